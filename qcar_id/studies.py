"""The thesis's simulation studies of the open-loop estimator (sec. 4.4, 4.5).

Three tests (Table 4-3), made with :func:`qcar_id.simulate.random_record`
(``w``: white noise through the 6-pole 0.5-15 Hz band-pass Butterworth;
``F_d``: white noise through the 4-pole 2 Hz low-pass Butterworth; seeded):

* test 1 -- random ``w`` only;
* test 2 -- random ``F_d`` only;
* test 3 -- both (same noise streams as tests 1 and 2, so test 3 = 1 + 2).

Two plants produce the accelerations from those inputs:

* ``"exact"`` -- the continuous car simulated exactly (matrix exponential,
  noise held over 0.1 ms): what a rig would measure, noise-free;
* ``"tustin"`` -- the car discretised with the same Tustin map as the
  estimator, driven by ``w'`` with ``w`` its trapezoid integral (the
  appendix form, ``w`` a state): the thesis's "simulation in discrete
  time", where the ideal integrator is the plant's exact inverse.

Errors are Eq. 5.1 in dB: ``10 log10(mean(e^2) / P_ref)`` with ``P_ref`` the
mean square of the true signal in that test.  Where a test does not excite
a quantity (``w``, ``w'`` in test 2; ``F_d`` in test 1) its power in test 3
is the reference instead (marked ``*`` in the tables), so a stray estimate
of an absent input is measured against the size the input has when present.

:func:`integrator_study` reproduces sec. 4.4: each test with each integrator
at the thesis's settings (:data:`THESIS_INTEGRATOR_SETTINGS`).
:func:`sensitivity_study` reproduces Table 4-4: each estimator parameter
-20 % in turn, ideal integrator, tests 1-3; each cell is the dB of the
change of the estimate against the unperturbed estimator (same reference
power), classed ``negligible`` (below -40 dB, under 1 % RMS), ``small``
(-40 to -20 dB, 1 to 10 %) or ``significant`` (above -20 dB, over 10 %),
and set beside the thesis's words (:data:`THESIS_TABLE_4_4`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import UsageError
from .estimator import EstimatorSettings, OpenLoopEstimator
from .estimator.openloop import INTEGRATORS
from .params import QuarterCarParams
from .records import Record

__all__ = [
    "CLASS_THRESHOLDS_DB",
    "ESTIMATES",
    "TESTS",
    "THESIS_INTEGRATOR_SETTINGS",
    "THESIS_TABLE_4_4",
    "IntegratorStudyResult",
    "SensitivityResult",
    "StudySettings",
    "classify",
    "integrator_plot_paths",
    "integrator_study",
    "integrators_report",
    "plot_integrator_study",
    "sensitivity_report",
    "sensitivity_study",
    "study_records",
]

#: The three tests of Table 4-3.
TESTS: dict[int, str] = {1: "random w only", 2: "random F_d only", 3: "random w and F_d"}
#: Estimates scored in the studies.
ESTIMATES: tuple[str, ...] = ("w", "w_dot", "F_t", "F_d")
_LABEL = {"w": "w", "w_dot": "w'", "F_t": "F_t", "F_d": "F_d"}

#: Integrator settings of sec. 4.4.1-4.4.3 per test: (break Hz, zeta) by integrator.
THESIS_INTEGRATOR_SETTINGS: dict[int, dict[str, tuple[float, float]]] = {
    1: {"single": (0.1, 0.3), "complex": (0.1, 0.3)},
    2: {"single": (0.05, 0.3), "complex": (0.03, 0.3)},
    3: {"single": (0.02, 0.3), "complex": (0.02, 0.3)},
}

#: Upper dB limits of the classes ``negligible`` and ``small`` (Eq. 5.1 of the
#: change): -40 dB is 1 % RMS, -20 dB is 10 % RMS.
CLASS_THRESHOLDS_DB: tuple[float, float] = (-40.0, -20.0)


def classify(db: float, thresholds_db: tuple[float, float] = CLASS_THRESHOLDS_DB) -> str:
    """``negligible`` (< -40 dB), ``small`` (-40 to -20 dB) or ``significant`` (>= -20 dB).

    Parameters
    ----------
    db : float
        Eq. 5.1 change of an estimate, dB (``-inf``: no change).
    thresholds_db : (float, float)
        Upper limits of ``negligible`` and ``small``, dB.

    Returns
    -------
    str
        ``"negligible"``, ``"small"`` or ``"significant"``.
    """
    lo, hi = thresholds_db
    if not db >= lo:  # also -inf (no change at all)
        return "negligible"
    return "small" if db < hi else "significant"


def _cells(words: str) -> dict[str, str | None]:
    # "F_d:significant w:good ..." -> {"F_d": "significant", ...}
    out: dict[str, str | None] = {}
    for item in words.split(";"):
        k, v = item.split("=")
        out[k.strip()] = None if v.strip() == "?" else v.strip()
    return out


#: Table 4-4 of the thesis, per varied parameter, per test, per estimate, in
#: the thesis's words.  ``less significant`` (k_s, b_s, test 1, F_d) lies
#: between small and significant; k_s test 2 ``w'`` is cut off in the text
#: ("w' is") and left out (None).
THESIS_TABLE_4_4: dict[str, dict[int, dict[str, str | None]]] = {
    "m_s": {1: _cells("F_d=significant; w=good; w_dot=good; F_t=good"),
            2: _cells("F_d=negligible; w=good; w_dot=good; F_t=good"),
            3: _cells("F_d=significant; w=good; w_dot=good; F_t=good")},
    "k_s": {1: _cells("w=small; w_dot=small; F_t=small; F_d=less significant"),
            2: _cells("F_t=small; F_d=small; w=negligible; w_dot=?"),
            3: _cells("w=small; w_dot=small; F_t=small; F_d=significant")},
    "b_s": {1: _cells("w=small; w_dot=small; F_t=small; F_d=less significant"),
            2: _cells("F_d=negligible; w=good; w_dot=good; F_t=good"),
            3: _cells("w=small; w_dot=small; F_t=small; F_d=significant")},
    "b_sf": {1: _cells("F_d=negligible; w=good; w_dot=good; F_t=good"),
             2: _cells("F_d=negligible; w=good; w_dot=good; F_t=good"),
             3: _cells("F_d=small; w=good; w_dot=good; F_t=good")},
    "m_u": {1: _cells("w=negligible; w_dot=negligible; F_t=negligible; F_d=good"),
            2: _cells("w=good; w_dot=good; F_t=good; F_d=good"),
            3: _cells("w=negligible; w_dot=negligible; F_t=negligible; F_d=negligible")},
    "k_u": {1: _cells("w=significant; w_dot=significant; F_t=good; F_d=good"),
            2: _cells("w=negligible; w_dot=good; F_d=good; F_t=good"),
            3: _cells("w=small; w_dot=small; F_t=good; F_d=good")},
    "b_u": {1: _cells("w=negligible; w_dot=negligible; F_t=good; F_d=good"),
            2: _cells("w=good; w_dot=good; F_t=good; F_d=good"),
            3: _cells("w=good; w_dot=good; F_t=good; F_d=good")},
}

#: Parameters varied, in the order of Table 4-4.
_VARIED: tuple[str, ...] = ("m_s", "k_s", "b_s", "b_sf", "m_u", "k_u", "b_u")

#: Classes each of the thesis's words agrees with.
_WORD_CLASSES: dict[str, tuple[str, ...]] = {
    "good": ("negligible",),
    "negligible": ("negligible",),
    "small": ("small",),
    "less significant": ("small", "significant"),
    "significant": ("significant",),
}


@dataclass(frozen=True)
class StudySettings:
    """Inputs and plant of the simulation studies."""

    duration_s: float = 60.0
    """Length of each test record, s."""
    fs: float = 1000.0
    """Sample rate of records and estimator, Hz."""
    w_rms: float = 1e-3
    """RMS of the road input ``w`` in tests 1 and 3, m."""
    band_hz: tuple[float, float] = (0.5, 15.0)
    """Pass band of the 6-pole band-pass Butterworth on ``w``, Hz."""
    fd_rms: float = 50.0
    """RMS of the disturbance force ``F_d`` in tests 2 and 3, N."""
    fd_fc_hz: float = 2.0
    """Cut-off of the 4-pole low-pass Butterworth on ``F_d``, Hz."""
    seed: int = 0
    """Seed of the excitation noise."""
    plant: str = "exact"
    """``"exact"`` (continuous car, simulated exactly) or ``"tustin"`` (the car
    discretised like the estimator, the thesis's discrete-time simulation)."""
    skip_s: float = 0.0
    """Start-up time excluded from the scores, s (records and estimator start at rest)."""

    def __post_init__(self) -> None:
        if self.plant not in ("exact", "tustin"):
            raise UsageError(f"plant must be 'exact' or 'tustin', got {self.plant!r}")
        if not (self.duration_s > 0 and self.fs > 0):
            raise UsageError(f"duration and fs must be positive, got {self.duration_s!r} s, {self.fs!r} Hz")
        if not (self.w_rms > 0 and self.fd_rms > 0):
            raise UsageError(f"w RMS and F_d RMS must be positive, got {self.w_rms!r} m, {self.fd_rms!r} N")
        if not self.skip_s >= 0 or self.skip_s >= self.duration_s:
            raise UsageError(f"skip must lie in [0, duration), got {self.skip_s!r} s")


def _tustin_channels(p: QuarterCarParams, fs: float, w_dot: np.ndarray, F_d: np.ndarray) -> dict:
    """The appendix plant (``w`` a state driven by ``w'``), Tustin-discretised, from rest."""
    from scipy import signal

    from .model import OUTPUTS, appendix_matrices

    m = appendix_matrices(p)
    # inputs [F_d, w'] through F and E; F_c = 0
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((m.A, m.F, m.C, m.E), 1.0 / fs, method="bilinear")
    u = np.column_stack([F_d, w_dot])
    Bu = u @ Bd.T
    X = np.empty((u.shape[0], Ad.shape[0]))
    x = np.zeros(Ad.shape[0])
    for k in range(u.shape[0]):
        X[k] = x
        x = Ad @ x + Bu[k]
    y = X @ Cd.T + u @ Dd.T
    out = {name: y[:, i] for i, name in enumerate(OUTPUTS)}
    return {"a_s": out["a_s"], "a_u": out["a_u"], "w": out["w"], "w_dot": np.array(w_dot),
            "F_t": out["F_t"], "F_d": np.array(F_d), "F_c": np.zeros_like(w_dot)}


def study_records(p: QuarterCarParams, settings: StudySettings = StudySettings()) -> dict[int, Record]:
    """The records of tests 1-3 (Table 4-3) for a car and study settings.

    Parameters
    ----------
    p : QuarterCarParams
        The car (plant), SI units.
    settings : StudySettings
        Length (s), rate (Hz), input levels (m, N), seed and plant.

    Returns
    -------
    dict of int to Record
        Keys 1, 2, 3; channels ``a_s``, ``a_u`` (m/s^2), ``w`` (m), ``w_dot``
        (m/s), ``F_t``, ``F_d``, ``F_c`` (N), noise-free, from rest.
    """
    from .simulate import RandomSettings, random_record

    s = settings
    recs: dict[int, Record] = {}
    for test, (w_rms, fd_rms) in {1: (s.w_rms, 0.0), 2: (0.0, s.fd_rms), 3: (s.w_rms, s.fd_rms)}.items():
        rs = RandomSettings(duration_s=s.duration_s, fs=s.fs, w_rms=w_rms, band_hz=tuple(s.band_hz),
                            fd_rms=fd_rms, fd_fc_hz=s.fd_fc_hz, seed=s.seed)
        rec = random_record(p, rs)
        ch = dict(rec.channels)
        if s.plant == "tustin":
            ch = _tustin_channels(p, s.fs, rec["w_dot"], rec["F_d"])
        recs[test] = Record(ch, s.fs, name=f"test{test}", source=f"{s.plant} plant",
                            attrs=dict(rec.attrs))
    return recs


def _powers(recs: dict[int, Record], k0: int) -> dict[int, dict[str, tuple[float, bool]]]:
    """Reference power per test and estimate, and whether test 3 supplied it."""
    out: dict[int, dict[str, tuple[float, bool]]] = {}
    for test, rec in recs.items():
        out[test] = {}
        for name in ESTIMATES:
            pw = float(np.mean(rec[name][k0:] ** 2))
            if pw > 0:
                out[test][name] = (pw, False)
            else:
                out[test][name] = (float(np.mean(recs[3][name][k0:] ** 2)), True)
    return out


def _db(err: np.ndarray, power: float) -> float:
    ms = float(np.mean(err**2))
    return float(10 * np.log10(ms / power)) if ms > 0 else float("-inf")


# --- integrators (sec. 4.4) --------------------------------------------------

@dataclass(frozen=True)
class IntegratorStudyResult:
    """Outcome of :func:`integrator_study`.

    ``rows``: one per test and integrator with ``test``, ``integrator``,
    ``settings`` (dict), ``db`` (per estimate, Eq. 5.1 against the reference
    power) and ``ref_from_test3`` (estimates whose reference came from test 3).
    ``records`` and ``estimates`` keep the time series behind the rows (not
    in the JSON document), for :func:`plot_integrator_study`.
    """

    settings: StudySettings
    params: dict[str, float]
    rows: list[dict[str, Any]]
    records: dict[int, Record] = field(default_factory=dict, compare=False, repr=False)
    """The test records 1-3 (SI units)."""
    estimates: dict[tuple[int, str], dict[str, np.ndarray]] = field(
        default_factory=dict, compare=False, repr=False)
    """Per ``(test, integrator)``: the estimates ``w`` (m), ``w_dot`` (m/s), ``F_t``,
    ``F_d`` (N), full length."""

    def estimate_result(self, test: int, integrator: str):
        """One row as a :class:`~qcar_id.estimator.EstimateResult` (for plotting).

        Parameters
        ----------
        test : int
            Test 1, 2 or 3.
        integrator : str
            ``"ideal"``, ``"single"`` or ``"complex"``.

        Returns
        -------
        qcar_id.estimator.EstimateResult
            The study's own estimates and scores: ``metrics[k]["db"]`` is the
            row's dB (against the reference power of the study, test 3's where
            the test does not excite ``k``), ``percent`` its Eq. 5.2 value and
            ``fit_percent`` against the true signal; the truth is the
            measurement wherever it is not identically zero.
        """
        from .evaluation.scoring import EstimateResult
        from .metrics import fit_percent

        row = next((r for r in self.rows if r["test"] == test and r["integrator"] == integrator), None)
        if row is None or (test, integrator) not in self.estimates:
            raise UsageError(f"integrator study: no series kept for test {test!r}, "
                             f"integrator {integrator!r}")
        rec = self.records[test]
        out = self.estimates[(test, integrator)]
        k0 = int(round(self.settings.skip_s * self.settings.fs))
        measured = {k: rec[k] for k in ESTIMATES if np.any(rec[k][k0:])}
        metrics = {}
        for k in ESTIMATES:
            db = row["db"][k]
            fp = fit_percent(out[k][k0:], rec[k][k0:]) if k in measured else float("nan")
            metrics[k] = {"db": db, "percent": float(100 * 10 ** (db / 20)), "fit_percent": fp}
        es = EstimatorSettings.from_dict(row["settings"])
        ref3 = row["ref_from_test3"]
        notes = (f"dB relative to the power in test 3: {', '.join(ref3)}",) if ref3 else ()
        return EstimateResult(
            record=rec.label, fs=self.settings.fs, estimates=dict(out),
            compared={k: out[k] for k in measured}, measured=measured, metrics=metrics,
            estimator="open-loop", settings=es.to_dict(), description=es.describe(),
            skip_s=self.settings.skip_s, params=dict(self.params), notes=notes)

    def to_dict(self) -> dict[str, Any]:
        return {"schema": "qcar-id.study-integrators/1", "study": asdict(self.settings),
                "params": self.params, "rows": self.rows}

    def to_json(self) -> str:
        from ._io import dumps

        return dumps(self.to_dict())

    def to_pandas(self):
        """One row per test and integrator; columns ``db_<estimate>``."""
        import pandas as pd

        return pd.DataFrame([{"test": r["test"], "integrator": r["integrator"],
                              "describe": EstimatorSettings.from_dict(r["settings"]).describe(),
                              **{f"db_{k}": r["db"][k] for k in ESTIMATES}} for r in self.rows])


def integrator_study(p: QuarterCarParams, settings: StudySettings = StudySettings(), *,
                     records: dict[int, Record] | None = None) -> IntegratorStudyResult:
    """Sec. 4.4: tests 1-3, each with the ideal, single- and complex-pole integrator.

    The pseudo-integrators use the thesis's settings for each test
    (:data:`THESIS_INTEGRATOR_SETTINGS`); no high-pass (chapter 4 had none);
    the estimator has the exact parameters ``p``.

    Parameters
    ----------
    p : QuarterCarParams
        The car and the estimator's model of it, SI units.
    settings : StudySettings
        Records and plant; ``skip_s`` (s) is left out of the scores.
    records : dict of int to Record, optional
        Test records 1-3 to use instead of simulating them (:func:`study_records`).

    Returns
    -------
    IntegratorStudyResult
        Nine rows (tests x integrators) with Eq. 5.1 errors in dB, and the
        series behind them.
    """
    recs = records or study_records(p, settings)
    k0 = int(round(settings.skip_s * settings.fs))
    powers = _powers(recs, k0)
    rows: list[dict[str, Any]] = []
    series: dict[tuple[int, str], dict[str, np.ndarray]] = {}
    for test in (1, 2, 3):
        rec = recs[test]
        for integ in INTEGRATORS:
            b, z = THESIS_INTEGRATOR_SETTINGS[test].get(integ, (0.1, 0.3))
            es = EstimatorSettings(integrator=integ, break_hz=b, zeta=z)
            out = OpenLoopEstimator(p, fs=settings.fs, settings=es).estimate(rec["a_s"], rec["a_u"])
            db = {k: _db(out[k][k0:] - rec[k][k0:], powers[test][k][0]) for k in ESTIMATES}
            rows.append({"test": test, "integrator": integ, "settings": es.to_dict(), "db": db,
                         "ref_from_test3": [k for k in ESTIMATES if powers[test][k][1]]})
            series[(test, integ)] = {k: np.asarray(out[k]) for k in ESTIMATES}
    return IntegratorStudyResult(settings, p.to_dict(), rows, dict(recs), series)


def integrator_plot_paths(plot_dir: str | Path, *, force: bool = False) -> list[Path]:
    """The figures :func:`plot_integrator_study` writes, checked before the study runs.

    Parameters
    ----------
    plot_dir : str or Path
        An existing folder.
    force : bool
        Whether figures that exist may be replaced.

    Returns
    -------
    list of Path
        ``test<T>_<integrator>.png`` for tests 1-3 and each integrator.

    Raises
    ------
    UsageError
        ``plot_dir`` is not an existing folder (exit 2).
    OutputExistsError
        A figure exists and ``force`` is false (exit 2).
    """
    from .errors import OutputExistsError

    plot_dir = Path(plot_dir)
    if not plot_dir.is_dir():
        raise UsageError(f"{plot_dir}: --plot-dir must be an existing folder")
    paths = [plot_dir / f"test{t}_{i}.png" for t in (1, 2, 3) for i in INTEGRATORS]
    for path in paths:
        if path.exists() and not force:
            raise OutputExistsError(f"{path}: output exists; pass --force to replace it")
    return paths


def plot_integrator_study(result: IntegratorStudyResult, plot_dir: str | Path, *,
                          force: bool = False) -> list[Path]:
    """Actual vs estimated ``w``, ``w'``, ``F_t``, ``F_d`` per test and integrator
    (Figures 4-4..4-19), drawn from the study's own series.

    Parameters
    ----------
    result : IntegratorStudyResult
        From :func:`integrator_study` (its ``estimates`` kept).
    plot_dir : str or Path
        Existing folder for ``test<T>_<integrator>.png``.
    force : bool
        Replace figures that exist.

    Returns
    -------
    list of Path
        The figures written (PNG, atomically), in the order of ``result.rows``.
    """
    from .evaluation.plot import save_estimates_plot as plot_estimates

    integrator_plot_paths(plot_dir, force=force)
    written = []
    for row in result.rows:
        er = result.estimate_result(row["test"], row["integrator"])
        written.append(plot_estimates(er, Path(plot_dir) / f"test{row['test']}_{row['integrator']}.png",
                                      force=force))
    return written


def _fmt_db(v: float) -> str:
    return "   -inf" if v == float("-inf") else f"{v:7.1f}"


def integrators_report(result: IntegratorStudyResult) -> str:
    """Sec. 4.4 as text: per test, per integrator, the dB error of each estimate (pure).

    Parameters
    ----------
    result : IntegratorStudyResult

    Returns
    -------
    str
    """
    s = result.settings
    lines = [f"Integrator study (thesis sec. 4.4): {s.plant} plant, {s.duration_s:g} s at {s.fs:g} Hz, "
             f"w {s.w_rms * 1e3:g} mm RMS, F_d {s.fd_rms:g} N RMS, seed {s.seed}",
             "error of each estimate, Eq. 5.1 (dB; * = relative to the power it has in test 3)", ""]
    head = f"{'':<44}" + "".join(f"{_LABEL[k]:>9}" for k in ESTIMATES)
    for test in (1, 2, 3):
        lines.append(f"Test {test}: {TESTS[test]}")
        lines.append(head)
        for r in (r for r in result.rows if r["test"] == test):
            d = EstimatorSettings.from_dict(r["settings"]).describe().replace(", no high-pass", "")
            cells = "".join(f"{_fmt_db(r['db'][k])}{'*' if k in r['ref_from_test3'] else ' '} "
                            for k in ESTIMATES)
            lines.append(f"  {d:<44}{cells}")
        lines.append("")
    lines.append("ideal integrator on an exact plant: the trapezoid rule's small error integrates "
                 "into x_s, x_u (drift), the reason the thesis moved to pseudo-integrators"
                 if s.plant == "exact" else
                 "tustin plant: the ideal integrator is the plant's exact inverse (round-off)")
    return "\n".join(lines)


# --- sensitivity (sec. 4.5, Table 4-4) --------------------------------------

@dataclass(frozen=True)
class SensitivityResult:
    """Outcome of :func:`sensitivity_study`.

    ``cells``: one per test, varied parameter and estimate with ``db`` (the
    change against the unperturbed estimator, Eq. 5.1), ``class``,
    ``thesis`` (the thesis's word or None), ``agrees`` (None when the thesis
    gives no word).  ``baseline``: per test the unperturbed estimator's
    error against the truth, dB.
    """

    settings: StudySettings
    estimator: dict[str, Any]
    step: float
    params: dict[str, float]
    cells: list[dict[str, Any]]
    baseline: dict[int, dict[str, float]]
    thresholds_db: tuple[float, float] = field(default=CLASS_THRESHOLDS_DB)

    def cell(self, test: int, param: str, estimate: str) -> dict[str, Any]:
        """The cell of one test, parameter and estimate.

        Parameters
        ----------
        test : int
            1, 2 or 3.
        param : str
            The varied parameter (``"m_s"`` ...).
        estimate : str
            ``"w"``, ``"w_dot"``, ``"F_t"`` or ``"F_d"``.

        Returns
        -------
        dict
            ``db`` (dB), ``class``, ``thesis``, ``agrees``, ``ref_from_test3``.

        Raises
        ------
        KeyError
            No such cell.
        """
        for c in self.cells:
            if c["test"] == test and c["param"] == param and c["estimate"] == estimate:
                return c
        raise KeyError((test, param, estimate))

    @property
    def disagreements(self) -> list[dict[str, Any]]:
        """Cells whose class differs from the thesis's word."""
        return [c for c in self.cells if c["agrees"] is False]

    def worst_db(self, param: str) -> float:
        """The largest change any estimate shows in any test when ``param`` is varied.

        Parameters
        ----------
        param : str
            The varied parameter.

        Returns
        -------
        float
            dB (Eq. 5.1 of the change).
        """
        return max(c["db"] for c in self.cells if c["param"] == param)

    @property
    def findings(self) -> list[dict[str, Any]]:
        """The thesis's main findings (sec. 4.5), each checked against the numbers."""
        fd = {t: {n: self.cell(t, n, "F_d")["db"] for n in _VARIED} for t in (1, 3)}
        ms_top = all(max(fd[t], key=fd[t].get) == "m_s" for t in (1, 3))
        ku = [self.cell(1, "k_u", k) for k in ("w", "w_dot")]
        ku_sig = all(c["class"] == "significant" for c in ku)
        unsprung = max(self.worst_db("m_u"), self.worst_db("b_u"))
        sprung = min(self.worst_db(n) for n in ("m_s", "k_s", "b_s"))
        return [
            {"finding": "m_s dominates the F_d error (tests 1 and 3)", "holds": ms_top,
             "detail": ", ".join(f"test {t}: m_s {fd[t]['m_s']:.1f} dB, next "
                                 f"{sorted(fd[t].values())[-2]:.1f} dB" for t in (1, 3))},
            {"finding": "k_u moves w and w' in test 1", "holds": ku_sig,
             "detail": f"w {ku[0]['db']:.1f} dB, w' {ku[1]['db']:.1f} dB"},
            {"finding": "m_u and b_u hardly matter (worst change below that of m_s, k_s, b_s)",
             "holds": unsprung < sprung,
             "detail": f"worst m_u {self.worst_db('m_u'):.1f} dB, b_u {self.worst_db('b_u'):.1f} dB; "
                       f"least worst of m_s, k_s, b_s {sprung:.1f} dB"},
        ]

    def to_dict(self) -> dict[str, Any]:
        return {"schema": "qcar-id.study-sensitivity/1", "study": asdict(self.settings),
                "estimator": self.estimator, "step": self.step, "params": self.params,
                "thresholds_db": {"negligible_below": self.thresholds_db[0],
                                  "small_below": self.thresholds_db[1]},
                "baseline_db": {str(k): v for k, v in self.baseline.items()},
                "cells": self.cells, "findings": self.findings,
                "disagreements": len(self.disagreements)}

    def to_json(self) -> str:
        from ._io import dumps

        return dumps(self.to_dict())

    def to_pandas(self):
        import pandas as pd

        return pd.DataFrame(self.cells)


def sensitivity_study(p: QuarterCarParams, settings: StudySettings | None = None, *,
                      step: float = -0.2, estimator: EstimatorSettings | None = None,
                      thresholds_db: tuple[float, float] = CLASS_THRESHOLDS_DB,
                      records: dict[int, Record] | None = None) -> SensitivityResult:
    """Table 4-4: each estimator parameter changed by ``step`` (-20 %) in turn.

    Parameters
    ----------
    p : QuarterCarParams
        The car (plant) and the unperturbed estimator.
    settings : StudySettings, optional
        Default: as :class:`StudySettings` but ``plant="tustin"``, so the
        ideal integrator is drift-free as in the thesis's discrete-time study
        and the cells measure the parameter alone.
    step : float
        Relative change of each parameter (-0.2: -20 %).
    estimator : EstimatorSettings, optional
        Default: the ideal integrator, as the thesis.
    thresholds_db : (float, float)
        Upper limits of ``negligible`` and ``small``, dB (default -40, -20).
    records : dict, optional
        Test records 1-3 to use instead of simulating them.

    Returns
    -------
    SensitivityResult
        3 tests x 7 parameters x 4 estimates cells (dB, class, thesis word).

    Raises
    ------
    UsageError
        Thresholds not increasing, or a step that is zero or <= -1.
    """
    settings = settings or StudySettings(plant="tustin")
    lo, hi = (float(x) for x in thresholds_db)
    if not lo < hi:
        raise UsageError(f"class thresholds must be increasing dB values, got {thresholds_db!r}")
    if not (-1 < step and step != 0 and np.isfinite(step)):
        raise UsageError(f"step must be a non-zero relative change > -1, got {step!r}")
    est_settings = estimator or EstimatorSettings(integrator="ideal")
    recs = records or study_records(p, settings)
    k0 = int(round(settings.skip_s * settings.fs))
    powers = _powers(recs, k0)
    cells: list[dict[str, Any]] = []
    baseline: dict[int, dict[str, float]] = {}
    for test in (1, 2, 3):
        rec = recs[test]
        base = OpenLoopEstimator(p, fs=settings.fs, settings=est_settings).estimate(rec["a_s"], rec["a_u"])
        baseline[test] = {k: _db(base[k][k0:] - rec[k][k0:], powers[test][k][0]) for k in ESTIMATES}
        for name in _VARIED:
            pp = p.replace(**{name: getattr(p, name) * (1 + step)})
            out = OpenLoopEstimator(pp, fs=settings.fs, settings=est_settings).estimate(rec["a_s"], rec["a_u"])
            for k in ESTIMATES:
                db = _db(out[k][k0:] - base[k][k0:], powers[test][k][0])
                cls = classify(db, (lo, hi))
                word = THESIS_TABLE_4_4[name][test].get(k)
                agrees = None if word is None else cls in _WORD_CLASSES[word]
                cells.append({"test": test, "param": name, "estimate": k, "db": db, "class": cls,
                              "thesis": word, "agrees": agrees,
                              "ref_from_test3": powers[test][k][1]})
    return SensitivityResult(settings, est_settings.to_dict(), step, p.to_dict(), cells, baseline,
                             (lo, hi))


_SHORT = {"negligible": "negl", "small": "small", "significant": "SIGN"}


def sensitivity_report(result: SensitivityResult) -> str:
    """Table 4-4 as text, numbers beside the thesis's words, disagreements named (pure).

    Parameters
    ----------
    result : SensitivityResult

    Returns
    -------
    str
    """
    s = result.settings
    lo, hi = result.thresholds_db
    es = EstimatorSettings.from_dict(result.estimator)
    lines = [f"Parameter sensitivity (thesis sec. 4.5, Table 4-4): each estimator parameter "
             f"{result.step * 100:+g} % in turn; {es.describe()}; {s.plant} plant, {s.duration_s:g} s, "
             f"seed {s.seed}",
             f"cell: dB change of the estimate against the unperturbed estimator (Eq. 5.1; "
             f"* = relative to its power in test 3); class negligible < {lo:g} dB <= small < {hi:g} dB "
             f"<= significant; [thesis word]; '!' where they disagree", ""]
    for test in (1, 2, 3):
        b = result.baseline[test]
        lines.append(f"Test {test}: {TESTS[test]}  (unperturbed error: "
                     + ", ".join(f"{_LABEL[k]} {_fmt_db(b[k]).strip()} dB" for k in ESTIMATES) + ")")
        lines.append(f"{'param':<6}" + "".join(f"{_LABEL[k]:<29}" for k in ESTIMATES))
        for name in _VARIED:
            row = f"{name:<6}"
            for k in ESTIMATES:
                c = result.cell(test, name, k)
                word = c["thesis"] if c["thesis"] is not None else "n/a"
                mark = "!" if c["agrees"] is False else " "
                star = "*" if c["ref_from_test3"] else " "
                row += f"{_fmt_db(c['db'])}{star}{_SHORT[c['class']]:<6}{mark}[{word}]".ljust(29)
            lines.append(row.rstrip())
        lines.append("")
    lines.append("main findings of sec. 4.5:")
    for f in result.findings:
        lines.append(f"  {'holds ' if f['holds'] else 'FAILS '} {f['finding']}: {f['detail']}")
    dis = result.disagreements
    n_cmp = sum(c["agrees"] is not None for c in result.cells)
    lines.append(f"agreement with Table 4-4: {n_cmp - len(dis)} of {n_cmp} cells")
    for c in dis:
        lines.append(f"  differs: test {c['test']}, {c['param']} -> {_LABEL[c['estimate']]}: "
                     f"{_fmt_db(c['db']).strip()} dB ({c['class']}); thesis: {c['thesis']}")
    return "\n".join(lines)
