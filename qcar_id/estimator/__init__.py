"""Disturbance estimators and their scoring (``qcar-id evaluate``).

* :mod:`.openloop` -- the open-loop inverse model of thesis sec. 3.2
  (:class:`OpenLoopEstimator`, :class:`EstimatorSettings`).
* :mod:`.evaluate` -- scoring a record (Eq. 5.1/5.2, Table 5-3), the result
  object, the plot, and tuning (:func:`evaluate_record`, :func:`tune_record`).

Another estimator with the same batch interface (``estimate(a_s, a_u, F_c)``
returning at least ``w``, ``w_dot``, ``F_t``, ``F_d``) is scored the same way:
register it with :func:`register_estimator` or pass the instance as
``evaluate_record(..., estimator=obj)``.
"""

from .evaluate import (
    ESTIMATORS,
    EstimateResult,
    TuneResult,
    evaluate_record,
    evaluate_report,
    make_estimator,
    plot_estimates,
    register_estimator,
    tune_record,
    tune_report,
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

__all__ = [
    "ESTIMATE_NAMES",
    "ESTIMATORS",
    "HIGHPASSES",
    "INTEGRATORS",
    "SCORED",
    "EstimateResult",
    "EstimatorSettings",
    "OpenLoopEstimator",
    "TuneResult",
    "evaluate_record",
    "evaluate_report",
    "highpass_tf",
    "integrator_tf",
    "make_estimator",
    "plot_estimates",
    "register_estimator",
    "tune_record",
    "tune_report",
]
