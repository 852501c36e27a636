"""Section 4, the open-loop estimator: the integrator study (sec. 4.4), the parameter
sensitivity (Table 4-4) and the rig-like record (Table 5-3)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ... import thesis
from ...document import Document
from ...estimator import EstimatorSettings
from ...evaluation import evaluate_record
from ...evaluation import save_estimates_plot as plot_estimates
from ...params import QuarterCarParams
from ...records import Record
from ...studies import (
    TESTS,
    IntegratorStudyResult,
    SensitivityResult,
    StudySettings,
    integrator_study,
    plot_integrator_grid,
    sensitivity_study,
)
from ._fmt import LABEL, dbs

__all__ = ["EstimatorSection", "compute_estimator", "compute_studies", "render_estimator"]

#: The pseudo-integrator setting of the thesis's simulations that drifts on the rig.
_DRIFT = {"integrator": "complex", "break_hz": 0.1, "zeta": 0.3}


@dataclass(frozen=True)
class EstimatorSection:
    """The numbers of section 4."""

    label: str
    """How the text names the model's parameters (``"fitted"``, ``"given"``)."""
    study: StudySettings
    """Settings of the integrator study (exact plant)."""
    integrators: IntegratorStudyResult | None
    """Sec. 4.4: tests 1-3 by integrator (dB per estimate); None: the studies were not run."""
    sensitivity: SensitivityResult | None
    """Table 4-4 (tustin plant); None: the studies were not run."""
    default: Any
    """:class:`~qcar_id.estimator.EstimateResult` at the estimator's defaults on the record."""
    drift: Any
    """The same with the thesis's simulation setting (:data:`_DRIFT`)."""
    yours: bool = False
    """The record is the user's own (the text says "your record"), not the shipped one."""

    def db(self, test: int, integrator: str) -> dict[str, float]:
        """The integrator study's dB per estimate for one test and integrator."""
        return next(r for r in self.integrators.rows
                    if r["test"] == test and r["integrator"] == integrator)["db"]

    @property
    def agree(self) -> int:
        """Cells of Table 4-4 whose class agrees with the thesis's word."""
        return sum(1 for c in self.sensitivity.cells if c["agrees"])

    @property
    def judged(self) -> int:
        """Cells of Table 4-4 the thesis gives a word for."""
        return sum(1 for c in self.sensitivity.cells if c["agrees"] is not None)

    def to_dict(self) -> dict:
        ev, ev_d = self.default, self.drift
        d = {"evaluate": {"settings": ev.settings, "metrics": ev.metrics,
                          "drift_settings": ev_d.settings, "drift_metrics": ev_d.metrics}}
        if self.integrators is not None:
            d["integrators"] = self.integrators.rows
        if self.sensitivity is not None:
            d["sensitivity"] = {"agree": self.agree, "judged": self.judged,
                                "findings": self.sensitivity.findings}
        return d


def compute_studies(*, duration_s: float, seed: int) -> tuple[IntegratorStudyResult, SensitivityResult]:
    """The thesis's simulation studies on the car of Table 4-2: sec. 4.4 and Table 4-4.

    Parameters
    ----------
    duration_s : float
        Length of each simulated test, s.
    seed : int
        Seed of the simulated tests.
    """
    p_thesis = QuarterCarParams.preset("thesis")
    res = integrator_study(p_thesis, StudySettings(duration_s=duration_s, seed=seed))
    sens = sensitivity_study(p_thesis, StudySettings(duration_s=duration_s, seed=seed, plant="tustin"))
    return res, sens


_UNSET = object()


