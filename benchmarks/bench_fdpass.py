"""Microbenchmark of the frequency-domain fit's compiled pass over the bins (qcar_id/fit/_fdpass.py).

Run from the repository root::

    python benchmarks/bench_fdpass.py [--duration 60] [--fs 1000] [--repeat 7] [--evals 20]

One evaluation (cost, ``J'r``, ``J'J``, residuals) of the C loop over the bin table of a
simulated record (60 s at 1 kHz by default, channels ``a_s, a_u``, the default options):

* ``full DFT``: the record's DFT bins in the default band with the transient polynomial
  (``qcar-id fit --domain frequency``; deg 4: 27 variables),
* ``Welch``: the pseudo-bins of the time-domain fit's warm start (Welch-averaged spectra,
  no transient columns, 7 variables; also records longer than ``welch_above_s``).

Prints ms per evaluation (best and median of ``--repeat`` rounds of ``--evals``
evaluations, CPU time of this process, the loops in turn) of

* the loop :func:`qcar_id.fit._fdpass.bin_pass` builds on this machine (lane vectors,
  ``-march=native`` where it compiles, else the portable flags),
* the same source with the portable flags,
* the scalar loop it replaced (tests/fdpass_scalar.c, main at 2f3e631, its flags
  ``-O2 -funroll-loops -ffp-contract=off``),

the ratio of the scalar loop's time to each, and whether the outputs are those of the
scalar loop to the bit.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from qcar_id.fit import _compile, _fdpass, core  # noqa: E402
from qcar_id.fit.freqdomain import FreqDomainRecord, n_coefficients  # noqa: E402
from qcar_id.fit.inputs import prepare_inputs  # noqa: E402
from qcar_id.fit.options import FitOptions  # noqa: E402
from qcar_id.params import QuarterCarParams  # noqa: E402
from qcar_id.simulate import RandomSettings, SensorSettings, random_record  # noqa: E402

SCALAR = (Path(__file__).resolve().parents[1] / "tests" / "fdpass_scalar.c").read_text()


def loops(channels, ac_flags, deg, K):
    """name -> BinPass: this machine's loop, the portable build, the scalar reference."""
    ncf = [n_coefficients(deg, a) for a in ac_flags]
    head = _fdpass._header(channels, ncf)
    tag = "_".join(channels) + "_" + "_".join(map(str, ncf))
    out = {"this machine": _fdpass.bin_pass(channels, ac_flags, deg, K)}
    for name, src in (("portable", _fdpass._SOURCE), ("scalar (2f3e631)", SCALAR)):
        lib = _compile.compiled_c(f"bench_fd_{name.split()[0]}_{tag}", head + src)
        out[name] = _fdpass.BinPass(*_fdpass._entry(lib, len(channels), ncf), K)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--fs", type=float, default=1000.0)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--evals", type=int, default=20)
    a = ap.parse_args(argv)
    p = QuarterCarParams.preset("thesis")
    rec = random_record(p, RandomSettings(duration_s=a.duration, fs=a.fs, fd_rms=50.0, seed=3),
                        SensorSettings(noise=0.01))
    opt = FitOptions()
    u, y, scale, ac, _ = prepare_inputs(rec, opt)
    full = FreqDomainRecord(u, y, scale, rec.sample_rate_hz, opt.channels, ac, opt.band,
                            opt.transient_order, rec.label)
    warm = core._warm_part(rec, u, y, scale, ac, opt)
    pref = opt.initial_params().as_array()
    rng = np.random.default_rng(1)
    print(f"ms per evaluation (CPU, best / median of {a.repeat} rounds of {a.evals}, the loops "
          f"in turn); native flags {'used' if _compile._machine() else 'not available'}")
    for label, part in (("full DFT", full), ("Welch", warm)):
        ls = loops(part.channels, part.ac_flags, part.deg, part.K)
        V = np.zeros(part.nv)
        V[:7] = rng.normal(0, 0.1, 7)
        V[7:] = rng.normal(0, 1.0, part.nv - 7)
        ts = {name: [] for name in ls}
        outs = {}
        for _ in range(a.repeat):  # the loops in turn: a load on the machine hits each alike
            for name, bp in ls.items():
                t0 = time.process_time()
                for _ in range(a.evals):
                    out = bp.evaluate(V, pref, part.packed)
                ts[name].append((time.process_time() - t0) / a.evals)
                outs[name] = out
        ref = outs["scalar (2f3e631)"]
        best = {n: min(t) for n, t in ts.items()}
        med = {n: statistics.median(t) for n, t in ts.items()}
        print(f"{label}: K={part.K} bins, {part.nv} variables, channels {','.join(part.channels)}, "
              f"deg {part.deg}")
        for name in ls:
            same = all(np.array_equal(np.asarray(x), np.asarray(r)) for x, r in zip(outs[name], ref, strict=True))
            print(f"  {name:17s} {1e3 * best[name]:6.3f} / {1e3 * med[name]:6.3f} ms   "
                  f"{best['scalar (2f3e631)'] / best[name]:5.2f}x / "
                  f"{med['scalar (2f3e631)'] / med[name]:5.2f}x   "
                  f"{'identical to the bit' if same else 'DIFFERENT'}")


if __name__ == "__main__":
    main()
