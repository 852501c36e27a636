"""The integrator study of thesis sec. 4.4: tests 1-3 with each integrator.

:func:`integrator_study` runs each test with the ideal, single- and
complex-pole integrator at the thesis's settings
(:data:`THESIS_INTEGRATOR_SETTINGS`) and returns the numbers
(:class:`IntegratorStudyResult`); :mod:`.text` and :mod:`.plot` render them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import thesis
from .._progress import advance
from ..errors import UsageError
from ..estimator import EstimatorSettings, OpenLoopEstimator
from ..estimator.openloop import INTEGRATORS
from ..params import QuarterCarParams
from ..records import Record
from .common import ESTIMATES, StudySettings, error_db, reference_powers, study_records

__all__ = ["THESIS_INTEGRATOR_SETTINGS", "IntegratorStudyResult", "integrator_study"]

#: Integrator settings of sec. 4.4.1-4.4.3 per test: (break Hz, zeta) by integrator.
THESIS_INTEGRATOR_SETTINGS: dict[int, dict[str, tuple[float, float]]] = thesis.INTEGRATOR_SETTINGS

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
    figures: tuple[Path, ...] = field(default=(), compare=False, repr=False)
    """The figures :func:`integrator_study` wrote with ``plot_dir`` (not in the document)."""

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
        from ..evaluation.scoring import EstimateResult
        from ..metrics import fit_percent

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
        from .._io import dumps

        return dumps(self.to_dict())

    def to_pandas(self):
        """One row per test and integrator; columns ``db_<estimate>``."""
        import pandas as pd

        return pd.DataFrame([{"test": r["test"], "integrator": r["integrator"],
                              "describe": EstimatorSettings.from_dict(r["settings"]).describe(),
                              **{f"db_{k}": r["db"][k] for k in ESTIMATES}} for r in self.rows])


def integrator_study(p: QuarterCarParams, settings: StudySettings = StudySettings(), *,
                     records: dict[int, Record] | None = None,
                     progress=None, plot_dir: str | Path | None = None,
                     force: bool = False) -> IntegratorStudyResult:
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

    progress : qcar_id._progress.Steps, optional
        Told of the simulated records and of each finished test (four steps); None: silent.
    plot_dir : str or Path, optional
        Also draw Figures 4-4..4-19 into this folder (:func:`~qcar_id.studies.plot.plot_integrator_study`;
        the paths are checked before the study runs).
    force : bool
        With ``plot_dir``: replace figures that exist.

    Returns
    -------
    IntegratorStudyResult
        Nine rows (tests x integrators) with Eq. 5.1 errors in dB, the series behind them
        and, with ``plot_dir``, the figures written (``figures``).

    Raises
    ------
    OutputExistsError
        A figure exists and ``force`` is false (before any work).
    """
    if plot_dir is not None:
        from dataclasses import replace

        from .plot import integrator_plot_paths, plot_integrator_study

        integrator_plot_paths(plot_dir, force=force)  # before the study runs
        res = integrator_study(p, settings, records=records, progress=progress)
        return replace(res, figures=tuple(plot_integrator_study(res, plot_dir, force=force)))
    recs = records or study_records(p, settings)
    advance(progress, "test records")
    k0 = int(round(settings.skip_s * settings.fs))
    powers = reference_powers(recs, k0)
    rows: list[dict[str, Any]] = []
    series: dict[tuple[int, str], dict[str, np.ndarray]] = {}
    for test in (1, 2, 3):
        rec = recs[test]
        for integ in INTEGRATORS:
            b, z = THESIS_INTEGRATOR_SETTINGS[test].get(integ, (0.1, 0.3))
            es = EstimatorSettings(integrator=integ, break_hz=b, zeta=z)
            out = OpenLoopEstimator(p, fs=settings.fs, settings=es).estimate(rec["a_s"], rec["a_u"])
            db = {k: error_db(out[k][k0:] - rec[k][k0:], powers[test][k][0]) for k in ESTIMATES}
            rows.append({"test": test, "integrator": integ, "settings": es.to_dict(), "db": db,
                         "ref_from_test3": [k for k in ESTIMATES if powers[test][k][1]]})
            series[(test, integ)] = {k: np.asarray(out[k]) for k in ESTIMATES}
        advance(progress, f"test {test}")
    return IntegratorStudyResult(settings, p.to_dict(), rows, dict(recs), series)
