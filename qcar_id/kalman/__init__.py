"""Closed-loop disturbance estimation (thesis sec. 6.2): a steady-state Kalman filter.

* :mod:`.filter` -- the augmented quarter-car model, its discretisation, the
  steady-state gain, the observability check, and :class:`KalmanEstimator`
  (batch, streaming and offline-smoothed forms), with its tuning
  (:class:`KalmanSettings`, derived from the record by default).
* :mod:`.compare` -- the Kalman estimator on ``qcar-id evaluate``'s scoring path
  (:func:`~.compare.evaluate_kalman`), both estimators side by side
  (:func:`~.compare.compare_record`, :func:`~.compare.compare_report`), how much of an
  ``F_t`` error is the ``F_d`` error (:func:`~.compare.ft_floor`) and the
  report section; imported on demand (it needs :mod:`qcar_id.estimator`).

See :mod:`qcar_id.liftoff` for the tire lift-off flags.
"""

from .filter import (
    ESTIMATES,
    FD_MODELS,
    ROAD_MODELS,
    KalmanDesign,
    KalmanEstimator,
    KalmanSettings,
    UnobservableError,
    design,
    fit_intensities,
    fit_road_filter,
    noise_floor,
    settings_from_dict,
)

__all__ = [
    "ESTIMATES",
    "FD_MODELS",
    "ROAD_MODELS",
    "KalmanDesign",
    "KalmanEstimator",
    "KalmanSettings",
    "UnobservableError",
    "design",
    "fit_intensities",
    "fit_road_filter",
    "noise_floor",
    "settings_from_dict",
]
