"""How well the measurement chain's anti-alias operator stands in for the import's.

``qcar-id import --resample`` low-passes a channel at 0.4 x the new rate *at the source's
rate*, then interpolates; the chain (``qcar_id.chain``) can only run the same Butterworth
at the record's rate on the model output.  Here the car is simulated at the source rate
(``random_record``, thesis preset, 20 s); the reference is what the import makes of its
``a_s``/``a_u`` (filtered at the source rate, sampled onto the record's grid); the table
gives the RMS error, in percent of the reference's RMS (ends excluded), of the model output
at the record's rate taken unfiltered and through the chain's operator.  An accuracy
measurement, not a timing; run from the repository root:

    python benchmarks/bench_chain_antialias.py
"""

from __future__ import annotations

import numpy as np

from qcar_id.importers.filters import lowpass
from qcar_id.params import QuarterCarParams
from qcar_id.simulate import RandomSettings, random_record


def main() -> None:
    P = QuarterCarParams.preset("thesis")
    print(f"{'source Hz':>9} {'record Hz':>9} {'channel':>7} {'unfiltered %':>13} {'chain %':>9} {'ratio':>6}")
    for src, rs in ((2000.0, 500.0), (2000.0, 200.0), (2000.0, 100.0)):
        r = random_record(P, RandomSettings(duration_s=20, fs=src, seed=1))
        k = int(src / rs)
        for c in ("a_s", "a_u"):
            x = r[c]
            ref = lowpass(x, 0.4 * rs, fs=src)[::k]
            raw = x[::k]
            chain = lowpass(raw, 0.4 * rs, fs=rs)
            rms = np.sqrt(np.mean(ref[200:-200] ** 2))

            def err(y, ref=ref, rms=rms):
                return 100 * np.sqrt(np.mean((y - ref)[200:-200] ** 2)) / rms

            e_raw, e_ch = err(raw), err(chain)
            print(f"{src:9g} {rs:9g} {c:>7} {e_raw:13.4f} {e_ch:9.4f} {e_ch / e_raw:6.2f}")


if __name__ == "__main__":
    main()
