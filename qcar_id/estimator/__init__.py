"""Disturbance estimators and their scoring (``qcar-id evaluate``).

* :mod:`.openloop` -- the open-loop inverse model of thesis sec. 3.2
  (:class:`OpenLoopEstimator`, :class:`EstimatorSettings`).
* :mod:`.evaluate` -- scoring a record (Eq. 5.1/5.2, Table 5-3), the result
  object, the plot, and tuning (:func:`evaluate_record`, :func:`tune_record`).
* :mod:`.run` -- one ``qcar-id evaluate`` run from a file: options and outputs
  checked first, lift-off flagged, CSV and plots written (:func:`run_evaluate`).

Another estimator with the same batch interface (``estimate(a_s, a_u, F_c)``
returning at least ``w``, ``w_dot``, ``F_t``, ``F_d``) is scored the same way:
register it with :func:`register_estimator` or pass the instance as
``evaluate_record(..., estimator=obj)``.
"""

from .evaluate import (
    ESTIMATORS,
    EstimateResult,
    TuneResult,
    check_estimator,
    evaluate_record,
    evaluate_report,
    make_estimator,
    plot_estimates,
    register_estimator,
    tune_record,
    tune_report,
    unscored_text,
)
from .openloop import (
    ESTIMATE_NAMES,
    HIGHPASSES,
    INTEGRATORS,
    SCORED,
    EstimatorSettings,
    OpenLoopEstimator,
    highpass_tf,
    integrator_tf,
)
from .run import EvaluateRun, check_output, evaluate_outputs, evaluate_run_report, run_evaluate

__all__ = [
    "ESTIMATE_NAMES",
    "ESTIMATORS",
    "HIGHPASSES",
    "INTEGRATORS",
    "SCORED",
    "EstimateResult",
    "EstimatorSettings",
    "EvaluateRun",
    "OpenLoopEstimator",
    "TuneResult",
    "check_output",
    "evaluate_outputs",
    "evaluate_record",
    "evaluate_report",
    "evaluate_run_report",
    "highpass_tf",
    "integrator_tf",
    "check_estimator",
    "make_estimator",
    "plot_estimates",
    "register_estimator",
    "run_evaluate",
    "tune_record",
    "tune_report",
    "unscored_text",
]
