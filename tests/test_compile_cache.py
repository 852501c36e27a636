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
