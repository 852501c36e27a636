"""Scoring disturbance estimators on records (``qcar-id evaluate``): above every estimator.

* :mod:`.scoring` -- one estimator on one record, scored as thesis sec. 5.4 /
  Table 5-3 does (:func:`evaluate_record`, :class:`EstimateResult`).
* :mod:`.tune` -- the open-loop estimator's settings searched on a record
  (:func:`tune_record`, :class:`TuneResult`).
* :mod:`.compare` -- estimators side by side (:func:`compare_record`,
  :class:`CompareResult`), the Kalman estimator on the scoring path
  (:func:`evaluate_kalman`), the ``F_t`` floor (:func:`ft_floor`).
* :mod:`.analysis` -- the report's closed- against open-loop section.
* :mod:`.text`, :mod:`.plot` -- the results as text (pure ``*_report``) and figures
  (returned; written only when given a path); ``result.report()`` and
  ``result.plot()`` call them.
* :mod:`.run` -- a record file evaluated as ``qcar-id evaluate`` does, outputs
  checked first (:func:`run_evaluate`).

The estimators (:mod:`qcar_id.estimator`) never import this package.
"""

from .compare import CompareResult, compare_record, evaluate_kalman, ft_floor, liftoff_for
from .plot import plot_compare, plot_estimates, plot_tune, save_estimates_plot
from .run import EvaluateRun, check_evaluate_options, evaluate_outputs, run_evaluate
from .scoring import (
    DEFAULT_SKIP_S,
    WARMUP_S,
    EstimateResult,
    check_steady_state,
    default_skip_s,
    estimate_chain,
    evaluate_record,
)
from .text import compare_report, evaluate_report, evaluate_run_report, tune_report, unscored_text
from .tune import TUNE_TARGETS, TuneResult, tune_record

__all__ = [
    "DEFAULT_SKIP_S",
    "TUNE_TARGETS",
    "WARMUP_S",
    "CompareResult",
    "EstimateResult",
    "EvaluateRun",
    "TuneResult",
    "check_evaluate_options",
    "check_steady_state",
    "compare_record",
    "compare_report",
    "default_skip_s",
    "estimate_chain",
    "evaluate_kalman",
    "evaluate_outputs",
    "evaluate_record",
    "evaluate_report",
    "evaluate_run_report",
    "ft_floor",
    "liftoff_for",
    "plot_compare",
    "plot_estimates",
    "plot_tune",
    "run_evaluate",
    "save_estimates_plot",
    "tune_record",
    "tune_report",
    "unscored_text",
]
