"""The compiled-function cache across processes (qcar_id/fit/_compile.py ``compiled_for``):
a second process loads the object without building the expression graph, a broken or
mismatched entry is built again (never used), and ``QCAR_ID_CACHE`` says where it lives."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from qcar_id.fit import _compile

ROOT = Path(__file__).resolve().parents[1]

# the frequency-domain fit's compiled per-bin function obtained in a fresh process (the
# time-domain pass is hand-written C, cached by its source: qcar_id/fit/_tdpass.py): how it was
# obtained, whether its graph was built (the builder's code ran) and its value at one point
CHILD = r"""
import json, sys
import numpy as np
built = []
def prof(frame, event, arg):
    if event == "call" and frame.f_code.co_name == "_bin_jacobian":
        built.append(1)
sys.setprofile(prof)
from qcar_id.fit.freqdomain import _rj_function
binmap, how = _rj_function(("a_s", "a_u"), (False, False), -1, 8)
sys.setprofile(None)
fbj = binmap.fbj
rng = np.random.default_rng(3)
V = np.zeros(fbj.nnz_in(0)); V[:7] = 0.05
pref = np.array([246.0, 45, 33000, 385000, 1400, 100, 10])
d = rng.normal(0, 1.0, fbj.nnz_in(2))
d[0] = 2 * np.pi * 3.0  # a bin at 3 Hz
out = fbj(V, pref, d)
print(json.dumps({"status": how, "built": bool(built), "cost": float(out[0]),
                  "g": [float(x) for x in np.asarray(out[1]).ravel()]}))
"""


def _child(cache: Path, **env) -> dict:
    e = {**os.environ, "PYTHONPATH": str(ROOT), "QCAR_ID_CACHE": str(cache), **env}
    if "QCAR_ID_NO_COMPILE" not in env:
        e.pop("QCAR_ID_NO_COMPILE", None)
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=e,
                         cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_a_second_process_loads_the_step_and_a_broken_entry_is_built_again(tmp_path):
    if _compile._compiler() is None:
        pytest.skip("no C compiler: nothing is compiled or cached")
    cache = tmp_path / "cache"
    ref = _child(tmp_path / "unused", QCAR_ID_NO_COMPILE="1")  # the interpreted graph
    assert ref["status"] == "interpreted" and ref["built"]
    first = _child(cache)
    assert first["status"] == "compiled" and first["built"]
    (so,) = cache.glob("qcar_freq_bin_a_s_a_unn_welch-*.so")
    meta = so.with_suffix(".json")
    assert json.loads(meta.read_text())["name"] == "qcar_freq_bin_a_s_a_unn_welch"
    # the compiled object computes what the graph does
    assert first["cost"] == pytest.approx(ref["cost"], rel=1e-12)
    assert first["g"] == pytest.approx(ref["g"], rel=1e-10, abs=1e-12 * max(map(abs, ref["g"])))
    # a second process: loaded, the graph not built, the same numbers to the last bit
    second = _child(cache)
    assert second == {**first, "status": "cached", "built": False}
    assert not list((tmp_path / "unused").glob("*.so"))  # only QCAR_ID_CACHE was written

    # a broken object: built and compiled again, not used
    so.write_bytes(b"not a shared object")
    third = _child(cache)
    assert third["status"] == "compiled" and third["built"] and third["cost"] == first["cost"]
    assert _child(cache)["status"] == "cached"
    # a sidecar that does not describe the object (another function under this name)
    doc = json.loads(meta.read_text())
    meta.write_text(json.dumps({**doc, "in": [[1, 1], [1, 1]]}))
    fourth = _child(cache)
    assert fourth["status"] == "compiled" and fourth["built"] and fourth["cost"] == first["cost"]
    assert json.loads(meta.read_text())["in"] == doc["in"]
    # no sidecar at all: built again too
    meta.unlink()
    assert _child(cache)["status"] == "compiled" and meta.exists()


def test_the_code_version_follows_the_builders_code(tmp_path, monkeypatch):
    def build_a():
        return 1

    def build_b():
        return 1

    assert _compile.code_version(build_a) != _compile.code_version(build_b)
    assert _compile.code_version(build_a) == _compile.code_version(build_a)
    # an edited source file of the builder's module gives a new version
    mod = tmp_path / "qcar_cache_probe.py"
    mod.write_text("def build():\n    return 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import qcar_cache_probe

    v1 = _compile.code_version(qcar_cache_probe.build)
    mod.write_text("def build():\n    return 2\n")
    monkeypatch.setattr(_compile, "_SOURCES", {})  # a new process reads the file again
    assert _compile.code_version(qcar_cache_probe.build) != v1


def test_the_key_holds_platform_architecture_and_compiler_version(monkeypatch):
    import platform
    import shutil

    cc = _compile._compiler()
    if cc is None:
        pytest.skip("no C compiler")
    path = shutil.which(cc)
    line = subprocess.run([path, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    assert _compile.toolchain() == f"{sys.platform}|{platform.machine()}|{path}|{line.strip()}"
    monkeypatch.setenv("QCAR_ID_CC", "")  # no compiler
    assert _compile.toolchain().endswith("|none|none")


def _with_version(monkeypatch, version):
    """This process's compiler as if ``cc --version`` had said ``version``."""
    import shutil

    path = shutil.which(_compile._compiler())
    monkeypatch.setitem(_compile._TOOLCHAIN, path, f"{sys.platform}|x|{path}|{version}")


