"""The parameter sensitivity study of thesis sec. 4.5 (Table 4-4).

:func:`sensitivity_study` changes each estimator parameter by -20 % in turn
(ideal integrator, tests 1-3); each cell is the dB of the change of the
estimate against the unperturbed estimator (same reference power), classed
``negligible`` (below -40 dB, under 1 % RMS), ``small`` (-40 to -20 dB, 1 to
10 %) or ``significant`` (above -20 dB, over 10 %), and set beside the
thesis's words (:data:`THESIS_TABLE_4_4`).  :mod:`.text` renders it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .. import thesis
from .._progress import advance
from ..errors import UsageError
from ..estimator import EstimatorSettings, OpenLoopEstimator
from ..params import QuarterCarParams
from ..records import Record
from .common import (
    CLASS_THRESHOLDS_DB,
    ESTIMATES,
    StudySettings,
    classify,
    error_db,
    reference_powers,
    study_records,
)

__all__ = ["THESIS_TABLE_4_4", "SensitivityResult", "sensitivity_study"]

#: Table 4-4 of the thesis in its words (:data:`qcar_id.thesis.TABLE_4_4`).
THESIS_TABLE_4_4: dict[str, dict[int, dict[str, str | None]]] = thesis.TABLE_4_4

#: Parameters varied, in the order of Table 4-4.
VARIED_PARAMS: tuple[str, ...] = thesis.TABLE_4_4_PARAMS

#: Classes each of the thesis's words agrees with.
_WORD_CLASSES: dict[str, tuple[str, ...]] = {
    "good": ("negligible",),
    "negligible": ("negligible",),
    "small": ("small",),
    "less significant": ("small", "significant"),
    "significant": ("significant",),
}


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
        fd = {t: {n: self.cell(t, n, "F_d")["db"] for n in VARIED_PARAMS} for t in (1, 3)}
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
        from .._io import dumps

        return dumps(self.to_dict())

    def to_pandas(self):
        import pandas as pd

        return pd.DataFrame(self.cells)


def sensitivity_study(p: QuarterCarParams, settings: StudySettings | None = None, *,
                      step: float = thesis.SENSITIVITY_STEP, estimator: EstimatorSettings | None = None,
                      thresholds_db: tuple[float, float] = CLASS_THRESHOLDS_DB,
                      records: dict[int, Record] | None = None,
                      progress=None) -> SensitivityResult:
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

    progress : qcar_id._progress.Steps, optional
        Told of the simulated records and of each finished test (four steps); None: silent.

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
    advance(progress, "test records")
    k0 = int(round(settings.skip_s * settings.fs))
    powers = reference_powers(recs, k0)
    cells: list[dict[str, Any]] = []
    baseline: dict[int, dict[str, float]] = {}
    for test in (1, 2, 3):
        rec = recs[test]
        base = OpenLoopEstimator(p, fs=settings.fs, settings=est_settings).estimate(rec["a_s"], rec["a_u"])
        baseline[test] = {k: error_db(base[k][k0:] - rec[k][k0:], powers[test][k][0]) for k in ESTIMATES}
        for name in VARIED_PARAMS:
            pp = p.replace(**{name: getattr(p, name) * (1 + step)})
            out = OpenLoopEstimator(pp, fs=settings.fs, settings=est_settings).estimate(rec["a_s"], rec["a_u"])
            for k in ESTIMATES:
                db = error_db(out[k][k0:] - base[k][k0:], powers[test][k][0])
                cls = classify(db, (lo, hi))
                word = THESIS_TABLE_4_4[name][test].get(k)
                agrees = None if word is None else cls in _WORD_CLASSES[word]
                cells.append({"test": test, "param": name, "estimate": k, "db": db, "class": cls,
                              "thesis": word, "agrees": agrees,
                              "ref_from_test3": powers[test][k][1]})
        advance(progress, f"test {test}")
    return SensitivityResult(settings, est_settings.to_dict(), step, p.to_dict(), cells, baseline,
                             (lo, hi))

