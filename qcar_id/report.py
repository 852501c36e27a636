"""``qcar-id report``: the thesis's study reproduced end to end.

:func:`build_report` runs the pipeline on a random record (and a sweep), and
writes ``report.md``, ``report.html`` (figures embedded) and the PNG figures
into one folder.  Every number in the text is computed here; the thesis's
own numbers are quoted beside them, labelled as the thesis's.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from ._io import sha256_file, write_text_atomic
from .document import Document
from .errors import OutputExistsError, UsageError
from .params import QuarterCarParams, load_params
from .records import Record, read_record

__all__ = ["ReportOptions", "ReportResult", "build_report"]


@dataclass(frozen=True)
class ReportOptions:
    """Settings of :func:`build_report`."""

    out: Path = Path("reports")
    """Output folder (created; files in it are replaced atomically)."""
    data: Path = Path("datasets/rig_random.h5")
    """Random-input record to identify and evaluate on (HDF5)."""
    group: str | None = None
    """Group of the record in ``data`` when it holds several."""
    sweep: Path | None = Path("datasets/sweep.h5")
    """Sine-dwell sweep file for the frequency-response section (None: skip)."""
    params: str | None = None
    """Parameter preset or file to use instead of fitting (None: fit)."""
    initial: str = "thesis-initial"
    """Start of the fit (preset or file)."""
    seed: int = 0
    """Seed of the simulation studies."""
    study_duration_s: float = 60.0
    """Length of the simulated records of the estimator studies, s."""
    quick: bool = False
    """Shorter studies for tests and previews."""
    force: bool = False
    """Replace a report already in ``out`` (otherwise that is an error)."""
    mc_seeds: int = 200
    """Seeds of the Monte Carlo check of the fit's intervals (0: skip; ``quick``: at most 6)."""


@dataclass
class ReportResult:
    """What :func:`build_report` wrote and computed."""

    out: Path
    """Output folder."""
    markdown: Path
    """The Markdown report."""
    html: Path
    """The single-file HTML report."""
    figures: list[Path] = field(default_factory=list)
    """PNG figures written."""
    numbers: dict = field(default_factory=dict)
    """The main computed numbers, by section (JSON-ready)."""
    elapsed_s: float = 0.0
    """Wall time of the whole build, s."""

    def to_json(self) -> str:
        from ._io import dumps

        return dumps({"out": str(self.out), "markdown": str(self.markdown), "html": str(self.html),
                      "figures": [str(f) for f in self.figures], "numbers": self.numbers,
                      "elapsed_s": self.elapsed_s})


def _fmt(x: float, digits: int = 4) -> str:
    return f"{x:.{digits}g}"


def _true_params(rec: Record) -> QuarterCarParams | None:
    """Truth of a synthetic record: its ``params`` attribute or a ``.truth.json`` beside it."""
    raw = rec.attrs.get("params")
    if raw:
        try:
            return load_params(json.loads(raw))
        except (ValueError, TypeError):
            return None
    if rec.source:
        truth = Path(rec.source).with_suffix("").with_suffix(".truth.json")
        if truth.exists():
            data = json.loads(truth.read_text())
            return load_params(data.get("true_params", data))
    return None


