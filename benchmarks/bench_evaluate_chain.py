"""Cost of scoring an estimator through the record's measurement chain (``evaluate``).

Run from the repository root::

    python benchmarks/bench_evaluate_chain.py [--duration 30] [--fs 500] [--fc 12] [--repeat 5]

A simulated encoder record (``qcar_id.simulate.apply_import_chain``: ``w`` and ``F_t``
low-passed at ``--fc`` Hz, ``w_dot`` derived from ``w`` and low-passed, ``a_s``/``a_u`` the
import's second derivatives of ``x_s``/``x_u``) is scored by the open-loop estimator
(:func:`qcar_id.evaluation.evaluate_record`) through the chain and, as the baseline measured
in the same run, with ``chain=False`` (the raw estimates).  Prints the best wall
time of ``--repeat`` of each and the ratio chained / raw.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from qcar_id.evaluation import evaluate_record  # noqa: E402
from qcar_id.params import QuarterCarParams  # noqa: E402
from qcar_id.simulate import ImportChain, RandomSettings, apply_import_chain, random_record  # noqa: E402


def _best(f, repeat):
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        out.append(time.perf_counter() - t0)
    return min(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--fs", type=float, default=500.0)
    ap.add_argument("--fc", type=float, default=12.0)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    p = QuarterCarParams.preset("thesis")
    rec = random_record(p, RandomSettings(duration_s=a.duration, fs=a.fs, seed=1), positions=True)
    chain = ImportChain(lowpass_hz=tuple((c, a.fc) for c in ("w", "w_dot", "F_t", "a_s", "a_u")),
                        derive=(("w_dot", "w"), ("a_s", "x_s"), ("a_u", "x_u")))
    rec = apply_import_chain(rec, chain)
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"{a.duration:g} s at {a.fs:g} Hz ({rec.n} samples); chain: {chain.describe()}")
    print(f"{'estimator':12s} {'raw s':>8s} {'chained s':>10s} {'ratio':>6s}")
    evaluate_record(rec, p)  # warm: imports, filter design
    raw = _best(lambda: evaluate_record(rec, p, chain=False), a.repeat)
    chained = _best(lambda: evaluate_record(rec, p), a.repeat)
    print(f"{'open-loop':12s} {raw:8.3f} {chained:10.3f} {chained / raw:6.2f}")


if __name__ == "__main__":
    main()
