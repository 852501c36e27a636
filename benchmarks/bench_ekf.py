"""Extended Kalman filter benchmark: CPU per sample of the compiled steps against the numpy loops.

A 60 s, 1 kHz record of a car with friction on the unsprung mass and across the suspension
(and, with ``--smooth``, the asymmetric damper and cubic springs too); runs the linear Kalman
estimator and :class:`qcar_id.estimator.extended.ExtendedKalman` in its steady-state form (the
default for friction alone) and relinearised (``friction_slope="measurement"``), each compiled
(``backend="casadi"``: the step and its loop over chunks of samples generated as C; the first
call compiles or loads, not counted) and as the numpy loop, and prints CPU seconds, us per
sample and the ratio to the linear filter, measured in the same run (CPU time: the machine may
be shared).

    python benchmarks/bench_ekf.py                 # 60 s at 1 kHz
    python benchmarks/bench_ekf.py --duration 10 --smooth
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # small matrix products: threads only cost
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--fs", type=float, default=1000.0)
    ap.add_argument("--smooth", action="store_true", help="add damper=asymmetric,spring=cubic")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs")
    a = ap.parse_args()

    from qcar_id.estimator.extended import ExtendedKalman
    from qcar_id.estimator.kalman import kalman_for_record
    from qcar_id.params import QuarterCarParams
    from qcar_id.simulate import RandomSettings, SensorSettings, random_record
    from qcar_id.structure import ModelStructure

    p = QuarterCarParams.preset("thesis")
    weight = (p.m_s + p.m_u) * 9.80665
    spec = "friction=unsprung,friction=suspension"
    vals = {"Ff_u": 0.01 * weight, "Ff_su": 0.005 * weight}
    if a.smooth:
        spec += ",damper=asymmetric,spring=cubic"
        vals.update(b_sr=0.8 * p.b_s, k3_s=1e9, k3_u=1e10)
    s = ModelStructure.from_spec(spec, p, vals)
    rec = random_record(p, RandomSettings(duration_s=a.duration, fs=a.fs, seed=1),
                        SensorSettings(noise=0.005), structure=s)
    est = kalman_for_record(rec, p)
    a_s, a_u = rec.channels["a_s"], rec.channels["a_u"]
    n = a_s.size
    for kw in ({}, {"friction_slope": "measurement"}):
        ExtendedKalman(est, s, **kw).run(a_s[:300], a_u[:300])  # compile (or load) the steps
    cases = (("linear Kalman", lambda: est.estimate(a_s, a_u)),
             ("steady, compiled", lambda: ExtendedKalman(est, s).run(a_s, a_u)),
             ("steady, numpy loop", lambda: ExtendedKalman(est, s).run(a_s, a_u, keep_gain=True)),
             ("EKF, compiled", lambda: ExtendedKalman(est, s, friction_slope="measurement").run(a_s, a_u)),
             ("EKF, numpy loop", lambda: ExtendedKalman(est, s, friction_slope="measurement",
                                                        backend="numpy").run(a_s, a_u)))
    rows = []
    for name, fn in cases:
        best = float("inf")
        for _ in range(a.repeat):
            t = time.process_time()
            fn()
            best = min(best, time.process_time() - t)
        rows.append((name, best))
    print(f"EKF on {n} samples ({a.duration:g} s at {a.fs:g} Hz), model {spec}, best of {a.repeat}, CPU")
    print("  (steady: friction alone, its slope out of the gain, the default; EKF: friction_slope="
          "'measurement', covariance propagated)")
    lin = rows[0][1]
    for name, cpu in rows:
        print(f"  {name:20s} {cpu:7.3f} s  {cpu / n * 1e6:7.2f} us/sample  {cpu / lin:6.1f}x linear")
    print(f"  numpy loop / compiled: steady {rows[2][1] / rows[1][1]:.1f}x, EKF {rows[4][1] / rows[3][1]:.1f}x")


if __name__ == "__main__":
    main()
