"""Benchmark of the extended fit through the measurement chain (derived and filtered channels).

Run from the repository root::

    python benchmarks/bench_chain_extended.py [--duration 30] [--fs 500] [--model friction=unsprung,friction=suspension,delay=a_s]

Simulates two records of an encoder rig (the car with friction, positions with
1 um noise), and imports them twice: once as a rig with encoders is imported
(``a_s``, ``a_u`` the second derivatives of the positions, low-passed at 12 Hz:
channel attributes ``derived_from``, ``derivative_order``, ``lowpass_hz``; the source
of a delayed channel delayed as the simulator delays that channel, so both fits have
the same truth), once with the simulator's raw accelerations (no operation on any
channel).  Then
prints, all measured in this run:

- the extended fit (``--model``) of both records on the derived and filtered
  channels (compiled per-sample outputs and sensitivities, the chain in numpy,
  :class:`qcar_id.fit.extkernel.ExtProblem`) against the same fit on the raw
  channels (the baseline), as a ratio (goal: at most 2x, and under 10 s);
- ``validate`` of one record with that fit (the fit's compiled function, the
  record's chain; goal under 1 s; the first call includes loading or compiling
  validate's function);
- the extended fit's cost per evaluation (cost, ``J'e``, ``J'J``) against the
  linear time-domain fit's on the raw records, as a ratio.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # as the qcar-id command runs BLAS (before numpy loads)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from qcar_id.extended import delay_output  # noqa: E402
from qcar_id.fit import FitOptions, core, fit_records  # noqa: E402
from qcar_id.fit.nonlinear import fit_extended  # noqa: E402
from qcar_id.fit.validate import validate_records  # noqa: E402
from qcar_id.importers.filters import LOWPASS_METHOD, LOWPASS_ORDER, derivative, lowpass  # noqa: E402
from qcar_id.params import QuarterCarParams  # noqa: E402
from qcar_id.records import Record  # noqa: E402
from qcar_id.simulate import RandomSettings, SensorSettings, random_record  # noqa: E402
from qcar_id.structure import G, ModelStructure  # noqa: E402

P = QuarterCarParams.preset("thesis")
WEIGHT = (P.m_s + P.m_u) * G


def records(model: str, duration: float, fs: float, derived: bool):
    """The two rig records, derived and filtered on import or raw."""
    exts = tuple(model.split(","))
    vals = {"Ff_u": 0.01 * WEIGHT, "Ff_su": 0.005 * WEIGHT, "tau_a_s": 2e-3}
    true = ModelStructure.from_spec(model, P, {k: v for k, v in vals.items()
                                               if k in ModelStructure.defaults(exts, P)})
    out = []
    for seed in (11, 12):
        r = random_record(P, RandomSettings(duration_s=duration, fs=fs, seed=seed),
                          SensorSettings(noise=0.005), positions=True, structure=true)
        ch = {c: r[c] for c in ("w", "w_dot", "x_s", "x_u")}
        attrs = {}
        if derived:
            lp = {"lowpass_order": LOWPASS_ORDER, "lowpass_method": LOWPASS_METHOD, "lowpass_hz": 12.0}
            for a, x in (("a_s", "x_s"), ("a_u", "x_u")):
                # the same truth as the raw records: a delayed output channel is delayed in
                # its source too (the simulator delays a_s, not x_s); without this the
                # derived fit's delay optimum sits on its bound 0 and IPOPT spends 6 more
                # iterations approaching it (measured: 13 evaluations against 7)
                tau = vals.get(f"tau_{a}") if f"delay={a}" in exts else None
                xs = delay_output(r[x], tau * fs) if tau else r[x]
                ch[a] = derivative(lowpass(xs, 12.0, fs=fs), 2, fs=fs)
                attrs[a] = {"derived_from": x, "derivative_order": 2, **lp}
        else:
            ch["a_s"], ch["a_u"] = r["a_s"], r["a_u"]
        out.append(Record(ch, fs, name=f"run{seed}", channel_attrs=attrs))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="record length, s")
    ap.add_argument("--fs", type=float, default=500.0, help="sample rate, Hz")
    ap.add_argument("--model", default="friction=unsprung,friction=suspension,delay=a_s")
    a = ap.parse_args()
    start = P.replace(**{n: getattr(P, n) * 1.05 for n in ("m_u", "k_s", "k_u", "b_s", "b_u", "b_sf")})
    # both fits start from the same point with a model (the linear fit first ignores the chain)
    opts = FitOptions(initial=(start, ModelStructure.from_spec(a.model, start, {})), wide=True)
    raw, der = records(a.model, a.duration, a.fs, False), records(a.model, a.duration, a.fs, True)
    fit_extended([r for r in raw], a.model, opts)  # compile or load the functions once
    fit_extended([r for r in der], a.model, opts)
    rows = {}
    for label, recs in (("raw", raw), ("derived", der)):
        c, t = time.process_time(), time.perf_counter()
        f = fit_extended(recs, a.model, opts)
        rows[label] = (f, time.perf_counter() - t, time.process_time() - c)
    # the linear solver reports wall time only: the bench times its kernel's CPU itself
    lin_cpu = [0.0]
    real_eval = core._JointKernel.evaluate

    def timed(self, *args):
        c0 = time.process_time()
        try:
            return real_eval(self, *args)
        finally:
            lin_cpu[0] += time.process_time() - c0

    core._JointKernel.evaluate = timed
    t = time.perf_counter()
    lin = fit_records(raw, FitOptions(initial=start, wide=True))
    lin_wall = time.perf_counter() - t
    core._JointKernel.evaluate = real_eval
    print(f"two records of {a.duration:g} s at {a.fs:g} Hz ({raw[0].n} samples each), model {a.model}")
    print(f"{'fit':<10}{'status':>18}{'iter':>6}{'evals':>7}{'wall s':>9}{'cpu s':>8}{'s/eval':>9}"
          f"{'cpu s/eval':>11}  evaluator")
    per, cpu_per = {}, {}
    for label, (f, wall, cpu) in rows.items():
        s = f.solver
        n = max(s["n_evals"], 1)
        per[label] = s["eval_s"] / n
        cpu_per[label] = s["eval_cpu_s"] / n
        print(f"{label:<10}{s['status']:>18}{s['iterations']:>6}{s['n_evals']:>7}{wall:>9.2f}{cpu:>8.2f}"
              f"{per[label]:>9.4f}{s['eval_cpu_s'] / n:>11.4f}  {s['evaluator']}")
    ls = lin.solver
    per["linear"] = ls["eval_s"] / max(ls["n_evals"], 1)
    cpu_per["linear"] = lin_cpu[0] / max(ls["n_evals"], 1)
    print(f"{'linear':<10}{ls['status']:>18}{ls['iterations']:>6}{ls['n_evals']:>7}{lin_wall:>9.2f}"
          f"{'':>8}{per['linear']:>9.4f}{cpu_per['linear']:>11.4f}  (raw records)")
    d, r = rows["derived"], rows["raw"]
    print(f"ratio derived+filtered / raw fit: {d[1] / r[1]:.2f} wall, {d[2] / r[2]:.2f} CPU; per "
          f"evaluation {per['derived'] / per['raw']:.2f} wall, {cpu_per['derived'] / cpu_per['raw']:.2f} "
          f"CPU (goal <= 2, and < 10 s: {d[1]:.2f} s wall)")
    print("ratio extended / linear cost per evaluation: " + ", ".join(
        f"{k} {per[k] / per['linear']:.0f} wall, {cpu_per[k] / cpu_per['linear']:.0f} CPU"
        for k in ("derived", "raw")))
    print("fitted " + "; ".join(
        f"{n}: " + ", ".join(f"{k} {rows[k][0].structure.values[n]:.6g}" for k in rows)
        for n in rows["raw"][0].structure.values if n != "v_eps") + " (SI)")
    doc = rows["derived"][0].to_dict()
    for which in ("first", "again"):
        t, c = time.perf_counter(), time.process_time()
        v = validate_records(doc, [der[0]])
        print(f"validate of one {a.duration:g} s record ({which}): {time.perf_counter() - t:.3f} s wall, "
              f"{time.process_time() - c:.3f} s CPU (goal < 1 s)")
    q = {x["channel"]: x["percent"] for x in rows["derived"][0].quality if x["record"] == der[0].label}
    print("in-sample " + ", ".join(f"{c} fit {q[c]:.4f} % validate {v.records[0]['channels'][c]['percent']:.4f} %"
                                   for c in q))


if __name__ == "__main__":
    main()
