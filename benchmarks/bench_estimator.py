"""Speed of the open-loop estimator: batch throughput and streaming cost per sample.

Run from the project root::

    python benchmarks/bench_estimator.py [--record FILE.h5] [--repeat N]

Prints, for a 60 s record at 1 kHz (default: the independent reference
record ``datasets/reference/thesis_random_rig.h5``):

* batch form (:meth:`OpenLoopEstimator.estimate`, scipy ``sosfilt``):
  samples per second, the ratio to the 10 million samples/s goal, and the
  time relative to a baseline measured in the same run (one ``sosfilt``
  biquad over both accelerations: the floor any SOS estimator pays);
* streaming form (:meth:`OpenLoopEstimator.step`, pure Python): microseconds
  per sample, the ratio of the 1 ms budget of a 1 kHz loop to that cost
  (goal: at least 50, i.e. under 20 us), and the cost relative to a
  baseline pure-Python loop doing one biquad per sample.

Timings are the best of ``--repeat`` runs (timeit); numbers depend on the machine.
"""

from __future__ import annotations

import argparse
import sys
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from scipy import signal  # noqa: E402

from qcar_id.estimator import EstimatorSettings, OpenLoopEstimator  # noqa: E402
from qcar_id.params import QuarterCarParams  # noqa: E402
from qcar_id.records import read_record  # noqa: E402

BATCH_GOAL = 10e6  # samples per second
STREAM_BUDGET_S = 1e-3  # one sample period of a 1 kHz loop
STREAM_GOAL_RATIO = 50.0


def _biquad_loop(sos_row, xs):
    b0, b1, b2, _, a1, a2 = (float(c) for c in sos_row)
    z1 = z2 = 0.0
    y = 0.0
    for x in xs:
        y = b0 * x + z1
        z1 = b1 * x - a1 * y + z2
        z2 = b2 * x - a2 * y
    return y


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--record", default="datasets/reference/thesis_random_rig.h5")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--stream-samples", type=int, default=20000)
    args = ap.parse_args(argv)

    rec = read_record(args.record)
    a_s, a_u = rec["a_s"], rec["a_u"]
    n = rec.n
    p = QuarterCarParams.preset("thesis")
    print(f"record {args.record}: {n} samples, {rec.duration_s:g} s at {rec.sample_rate_hz:g} Hz")

    configs = [("default", EstimatorSettings()),
               ("complex + complex high-pass", EstimatorSettings(highpass="complex", hp_hz=0.1)),
               ("ideal, exact Z_u", EstimatorSettings(integrator="ideal", far_pole_factor=None))]
    acc = np.vstack([a_s, a_u])
    base_sos = OpenLoopEstimator(p, fs=rec.sample_rate_hz).sections["integrator"]

    def baseline():
        signal.sosfilt(base_sos, acc, axis=-1)

    print("\nbatch baseline: one sosfilt biquad over a_s, a_u (timed interleaved with each row)")
    print(f"{'batch form':<30}{'ms':>8}{'samples/s':>14}{'x goal 10M/s':>14}"
          f"{'baseline ms':>13}{'x baseline':>12}")
    for name, st in configs:
        est = OpenLoopEstimator(p, fs=rec.sample_rate_hz, settings=st)
        t_est, t_base = [], []
        for _ in range(args.repeat):  # interleaved, so machine load hits both alike
            t_base.append(timeit.timeit(baseline, number=5) / 5)
            t_est.append(timeit.timeit(lambda est=est: est.estimate(a_s, a_u), number=5) / 5)
        t, tb = min(t_est), min(t_base)
        rate = n / t
        print(f"{name:<30}{t * 1e3:8.2f}{rate:14.3g}{rate / BATCH_GOAL:14.2f}"
              f"{tb * 1e3:13.2f}{t / tb:12.1f}")

    m = min(args.stream_samples, n)
    xs, ys = a_s[:m].tolist(), a_u[:m].tolist()
    t_loop = min(timeit.repeat(lambda: _biquad_loop(base_sos[0], xs), number=1,
                               repeat=args.repeat)) / m
    print(f"\nstreaming baseline: pure-Python loop, one biquad per sample: {t_loop * 1e6:.2f} us")
    print(f"{'streaming form (step)':<30}{'us/sample':>10}{'budget/cost':>13}{'x baseline':>12}")
    for name, st in configs:
        est = OpenLoopEstimator(p, fs=rec.sample_rate_hz, settings=st)

        def run(est=est):
            est.reset()
            step = est.step
            for x, y in zip(xs, ys, strict=True):
                step(x, y)

        t = min(timeit.repeat(run, number=1, repeat=args.repeat)) / m
        print(f"{name:<30}{t * 1e6:10.2f}{STREAM_BUDGET_S / t:13.0f}{t / t_loop:12.1f}")
    print(f"\ngoals: batch > {BATCH_GOAL:.0e} samples/s (x goal > 1); "
          f"streaming budget/cost > {STREAM_GOAL_RATIO:g} (under 20 us per sample)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
