"""Issue 27: the extended estimators' CPU per sample against the linear ones, on the tabletop rig.

The synthetic tabletop rig of tests/_tabletop.py (solve_ivp, encoder-derived accelerations,
friction on the unsprung mass and across the suspension, v_eps 1 mm/s) at ``--fs``; times
``estimate`` of the linear and the extended open-loop estimator and of the linear Kalman
estimator and the extended Kalman filter (the design and, for the EKF, the first call that
compiles or loads its step are not counted), and prints CPU us per sample and the ratio
extended / linear, measured in the same run (CPU time: the machine may be shared).

    python benchmarks/bench_tabletop.py            # 20 s at 500 Hz
    python benchmarks/bench_tabletop.py --fs 1000 --repeat 5
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
_ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(_ROOT), str(_ROOT / "tests")]


def _cpu(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fs", type=float, default=500.0)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()

    from _tabletop import rig_params, rig_structure, tabletop_record

    from qcar_id.estimator.ekf import ExtendedKalman
    from qcar_id.estimator.kalman import kalman_for_record
    from qcar_id.estimator.openloop import OpenLoopEstimator
    from qcar_id.evaluation.compare import open_loop_for

    rec = tabletop_record(a.fs, a.duration)
    p, s = rig_params(), rig_structure()
    a_s, a_u, n = rec["a_s"], rec["a_u"], rec.n
    ol_lin = OpenLoopEstimator(p, fs=a.fs)
    ol_ext = open_loop_for(rec, p, s)
    k_lin = kalman_for_record(rec, p)
    k_ext = ExtendedKalman(k_lin, s)
    for est in (ol_lin, ol_ext, k_lin, k_ext):
        est.estimate(a_s, a_u)  # warm: compiles or loads the EKF step
    rows = []
    for name, lin, ext in (("open-loop", ol_lin, ol_ext), ("kalman", k_lin, k_ext)):
        tl = _cpu(lambda e=lin: e.estimate(a_s, a_u), a.repeat)
        te = _cpu(lambda e=ext: e.estimate(a_s, a_u), a.repeat)
        rows.append((name, 1e6 * tl / n, 1e6 * te / n, te / tl))
    print(f"tabletop rig, {a.duration:g} s at {a.fs:g} Hz ({n} samples), best of {a.repeat}, CPU")
    print(f"{'estimator':<11}{'linear us/sample':>18}{'extended us/sample':>20}{'ratio':>8}")
    for name, tl, te, r in rows:
        print(f"{name:<11}{tl:>18.2f}{te:>20.2f}{r:>7.1f}x")


if __name__ == "__main__":
    main()
