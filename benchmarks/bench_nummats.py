"""Benchmark of the time-domain fit's discrete matrices: numpy against the CasADi function.

Run from the repository root::

    python benchmarks/bench_nummats.py [--fs 1000] [--repeat 5]

For each hold (and Tustin with an AC-coupled ``F_t``) prints the CPU time of building
the interpreted CasADi function ``qcar_fit_mats`` of
:func:`qcar_id.fit.timedomain._matrices_function` (its graph, Jacobian and Function,
paid once in every process before :mod:`qcar_id.fit._nummats`), of constructing
:class:`qcar_id.fit._nummats.DiscreteMatrices`, and the best per-call time of each
(``(z, pref) -> (m, dm/dz, Ad, B0, B1, C, D)``), and the largest difference between them
relative to each output's size.
"""

from __future__ import annotations

import argparse
import sys
import time
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from qcar_id.fit import timedomain as td  # noqa: E402
from qcar_id.fit._nummats import DiscreteMatrices  # noqa: E402
from qcar_id.fit.inputs import highpass1  # noqa: E402

PREF = np.array([246.0, 45, 33000, 385000, 1400, 100, 10])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--fs", type=float, default=1000.0, help="sample rate, Hz")
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    fs, z = a.fs, np.full(7, 0.05)
    cases = [("hermite", ("a_s", "a_u"), {}), ("tustin", ("a_s", "a_u"), {}),
             ("tustin", ("a_s", "F_t"), {"F_t": (*highpass1(0.3, fs=fs), 0.3)})]
    print(f"fs {fs:g} Hz; CPU times; calls best of {a.repeat} x 500")
    print(f"{'case':28s} {'build casadi ms':>15s} {'numpy us':>9s} {'call casadi ms':>15s} "
          f"{'numpy ms':>9s} {'max rel diff':>12s}")
    for hold, ch, ac in cases:
        td._MAT_CACHE.clear()
        t = time.process_time()
        f = td._matrices_function(1 / fs, hold, ch, ac)
        tb = time.process_time() - t
        t = time.process_time()
        g = DiscreteMatrices(1 / fs, hold, ch, ac)
        tg = time.process_time() - t
        cf = min(timeit.repeat(lambda f=f: f(z, PREF), number=500, repeat=a.repeat)) / 500
        cg = min(timeit.repeat(lambda g=g: g(z, PREF), number=500, repeat=a.repeat)) / 500
        diff = max(np.abs(np.asarray(x) - y).max() / max(np.abs(np.asarray(x)).max(), 1e-300)
                   for x, y in zip(f(z, PREF), g(z, PREF), strict=True))
        name = f"{hold} {','.join(ch)}{' ac' if ac else ''}"
        print(f"{name:28s} {tb * 1e3:15.1f} {tg * 1e6:9.0f} {cf * 1e3:15.3f} {cg * 1e3:9.3f} "
              f"{diff:12.1e}")


if __name__ == "__main__":
    main()
