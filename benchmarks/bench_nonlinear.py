"""Benchmark of ``qcar-id fit --model`` (the extended car) against the linear fit, same run.

Run from the repository root::

    python benchmarks/bench_nonlinear.py [--duration 60] [--fs 1000] [--model friction=unsprung,friction=suspension]

Simulates one record of a car with friction (each term 0.5-1 % of the static
weight, 0.5 % noise on the accelerations) with the extended simulator, fits
the linear car (time domain, Hermite hold) and the extended car (RK4, 4
sub-steps, output error by CasADi/IPOPT) to it, and prints for each: wall
and CPU time of the solve, iterations, cost per evaluation (cost, gradient and
Gauss-Newton matrix) and per IPOPT iteration, and their ratio nonlinear /
linear (CPU time per evaluation beside the wall times: on a loaded machine
compare that).  The extended fit runs twice: on the compiled sums kernel
(:mod:`qcar_id.fit.extkernel`, what ``fit --model`` uses on plain channels) and on
the compiled per-sample outputs through the measurement chain (what it uses on
derived, filtered or delayed channels; here the identity chain; ``--skip-chain``
leaves it out).  The interpreted CasADi graph both replaced is no product code any
more (``tests/_extgraph.py``; its times are in ``benchmarks/README.md``).  Also prints the
simulator's time for the record.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from qcar_id.fit import FitOptions, core, fit_records, nonlinear  # noqa: E402
from qcar_id.fit.nonlinear import fit_extended  # noqa: E402
from qcar_id.params import QuarterCarParams  # noqa: E402
from qcar_id.simulate import RandomSettings, SensorSettings, random_record  # noqa: E402
from qcar_id.structure import G, ModelStructure  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="record length, s")
    ap.add_argument("--fs", type=float, default=1000.0, help="sample rate, Hz")
    ap.add_argument("--model", default="friction=unsprung,friction=suspension")
    ap.add_argument("--skip-chain", action="store_true",
                    help="do not time the per-sample path through the (identity) chain")
    a = ap.parse_args()
    p = QuarterCarParams.preset("thesis")
    weight = (p.m_s + p.m_u) * G
    true = ModelStructure.from_spec(a.model, p, {k: v for k, v in {"Ff_u": 0.01 * weight,
                                                                    "Ff_su": 0.005 * weight}.items()
                                                 if k in ModelStructure.defaults(
                                                     tuple(a.model.split(",")), p)})
    t = time.perf_counter()
    rec = random_record(p, RandomSettings(duration_s=a.duration, fs=a.fs, seed=11),
                        SensorSettings(noise=0.005), structure=true)
    sim_s = time.perf_counter() - t
    start = p.replace(**{n: getattr(p, n) * 1.05 for n in ("m_u", "k_s", "k_u", "b_s", "b_u", "b_sf")})
    opts = FitOptions(initial=start, wide=True)

    # CPU time of the linear fit's evaluations: its solver reports wall time only (a loaded
    # machine inflates that), so the bench times the kernel's evaluate itself
    lin_cpu_eval = [0.0]
    real_eval = core._JointKernel.evaluate

    def timed(self, *args):
        c0 = time.process_time()
        try:
            return real_eval(self, *args)
        finally:
            lin_cpu_eval[0] += time.process_time() - c0

    core._JointKernel.evaluate = timed
    c = time.process_time()
    t = time.perf_counter()
    lin = fit_records([rec], opts)
    lin_wall, lin_cpu = time.perf_counter() - t, time.process_time() - c
    core._JointKernel.evaluate = real_eval
    s = {**lin.solver, "eval_cpu_s": lin_cpu_eval[0]}

    rows = [("linear", s, lin_wall, lin_cpu)]
    for label, use_kernel in (("extended", True), ("chain", False)):
        if not use_kernel and a.skip_chain:
            continue
        nonlinear._USE_KERNEL = use_kernel
        c = time.process_time()
        t = time.perf_counter()
        ext = fit_extended([rec], a.model, opts)  # runs the linear fit first, as the CLI does
        rows.append((label, ext.solver, time.perf_counter() - t, time.process_time() - c))
        if use_kernel:
            kern = ext
    nonlinear._USE_KERNEL = True

    print(f"record: {a.duration:g} s at {a.fs:g} Hz ({rec.n} samples), model {a.model}; "
          f"extended simulator {sim_s:.2f} s")
    print(f"{'fit':<10}{'status':>18}{'iter':>6}{'evals':>7}{'solve s':>10}{'build s':>9}"
          f"{'wall s':>9}{'cpu s':>8}{'s/eval':>10}{'s/iter':>10}{'cpu s/eval':>12}  evaluator")
    per = {}
    for label, e, wall, cpu in rows:
        n = max(e["n_evals"], 1)
        per[label] = (e["eval_s"] / n, e["solve_s"] / max(e["iterations"], 1), e["eval_cpu_s"] / n)
        print(f"{label:<10}{e['status']:>18}{e['iterations']:>6}{e['n_evals']:>7}{e['solve_s']:>10.3f}"
              f"{e['build_s']:>9.3f}{wall:>9.2f}{cpu:>8.2f}{per[label][0]:>10.4f}{per[label][1]:>10.4f}"
              f"{per[label][2]:>12.4f}  {e.get('evaluator', '-')}")
    for label, what in (("extended", "compiled kernel (fit --model)"),
                        ("chain", "per-sample outputs through the chain")):
        if label in per:
            r = [per[label][i] / per["linear"][i] for i in range(3)]
            print(f"ratio {what} / linear: {r[2]:.1f} per evaluation (CPU), {r[0]:.1f} per "
                  f"evaluation (wall), {r[1]:.1f} per iteration (wall)")
    ext = kern
    errs = {n: ext.structure.values[n] / true.values[n] - 1 for n in true.values if n.startswith("Ff_")}
    print("friction error: " + ", ".join(f"{n} {100 * v:+.3f} %" for n, v in errs.items())
          + f"; a_s error linear {lin.quality[0]['percent']:.3f} %, extended {ext.quality[0]['percent']:.3f} %")


if __name__ == "__main__":
    main()
