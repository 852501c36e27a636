"""Regenerates datasets/search_rig/: a synthetic encoder rig hiding ``actuator=lag`` (8 ms)
and ``friction=unsprung`` (1.2 % of the static weight), for the structure search walk-through
of docs/extensions.md.

Made by the independent simulator of tests/_rigs.py (solve_ivp of the car written out, the
lag a fifth state; road and command sums of sines), positions at 500 Hz quantised to 1 um,
the command F_c logged; imported by ``qcar-id import`` (w_dot, a_s, a_u derived, a_s and a_u
low-passed at 30 Hz).  Two training runs and one held-out run of 8 s (seeds 1, 2 and 7).
"""

import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1] / "tests"))

import _rigs  # noqa: E402

TRUTH = {"tau_act": 0.008, "g_act": 1.0, "Ff_u": 0.012 * _rigs.WEIGHT, "v_eps": 1e-3}

if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        for name, seed in (("train1", 1), ("train2", 2), ("heldout", 7)):
            path, _ = _rigs.import_run(Path(tmp), name, TRUTH, seed, 8.0)
            shutil.copyfile(path, HERE / f"{name}.h5")
