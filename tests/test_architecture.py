"""The package's import structure: no cycle inside ``qcar_id``, no module importing a layer above.

The graph is read from the source (``ast``; nothing is imported): every
``import`` and ``from ... import`` of a ``qcar_id`` module, at module level and
inside functions alike (a function-level import is still a dependency, only a
later one), relative imports resolved against the importing module.  Imports under
``if TYPE_CHECKING:`` serve annotations only and are not counted.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "qcar_id"

#: Layers, lowest first: a module may import its own layer and those below it.
#: Keys are module names or package prefixes (the longest matching prefix wins).
LAYERS: dict[str, int] = {
    # foundations: no qcar_id imports but each other
    "qcar_id": 0, "qcar_id.__main__": 7, "qcar_id.errors": 0, "qcar_id._io": 0,
    "qcar_id.params": 0, "qcar_id.model": 0, "qcar_id.records": 0, "qcar_id.document": 0,
    "qcar_id._result": 0, "qcar_id._dask": 0, "qcar_id._worker_plugin": 0,
    # signals and numbers derived from records and the model
    "qcar_id.simulate": 1, "qcar_id.excitation": 1, "qcar_id.metrics": 1,
    "qcar_id.liftoff": 1, "qcar_id.frf": 1, "qcar_id.fit": 1, "qcar_id.importers": 1,
    "qcar_id.chain": 1,
    # the estimators
    "qcar_id.estimator": 2,
    # scoring the estimators
    "qcar_id.evaluation": 3,
    # studies, reports and batches built on everything below
    "qcar_id.studies": 4, "qcar_id.montecarlo": 4, "qcar_id.batch": 4,
    # the fitted model and its estimators out to the tools that run rigs, and the live loop
    "qcar_id.export": 4, "qcar_id.live": 4,
    # what `qcar-id info` reports: a record file, or the compiled-code cache of the fit
    "qcar_id.info": 4,
    "qcar_id.report": 5,
    # the front door's functions (qcar_id/__init__.py names them lazily): over every library layer
    "qcar_id.api": 5,
    # the command line
    "qcar_id.commands": 6, "qcar_id.cli": 7,
}
#: The layer of a module the table does not name (a package added later): between the
#: evaluation and the commands, so it may use any library layer and the CLI may use it;
#: give it a row above to hold it lower.
DEFAULT_LAYER = 4


def modules() -> dict[str, Path]:
    """Every module of the package by dotted name."""
    out = {}
    for path in sorted(PKG.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _resolve(name: str, known: set[str]) -> str | None:
    """The ``qcar_id`` module ``name`` refers to (a name inside a module: that module)."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def import_graph(unresolved: list[str] | None = None) -> dict[str, set[str]]:
    """Module -> the ``qcar_id`` modules it imports (anywhere in its source).

    Imports of a ``qcar_id`` module that does not exist are appended to ``unresolved``.
    """
    mods = modules()
    known = set(mods)
    graph: dict[str, set[str]] = {}
    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"
        base = mod.split(".") if is_pkg else mod.split(".")[:-1]
        deps: set[str] = set()
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        # imports under `if TYPE_CHECKING:` are for annotations only, never run
        typing_only = {id(n) for blk in ast.walk(tree) if isinstance(blk, ast.If)
                       and getattr(blk.test, "id", getattr(blk.test, "attr", None)) == "TYPE_CHECKING"
                       for stmt in blk.body for n in ast.walk(stmt)}
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
                need = targets
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    head = base[: len(base) - node.level + 1]
                    stem = ".".join(head + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                # "from .x import y": y may be a submodule or a name in x
                targets = [f"{stem}.{a.name}" for a in node.names]
                need = [stem]
            else:
                continue
            if unresolved is not None:
                unresolved += [f"{mod}:{node.lineno} imports {n}" for n in need
                               if (n == "qcar_id" or n.startswith("qcar_id.")) and n not in known]
            for t in targets:
                if t == "qcar_id" or t.startswith("qcar_id."):
                    r = _resolve(t, known)
                    if r is not None and r != mod:
                        deps.add(r)
        graph[mod] = deps
    return graph


def layer(mod: str) -> int:
    name = mod
    while name:
        if name in LAYERS:
            return LAYERS[name]
        name = name.rpartition(".")[0]
    return DEFAULT_LAYER


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a closed path of module names, or ``None``."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if d not in state:
                found = visit(d)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def _is_parent_package(a: str, b: str) -> bool:
    """Whether ``b`` is a package that contains ``a`` (importing ``a`` runs ``b/__init__``)."""
    return a.startswith(b + ".")


def test_the_graph_sees_both_kinds_of_import():
    # a module-level and a function-level import that exist today, so the walk cannot
    # silently read nothing
    g = import_graph()
    assert "qcar_id.estimator.base" in g["qcar_id.estimator.openloop"]
    assert "qcar_id.evaluation.text" in g["qcar_id.evaluation.scoring"]  # inside report()
    assert "qcar_id.evaluation.run" in g["qcar_id.evaluation"]


def test_every_package_import_names_a_module_that_exists():
    # a relative import one level too shallow after a move fails only when its function runs
    bad: list[str] = []
    import_graph(bad)
    assert not bad, "\n".join(bad)


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle_inside_the_package():
    g = import_graph()
    # a package's __init__ importing its own submodules is how packages work; a
    # submodule importing its package's __init__ back is a cycle only if that __init__
    # imports the submodule, which the graph shows as such
    cycle = find_cycle(g)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_no_module_imports_a_layer_above_its_own():
    g = import_graph()
    bad = sorted(f"{m} (layer {layer(m)}) imports {d} (layer {layer(d)})"
                 for m, deps in g.items() for d in deps
                 if layer(d) > layer(m) and not _is_parent_package(m, d))
    assert not bad, "\n".join(bad)


def test_the_layer_table_names_existing_modules():
    # a row for a module that is gone is a stale table; rows for packages that other
    # branches add (frf/, studies/, report/, importers/) match their prefix when they land
    mods = modules()
    future = {"qcar_id.importers"}
    for name in LAYERS:
        assert name in future or any(m == name or m.startswith(name + ".") for m in mods), name


def test_estimators_never_import_the_scoring_layer():
    g = import_graph()
    for m, deps in g.items():
        if m.startswith("qcar_id.estimator"):
            assert not {d for d in deps if d.startswith(("qcar_id.evaluation", "qcar_id.commands"))}, m


@pytest.mark.parametrize("module", ["qcar_id.estimator.kalman", "qcar_id.estimator"])
def test_importing_the_estimators_loads_no_scoring_or_cli(module):
    code = (f"import sys, {module}; "
            "print(sorted(m for m in sys.modules if m.startswith(('qcar_id.evaluation', "
            "'qcar_id.commands', 'qcar_id.cli'))))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, check=True)
    assert proc.stdout.strip() == "[]", proc.stdout


def private_imports() -> list[tuple[str, int, str, str]]:
    """``(module, line, from_module, name)`` for every use of a private name (one
    underscore, not a dunder) that another ``qcar_id`` module defines: see :func:`scan_private`.
    A private *module* (``qcar_id._io``, ``qcar_id.fit._compile``) is the package's own and not
    counted: its public names are what it offers the rest of the package."""
    mods = modules()
    known = set(mods)
    out = []
    for mod, path in mods.items():
        out += scan_private(mod, path.name == "__init__.py", path.read_text(encoding="utf-8"), known)
    return out


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def scan_private(mod: str, is_package: bool, text: str, known: set) -> list[tuple[str, int, str, str]]:
    """The private-name uses in one module's source ``text``, two kinds:

    * ``from X import _name`` where ``X`` is another ``qcar_id`` module (relative or
      absolute, at module level or inside a function);
    * ``M._name`` (also ``M.sub._name``) where ``M`` is bound in this source to another
      ``qcar_id`` module, by ``import qcar_id.x as M``, ``from qcar_id import x`` or
      ``from . import x``.

    ``_name`` that is itself a module (``from ..fit import _compile``) is a private module,
    not a private name, and is not reported."""
    base = mod.split(".") if is_package else mod.split(".")[:-1]
    tree = ast.parse(text)
    out = []
    bound: dict[str, str] = {}  # local name -> the qcar_id module it stands for
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == "qcar_id" or a.name.startswith("qcar_id."):
                    if a.asname:
                        bound[a.asname] = a.name
                    else:  # "import qcar_id.x" binds qcar_id
                        bound["qcar_id"] = "qcar_id"
            continue
        if not isinstance(node, ast.ImportFrom):
            continue
        if node.level:
            stem = ".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else []))
        else:
            stem = node.module or ""
        if not (stem == "qcar_id" or stem.startswith("qcar_id.")):
            continue
        for a in node.names:
            if f"{stem}.{a.name}" in known:
                bound[a.asname or a.name] = f"{stem}.{a.name}"
        if stem == mod:
            continue
        out += [(mod, node.lineno, stem, a.name) for a in node.names
                if _private(a.name) and f"{stem}.{a.name}" not in known]
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and _private(node.attr)):
            continue
        chain, v = [], node.value
        while isinstance(v, ast.Attribute):
            chain.append(v.attr)
            v = v.value
        if not (isinstance(v, ast.Name) and v.id in bound):
            continue
        target = ".".join([bound[v.id], *reversed(chain)])
        if target in known and target != mod and f"{target}.{node.attr}" not in known:
            out.append((mod, node.lineno, target, node.attr))
    return sorted(set(out))


def test_private_imports_are_found():
    known = set(modules())
    src = ("from .common import _LABEL, ESTIMATES\n"
           "def f():\n    from ..records import _open\n"
           "from .._io import dumps\nfrom ..fit import _compile\nfrom numpy import _x\n"
           "from .. import model\nimport qcar_id.fit.solver as solver\nimport numpy as np\n"
           "model._P(1); model.linear._hermite_discretize; solver._Stop; np._x; model.lti\n"
           "self._x; _compile.compiled_c\n")
    found = {(s, n) for _, _, s, n in scan_private("qcar_id.studies.text", False, src, known)}
    # relative imports, also inside a function; attributes of an imported module, also
    # through a subpackage; a private module is not a private name; another package's private
    # names are its own business
    assert found == {("qcar_id.studies.common", "_LABEL"), ("qcar_id.records", "_open"),
                     ("qcar_id.model", "_P"), ("qcar_id.model.linear", "_hermite_discretize"),
                     ("qcar_id.fit.solver", "_Stop")}


#: Private names one module may take from another (``module: {(from_module, name)}``), each
#: with its reason.  Empty: what one module uses of another is public there.
PRIVATE_ALLOWED: dict[str, set[tuple[str, str]]] = {}


def test_no_module_uses_another_modules_private_names():
    # issue 25: "nothing imports another module's private names", over all of qcar_id/ (the
    # tests may: they are not the package)
    bad = [f"{m}:{line} uses {n} of {s}" for m, line, s, n in private_imports()
           if (s, n) not in PRIVATE_ALLOWED.get(m, set())]
    assert not bad, "\n".join(bad)


# ---------------------------------------------------------------------------------------
# One definition of the car (issue 23): the equations of motion are written in
# qcar_id/model/ only (qcar_id.model.equations.car); every other module takes them from there.

#: Names the equations use for the masses and for the spring and damper coefficients
#: (locals, attributes ``p.m_s``, keys ``th["m_s"]`` and index constants ``th[M_S]``).
_MASSES = {"ms", "mu", "m_s", "m_u", "_MS", "_MU", "M_S", "M_U"}
_COEFS = {"ks", "ku", "bs", "bu", "bsf", "k_s", "k_u", "b_s", "b_u", "b_sf",
          "_KS", "_KU", "_BS", "_BU", "_BSF", "K_S", "K_U", "B_S", "B_U", "B_SF"}
#: Where the equations may be written: the model package, and the nonlinear car's own
#: right-hand side (qcar_id.extended.rhs: the same forces with the extensions; with none it
#: is model.equations.car, which tests/test_model.py checks).
_EQUATIONS_HOME = ("qcar_id/model/",)
_EQUATIONS_ALSO = {("qcar_id/extended.py", "rhs")}


def _names(node) -> set[str]:
    out: set[str] = set()
    for n in ast.walk(node):
        if isinstance(n, ast.Name):
            out.add(n.id)
        elif isinstance(n, ast.Attribute):
            out.add(n.attr)
        elif isinstance(n, ast.Constant) and isinstance(n.value, str):
            out.add(n.value)
    return out


_ARITH = (ast.BinOp, ast.UnaryOp, ast.Name, ast.Attribute, ast.Subscript, ast.Constant,
          ast.Tuple, ast.operator, ast.unaryop, ast.expr_context, ast.Slice)


def car_equations(source: str, filename: str = "<source>") -> list[tuple[int, str, str]]:
    """``(line, function, expression)`` of every place ``source`` writes the car's equations:
    a division by a mass of a term made of spring or damper coefficients (``ks / ms``,
    ``-(bs + bsf) / ms``, a force summed from ``k_s`` and ``b_s`` terms and then divided by
    ``th["m_s"]``), or a sum of two different coefficients (``bs + bsf``, ``ks + ku``)."""
    tree = ast.parse(source, filename)
    owner: dict[int, ast.AST] = {}  # node -> its innermost function (or the module)

    def visit(node, fn):
        for child in ast.iter_child_nodes(node):
            owner[id(child)] = fn
            visit(child, child if isinstance(child, (ast.FunctionDef, ast.Lambda)) else fn)

    visit(tree, tree)
    nodes = list(ast.walk(tree))
    out = []
    for fn in {id(f): f for f in owner.values()}.values():
        name = getattr(fn, "name", "<module>")
        mine = [n for n in nodes if owner.get(id(n)) is fn]
        # a local computed by arithmetic from coefficients carries them (F_s = k_s d + b_s d')
        tainted = set(_COEFS)
        assigns = [n for n in mine if isinstance(n, (ast.Assign, ast.AugAssign))
                   and all(isinstance(x, _ARITH) for x in ast.walk(n.value))]
        while True:
            grown = set(tainted)
            for a in assigns:
                if _names(a.value) & tainted:
                    for t in (a.targets if isinstance(a, ast.Assign) else [a.target]):
                        grown |= {n.id for n in ast.walk(t) if isinstance(n, ast.Name)}
            if grown == tainted:
                break
            tainted = grown
        for n in mine:
            if not isinstance(n, ast.BinOp):
                continue
            left, right = _names(n.left), _names(n.right)
            if isinstance(n.op, ast.Div) and left & tainted and right & _MASSES \
                    and not right & _COEFS:
                out.append((n.lineno, name, ast.unparse(n)))
            elif isinstance(n.op, (ast.Add, ast.Sub)) and left & _COEFS and right & _COEFS \
                    and left & _COEFS != right & _COEFS \
                    and all(isinstance(x, (ast.Name, ast.Attribute, ast.Subscript))
                            for x in (n.left, n.right)):
                out.append((n.lineno, name, ast.unparse(n)))
    return sorted(set(out))


def test_the_scan_finds_the_equations_where_they_are_written():
    # the one definition is found (the scan cannot silently read nothing) ...
    home = car_equations((PKG / "model" / "equations.py").read_text(encoding="utf-8"))
    assert any("/ th[M_S]" in e for _, _, e in home) and any("/ th[M_U]" in e for _, _, e in home)
    # ... and so is the nonlinear car's right-hand side, the one allowed elsewhere
    assert any(f == "rhs" for _, f, _ in car_equations((PKG / "extended.py").read_text(encoding="utf-8")))


@pytest.mark.parametrize("planted", [
    # the former numpy copy (model.py) and CasADi copy (fit/symbolic.py)
    "def A(p):\n    ms, mu, ks, ku, bs, bu, bsf = p.as_array()\n"
    "    return [[-ks / ms, -(bs + bsf) / ms, ks / ms, bs / ms]]\n",
    "def A(th):\n    ms, ks = th[0], th[2]\n    return ca.horzcat(-ks / ms, 0)\n",
    # the hand-written derivative lanes of fit/_nummats.py
    "def lanes(th):\n    A[1 + _KS, 1, 0] = -th[_KS] / th[_MS]\n",
    # a right-hand side summing the forces before dividing by the mass
    "def f(x, th):\n    F = th['k_s'] * (x[2] - x[0])\n    acc = F - x[1]\n    return acc / th['m_s']\n",
    "def g(p):\n    return p.k_s + p.k_u\n",
])
def test_the_scan_catches_a_planted_copy(planted):
    assert car_equations(planted)


def test_no_module_outside_the_model_writes_the_car_equations():
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith(_EQUATIONS_HOME):
            continue
        bad += [f"{rel}:{line} in {fn}: {expr}"
                for line, fn, expr in car_equations(path.read_text(encoding="utf-8"), rel)
                if (rel, fn) not in _EQUATIONS_ALSO]
    assert not bad, ("the car's equations are written outside qcar_id/model/ "
                     "(use qcar_id.model.equations):\n" + "\n".join(bad))

#: the car's quantities as a C source would name them: the parameters (thesis names and the
#: short forms), the impedances and dynamic stiffnesses, the denominator, the states
_C_PHYSICS = {"m_s", "m_u", "k_s", "k_u", "b_s", "b_u", "b_sf", "ms", "mu", "ks", "ku", "bs",
              "bu", "bsf", "Z_s", "Z_u", "D_s", "D_u", "Zs", "Zu", "Ds", "Du", "Delta", "DuZs",
              "x_s", "x_u", "xs", "xu", "dDs", "dDu", "dZs", "dDelta", "F_t"}


def c_physics(source: str) -> list[str]:
    """Identifiers of the car's physics in C ``source``, comments left out."""
    import re

    code = re.sub(r"/\*.*?\*/|//[^\n]*", " ", source, flags=re.DOTALL)
    return sorted(set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", code)) & _C_PHYSICS)


def test_the_c_scan_catches_the_hand_derived_model():
    # the hand-written loops the generated model replaced (kept as references)
    for ref in (ROOT / "tests" / "fdpass_scalar.c", ROOT / "benchmarks" / "fdpass_hand.c"):
        assert {"ks", "ku", "Zs", "Delta"} <= set(c_physics(ref.read_text(encoding="utf-8")))


def test_the_package_c_sources_hold_no_physics():
    # the model-independent loops only: the frequency-domain pass's model is generated from
    # the one definition (qcar_id/fit/_fdpass.py generated_source), never written in C
    csrc = sorted((PKG / "fit" / "csrc").glob("*.[ch]"))
    assert any(p.name == "fdpass.c" for p in csrc)
    bad = {p.name: c_physics(p.read_text(encoding="utf-8")) for p in csrc}
    assert not any(bad.values()), f"the car's physics written in C: {bad}"

# --- the library writes only what a caller gave it -----------------------------------------

#: Calls that write a file: ``open``/``h5py.File`` in a writing mode, and these names (a
#: method or a function: pandas, matplotlib, scipy.io, pathlib, and qcar_id._io's helpers).
WRITE_CALLS = {"savefig", "to_csv", "to_parquet", "to_hdf", "to_excel", "savetxt", "savemat",
               "write_text", "write_bytes", "mkdir", "makedirs", "unlink", "rename",
               "write_text_atomic", "atomic_path", "save_figure", "output_folder", "all_or_none",
               "write_records", "write_random_record", "mkstemp", "NamedTemporaryFile", "mkdtemp"}
OPENERS = {"open", "File"}

#: The writer functions of the library (outside qcar_id.commands and qcar_id.cli): the
#: function (``module:qualname``, nested functions count as their outer one) and the
#: parameter the caller passes the path in (``self``: a writer object given its path when
#: made).  A write anywhere else is a library module writing a file nobody gave it.
WRITERS = {
    "qcar_id._plot:finish_figure": "path", "qcar_id._result:Result.save": "path",
    "qcar_id.batch.engine:_write_table": "out_dir", "qcar_id.batch.engine:run_batch": "out_dir",
    "qcar_id.evaluation.run:run_evaluate": "csv",
    "qcar_id.evaluation.streamed:evaluate_stream": "csv",
    "qcar_id.evaluation.streamed:_CsvWriter.write": "self",
    "qcar_id.export:_write_mat": "path", "qcar_id.export:export_fit": "out",
    "qcar_id.live.loop:LiveLog.__init__": "path", "qcar_id.live.loop:LiveLog.flush": "self",
    "qcar_id.montecarlo:run_montecarlo": "out_dir",
    "qcar_id.records:write_records": "path", "qcar_id.simulate:write_random_record": "path",
    "qcar_id.simulate:write_random": "path", "qcar_id.simulate:_write_simulated": "path",
    "qcar_id.report.build:_check_and_build": "opts", "qcar_id.report.build:_build": "out",
    "qcar_id.report.sections.record:render_record": "figdir",
    "qcar_id.studies.plot:plot_integrator_grid": "path",
    "qcar_id.studies.plot:plot_integrator_study": "plot_dir",
}
#: Modules that write by design: qcar_id._io (the atomic-write primitives every writer
#: uses, on the paths it is handed) and qcar_id.fit._compile (the compiled-code cache in the
#: user's cache folder, $QCAR_ID_CACHE or ~/.cache/qcar-id; docs/cli/info.md).
WRITING_MODULES = ("qcar_id._io", "qcar_id.fit._compile")


def write_sites() -> list[tuple[str, str, int, str, tuple[str, ...]]]:
    """``(module, owner, line, call, owner's parameters)`` of every write call in the library
    outside the CLI; ``owner`` is the outermost function (``Class.method`` for a method)."""
    out = []
    for mod, path in modules().items():
        if mod.startswith("qcar_id.commands") or mod == "qcar_id.cli":
            continue

        def visit(node, scope, owner, params, mod=mod):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and owner is None:
                owner = ".".join([*scope, node.name])
                params = tuple(a.arg for a in [*node.args.posonlyargs, *node.args.args,
                                               *node.args.kwonlyargs])
            if isinstance(node, ast.ClassDef) and owner is None:
                scope = [*scope, node.name]
            if isinstance(node, ast.Call):
                f = node.func
                name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
                if name in OPENERS:
                    modes = node.args[1:2] + [k.value for k in node.keywords if k.arg == "mode"]
                    if any(isinstance(m, ast.Constant) and isinstance(m.value, str)
                           and set(m.value) & set("wax+") for m in modes):
                        out.append((mod, owner or "<module>", node.lineno, name, params))
                elif name in WRITE_CALLS:
                    out.append((mod, owner or "<module>", node.lineno, name, params))
            for c in ast.iter_child_nodes(node):
                visit(c, scope, owner, params, mod)

        visit(ast.parse(path.read_text(encoding="utf-8")), [], None, ())
    return out


def test_write_scan_sees_the_writers():
    found = {(m, o) for m, o, _, _, _ in write_sites()}
    # an h5py.File(..., "w") and a DataFrame.to_csv inside a method's nested function
    assert ("qcar_id.records", "write_records") in found
    assert ("qcar_id.evaluation.streamed", "_CsvWriter.write") in found


def test_no_library_module_writes_a_file_it_was_not_given():
    bad = [f"{m}:{line} {o} calls {call}" for m, o, line, call, _ in write_sites()
           if not m.startswith(WRITING_MODULES) and f"{m}:{o}" not in WRITERS]
    assert not bad, bad


def test_every_listed_writer_takes_its_path_from_the_caller():
    params = {f"{m}:{o}": p for m, o, _, _, p in write_sites()}
    stale = sorted(set(WRITERS) - set(params))
    assert not stale, f"listed writers that write nothing (drop them): {stale}"
    missing = {k: (WRITERS[k], params[k]) for k in WRITERS if WRITERS[k] not in params[k]}
    assert not missing, missing


# --- a command is argument handling and one call (issue 25) --------------------------------

#: The command line's vocabulary (parsing, checking outputs, printing, the tail): calls into
#: these are argument handling and printing, not work.
COMMAND_VOCABULARY = ("qcar_id.commands._common", "qcar_id.commands._coerce",
                      "qcar_id.commands._emit", "qcar_id.commands._help")
#: Library modules a command may call freely: the exceptions (a usage error raised), the
#: atomic I/O primitives and the progress display (a command does I/O).
COMMAND_FREE_MODULES = ("qcar_id.errors", "qcar_id._io", "qcar_id._progress")
#: Readers that turn a path argument into the object the library takes (a record, one read
#: in chunks, a parameter set, a model structure, a channel map), and the writer of a record to the path the user gave (the
#: HDF5 counterpart of ``emit``: a command does I/O).
ARGUMENT_READERS = {("qcar_id.records", "read_record"), ("qcar_id.records", "read_records"),
                    ("qcar_id.stream", "open_record"), ("qcar_id.params", "load_params"),
                    ("qcar_id.structure", "load_model"), ("qcar_id.importers", "load_map"),
                    ("qcar_id.records", "write_records")}
#: Calls whose value is printed: a library function directly inside one of these is a
#: presenter of a result (``typer.echo(checks_report(result.checks))``), not work.
PRINTERS = {"echo", "secho", "echo_report", "note", "warn"}

#: Commands that still do more than one call's work, with the number of library functions
#: they call (measured by this test when it was written: 18 of 23 commands).  This list
#: only shrinks: a listed command may not call more, and one that satisfies the rule fails
#: the test until its row is removed.
COMMANDS_PENDING: dict[str, int] = {}


def command_functions() -> dict[str, object]:
    """``"fit"``, ``"simulate random"``, ...: the callback of every command of ``qcar-id``, as
    registered on the Typer apps the root group builds (qcar_id.cli.COMMANDS)."""
    from qcar_id import cli

    out = {}
    for name, (_mod, _attr, is_group) in cli.COMMANDS.items():
        obj = cli._typer_app(name)
        if is_group:
            for info in obj.registered_commands:
                out[f"{name} {info.name or info.callback.__name__}"] = info.callback
        else:
            out[name] = obj
    return out


class _CommandScan:
    """The library functions a command's code calls (see :func:`command_work`)."""

    def __init__(self):
        self.mods = modules()
        self.trees: dict[str, ast.Module] = {}

    def tree(self, mod: str) -> ast.Module:
        if mod not in self.trees:
            self.trees[mod] = ast.parse(self.mods[mod].read_text(encoding="utf-8"))
        return self.trees[mod]

    def bindings(self, mod: str, nodes) -> dict[str, tuple[str, str | None]]:
        """Local name -> (module, name) for the imports among ``nodes`` (name ``None``: the
        local name is the module itself)."""
        base = mod.split(".") if self.mods[mod].name == "__init__.py" else mod.split(".")[:-1]
        out: dict[str, tuple[str, str | None]] = {}
        for node in nodes:
            if isinstance(node, ast.ImportFrom):
                stem = (".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else []))
                        if node.level else node.module or "")
                for a in node.names:
                    out[a.asname or a.name] = self.target(stem, a.name)
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.asname:
                        out[a.asname] = (a.name, None)
        return out

    def target(self, stem: str, name: str) -> tuple[str, str | None]:
        """What ``from stem import name`` binds: a submodule (``(module, None)``) or a name
        of ``stem`` (a package that re-exports a function under its submodule's name gives
        the function, as Python does)."""
        import importlib
        import types

        full = f"{stem}.{name}"
        if full in self.mods and stem.startswith("qcar_id"):
            if not isinstance(getattr(importlib.import_module(stem), name, None), types.ModuleType):
                return stem, name
            return full, None
        return stem, name

    def function(self, mod: str, name: str):
        return next((n for n in self.tree(mod).body
                     if isinstance(n, ast.FunctionDef) and n.name == name), None)

    def work(self, mod: str, fn: ast.FunctionDef, seen: set, out: dict[str, str]) -> None:
        import importlib

        from qcar_id._settings import Settings

        if (mod, fn.name) in seen:
            return
        seen.add((mod, fn.name))
        names = self.bindings(mod, self.tree(mod).body)
        names.update(self.bindings(mod, list(ast.walk(fn))))
        printed = set()
        for n in ast.walk(fn):
            if isinstance(n, ast.Call) and getattr(n.func, "id", getattr(n.func, "attr", "")) in PRINTERS:
                printed |= {id(a) for a in n.args if isinstance(a, ast.Call)}
        for n in ast.walk(fn):
            if not isinstance(n, ast.Call):
                continue
            f, target = n.func, None
            if isinstance(f, ast.Name) and f.id in names:
                target = names[f.id]
            elif isinstance(f, ast.Name) and self.function(mod, f.id) is not None:
                target = (mod, f.id)  # a helper of the same module
            elif isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) \
                    and names.get(f.value.id, ("", ""))[1] is None:
                target = (names[f.value.id][0], f.attr)  # module.function(...)
            if target is None or not target[0].startswith("qcar_id") or target[1] is None:
                continue
            m, name = target
            if m.startswith("qcar_id.commands"):
                helper = None if m in COMMAND_VOCABULARY else self.function(m, name)
                if helper is not None:  # a command's helper: its calls are the command's
                    self.work(m, helper, seen, out)
                continue
            if m == "qcar_id.cli" or m.startswith(COMMAND_FREE_MODULES) \
                    or (m, name) in ARGUMENT_READERS or id(n) in printed:
                continue
            obj = getattr(importlib.import_module(m), name, None)
            if isinstance(obj, type) and issubclass(obj, (Settings, Exception)):
                continue  # the settings object built from the arguments; a usage error
            out.setdefault(f"{m}.{name}", f"{mod}:{n.lineno}")


def command_work(callback) -> dict[str, str]:
    """The library functions a command calls: ``{"module.function": "where"}``.

    The rule of issue 25 ("no command module holds more than argument handling and one
    call"), read from the source (``ast``):

    * the code scanned is the command's function and, transitively, every function of
      ``qcar_id.commands`` it calls (a helper's calls are the command's) but those of the
      vocabulary modules :data:`COMMAND_VOCABULARY` (parsing, output checks, ``emit``,
      printing);
    * a call counts when it names a function of a ``qcar_id`` module outside
      ``qcar_id.commands`` and ``qcar_id.cli``, by an imported name or ``module.function``;
    * not counted: :data:`COMMAND_FREE_MODULES`, the :data:`ARGUMENT_READERS`, settings
      classes (subclasses of ``qcar_id._settings.Settings``: the arguments as one object)
      and exceptions, and a call that is a direct argument of a :data:`PRINTERS` call (a
      presenter of a result).  A method called on an object (``result.report()``) is not
      resolved and not counted: a command hands results on.

    A command satisfies the rule when it calls at most one library function, counted over
    all of its branches (a command with modes calls a library function that has them).
    """
    scan = _CommandScan()
    mod = callback.__module__
    out: dict[str, str] = {}
    scan.work(mod, scan.function(mod, callback.__name__), set(), out)
    return out


def test_the_command_scan_counts_calls_helpers_and_exemptions():
    # today's fit command reaches the library through helpers in commands/ (fit_auto,
    # compare_models) and calls the front door's fit_structure itself: the scan sees both
    cmds = command_functions()
    assert {"fit", "simulate random", "batch fit", "study montecarlo"} <= set(cmds)
    work = command_work(cmds["replay"])
    assert list(work) == ["qcar_id.live.replay"], work
    # readers, errors, settings classes and presenters are not counted (evaluate: one call)
    assert list(command_work(cmds["evaluate"])) == ["qcar_id.evaluation.run_evaluate"]


def test_every_command_is_argument_handling_and_one_call():
    cmds = command_functions()
    bad, done = [], []
    for name, cb in sorted(cmds.items()):
        work = command_work(cb)
        if name in COMMANDS_PENDING:
            if len(work) <= 1:
                done.append(name)
            elif len(work) > COMMANDS_PENDING[name]:
                bad.append(f"{name}: {len(work)} library calls, more than the "
                           f"{COMMANDS_PENDING[name]} listed: " + ", ".join(work))
            continue
        if len(work) > 1:
            bad.append(f"{name}: {len(work)} library calls: "
                       + ", ".join(f"{k} ({v})" for k, v in work.items()))
    assert not done, f"these commands satisfy the rule now: drop them from COMMANDS_PENDING: {done}"
    assert not bad, ("a command does more than argument handling and one library call (move "
                     "the work into one library function):\n" + "\n".join(bad))
    assert not set(COMMANDS_PENDING) - set(cmds), "COMMANDS_PENDING names a command that is gone"
