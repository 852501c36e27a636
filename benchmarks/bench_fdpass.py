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

* ``generated``: the loop :func:`qcar_id.fit._fdpass.bin_pass` builds on this machine
  (csrc/fdpass.c calling the model CasADi generates from the one definition, lane vectors,
  ``-march=native`` where it compiles, else the portable flags),
* ``generated portable``: the same source with the portable flags,
* ``hand C (9e6b682)``: the loop with the hand-derived model it replaced
  (benchmarks/fdpass_hand.c, ``-march=native``), and ``hand C portable`` (the portable
  flags),
* ``scalar (2f3e631)``: the scalar hand-written loop before the lane vectors
  (tests/fdpass_scalar.c, ``-O2 -funroll-loops -ffp-contract=off``),

each one's time over the hand C's, and how far its outputs are from the scalar loop's
(largest difference over the largest value of each output: rounding, about 1e-15).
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
#: the hand-written lane-vector loop with its hand-derived model (csrc/fdpass.c at 9e6b682)
HAND = (Path(__file__).resolve().parent / "fdpass_hand.c").read_text()
#: the hand-written loops' channel codes (their ``KIND`` table)
KIND = {"a_s": 0, "a_u": 1, "x_s": 2, "x_u": 3, "F_t": 4}


def hand_header(channels, ncf):
    """The sizes and tables the hand-written loops (HAND, SCALAR) are compiled with."""
    kinds = ", ".join(str(KIND[c]) for c in channels)
    return _fdpass._header(channels, ncf) + f"static const int KIND[{len(channels)}] = {{{kinds}}};\n"


def loops(channels, ac_flags, deg, K):
    """name -> BinPass: the generated pass (this machine, portable), the hand C (this
    machine), the scalar reference."""
    ncf = [n_coefficients(deg, a) for a in ac_flags]
    head = hand_header(channels, ncf)
    tag = "_".join(channels) + "_" + "_".join(map(str, ncf))
    out = {"generated": _fdpass.bin_pass(channels, ac_flags, deg, K)}
    for name, src, native in (("generated portable", _fdpass.translation_unit(channels, ncf), False),
                              ("hand C (9e6b682)", head + HAND, True),
                              ("hand C portable", head + HAND, False),
                              ("scalar (2f3e631)", head + SCALAR, False)):
        lib = _compile.compiled_c(f"bench_fd_{name.split()[0]}_{name.split()[1][:4]}_{tag}", src,
                                  native=native)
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
        ref, base = outs["scalar (2f3e631)"], "hand C (9e6b682)"
        best = {n: min(t) for n, t in ts.items()}
        med = {n: statistics.median(t) for n, t in ts.items()}
        print(f"{label}: K={part.K} bins, {part.nv} variables, channels {','.join(part.channels)}, "
              f"deg {part.deg}; ratios: time / the hand C's")
        for name in ls:
            dev = max(float(np.max(np.abs(np.asarray(x) - np.asarray(r))) / max(np.max(np.abs(r)), 1e-300))
                      for x, r in zip(outs[name], ref, strict=True))
            print(f"  {name:18s} {1e3 * best[name]:6.3f} / {1e3 * med[name]:6.3f} ms   "
                  f"{best[name] / best[base]:5.2f}x / {med[name] / med[base]:5.2f}x   "
                  f"max |difference| / max |scalar reference| {dev:.1e}")


if __name__ == "__main__":
    main()