def test_another_compiler_version_gives_another_object(tmp_path, monkeypatch):
    import casadi as ca

    if _compile._compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("QCAR_ID_CACHE", str(tmp_path))
    src = "double qcar_twice(double x) { return 2.0 * x; }\n"
    x = ca.SX.sym("x")
    fn = ca.Function("qcar_probe", [x], [2 * x])
    keys, names = [], []
    for version in ("gcc (A) 12.2.0", "gcc (A) 13.1.0"):
        _with_version(monkeypatch, version)
        keys.append(_compile.function_key(fn))
        assert _compile.compiled_c("twice", src) is not None
        names.append({p.name for p in tmp_path.glob("twice-*.so")})
    assert keys[0] != keys[1]
    assert len(names[0]) == 1 and len(names[1]) == 2  # the second version built its own
    # compiled_for too: one entry per compiler version
    for version in ("gcc (A) 12.2.0", "gcc (A) 13.1.0"):
        _with_version(monkeypatch, version)
        got, how = _compile.compiled_for("qcar_probe", (1,), lambda: fn, ())
        assert how == "compiled" and float(got(1.5)) == 3.0
    assert len(list(tmp_path.glob("qcar_probe-s*.so"))) == 2


def test_a_source_made_on_demand_is_made_only_to_build_and_its_key_names_the_object(
        tmp_path, monkeypatch):
    # compiled_c with a callable source (the bin pass's generated model): a cached object
    # loads without writing the source, and another key is another object
    if _compile._compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("QCAR_ID_CACHE", str(tmp_path))
    made = []

    def source():
        made.append(1)
        return "double qcar_thrice(double x) { return 3.0 * x; }\n"

    with pytest.raises(ValueError, match="key"):
        _compile.compiled_c("thrice", source)
    lib = _compile.compiled_c("thrice", source, key="v1")
    assert lib is not None and len(made) == 1
    monkeypatch.setattr(_compile, "_LOADED_C", {})  # as a fresh process
    assert _compile.compiled_c("thrice", source, key="v1") is not None and len(made) == 1
    assert _compile.compiled_c("thrice", source, key="v2") is not None and len(made) == 2
    assert len(list(tmp_path.glob("thrice-*.so"))) == 2


