"""Benchmark of ``qcar-id fit`` against the plain-scipy fit a user would write.

Run from the repository root::

    python benchmarks/bench_fit.py [--record datasets/reference/thesis_random_clean.h5] [--coverage 20]

Fits one 60 s, 1 kHz record (the independent reference by default), started
10 % off (alternating signs) inside the default bounds, with

* qcar-id, time domain (Hermite) and frequency domain, in this process
  (solver already built: the solve alone) and as a whole ``qcar-id fit``
  process;
* the baseline: ``scipy.optimize.least_squares(method="trf")`` on the same
  log-scaled variables and bounds, finite-difference Jacobian, simulation by
  the Tustin model through ``scipy.signal.lfilter``.

Prints wall times, CPU times (less disturbed by other processes on a shared
machine), the worst ratio error and the ratios to the baseline, the
cost of one time-domain evaluation (cost, gradient, Gauss-Newton matrix) for
15, 60 and 240 s records, and with ``--coverage N`` how many of N noisy
seeds' 95 % intervals (of the ratios p/m_s) cover the truth.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scipy import optimize, signal  # noqa: E402

from qcar_id.fit import FitOptions, fit_records, resolve_bounds  # noqa: E402
from qcar_id.model import discretize  # noqa: E402
from qcar_id.params import PARAM_NAMES, QuarterCarParams  # noqa: E402
from qcar_id.records import read_record  # noqa: E402

OFF = np.array([1.1, 0.9, 1.1, 0.9, 1.1, 0.9, 1.1])


def ratio_err(p, truth):
    t = truth.ratios()
    return max(abs(v / t[k] - 1) for k, v in p.ratios().items())


def baseline(rec, p0, bounds):
    """scipy least_squares, trf, FD Jacobian, Tustin via lfilter."""
    u = np.column_stack([rec["w"], rec["w_dot"]])
    y = np.column_stack([rec["a_s"], rec["a_u"]])
    sc = np.sqrt(np.mean(y**2, axis=0))
    pref = p0.as_array()
    fs = rec.sample_rate_hz

    def resid(z):
        p = QuarterCarParams.from_array(pref * np.exp(z))
        dm = discretize(p, fs=fs, method="tustin")
        out = np.zeros_like(y)
        for j in range(2):
            num, den = signal.ss2tf(dm.Ad, dm.Bd, dm.Cd[[0, 1]], dm.Dd[[0, 1]], input=j)
            for i in range(2):
                out[:, i] += signal.lfilter(num[i], den, u[:, j])
        return ((out - y) / sc).ravel()

    lb = np.log([bounds[n][0] / pref[i] for i, n in enumerate(PARAM_NAMES)])
    ub = np.log([bounds[n][1] / pref[i] for i, n in enumerate(PARAM_NAMES)])
    t = time.perf_counter()
    c = time.process_time()
    sol = optimize.least_squares(resid, np.zeros(7), bounds=(lb, ub), method="trf")
    cpu = time.process_time() - c
    wall = time.perf_counter() - t
    return QuarterCarParams.from_array(pref * np.exp(sol.x)), wall, sol.nfev, cpu


def whole_process(path, p0file, domain):
    cmd = [sys.executable, "-m", "qcar_id", "fit", str(path), "--initial", str(p0file), "--domain", domain,
           "--json"]
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    return time.perf_counter() - t, r.returncode


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--record", default="datasets/reference/thesis_random_clean.h5")
    ap.add_argument("--truth", default=None)
    ap.add_argument("--coverage", type=int, default=0)
    ap.add_argument("--baseline-only", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    rec = read_record(a.record)
    tpath = a.truth or a.record.replace(".h5", ".truth.json")
    truth = QuarterCarParams.from_mapping(json.load(open(tpath))["true_params"])
    p0 = QuarterCarParams.from_array(truth.as_array() * OFF)
    bounds = resolve_bounds(FitOptions(initial=p0), p0)
    if a.baseline_only:  # the baseline as a whole process (read, fit, print)
        pb, tb, nfev, _ = baseline(rec, p0, bounds)
        print(json.dumps(pb.to_dict()))
        return
    p0file = Path(tempfile.gettempdir()) / "qcar_bench_p0.json"
    p0file.write_text(p0.to_json())
    print(f"record {a.record}: {rec.duration_s:g} s at {rec.sample_rate_hz:g} Hz; start 10 % off")
    pb, tb, nfev, cb = baseline(rec, p0, bounds)
    t = time.perf_counter()
    subprocess.run([sys.executable, __file__, "--record", a.record, "--truth", tpath, "--baseline-only"],
                   capture_output=True, check=True)
    tbp = time.perf_counter() - t
    print(f"baseline scipy least_squares trf + FD + Tustin/lfilter: solve {tb:7.3f} s ({nfev} evaluations), "
          f"whole process {tbp:6.3f} s, worst ratio error {100 * ratio_err(pb, truth):.4f} %; "
          f"solve CPU {cb:7.3f} s")
    rows = []
    for domain in ("time", "frequency"):
        opts = FitOptions(initial=p0, domain=domain)
        t = time.perf_counter()
        fit_records([rec], opts)  # builds (and compiles/caches) the functions and the solver
        t_first = time.perf_counter() - t
        t = time.perf_counter()
        c = time.process_time()
        r = fit_records([rec], opts)
        c_call = time.process_time() - c
        t_call = time.perf_counter() - t
        solve = r.solver["solve_s"]
        wp, rc = whole_process(a.record, p0file, domain)
        rows.append((domain, solve, t_call, t_first, wp, r))
        print(f"qcar-id {domain:9s}: solve {solve:7.3f} s ({r.solver['iterations']} it, "
              f"{r.solver['n_evals']} evals)  fit_records {t_call:6.3f} s  first call {t_first:6.3f} s  "
              f"whole process {wp:6.3f} s (rc {rc})  worst ratio error {100 * ratio_err(r.params, truth):.5f} %")
        print(f"    ratio baseline/qcar-id: solve {tb / solve:6.2f}x, whole process {tbp / wp:6.2f}x; "
              f"CPU (robust on a shared machine): fit_records {c_call:6.3f} s, "
              f"baseline solve / fit_records {cb / c_call:6.2f}x")
    rt, rf = rows[0][5], rows[1][5]
    agree = max(abs(rt.params.ratios()[k] / rf.params.ratios()[k] - 1) for k in rt.params.ratios())
    print(f"time vs frequency domain: ratios agree within {100 * agree:.5f} %")
    # cost per evaluation against record length
    from qcar_id.fit.inputs import prepare_inputs
    from qcar_id.fit.timedomain import TimeDomainRecord
    from qcar_id.simulate import RandomSettings, random_record

    for dur in (15, 60, 240):
        rr = random_record(truth, RandomSettings(duration_s=dur, seed=4))
        u, y, sc, ac, _ = prepare_inputs(rr, FitOptions())
        td = TimeDomainRecord(u, y, sc, np.ones(rr.n, bool), rr.sample_rate_hz, "hermite", ("a_s", "a_u"), ac, ())
        V = np.zeros(td.nv)
        td.evaluate(V, truth.as_array())
        t = time.perf_counter()
        for _ in range(3):
            td.evaluate(V, truth.as_array())
        dt = (time.perf_counter() - t) / 3
        print(f"time-domain evaluation (cost, J'e, J'J) at {dur:4d} s: {1000 * dt:8.1f} ms "
              f"({1e6 * dt / rr.n:.2f} us/sample)")
    if a.coverage:
        from qcar_id.simulate import SensorSettings

        for domain in ("time", "frequency"):
            cover = {k: 0 for k in truth.ratios()}
            worst = 0.0
            for s in range(a.coverage):
                rr = random_record(truth, RandomSettings(duration_s=60, seed=100 + s), SensorSettings(noise=0.01))
                r = fit_records([rr], FitOptions(initial=p0, domain=domain))
                worst = max(worst, ratio_err(r.params, truth))
                for k, v in r.params.ratios().items():
                    cover[k] += abs(v - truth.ratios()[k]) <= 1.96 * r.ratio_std_errors[k]
            print(f"1 % noise, {a.coverage} seeds, {domain}: worst ratio error {100 * worst:.4f} %; "
                  f"95 % intervals cover truth: " + ", ".join(f"{k} {v}/{a.coverage}" for k, v in cover.items()))


if __name__ == "__main__":
    main()