def compute_estimator(rec: Record, p_model: QuarterCarParams, label: str, *, duration_s: float,
                      seed: int, studies=_UNSET, yours: bool = False) -> EstimatorSection:
    """The studies on the car of Table 4-2 and the estimator on ``rec`` with ``p_model``.

    Parameters
    ----------
    rec : Record
        The rig-like record (``a_s``, ``a_u`` in m/s^2).
    p_model : QuarterCarParams
        The estimator's model on ``rec``, SI units.
    label : str
        How the text names ``p_model``.
    duration_s : float
        Length of each simulated test, s.
    seed : int
        Seed of the simulated tests.
    studies : (IntegratorStudyResult, SensitivityResult) or None, optional
        The simulation studies (:func:`compute_studies`), None to leave them out; by
        default they are computed here.
    yours : bool
        The record is the user's own: the text calls it "your record".

    Returns
    -------
    EstimatorSection
    """
    st = StudySettings(duration_s=duration_s, seed=seed)
    if studies is _UNSET:
        studies = compute_studies(duration_s=duration_s, seed=seed)
    res, sens = studies if studies is not None else (None, None)
    ev = evaluate_record(rec, p_model, EstimatorSettings())
    ev_d = evaluate_record(rec, p_model, EstimatorSettings(**_DRIFT))
    return EstimatorSection(label, st, res, sens, ev, ev_d, yours)


def render_estimator(doc: Document, sec: EstimatorSection, figdir: Path) -> list[Path]:
    """Section 4 into ``doc``; its figures into ``figdir``."""
    figs: list[Path] = []
    doc.heading("4. Disturbance estimator")
    if sec.integrators is not None:
        figs += _render_integrators(doc, sec, figdir)
    if sec.sensitivity is not None:
        _render_sensitivity(doc, sec)
    figs += _render_rig(doc, sec, figdir)
    return figs


def _render_integrators(doc: Document, sec: EstimatorSection, figdir: Path) -> list[Path]:
    st, res = sec.study, sec.integrators
    doc.heading("4.1 Integrators (thesis sec. 4.4)", 3)
    doc.para(f"Tests 1-3 simulated exactly (car of Table 4-2, {st.duration_s:g} s at {st.fs:g} Hz, `w` "
             f"{st.w_rms * 1e3:g} mm RMS, `F_d` {st.fd_rms:g} N RMS, seed {st.seed}); the estimator "
             "has the exact parameters and the thesis's integrator settings for each test. "
             "Cells: error of each estimate, Eq. 5.1 in dB (lower is better; `*`: relative to the "
             "power the signal has in test 3, where the test itself has none).")
    rows = []
    for r in res.rows:
        desc = EstimatorSettings.from_dict(r["settings"]).describe()
        rows.append([f"test {r['test']}", desc] + [
            dbs(r["db"][k]) + ("*" if k in r["ref_from_test3"] else "") for k in LABEL])
    doc.table(["test", "integrator"] + list(LABEL.values()), rows,
              "Integrator study: error per estimate (dB, Eq. 5.1)")
    ideal1, cplx1 = sec.db(1, "ideal"), sec.db(1, "complex")
    doc.para(f"On an exact (continuous) plant the ideal integrator drifts: in test 1 its `w` error is "
             f"{dbs(ideal1['w'])} dB while `w'` is {dbs(ideal1['w_dot'])} dB; the trapezoid rule's "
             "small error integrates into position, which is why the thesis moved to "
             f"pseudo-integrators (complex pole: `w` {dbs(cplx1['w'])} dB).")
    path = figdir / "integrators_grid.png"
    plot_integrator_grid(res, path)
    doc.figure(path, "Integrator study, tests 1-3 (rows) by integrator (columns): RMS over 0.5 s "
                     "blocks of the w and F_t errors (colour) and of the true signals (grey), log "
                     "scale, the dB of each estimate in the panel title (Figs. 4-4 to 4-19 condensed)")
    return [path]


