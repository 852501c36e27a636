"""The ``qcar-id`` process: what a command imports and builds, and option values converted
without pydantic giving what typer's own conversion gives (qcar_id/commands/_coerce.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import typer
import typer.main

from qcar_id.cli import COMMANDS, app
from qcar_id.commands import _coerce

ROOT = Path(__file__).resolve().parents[1]


def _walk(cmd, path=()):
    yield path, cmd
    for name, sub in getattr(cmd, "commands", {}).items():
        yield from _walk(sub, (*path, name))


def _outcome(fn, *args, **kwargs):
    try:
        v = fn(*args, **kwargs)
    except typer.BadParameter as exc:
        return ("error", exc.format_message())
    return ("value", type(v).__name__, repr(v))


VALUES = [None, "", "abc", "5", "007", "+5", "-3", " 5", "1_000", "1.5", "1.", ".5", "1e3",
          "-.5e+2", "1E-3", "inf", "nan", "0x10", "٣", 5, 0, 2.5, True, "x.h5", "/tmp", ".",
          str(ROOT / "pyproject.toml"), ("a", "b"), ["1", "2.5"], [], ("x.h5",)]


def test_plain_conversion_gives_what_typer_gives_for_every_option():
    from typer._coercion import build_runtime_param

    root = typer.main.get_command(app)
    n = 0
    for path, cmd in _walk(root):
        ctx = typer.Context(cmd, info_name=" ".join(path) or "qcar-id")
        for p in cmd.params:
            conv = _coerce.converter(p)
            if conv is None:
                continue
            n += 1
            ref = build_runtime_param(p.type_descriptor)
            for v in VALUES:
                if (p.multiple or p.nargs == -1) != isinstance(v, (list, tuple)) and v is not None:
                    continue  # click hands a repeatable option a tuple, a plain one a string
                got = _outcome(conv.coerce, v, p, ctx)
                want = _outcome(ref.coerce, v, param=p, ctx=ctx)
                assert got == want, (path, p.name, v)
    assert n > 300, n  # every command's options were compared


def test_every_option_of_the_cli_gets_the_plain_conversion():
    # no option of this CLI needs pydantic for its plain values (a new type would show here)
    root = typer.main.get_command(app)
    kept = [(path, p.name) for path, cmd in _walk(root) for p in cmd.params
            if _coerce.converter(p) is None]
    assert kept == [], kept


def _child(*args: str, env=None) -> subprocess.CompletedProcess:
    code = ("import runpy, sys, json\n"
            "sys.argv = ['qcar-id', *json.loads(sys.argv[1])]\n"
            "try:\n    runpy.run_module('qcar_id', run_name='__main__')\n"
            "except SystemExit:\n    pass\n"
            "print('MODULES ' + json.dumps(sorted(sys.modules)))\n")
    e = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    return subprocess.run([sys.executable, "-c", code, json.dumps(list(args))], capture_output=True,
                          text=True, env=e, cwd=ROOT, timeout=600)


def _modules(proc) -> set[str]:
    line = [x for x in proc.stdout.splitlines() if x.startswith("MODULES ")][-1]
    return set(json.loads(line[len("MODULES "):]))


def test_help_imports_no_numerics_and_fit_builds_only_fit(tmp_path):
    proc = _child("--help")
    mods = _modules(proc)
    assert "Exit codes" in proc.stdout and "fit" in proc.stdout
    assert not {"numpy", "casadi", "h5py", "scipy", "pydantic"} & mods, mods
    # a command's --help builds that command alone
    proc = _child("fit", "--help")
    mods = _modules(proc)
    assert "--domain" in proc.stdout
    assert "qcar_id.commands.fit" in mods
    assert not {"qcar_id.commands.batch", "qcar_id.commands.evaluate", "numpy", "pydantic"} & mods


def test_a_fit_process_imports_only_what_it_uses(tmp_path):
    rec = ROOT / "datasets" / "rig_random.h5"
    proc = _child("fit", str(rec), "--domain", "frequency", "--json",
                  env={"QCAR_ID_CACHE": str(tmp_path / "cache")})
    doc = json.loads(proc.stdout.split("\nMODULES ")[0])
    assert doc["solver"]["success"], proc.stderr
    mods = _modules(proc)
    unused = {"pydantic", "click", "scipy", "matplotlib", "pandas", "rich", "importlib.metadata",
              "qcar_id.commands.batch", "qcar_id.commands.simulate", "qcar_id.evaluation"}
    assert not unused & mods, unused & mods
    # the provenance still names scipy's version, read without importing it
    from importlib.metadata import version

    assert doc["provenance"]["versions"]["scipy"] == version("scipy")


def test_a_bad_value_still_gets_typers_message():
    from typer.testing import CliRunner

    r = CliRunner().invoke(app, ["fit", "x.h5", "--starts", "1.5"])
    assert r.exit_code == 2
    assert "Invalid value for '--starts'" in r.stderr and "valid integer" in r.stderr
    r = CliRunner().invoke(app, ["simulate", "random", "x.h5", "--duration", "abc"])
    assert r.exit_code == 2 and "valid number" in r.stderr


def test_the_lazy_root_lists_every_command_in_typers_order():
    root = typer.main.get_command(app)
    assert list(root.commands) == list(COMMANDS)
    # groups after the plain commands, as typer orders a group's commands
    groups = [n for n, (_, _, g) in COMMANDS.items() if g]
    assert list(COMMANDS)[-len(groups):] == groups
    assert "nosuch" not in root.commands
    with pytest.raises(KeyError):
        root.commands["nosuch"]
    study = root.commands["study"]
    assert list(study.commands) == ["integrators", "sensitivity", "montecarlo"]
    # building again (every CliRunner call does) registers montecarlo once
    again = typer.main.get_command(app).commands["batch"]
    assert list(again.commands).count("montecarlo") == 1


def test_the_cli_runs_blas_on_one_thread_unless_told_otherwise():
    code = ("import os, sys, qcar_id.cli\n"
            "assert 'numpy' not in sys.modules  # it reads them when it is imported\n"
            "print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'])\n")
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env["PYTHONPATH"] = str(ROOT)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         check=True).stdout.split()
    assert out == ["1", "1"]
    env["OPENBLAS_NUM_THREADS"] = "2"  # the caller's setting wins
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         check=True).stdout.split()
    assert out == ["2", "1"]
