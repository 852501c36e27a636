"""Closed-loop disturbance estimator: a steady-state Kalman filter (thesis sec. 6.2).

The thesis ends by recommending a closed-loop, disturbance-accommodating
observer in place of its open-loop inverse model, whose pseudo-integrators
drift at low frequency.  This package is that observer: the two-port quarter
car (:func:`qcar_id.model.state_space`) augmented with models of the unknown
inputs, driven by white noise, with a steady-state Kalman gain.

Augmented continuous state ``x = [x_s, v_s, x_u, v_u, r..., f..., b_s, b_u]``:

* ``r`` -- the road shaping filter, output ``w = C_r r`` and ``w' = C_r A_r r``
  (relative degree >= 2, so ``w'`` is the exact derivative of ``w``).
  Choices (:attr:`KalmanSettings.road`): ``"bandpass"`` (the thesis's 6-pole
  band-pass Butterworth), ``"second-order"`` (``w = g/(s^2 + 2 zeta w0 s + w0^2)``
  white noise), ``"iso8608"`` (class and speed), ``"random-walk"`` (``w''``
  white: ``w'`` a random walk), or any :class:`~qcar_id.excitation.ShapingFilter`
  (e.g. :func:`fit_road_filter` of a record that measures ``w``).
* ``f`` -- the disturbance force ``F_d``: the thesis's 4-pole Butterworth
  low-pass (``"lowpass"``, the default), a first-order Gauss-Markov process
  (``"markov"``; with a high corner it absorbs model error), a random walk, a
  given shaping filter, or absent (``"none"``).
* ``b_s, b_u`` -- accelerometer biases, slow random walks.

Measurements: ``a_s``, ``a_u`` (the accelerometers, biases included) and,
where the model leaves a level unobservable, weak *pseudo-measurements*
``0 = w + v`` and ``0 = F_d + v`` (see below).  ``F_c`` is a known input.

The system is discretised at the record's rate exactly: the state transition
by the matrix exponential (zero-order hold on ``F_c``,
``scipy.signal.cont2discrete``) and the process noise by Van Loan's method.
The steady-state gain comes from ``scipy.linalg.solve_discrete_are``.

Observability.  Accelerometers cannot see levels: a constant ``w`` moves the
whole car rigidly (every spring and damper force unchanged) and a constant
``F_d`` only deflects the springs statically.  So a road model with an
integrator (``"random-walk"``) leaves absolute ``w`` unobservable, and a
random-walk ``F_d`` leaves its mean unobservable.  The design anchors such a
level by a pseudo-measurement that pulls it weakly toward zero mean (standard
deviation :attr:`KalmanSettings.w_anchor_m`, :attr:`KalmanSettings.fd_anchor_n`),
which makes the mode observable with a long time constant.  Without an
anchor the design raises :class:`UnobservableError` naming the mode.
Stationary road models (band-pass, second-order, ISO 8608 with its
low-frequency pole) and the Gauss-Markov ``F_d`` need no anchor.

Tuning (:class:`KalmanSettings`, every field overridable).  ``None`` fields
are derived from the record: the accelerometer noise from the flat floor of
each acceleration spectrum near the Nyquist frequency (:func:`noise_floor`),
the RMS of the road and of ``F_d`` by fitting the model's acceleration
spectra to the measured ones (non-negative least squares,
:func:`fit_intensities`).

Two forms, one truth: :meth:`KalmanEstimator.estimate` runs whole arrays
through the closed-loop steady-state filter in modal form (balanced; one
first-order ``scipy.signal.lfilter`` recursion per mode, or the complex
Schur form when the modes are ill conditioned), and
:meth:`KalmanEstimator.step` advances one sample with one matrix-vector
product.  Both start from the prior mean (zero) and agree to 1e-9 (tests).
:meth:`KalmanEstimator.smooth` is the offline fixed-interval smoother
(batch only: it uses future samples).

Results (true parameters, defaults, 5 s skipped, Eq. 5.1): on the reference
rig record ``w`` -11.9, ``w'`` -31.9, ``F_t`` -18.2 dB against -8.4, -20.8,
-12.8 dB for the open-loop estimator at its defaults; smoothed -21.1, -35.7,
-22.0 dB.  See docs/estimators.md, "The Kalman estimator".

Modules: :mod:`.settings` (:class:`KalmanSettings`), :mod:`.model` (the
augmented model, observability), :mod:`.tuning` (levels and road filter from a
record, settings from option values), :mod:`.design` (:func:`design`,
:class:`KalmanDesign`), :mod:`.estimator` (:class:`KalmanEstimator`,
:class:`SmoothedKalman`, :func:`kalman_for_record`).  Scoring it on a record
and comparing it with the open-loop estimator is :mod:`qcar_id.evaluation`'s.
"""

from .design import KalmanDesign, design
from .estimator import KalmanEstimator, SmoothedKalman, kalman_for_record
from .settings import (
    ESTIMATES,
    FD_MODELS,
    ROAD_MODELS,
    KalmanSettings,
    UnobservableError,
    settings_from_dict,
)
from .tuning import fit_intensities, fit_road_filter, noise_floor, settings_from_options

__all__ = [
    "ESTIMATES",
    "FD_MODELS",
    "ROAD_MODELS",
    "KalmanDesign",
    "KalmanEstimator",
    "KalmanSettings",
    "SmoothedKalman",
    "UnobservableError",
    "design",
    "fit_intensities",
    "fit_road_filter",
    "kalman_for_record",
    "noise_floor",
    "settings_from_dict",
    "settings_from_options",
]
