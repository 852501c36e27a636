"""Peak memory of the extended fit's evaluation through the measurement chain (issue 23).

Run from the repository root::

    python benchmarks/bench_chain_memory.py [--durations 60,240] [--fs 1000]

One record of the encoder rig of ``bench_chain_extended.py`` per duration (``a_s``,
``a_u`` second derivatives of the positions low-passed at 12 Hz, ``a_s`` delayed 2 ms),
model ``friction=unsprung,friction=suspension,delay=a_s``.  Measures with
:mod:`tracemalloc` (numpy's arrays are traced) the peak of building the problem and
evaluating the cost, ``J'e`` and ``J'J`` once at the start
(:func:`qcar_id.fit.nonlinear.fit_extended` with ``evaluate_start``), and the memory it
still holds after; prints both per sample and extrapolated linearly to an hour at
``--fs``.  The record itself is made before tracing starts.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import tracemalloc
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_chain_extended import P, records  # noqa: E402

from qcar_id.fit import FitOptions  # noqa: E402
from qcar_id.fit.nonlinear import fit_extended  # noqa: E402
from qcar_id.structure import ModelStructure  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", default="60,240", help="record lengths, s (comma-separated)")
    ap.add_argument("--fs", type=float, default=1000.0, help="sample rate, Hz")
    ap.add_argument("--model", default="friction=unsprung,friction=suspension,delay=a_s")
    a = ap.parse_args()
    opts = FitOptions(initial=(P, ModelStructure.from_spec(a.model, P, {})), wide=True)
    fit_extended(records(a.model, 5.0, a.fs, True)[:1], a.model, opts, evaluate_start=True)  # compile
    print(f"model {a.model}, {a.fs:g} Hz, one record")
    print(f"{'duration s':>10}{'samples':>10}{'peak MB':>10}{'held MB':>10}{'peak B/sample':>15}"
          f"{'1 h peak GB':>13}{'build+eval s':>14}")
    for dur in (float(d) for d in a.durations.split(",")):
        rec = records(a.model, dur, a.fs, True)[:1]
        tracemalloc.start()
        t = time.perf_counter()
        out = fit_extended(rec, a.model, opts, evaluate_start=True)
        el = time.perf_counter() - t
        held, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        del out
        n = rec[0].n
        print(f"{dur:>10g}{n:>10}{peak / 1e6:>10.1f}{held / 1e6:>10.1f}{peak / n:>15.0f}"
              f"{peak / n * 3600 * a.fs / 1e9:>13.2f}{el:>14.2f}")


if __name__ == "__main__":
    main()
