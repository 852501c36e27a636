"""Speed of the FRF estimators against plain numpy/scipy baselines in the same run.

Run: ``python benchmarks/bench_frf.py``.  Prints seconds and ratios; no asserts.

* sweep: :func:`qcar_id.frf.sweep_frf` on the 17-dwell reference sweep against
  one ``np.fft.rfft`` per channel and dwell (the exact-DFT-bin method it does
  not use), so the ratio is the price of the least-squares fit, the frequency
  check and the model side.
* random: :func:`qcar_id.frf.random_frf` on 60 s at 1 kHz against the bare
  ``scipy.signal.csd`` / ``welch`` calls it makes.
"""

from __future__ import annotations

import time

import numpy as np
from scipy import signal

from qcar_id.frf import random_frf, sweep_frf
from qcar_id.records import read_record, read_records


def best(fn, repeat=5):
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def main() -> None:
    recs = read_records("datasets/reference/thesis_sweep_clean.h5")
    chans = ("w", "a_s", "a_u", "F_t", "w_dot", "F_d")

    def dft_baseline():
        for r in recs:
            for c in chans:
                np.fft.rfft(r[c])

    t_base = best(dft_baseline)
    t_sweep = best(lambda: sweep_frf(recs, "thesis"))
    print(f"sweep  17 dwells: sweep_frf {t_sweep * 1e3:8.2f} ms, rfft baseline "
          f"{t_base * 1e3:8.2f} ms, ratio {t_sweep / t_base:6.1f}")

    rec = read_record("datasets/reference/thesis_random_clean.h5")
    kw = dict(fs=rec.sample_rate_hz, nperseg=4096)

    def welch_baseline():
        signal.welch(rec["w"], **kw)
        for c in ("a_s", "a_u", "F_t", "w_dot"):
            signal.csd(rec["w"], rec[c], **kw)
            signal.welch(rec[c], **kw)

    t_wb = best(welch_baseline)
    t_rand = best(lambda: random_frf(rec, "thesis"))
    print(f"random 60 s 1 kHz: random_frf {t_rand * 1e3:8.2f} ms, welch/csd baseline "
          f"{t_wb * 1e3:8.2f} ms, ratio {t_rand / t_wb:6.1f}")


if __name__ == "__main__":
    main()