def _render_sensitivity(doc: Document, sec: EstimatorSection) -> None:
    sens = sec.sensitivity
    doc.heading("4.2 Parameter sensitivity (Table 4-4)", 3)
    lo, hi = sens.thresholds_db
    doc.para(f"Each estimator parameter {sens.step * 100:+g} % in turn, ideal integrator as in the "
             "thesis, on a plant discretised like the estimator (so the cells measure the parameter "
             "alone). Cell: change of the estimate against the unperturbed estimator, Eq. 5.1 (dB), "
             f"classed negligible below {lo:g} dB, small below {hi:g} dB, significant above; the "
             "thesis's word (judged by eye) in brackets; **!** where the two disagree.")
    for test in (1, 2, 3):
        rows = []
        for name in thesis.TABLE_4_4_PARAMS:
            row = [f"`{name}`"]
            for k in LABEL:
                c = sens.cell(test, name, k)
                word = c["thesis"] or "-"
                flag = " **!**" if c["agrees"] is False else ""
                row.append(f"{dbs(c['db'])} {c['class']} [{word}]{flag}")
            rows.append(row)
        doc.table(["varied"] + list(LABEL.values()), rows, f"Test {test}: {TESTS[test]}")
    doc.para(f"Agreement with the thesis's words: {sec.agree} of {sec.judged} cells. The thesis's main "
             "findings, checked against the numbers:")
    doc.bullets([f"{'holds' if f['holds'] else 'does NOT hold'}: {f['finding']} ({f['detail']})"
                 for f in sens.findings])


def _render_rig(doc: Document, sec: EstimatorSection, figdir: Path) -> list[Path]:
    ev, ev_d = sec.default, sec.drift
    n = 1 + (sec.integrators is not None) + (sec.sensitivity is not None)
    doc.heading(f"4.{n} {'Your record' if sec.yours else 'The rig-like record'} (Table 5-3)", 3)
    rows = []
    for k, (tdb, tpct) in thesis.TABLE_5_3.items():
        if k not in ev.metrics:
            continue
        m = ev.metrics[k]
        rows.append([LABEL[k], f"{m['db']:.1f}", f"{m['percent']:.1f}", f"{m['fit_percent']:.1f}",
                     f"{tdb:.1f}", f"{tpct:.1f}", f"{100 * 10 ** (tdb / 20):.1f}"])
    if "F_d" in ev.metrics:
        m = ev.metrics["F_d"]
        rows.append([LABEL["F_d"], f"{m['db']:.1f}", f"{m['percent']:.1f}", f"{m['fit_percent']:.1f}",
                     "-", "-", "-"])
    doc.para(f"The estimator at its defaults ({ev.description}) with the {sec.label} parameters on "
             f"`{ev.record}`, the first {ev.skip_s:g} s excluded as start-up. The thesis's Table 5-3 "
             "is quoted beside it: its percent column does not follow from its dB column through "
             "Eq. 5.1/5.2 (the last column is what Eq. 5.2 gives from the thesis's dB).")
    doc.table(["estimate", "dB (Eq. 5.1)", "% (Eq. 5.2)", "fit %", "thesis dB", "thesis % (printed)",
               "Eq. 5.2 of thesis dB"], rows, "Estimator scores against the thesis's Table 5-3")
    if ev.notes:
        doc.bullets(list(ev.notes))
    path = figdir / "estimates_default.png"
    plot_estimates(ev, path)
    doc.figure(path, "Measured and estimated w, w', F_t, F_d at the default settings: whole record "
                     "(left) and a 2 s window (right), error in grey (Figs. 5-12, 5-13)")
    path_d = figdir / "estimates_drift.png"
    plot_estimates(ev_d, path_d)
    doc.para(f"Where it fails: with the thesis's simulation setting ({ev_d.description}) the "
             "accelerometer bias, a step when the record starts, rings through the slow, lightly "
             "damped pseudo-integrators for tens of seconds and swamps the displacement: "
             f"`w` {ev_d.metrics['w']['db']:.1f} dB, `w'` {ev_d.metrics['w_dot']['db']:.1f} dB, "
             f"`F_t` {ev_d.metrics['F_t']['db']:.1f} dB (compare Figs. 5-14, 5-15). The velocity "
             "suffers least, as on the rig, because it passes one integrator fewer.")
    doc.figure(path_d, f"Drift with {ev_d.description} (Figs. 5-14, 5-15)")
    return [path, path_d]