def test_the_bin_pass_loads_from_the_cache_without_generating_its_model(tmp_path, monkeypatch):
    from qcar_id.fit import _fdpass

    if _compile._compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.delenv("QCAR_ID_NO_COMPILE", raising=False)
    monkeypatch.setenv("QCAR_ID_CACHE", str(tmp_path))
    def bin_pass_generating():
        """the pass and whether its model was generated (a replaced physics_function would
        change the code the cache key is made of: watched instead)"""
        monkeypatch.setattr(_fdpass, "_FUNCS", {})
        built = []

        def prof(frame, event, arg):
            if event == "call" and frame.f_code.co_name == "physics_function":
                built.append(1)

        sys.setprofile(prof)
        try:
            return _fdpass.bin_pass(("a_u",), (False,), -1, 5), bool(built)
        finally:
            sys.setprofile(None)

    got, built = bin_pass_generating()
    assert got is not None and built
    monkeypatch.setattr(_compile, "_LOADED_C", {})  # as a fresh process
    got, built = bin_pass_generating()
    assert got is not None and not built


def test_the_bin_pass_key_follows_the_model_definition_and_the_loop(monkeypatch):
    # an edit of the one definition (equations.py), of the spectra, or of the loop's C gives
    # another object: the generated model is never stale
    from qcar_id.fit import _fdpass
    from qcar_id.model import equations, spectra

    args = (("a_s", "a_u"), [5, 5], ())
    k0 = _fdpass._key(*args)
    assert _fdpass._key(("a_s", "a_u"), [5, 5], (True, False)) != k0
    for mod in (equations, spectra):
        with monkeypatch.context() as m:
            m.setitem(_compile._SOURCES, mod.__file__, "an edited file")
            assert _fdpass._key(*args) != k0, mod.__name__
    with monkeypatch.context() as m:
        m.setattr(_fdpass, "_SOURCE", _fdpass._SOURCE + "\n")
        assert _fdpass._key(*args) != k0
    assert _fdpass._key(*args) == k0


def test_a_failed_marker_of_another_compiler_does_not_block_this_one(tmp_path, monkeypatch):
    if _compile._compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("QCAR_ID_CACHE", str(tmp_path))
    monkeypatch.setattr(_compile, "_MACHINE", ["dddd3333dddd3333"])
    src = "double qcar_twice(double x) { return 2.0 * x; }\n"
    native = _compile._CFLAGS_NATIVE
    refused = ("-fno-such-flag-qcar",) + _compile._CFLAGS_C
    tried = []  # the flags of each build the cache asked the compiler for
    real = _compile._cc_shared
    monkeypatch.setattr(_compile, "_cc_shared",
                        lambda cc, flags, *a, **k: tried.append(flags) or real(cc, flags, *a, **k))
    # compiler A refuses the native flags: the portable object, the refusal recorded
    _with_version(monkeypatch, "cc (A) 1.0")
    monkeypatch.setattr(_compile, "_CFLAGS_NATIVE", refused)
    assert _compile.compiled_c("twice", src, native=True) is not None
    assert len(list(tmp_path.glob("twice-dddd*.failed"))) == 1
    assert not list(tmp_path.glob("twice-dddd*.so")) and tried == [refused, _compile._CFLAGS_C]
    # A again (a new process: nothing loaded): its marker holds, the native build not tried
    monkeypatch.setattr(_compile, "_LOADED_C", {})
    tried.clear()
    assert _compile.compiled_c("twice", src, native=True) is not None
    assert tried == []
    # compiler B, same flags, same machine: tries the native build (and records its own
    # refusal) instead of taking A's marker for its own
    _with_version(monkeypatch, "cc (B) 2.0")
    assert _compile.compiled_c("twice", src, native=True) is not None
    assert tried == [refused, _compile._CFLAGS_C]
    assert len(list(tmp_path.glob("twice-dddd*.failed"))) == 2
    # compiler C, whose native flags work: its native object, A's and B's markers beside it
    _with_version(monkeypatch, "cc (C) 3.0")
    monkeypatch.setattr(_compile, "_CFLAGS_NATIVE", native)
    assert _compile.compiled_c("twice", src, native=True) is not None
    assert len(list(tmp_path.glob("twice-dddd*.so"))) == 1


def _fit(args, **env) -> tuple[dict, str]:
    e = {**os.environ, "PYTHONPATH": str(ROOT), **env}
    e.pop("QCAR_ID_NO_COMPILE", None)
    out = subprocess.run([sys.executable, "-m", "qcar_id", "fit", *args, "--json"],
                         capture_output=True, text=True, env=e, cwd=ROOT, timeout=900)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout), out.stderr


