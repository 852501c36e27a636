"""Speed of the Kalman estimator: batch throughput and streaming cost per sample.

Run from the repository root::

    python benchmarks/bench_kalman.py [--repeat 5]

Baselines measured in the same run: the textbook Kalman recursion as a plain
numpy loop over the same record (for the batch form), the 1 ms budget of a
1 kHz real-time loop (for the streaming form), and, when the open-loop
estimator is installed (qcar_id.estimator), its batch and streaming forms.
Goals (issue 7): streaming under 50 us per sample.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from qcar_id.estimator.kalman import KalmanEstimator, KalmanSettings  # noqa: E402
from qcar_id.params import QuarterCarParams  # noqa: E402
from qcar_id.records import read_record  # noqa: E402


def best_of(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def numpy_loop(est: KalmanEstimator, a_s, a_u):
    d = est.design
    x = np.zeros(d.Ad.shape[0])
    ny = d.C.shape[0]
    y = np.zeros(ny)
    H, K, C, Ad = d.H, d.K, d.C, d.Ad
    out = np.empty((a_s.size, 4))
    for k in range(a_s.size):
        y[0] = a_s[k]
        y[1] = a_u[k]
        xp = x + K @ (y - C @ x)
        out[k] = H @ xp
        x = Ad @ xp
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--record", default=str(ROOT / "datasets" / "rig_random.h5"))
    args = ap.parse_args()
    rec = read_record(args.record)
    a_s, a_u = rec["a_s"], rec["a_u"]
    fs = rec.sample_rate_hz
    n = a_s.size
    p = QuarterCarParams.preset("thesis")

    t_design = best_of(lambda: KalmanEstimator(p, fs=fs, a_s=a_s, a_u=a_u), args.repeat)
    est = KalmanEstimator(p, fs=fs, a_s=a_s, a_u=a_u)
    fixed = KalmanEstimator(p, fs=fs, settings=KalmanSettings(**{
        k: est.settings.to_dict()[k] for k in ("road_scale", "fd_scale", "noise_a_s", "noise_a_u")}))
    t_fixed = best_of(lambda: KalmanEstimator(p, fs=fs, settings=fixed.settings), args.repeat)
    t_batch = best_of(lambda: est.estimate(a_s, a_u), args.repeat)
    est.smooth(a_s[:100], a_u[:100])  # build the backward pass once
    t_smooth = best_of(lambda: est.smooth(a_s, a_u), args.repeat)
    m = min(n, 20000)
    t_loop = best_of(lambda: numpy_loop(est, a_s[:m], a_u[:m]), 1) * n / m

    def stream():
        est.reset()
        step = est.step
        for a, b in zip(a_s[:m].tolist(), a_u[:m].tolist(), strict=True):
            step(a, b)

    t_stream = best_of(stream, max(1, args.repeat // 2)) / m
    lagged = KalmanEstimator(p, fs=fs, settings=replace(est.settings, lag_s=0.5))
    t_lag_batch = best_of(lambda: lagged.estimate(a_s, a_u), args.repeat)

    def stream_lag():
        lagged.reset()
        for a, b in zip(a_s[:m].tolist(), a_u[:m].tolist(), strict=True):
            lagged.step(a, b)

    t_lag = best_of(stream_lag, max(1, args.repeat // 2)) / m
    print(f"record {args.record}: {n} samples at {fs:g} Hz, {est.design.Ad.shape[0]} states")
    print(f"design (with levels derived from the record)  {t_design * 1e3:8.1f} ms")
    print(f"design (levels given)                         {t_fixed * 1e3:8.1f} ms")
    print(f"batch  Kalman (modal lfilter)               {n / t_batch / 1e6:8.2f} M samples/s"
          f"   ({t_batch * 1e3:.1f} ms for the record)")
    print(f"offline smoother (forward + backward)        {n / t_smooth / 1e6:8.2f} M samples/s"
          f"   ({t_smooth * 1e3:.1f} ms for the record)")
    print(f"batch  baseline: numpy loop of the recursion {n / t_loop / 1e6:8.3f} M samples/s"
          f"   ratio {t_loop / t_batch:6.1f}x")
    print(f"stream Kalman step()                         {t_stream * 1e6:8.2f} us/sample"
          f"   budget 1 ms / cost = {1e-3 / t_stream:6.0f}x   goal < 50 us: "
          f"{'met' if t_stream < 50e-6 else 'MISSED'}")
    print(f"batch  Kalman, fixed lag 0.5 s               {n / t_lag_batch / 1e6:8.2f} M samples/s"
          f"   ({t_lag_batch * 1e3:.1f} ms for the record)")
    print(f"stream Kalman step(), fixed lag 0.5 s        {t_lag * 1e6:8.2f} us/sample"
          f"   budget 1 ms / cost = {1e-3 / t_lag:6.0f}x   goal < 50 us: "
          f"{'met' if t_lag < 50e-6 else 'MISSED'}")
    try:
        from qcar_id.estimator import OpenLoopEstimator
    except ImportError:
        try:
            from qcar_id.estimator.openloop import OpenLoopEstimator
        except ImportError:
            OpenLoopEstimator = None
    if OpenLoopEstimator is not None:
        ol = OpenLoopEstimator(p, fs=fs)
        t_ol = best_of(lambda: ol.estimate(a_s, a_u), args.repeat)

        def ol_stream():
            ol.reset()
            for a, b in zip(a_s[:m].tolist(), a_u[:m].tolist(), strict=True):
                ol.step(a, b)

        t_ols = best_of(ol_stream, max(1, args.repeat // 2)) / m
        print(f"batch  open-loop estimator                   {n / t_ol / 1e6:8.2f} M samples/s"
              f"   Kalman/open-loop time {t_batch / t_ol:6.2f}x")
        print(f"stream open-loop step()                      {t_ols * 1e6:8.2f} us/sample"
              f"   Kalman/open-loop time {t_stream / t_ols:6.2f}x")
    else:
        print("open-loop estimator not installed: no comparison")


if __name__ == "__main__":
    main()