def _section_record(doc: Document, rec: Record, p_ref: QuarterCarParams, figdir: Path,
                    figs: list[Path]) -> dict:
    """Section 1: channels, length, RMS, spectrum of ``w`` against the two modes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import signal

    from .model import modes

    doc.heading("1. The record")
    doc.para(f"`{rec.label}`: {rec.n} samples at {rec.sample_rate_hz:g} Hz "
             f"({rec.duration_s:g} s), SHA-256 `{sha256_file(rec.source)}`.")
    rms = rec.rms()
    rows = []
    for ch, v in rms.items():
        note = ""
        if ch == "F_t" and rec.ft_ac_coupling_hz:
            note = f"AC-coupled, {rec.ft_ac_coupling_hz:g} Hz high-pass"
        rows.append([f"`{ch}`", {"a_s": "m/s^2", "a_u": "m/s^2", "w": "m", "w_dot": "m/s"}.get(ch, "N"),
                     _fmt(v), note])
    doc.table(["channel", "unit", "RMS", "note"], rows, "Channels of the record")
    w = rec["w"]
    fs = rec.sample_rate_hz
    nper = int(min(rec.n, 8 * fs))
    f, Pw = signal.welch(w, fs=fs, nperseg=nper)
    md = modes(p_ref)
    out = {"samples": rec.n, "fs": fs, "rms": rms}
    share_rows = []
    for m in md:
        band = (f >= m.frequency_hz / 1.5) & (f <= m.frequency_hz * 1.5)
        share = float(np.trapezoid(Pw[band], f[band]) / np.trapezoid(Pw, f))
        psd_at = float(np.interp(m.frequency_hz, f, Pw))
        out[f"w_power_share_{m.name}"] = share
        out[f"w_psd_at_{m.name}"] = psd_at
        share_rows.append([m.name, _fmt(m.frequency_hz, 3), _fmt(m.zeta, 2), f"{100 * share:.1f} %",
                           _fmt(psd_at, 3)])
    ratio = out["w_psd_at_sprung"] / out["w_psd_at_unsprung"]
    out["w_psd_ratio_sprung_unsprung"] = ratio
    doc.table(["mode", "frequency (Hz)", "zeta", "share of w power within f/1.5..1.5 f",
               "PSD of w at f (m^2/Hz)"], share_rows,
              "Where the excitation puts its power (modes of the reference parameter set)")
    doc.para(f"The PSD of `w` is {ratio:.3g} times higher at the sprung mode than at wheel hop: "
             "the excitation is weighted toward the sprung mass, as on the thesis's rig "
             "(\"an order of magnitude lower\" near the unsprung mode).")
    fig, ax = plt.subplots(figsize=(7.5, 3.6), constrained_layout=True)
    ax.loglog(f[1:], Pw[1:], color="C0", label="PSD of w (Welch)")
    for m, c in zip(md, ("C1", "C3"), strict=False):
        ax.axvline(m.frequency_hz, color=c, ls="--", label=f"{m.name} mode {m.frequency_hz:.2f} Hz")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("PSD of w (m$^2$/Hz)")
    ax.set_xlim(0.2, fs / 2)
    ax.set_ylim(Pw[1:].max() * 1e-9, Pw[1:].max() * 5)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("Road input spectrum and the two modes")
    path = figdir / "record_w_psd.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    figs.append(path)
    doc.figure(path, "Power spectral density of the road input w, with the modes marked")
    return out


def _section_fit(doc: Document, rec: Record, truth: QuarterCarParams | None, opts: ReportOptions,
                 figdir: Path, figs: list[Path]) -> tuple[dict, QuarterCarParams]:
    """Section 2: identification (Table 5-1 analogue), fit quality, residuals, warnings."""
    from .errors import SolverError
    from .fit import FitOptions, fit_records, plot_fit
    from .params import PARAM_NAMES, PARAM_UNITS

    doc.heading("2. Identification (Table 5-1)")
    initial = load_params(opts.initial)
    thesis = QuarterCarParams.preset("thesis")
    # the thesis's way: +-20 % bounds (m_s +-2 %) around the initial column
    narrow = fit_records([rec], FitOptions(initial=initial, detrend=True))
    wide = fit_records([rec], FitOptions(initial=initial, wide=True, detrend=True))
    freq = fit_records([rec], FitOptions(initial=initial, wide=True, detrend=True, domain="frequency"))
    for r in (wide, freq):
        if not r.success:
            raise SolverError(f"{rec.label}: the report's {r.domain}-domain fit did not converge "
                              f"({r.status})")
    doc.para(f"`qcar-id fit` on `{rec.label}` (channels `a_s`, `a_u`; measured `w`, `w'` and, where "
             "recorded, `F_d` as known inputs; accelerometer offsets estimated), started from the "
             f"`{opts.initial}` values, solved by IPOPT with exact derivatives. Three fits: the thesis's "
             "bounds (+-20 %, `m_s` +-2 %), and wide bounds (`--wide`) in the time domain (cubic-Hermite "
             "input hold) and in the frequency domain (exact continuous model).")
    head = ["parameter", "unit", "initial", "thesis bounds", "wide, time (+-95 %)",
            "wide, frequency (+-95 %)"]
    if truth:
        head.append("truth")
    head.append("thesis Table 4-2")
    rows = []
    for n in PARAM_NAMES:
        flag = narrow.at_bound[n]
        row = [f"`{n}`", PARAM_UNITS[n], _fmt(getattr(initial, n)),
               _fmt(getattr(narrow.params, n)) + (f" (at {flag} bound)" if flag else "")]
        for r in (wide, freq):
            se = r.std_errors[n]
            pm = f" +- {_fmt(1.959964 * se, 3)}" if se is not None and np.isfinite(se) else ""
            row.append(_fmt(getattr(r.params, n), 6) + pm)
        if truth:
            row.append(_fmt(getattr(truth, n), 6))
        row.append(_fmt(getattr(thesis, n), 6))
        rows.append(row)
    doc.table(head, rows, "Initial, fitted (95 % intervals) and reference parameters")
    n_bound = sum(1 for v in narrow.at_bound.values() if v)
    inside = [n for n in PARAM_NAMES
              if narrow.bounds[n][0] <= getattr(thesis, n) <= narrow.bounds[n][1]]
    doc.para(f"With the thesis's bounds {n_bound} of 7 parameters end on a bound. Of the thesis's "
             f"own Table 4-2 only {', '.join(f'`{n}`' for n in inside) or 'none'} lie inside those "
             f"bounds around the `{opts.initial}` values, so that procedure cannot reach the "
             "thesis's table. Wide bounds reach the optimum from the same start.")
    out: dict = {"narrow": narrow.params.to_dict(), "narrow_at_bound": narrow.at_bound,
                 "wide_time": wide.params.to_dict(), "wide_frequency": freq.params.to_dict(),
                 "std_errors_time": wide.std_errors,
                 # status only: timings differ run to run, the numbers of the report must not
                 "solver_time": {k: wide.solver.get(k) for k in ("success", "status", "iterations")},
                 "solver_frequency": {k: freq.solver.get(k) for k in ("success", "status", "iterations")}}
    if truth:
        err_t = {n: 100 * (getattr(wide.params, n) / getattr(truth, n) - 1) for n in PARAM_NAMES}
        err_f = {n: 100 * (getattr(freq.params, n) / getattr(truth, n) - 1) for n in PARAM_NAMES}
        cover = {n: (wide.ci95[n] is not None and wide.ci95[n][0] <= getattr(truth, n) <= wide.ci95[n][1])
                 for n in PARAM_NAMES}
        doc.table(["parameter", "error, time domain (%)", "error, frequency domain (%)",
                   "truth inside the 95 % interval (time)"],
                  [[f"`{n}`", f"{err_t[n]:+.3f}", f"{err_f[n]:+.3f}", "yes" if cover[n] else "no"]
                   for n in PARAM_NAMES], "Errors against the truth of the synthetic record")
        out.update(error_pct_time=err_t, error_pct_frequency=err_f, covered=cover)
    qrows = [[f"`{q['channel']}`", f"{q['db']:.1f}", f"{q['percent']:.2f}", f"{q['fit_percent']:.2f}"]
             for q in wide.quality]
    doc.table(["channel", "dB (Eq. 5.1)", "% (Eq. 5.2)", "fit %"], qrows,
              "Fit quality (wide, time domain): residual against measurement")
    white = [f"`{w['channel']}`: {w['n_outside']} of {w['lags']} lags outside the 99 % "
             f"band ({'white' if w['white'] else 'NOT white'})" for w in wide.whiteness]
    offs = [f"`{k}` {v:+.4g} m/s^2" for o in wide.offsets for k, v in o.items() if k in ("a_s", "a_u")]
    doc.bullets(["Residual whiteness (autocorrelation, as MATLAB's `resid`): " + "; ".join(white),
                 "Accelerometer offsets removed: " + (", ".join(offs) if offs else "none"),
                 f"Solver: {wide.solver.get('status')}, {wide.solver.get('iterations')} iterations "
                 f"(time domain); {freq.solver.get('status')}, {freq.solver.get('iterations')} "
                 "iterations (frequency domain)",
                 f"Condition number of J'J: {wide.condition_number:.3g}; scale identified: "
                 f"{'yes' if wide.scale_identified else 'no'}"])
    warns = list(dict.fromkeys(list(wide.warnings) + [w for w in narrow.warnings if "scale" in w]))
    if not wide.scale_identified or warns:
        doc.para("Identifiability: " + (" ".join(warns) if warns else
                 "accelerations alone fix the parameters only up to a common scale."))
    elif "F_d" in rec.channels and np.any(rec["F_d"]):
        doc.para("Identifiability: the measured `F_d` is a known force, which fixes the common scale "
                 "that accelerations alone leave free (with `F_d = F_c = 0` scaling all seven "
                 "parameters leaves `a_s`, `a_u` unchanged).")
    path = figdir / "fit_accelerations.png"
    plot_fit(wide, [rec], path, window_s=(30.0, 32.0) if rec.duration_s >= 32 else None)
    figs.append(path)
    doc.figure(path, "Measured and fitted accelerations and the residual (Figs. 5-1, 5-2)")
    return out, wide.params


def _section_frf(doc: Document, sweep: Path, p_model: QuarterCarParams, label: str,
                 figdir: Path, figs: list[Path]) -> dict:
    """Section 3: sweep measurement against the model (Fig. 5-11)."""
    from .frf import plot_frf, sweep_frf
    from .records import read_records

    doc.heading("3. Frequency response (Fig. 5-11)")
    res = sweep_frf(read_records(sweep), p_model)
    path = figdir / "frf_sweep.png"
    plot_frf(res, path, phase_reference="F_t")
    figs.append(path)
    summ = res.summary()
    rows = [[f"`{o}`/`w`", str(int(v["points"])), f"{v['max_abs_magnitude_db']:.3f}",
             f"{v['max_abs_phase_deg']:.2f}"] for o, v in summ.items()]
    doc.para(f"Sine dwells of `{sweep}` ({len(res.dwells)} dwells, "
             f"{min(d.frequency_hz for d in res.dwells):g} to {max(d.frequency_hz for d in res.dwells):g} Hz): "
             "the Fourier coefficient of each channel at the dwell frequency (least-squares sine fit "
             f"over whole periods) against the model with the {label} parameters.")
    doc.table(["response", "dwells", "worst magnitude ratio (dB)", "worst phase difference (deg)"],
              rows, "Measured against model frequency response")
    worst_q = max(d.quality for d in res.dwells)
    doc.para(f"Worst dwell quality (share of power outside the fundamental): {100 * worst_q:.3g} %."
             + (" Warnings: " + "; ".join(res.warnings) if res.warnings else ""))
    doc.figure(path, "Measured (markers) and model (lines) frequency response; phases of the "
                     "accelerations relative to F_t, as in the thesis's Fig. 5-11")
    return {"summary": summ, "worst_quality": worst_q, "warnings": list(res.warnings)}


_LABEL = {"w": "`w`", "w_dot": "`w'`", "F_t": "`F_t`", "F_d": "`F_d`"}
#: Table 5-3 of the thesis, as printed: estimate -> (dB, percent).
THESIS_TABLE_5_3 = {"w": (-9.8, 61.3), "w_dot": (-15.4, 46.3), "F_t": (-21.8, 33.6)}


def _dbs(v: float) -> str:
    return "-inf" if v == float("-inf") else f"{v:.1f}"


def _section_estimator(doc: Document, rec: Record, p_model: QuarterCarParams, label: str,
                       opts: ReportOptions, figdir: Path, figs: list[Path]) -> dict:
    """Section 4: simulation studies (sec. 4.4, 4.5) and the rig-record evaluation (Table 5-3)."""
    from .estimator import EstimatorSettings
    from .evaluation import evaluate_record
    from .evaluation import save_estimates_plot as plot_estimates
    from .studies import TESTS, StudySettings, integrator_study, sensitivity_study

    out: dict = {}
    doc.heading("4. Disturbance estimator")
    dur = 20.0 if opts.quick else opts.study_duration_s
    p_thesis = QuarterCarParams.preset("thesis")
    st = StudySettings(duration_s=dur, seed=opts.seed)
    doc.heading("4.1 Integrators (thesis sec. 4.4)", 3)
    res = integrator_study(p_thesis, st)
    doc.para(f"Tests 1-3 simulated exactly (car of Table 4-2, {dur:g} s at {st.fs:g} Hz, `w` "
             f"{st.w_rms * 1e3:g} mm RMS, `F_d` {st.fd_rms:g} N RMS, seed {st.seed}); the estimator "
             "has the exact parameters and the thesis's integrator settings for each test. "
             "Cells: error of each estimate, Eq. 5.1 in dB (lower is better; `*`: relative to the "
             "power the signal has in test 3, where the test itself has none).")
    rows = []
    for r in res.rows:
        desc = EstimatorSettings.from_dict(r["settings"]).describe()
        rows.append([f"test {r['test']}", desc] + [
            _dbs(r["db"][k]) + ("*" if k in r["ref_from_test3"] else "") for k in _LABEL])
    doc.table(["test", "integrator"] + list(_LABEL.values()), rows,
              "Integrator study: error per estimate (dB, Eq. 5.1)")
    ideal1 = next(r for r in res.rows if r["test"] == 1 and r["integrator"] == "ideal")["db"]
    cplx1 = next(r for r in res.rows if r["test"] == 1 and r["integrator"] == "complex")["db"]
    doc.para(f"On an exact (continuous) plant the ideal integrator drifts: in test 1 its `w` error is "
             f"{_dbs(ideal1['w'])} dB while `w'` is {_dbs(ideal1['w_dot'])} dB; the trapezoid rule's "
             "small error integrates into position, which is why the thesis moved to "
             f"pseudo-integrators (complex pole: `w` {_dbs(cplx1['w'])} dB).")
    out["integrators"] = res.rows

    doc.heading("4.2 Parameter sensitivity (Table 4-4)", 3)
    sens = sensitivity_study(p_thesis, StudySettings(duration_s=dur, seed=opts.seed, plant="tustin"))
    lo, hi = sens.thresholds_db
    doc.para(f"Each estimator parameter {sens.step * 100:+g} % in turn, ideal integrator as in the "
             "thesis, on a plant discretised like the estimator (so the cells measure the parameter "
             "alone). Cell: change of the estimate against the unperturbed estimator, Eq. 5.1 (dB), "
             f"classed negligible below {lo:g} dB, small below {hi:g} dB, significant above; the "
             "thesis's word (judged by eye) in brackets; **!** where the two disagree.")
    for test in (1, 2, 3):
        rows = []
        for name in ("m_s", "k_s", "b_s", "b_sf", "m_u", "k_u", "b_u"):
            row = [f"`{name}`"]
            for k in _LABEL:
                c = sens.cell(test, name, k)
                word = c["thesis"] or "-"
                flag = " **!**" if c["agrees"] is False else ""
                row.append(f"{_dbs(c['db'])} {c['class']} [{word}]{flag}")
            rows.append(row)
        doc.table(["varied"] + list(_LABEL.values()), rows, f"Test {test}: {TESTS[test]}")
    agree = sum(1 for c in sens.cells if c["agrees"])
    judged = sum(1 for c in sens.cells if c["agrees"] is not None)
    doc.para(f"Agreement with the thesis's words: {agree} of {judged} cells. The thesis's main "
             "findings, checked against the numbers:")
    doc.bullets([f"{'holds' if f['holds'] else 'does NOT hold'}: {f['finding']} ({f['detail']})"
                 for f in sens.findings])
    out["sensitivity"] = {"agree": agree, "judged": judged, "findings": sens.findings}

    doc.heading("4.3 The rig-like record (Table 5-3)", 3)
    es = EstimatorSettings()
    ev = evaluate_record(rec, p_model, es)
    rows = []
    for k, (tdb, tpct) in THESIS_TABLE_5_3.items():
        if k not in ev.metrics:
            continue
        m = ev.metrics[k]
        rows.append([_LABEL[k], f"{m['db']:.1f}", f"{m['percent']:.1f}", f"{m['fit_percent']:.1f}",
                     f"{tdb:.1f}", f"{tpct:.1f}", f"{100 * 10 ** (tdb / 20):.1f}"])
    if "F_d" in ev.metrics:
        m = ev.metrics["F_d"]
        rows.append([_LABEL["F_d"], f"{m['db']:.1f}", f"{m['percent']:.1f}", f"{m['fit_percent']:.1f}",
                     "-", "-", "-"])
    doc.para(f"The estimator at its defaults ({ev.description}) with the {label} parameters on "
             f"`{rec.label}`, the first {ev.skip_s:g} s excluded as start-up. The thesis's Table 5-3 "
             "is quoted beside it: its percent column does not follow from its dB column through "
             "Eq. 5.1/5.2 (the last column is what Eq. 5.2 gives from the thesis's dB).")
    doc.table(["estimate", "dB (Eq. 5.1)", "% (Eq. 5.2)", "fit %", "thesis dB", "thesis % (printed)",
               "Eq. 5.2 of thesis dB"], rows, "Estimator scores against the thesis's Table 5-3")
    if ev.notes:
        doc.bullets(list(ev.notes))
    path = figdir / "estimates_default.png"
    plot_estimates(ev, path)
    figs.append(path)
    doc.figure(path, "Measured and estimated w, w', F_t, F_d at the default settings: whole record "
                     "(left) and a 2 s window (right), error in grey (Figs. 5-12, 5-13)")
    drift = EstimatorSettings(integrator="complex", break_hz=0.1, zeta=0.3)
    ev_d = evaluate_record(rec, p_model, drift)
    path = figdir / "estimates_drift.png"
    plot_estimates(ev_d, path)
    figs.append(path)
    doc.para(f"Where it fails: with the thesis's simulation setting ({ev_d.description}) the "
             "accelerometer bias, a step when the record starts, rings through the slow, lightly "
             "damped pseudo-integrators for tens of seconds and swamps the displacement: "
             f"`w` {ev_d.metrics['w']['db']:.1f} dB, `w'` {ev_d.metrics['w_dot']['db']:.1f} dB, "
             f"`F_t` {ev_d.metrics['F_t']['db']:.1f} dB (compare Figs. 5-14, 5-15). The velocity "
             "suffers least, as on the rig, because it passes one integrator fewer.")
    doc.figure(path, f"Drift with {ev_d.description} (Figs. 5-14, 5-15)")
    out["evaluate"] = {"settings": ev.settings, "metrics": ev.metrics,
                       "drift_settings": ev_d.settings, "drift_metrics": ev_d.metrics}
    return out


def _section_kalman(doc: Document, rec: Record, p_model: QuarterCarParams, label: str,
                    figdir: Path, figs: list[Path]) -> dict:
    """Section 5: the closed-loop (Kalman) estimator beside the open-loop one (sec. 6.2)."""
    from .evaluation.analysis import report_section

    return report_section(doc, rec, p_model, figdir, figs, params_label=label,
                          heading="5. Closed-loop (Kalman) estimator against the open-loop one")


def _section_montecarlo(doc: Document, p_true: QuarterCarParams, label: str, opts: ReportOptions,
                        figdir: Path, figs: list[Path]) -> dict:
    """Section 6: are the fit's 95 % intervals honest?  Monte Carlo on the Dask engine."""
    from .batch.jobs import fit_options_to_dict
    from .fit import FitOptions
    from .montecarlo import MonteCarloSettings, plot_montecarlo, run_montecarlo

    seeds = min(opts.mc_seeds, 6) if opts.quick else opts.mc_seeds
    dur = 10.0 if opts.quick else 60.0
    channels = ("a_s", "a_u", "F_t")
    settings = MonteCarloSettings(truth=p_true.to_dict(), seeds=seeds, duration_s=dur, noise=0.01,
                                  noise_channels=channels, excitation_seed=opts.seed)
    fo = FitOptions(domain="frequency", channels=channels, initial=p_true)
    with tempfile.TemporaryDirectory(prefix=".mc.", dir=figdir) as tmp:
        res, mc = run_montecarlo(settings, fit_options_to_dict(fo), Path(tmp) / "mc", plot=False)
        path = figdir / "montecarlo.png"
        plot_montecarlo(mc, res.items, path)
    figs.append(path)
    doc.heading("6. Are the intervals honest? (Monte Carlo)")
    doc.para(f"The {label} car re-simulated {seeds} times ({dur:g} s random records, the same "
             "excitation, independent 1 % white noise on `a_s`, `a_u` and `F_t` per seed) and "
             "fitted each time in the frequency domain with `F_t` in the cost (which fixes the "
             "common scale), on the Dask engine (`qcar-id study montecarlo`). Honest 95 % "
             "intervals hold the truth in about 95 % of the seeds, and the mean reported standard "
             "error matches the observed spread (ratio about 1). The Monte Carlo has its own "
             f"sampling error: {seeds} seeds resolve the ratio to the interval given beside it "
             "(chi-square law of the spread) and a coverage to its Wilson interval, so a few of "
             "the thirteen quantities fall some points from 95 % by chance.")
    rows = []
    for q in mc.parameters:
        rows.append([f"`{q.name}`", _fmt(q.truth, 6), f"{100 * q.bias / q.truth:+.4f}",
                     f"{100 * q.std / abs(q.truth):.4f}", (f"{q.mean_se / q.std:.2f} ({q.se_ratio_lo:.2f}-{q.se_ratio_hi:.2f})" if q.std else "-"),
                     f"{100 * q.coverage:.1f} % ({100 * q.coverage_lo:.1f}-{100 * q.coverage_hi:.1f})",
                     str(q.n)])
    doc.table(["quantity", "truth", "bias (%)", "spread (%)", "mean SE / spread (95 %)",
               "coverage of the 95 % interval (Wilson 95 %)", "seeds"], rows,
              f"Monte Carlo over {seeds} seeds: {mc.converged} converged")
    doc.para("Without a force channel (accelerations only) the data leave the common scale of the "
             "seven parameters free: only the ratios `p/m_s` are identified, and the absolute "
             "intervals `qcar-id fit` reports are conditional on `m_s` (its warning says so).")
    doc.figure(path, "Spread of the fitted parameters over the seeds, with the truth")
    return {"seeds": seeds, "converged": mc.converged,
            "coverage": {q.name: q.coverage for q in mc.parameters}}