@pytest.mark.parametrize("domain", ["time", "frequency"])
def test_without_a_compiler_one_warning_line_and_the_same_answers(tmp_path, domain):
    """No compiler (QCAR_ID_CC naming none): the fit runs interpreted, says so in one line,
    and gives the compiled run's answers."""
    if _compile._compiler() is None:
        pytest.skip("no C compiler: nothing to compare the interpreted run with")
    args = ["datasets/rig_random.h5", "--domain", domain, "--wide", "--detrend"]
    want, err_c = _fit(args)
    got, err = _fit(args, QCAR_ID_CC=str(tmp_path / "no-such-cc"),
                    QCAR_ID_CACHE=str(tmp_path / "cache"))
    lines = [ln for ln in err.splitlines() if "C compiler" in ln]
    assert lines == [f"warning: no C compiler found (QCAR_ID_CC='{tmp_path / 'no-such-cc'}'): "
                     + _compile.SLOWER]
    assert "C compiler" not in err_c
    assert not (tmp_path / "cache").exists()  # nothing built, nothing cached
    for key in ("parameters", "std_errors"):
        for name, v in want[key].items():
            assert got[key][name] == pytest.approx(v, rel=1e-9), (key, name)
    for a, b in zip(want["quality"]["channels"], got["quality"]["channels"], strict=True):
        assert b["percent"] == pytest.approx(a["percent"], rel=1e-9)


def _cli(*args, env=None):
    from typer.testing import CliRunner

    from qcar_id.cli import app

    return CliRunner().invoke(app, [str(a) for a in args], env=env)


