"""Disturbance estimators: the protocol they share, the registry, and the built-in two.

* :mod:`.base` -- the :class:`Estimator` protocol, the scored estimate names
  (:data:`SCORED`), their labels and units.
* :mod:`.registry` -- estimators by name (``"open-loop"``, ``"kalman"``, and any
  :func:`register_estimator` adds), resolved lazily (:func:`make_estimator`).
* :mod:`.openloop` -- the open-loop inverse model of thesis sec. 3.2
  (:class:`OpenLoopEstimator`, :class:`EstimatorSettings`).
* :mod:`.kalman` -- the closed-loop steady-state Kalman estimator of sec. 6.2
  (imported on demand: ``qcar_id.estimator.kalman``).

Scoring an estimator on a record is :mod:`qcar_id.evaluation`'s (above this
package: nothing here imports it).
"""

from .base import LABELS, SCORED, UNITS, Estimator, check_inputs
from .openloop import (
    ESTIMATE_NAMES,
    HIGHPASSES,
    INTEGRATORS,
    EstimatorSettings,
    OpenLoopEstimator,
    highpass_tf,
    integrator_tf,
)
from .registry import (
    ESTIMATORS,
    check_estimator,
    estimator_factory,
    make_estimator,
    register_estimator,
)

__all__ = [
    "ESTIMATE_NAMES",
    "ESTIMATORS",
    "HIGHPASSES",
    "INTEGRATORS",
    "LABELS",
    "SCORED",
    "UNITS",
    "Estimator",
    "EstimatorSettings",
    "OpenLoopEstimator",
    "check_estimator",
    "check_inputs",
    "estimator_factory",
    "highpass_tf",
    "integrator_tf",
    "make_estimator",
    "register_estimator",
]
