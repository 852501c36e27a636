"""Cost of one evaluation of the linear time-domain fit through a measurement chain.

Run from the repository root::

    python benchmarks/bench_chain.py [--duration 30] [--fs 500] [--fc 12] [--repeat 7]

A simulated encoder record (``a_s``, ``a_u`` the import's second derivative of ``x_s``,
``x_u`` after its low-pass at ``--fc`` Hz) is evaluated (cost, ``J'e``, ``J'J``) by the
chained evaluator (:mod:`qcar_id.fit.tdchain`) and, as the baseline measured in the same
run, the same samples as plain channels by the time-domain kernel of
:mod:`qcar_id.fit.timedomain`.  Prints ms per evaluation (best of ``--repeat``) of both,
of the chained evaluator's parts (outputs and sensitivities; the chain; the sums), and
the ratio chained / plain.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from qcar_id.fit.inputs import prepare_inputs, record_chain  # noqa: E402
from qcar_id.fit.options import FitOptions  # noqa: E402
from qcar_id.fit.tdchain import model_sensitivities  # noqa: E402
from qcar_id.fit.timedomain import TimeDomainRecord  # noqa: E402
from qcar_id.importers.filters import LOWPASS_METHOD, LOWPASS_ORDER, derivative, lowpass  # noqa: E402
from qcar_id.params import QuarterCarParams  # noqa: E402
from qcar_id.records import Record  # noqa: E402
from qcar_id.simulate import RandomSettings, SensorSettings, random_record  # noqa: E402


def best(f, repeat):
    f()
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        out.append(time.perf_counter() - t)
    return 1e3 * min(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--fs", type=float, default=500.0)
    ap.add_argument("--fc", type=float, default=12.0)
    ap.add_argument("--repeat", type=int, default=7)
    a = ap.parse_args()
    p = QuarterCarParams.preset("thesis")
    rec = random_record(p, RandomSettings(duration_s=a.duration, fs=a.fs, seed=3), SensorSettings(),
                        positions=True)
    lp = {"lowpass_order": LOWPASS_ORDER, "lowpass_method": LOWPASS_METHOD}
    ch = {c: rec[c] for c in ("w", "w_dot")}
    for c in ("a_s", "a_u"):
        ch[c] = derivative(lowpass(rec["x" + c[1:]], a.fc, fs=a.fs), 2, fs=a.fs)
    attrs = {c: {"derived_from": "x" + c[1:], "derivative_order": 2, "lowpass_hz": a.fc, **lp}
             for c in ("a_s", "a_u")}
    enc = Record(ch, a.fs, name="enc", channel_attrs=attrs)
    opts = FitOptions()
    u, y, scale, ac, _ = prepare_inputs(enc, opts)
    mask = np.ones(enc.n, bool)
    chain = record_chain(enc, opts.channels)
    chained = TimeDomainRecord(u.copy(), y.copy(), scale, mask, a.fs, "hermite", opts.channels, ac, (),
                               chain)
    plain = TimeDomainRecord(u.copy(), y.copy(), scale, mask, a.fs, "hermite", opts.channels, ac, ())
    pref = p.as_array()
    V = np.zeros(chained.nv)
    V[:7] = 0.02
    t_chain = best(lambda: chained.evaluate(V, pref), a.repeat)
    t_plain = best(lambda: plain.evaluate(V, pref), a.repeat)
    n = chained.n
    S0 = np.zeros((n, 7 + n))
    S0[:, 7:] = np.diag(chained.xi_scale)
    Y, SY = model_sensitivities(chained._mats, V[:7], pref, chained.u, np.zeros(n), S0)
    t_sens = best(lambda: model_sensitivities(chained._mats, V[:7], pref, chained.u, np.zeros(n), S0),
                  a.repeat)
    t_apply = best(lambda: chain.apply(Y, SY), a.repeat)
    print(f"{a.duration:g} s at {a.fs:g} Hz, a_s, a_u = d^2/dt^2 of x_s, x_u low-passed at {a.fc:g} Hz "
          f"({enc.n} samples, {chained.nv} variables; {chained.compile_status})")
    print(f"  plain kernel (baseline)     {t_plain:8.2f} ms")
    print(f"  chained evaluation          {t_chain:8.2f} ms   ratio {t_chain / t_plain:.1f}")
    print(f"    outputs + sensitivities   {t_sens:8.2f} ms")
    print(f"    chain.apply               {t_apply:8.2f} ms")
    print(f"    sums (the rest)           {t_chain - t_sens - t_apply:8.2f} ms")


if __name__ == "__main__":
    main()