def test_info_cache_lists_and_clears_only_what_qcar_id_made(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    cache.mkdir()
    monkeypatch.setenv("QCAR_ID_CACHE", str(cache))
    h24, sig = "0123456789abcdef01234567", "fedcba9876543210"
    made = {  # names as the cache writes them, sizes chosen here
        f"qcar_td_pass_n4_y2_m7-{sig}-{h24}.so": 3000,       # native hand-written C
        f"qcar_sim_n4_y2-{h24}.so": 2000,                     # portable hand-written C
        f"qcar_fd_pass_a_s_a_u_5_5-{sig}-{h24}.failed": 0,   # a refused native build
        f"qcar_freq_bin_a_s_a_unn_welch-s{h24}.so": 5000,     # compiled_for object
        f"qcar_freq_bin_a_s_a_unn_welch-s{h24}.json": 120,    # and its sidecar
        f"qcar_ext_blk_0a1b2c3d4e-{h24}.so": 7000,            # compiled() CasADi object
        f".qcar_freq_bin_a_s_a_unn_welch-s{h24}.json.4242": 10,  # a sidecar write cut short
    }
    for name, size in made.items():
        (cache / name).write_bytes(b"x" * size)
    (cache / ".qcar-build-abc123").mkdir()  # an interrupted build's folder
    (cache / ".qcar-build-abc123" / "qcar_sim.c").write_bytes(b"y" * 400)
    theirs = ["notes.txt", "libfoo.so", f"other-{h24}.json", "sub"]  # not made by qcar-id
    for name in theirs[:3]:
        (cache / name).write_text("keep")
    (cache / "sub").mkdir()
    if _compile._compiler() is not None:  # one real object: its name is what the list reads
        assert _compile.compiled_c("qcar_probe_twice", "double f(double x) { return 2 * x; }\n")
        (real,) = cache.glob("qcar_probe_twice-*.so")
        made[real.name] = real.stat().st_size

    r = _cli("info", "--cache", "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["schema"] == "qcar-id.cache/1" and doc["folder"] == str(cache)
    got = {e["name"]: e for e in doc["entries"]}
    assert set(got) == set(made) | {".qcar-build-abc123"}
    for name, size in made.items():
        assert got[name]["size_bytes"] == size
    assert got[".qcar-build-abc123"]["size_bytes"] == 400
    assert doc["total_bytes"] == sum(made.values()) + 400
    kinds = {n: e["kind"] for n, e in got.items()}
    assert kinds[f"qcar_fd_pass_a_s_a_u_5_5-{sig}-{h24}.failed"] == "failed"
    assert kinds[f"qcar_freq_bin_a_s_a_unn_welch-s{h24}.json"] == "sidecar"
    assert kinds[".qcar-build-abc123"] == "partial"
    assert "tdpass.c" in got[f"qcar_td_pass_n4_y2_m7-{sig}-{h24}.so"]["builds"]
    assert got[f"qcar_td_pass_n4_y2_m7-{sig}-{h24}.so"]["machine"] == sig
    assert all(0 <= e["age_s"] < 3600 for e in got.values())

    text = _cli("info", "--cache")
    assert text.exit_code == 0
    assert text.stdout.splitlines()[0].startswith(f"compiled-code cache {cache}: ")
    assert f"{len(made) - 3} objects, 1 failed markers" in text.stdout

    r = _cli("info", "--cache", "--clear", "--json")
    assert r.exit_code == 0, r.output
    assert {e["name"] for e in json.loads(r.stdout)["entries"]} == set(got)
    assert sorted(p.name for p in cache.iterdir()) == sorted(theirs)
    assert json.loads(_cli("info", "--cache", "--json").stdout)["entries"] == []


def test_info_cache_options_that_do_not_go_together(tmp_path, monkeypatch):
    monkeypatch.setenv("QCAR_ID_CACHE", str(tmp_path / "none"))
    for args in (["info"], ["info", "--clear"], ["info", "datasets/rig_random.h5", "--cache"],
                 ["info", "--cache", "--group", "g"]):
        r = _cli(*args)
        assert r.exit_code == 2, (args, r.output)
    r = _cli("info", "--cache")
    assert r.exit_code == 0 and "does not exist" in r.stdout


def test_a_compiler_that_fails_is_said_once_and_the_fit_runs_interpreted(tmp_path):
    """A compiler that cannot build (here a script that prints an error and exits 1, as a
    gcc without the C library's headers does): one warning line naming it, the answers of
    the interpreted path, no object in the cache."""
    if _compile._compiler() is None:
        pytest.skip("no C compiler: nothing to compare the interpreted run with")
    bad = tmp_path / "badcc"
    bad.write_text('#!/bin/sh\necho "x.c:1:10: fatal error: math.h: No such file or directory" >&2\n'
                   "exit 1\n")
    bad.chmod(0o755)
    args = ["datasets/rig_random.h5", "--domain", "frequency", "--wide"]
    want, _ = _fit(args)
    got, err = _fit(args, QCAR_ID_CC=str(bad), QCAR_ID_CACHE=str(tmp_path / "cache"))
    lines = [ln for ln in err.splitlines() if "C compiler" in ln]
    assert len(lines) == 1 and lines[0].startswith(f"warning: the C compiler {bad} failed on ")
    assert "fatal error: math.h" in lines[0] and lines[0].endswith(_compile.SLOWER)
    # no object; the refused native builds' markers only (keyed by this compiler)
    assert {e.kind for e in _compile.cache_entries(tmp_path / "cache")} <= {"failed"}
    for name, v in want["parameters"].items():
        assert got["parameters"][name] == pytest.approx(v, rel=1e-9), name


def test_every_c_file_and_compiled_object_family_is_named_in_the_cache_listing():
    # qcar-id info --cache says what builds an object and where its code lives: every C file
    # of the package is named by one family, the chain's loops included
    from qcar_id.fit import _compile

    csrc = sorted(p.name for p in (Path(_compile.__file__).parent / "csrc").glob("*.c"))
    assert "chainsens.c" in csrc
    named = " ".join(what for _, what in _compile._BUILDERS)
    assert all(f"qcar_id/fit/csrc/{c}" in named for c in csrc), (csrc, named)
    assert "chainsens.c" in _compile._builds("qcar_chain_sens_n4_y2_m13")
    assert "measurement chain" in _compile._builds("qcar_ext_oblk_0a1b2c3d4e")
    assert _compile._builds("qcar_ext_blk_0a1b2c3d4e").startswith("extended model: CasADi fit")