def _section_reproduce(doc: Document, opts: ReportOptions) -> None:
    doc.heading("How to reproduce")
    cmd = ["qcar-id report", f"--out {opts.out}", f"--data {opts.data}"]
    if opts.sweep:
        cmd.append(f"--sweep {opts.sweep}")
    if opts.params:
        cmd.append(f"--params {opts.params}")
    cmd.append(f"--seed {opts.seed}")
    if opts.mc_seeds != 200:
        cmd.append(f"--mc-seeds {opts.mc_seeds}")
    if opts.quick:
        cmd.append("--quick")
    cmd.append("--force")
    doc.para("Everything above is regenerated by one command (the shipped datasets are made "
             "by `bash datasets/make.sh`, seeded):")
    doc.code(" ".join(cmd))
    doc.para(f"qcar-id {__version__}; numpy {np.__version__}.")


def build_report(opts: ReportOptions = ReportOptions()) -> ReportResult:
    """Run the pipeline and write the report.

    Parameters
    ----------
    opts : ReportOptions

    Returns
    -------
    ReportResult
    """
    t0 = time.perf_counter()
    rec = read_record(opts.data, opts.group)
    rec.require("a_s", "a_u", "w", purpose="the report")
    out = Path(opts.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out}: report output must be a folder")
    if not opts.force:
        for name in ("report.md", "report.html"):
            if (out / name).exists():
                raise OutputExistsError(f"{out / name}: a report exists; pass --force to replace it")
    out.mkdir(parents=True, exist_ok=True)
    # figures are drawn in a scratch folder and moved in at the end, so a failed
    # build leaves the previous report untouched
    scratch = Path(tempfile.mkdtemp(prefix=".report.", dir=out))
    try:
        figs: list[Path] = []
        doc = Document("qcar-id report: the thesis's study on a synthetic rig record")
        truth = _true_params(rec)
        p_ref = load_params(opts.params) if opts.params else (truth or QuarterCarParams.preset("thesis"))
        doc.para("Generated by `qcar-id report`; every number below is computed from the data. "
                 "Values quoted from the thesis are labelled as such.")
        numbers = {"options": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(opts).items()}}
        numbers["record"] = _section_record(doc, rec, p_ref, scratch, figs)
        if opts.params:
            p_model, p_label = p_ref, "given"
        else:
            numbers["fit"], p_model = _section_fit(doc, rec, truth, opts, scratch, figs)
            p_label = "fitted"
        if opts.sweep:
            numbers["frf"] = _section_frf(doc, Path(opts.sweep), p_model, p_label, scratch, figs)
        numbers["estimator"] = _section_estimator(doc, rec, p_model, p_label, opts, scratch, figs)
        numbers["kalman"] = _section_kalman(doc, rec, p_model, p_label, scratch, figs)
        if opts.mc_seeds > 0:
            numbers["montecarlo"] = _section_montecarlo(doc, p_model, p_label, opts, scratch, figs)
        _section_reproduce(doc, opts)
        final_figs = []
        for f in figs:
            dest = out / f.name
            f.replace(dest)
            final_figs.append(dest)
        doc.blocks = [(b[0], out / b[1].name, b[2]) if b[0] == "fig" else b for b in doc.blocks]
        md = write_text_atomic(out / "report.md", doc.to_markdown(relative_to=out))
        ht = write_text_atomic(out / "report.html", doc.to_html())
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    res = ReportResult(out, md, ht, final_figs, numbers, time.perf_counter() - t0)
    return res


