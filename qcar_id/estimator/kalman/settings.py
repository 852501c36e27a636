"""Settings of the Kalman estimator (:class:`KalmanSettings`) and the names of its models.

``None`` levels are derived from the record (:mod:`.tuning`); every field is
checked when the settings are made.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ..._settings import Settings
from ...errors import UsageError
from ...excitation import ShapingFilter

__all__ = ["ESTIMATES", "FD_MODELS", "ROAD_MODELS", "KalmanSettings", "UnobservableError",
           "settings_from_dict"]

#: Estimates returned by :meth:`KalmanEstimator.step` (and the main ones of the batch form).
ESTIMATES: tuple[str, ...] = ("w", "w_dot", "F_t", "F_d")
#: Road (``w``) models.
ROAD_MODELS: tuple[str, ...] = ("bandpass", "second-order", "iso8608", "random-walk")
#: Disturbance-force models.
FD_MODELS: tuple[str, ...] = ("lowpass", "markov", "random-walk", "none")


class UnobservableError(UsageError):
    """The chosen augmentation has a mode the measurements cannot see (exit 2)."""


def _pos(name: str, v, unit: str, *, allow_none: bool = False, allow_zero: bool = False) -> None:
    if v is None and allow_none:
        return
    ok = isinstance(v, (int, float)) and math.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        need = ">= 0" if allow_zero else "> 0"
        raise UsageError(f"Kalman setting {name} must be finite and {need}{' ' + unit if unit else ''}, got {v!r}")


@dataclass(frozen=True)
class KalmanSettings(Settings):
    """Settings of the closed-loop (Kalman) estimator.

    ``None`` means "derive from the record" (see the module docstring).
    The default shapes are the thesis's excitation models (sec. 4.4): the road
    a 0.5-15 Hz 6-pole band-pass Butterworth, ``F_d`` a 2 Hz 4-pole low-pass
    Butterworth; their levels and the accelerometer noise are derived from the
    record's accelerations.  For another road give its class and speed
    (``road="iso8608"``), or a filter fitted to a record that measures ``w``
    (:func:`fit_road_filter`)."""

    _what = "Kalman setting"

    road: str = "bandpass"
    """Road model: ``"bandpass"``, ``"second-order"``, ``"iso8608"`` or
    ``"random-walk"`` (ignored when :attr:`road_filter` is given)."""
    road_filter: ShapingFilter | None = None
    """An explicit road shaping filter from white noise to ``w`` (m), e.g. from
    :func:`fit_road_filter`; its own gain is ignored, :attr:`road_scale` sets it."""
    band_hz: tuple[float, float] = (0.5, 15.0)
    """Pass band of the ``"bandpass"`` road, Hz."""
    band_order: int = 6
    """Total order of the ``"bandpass"`` road (even, >= 4)."""
    level_band_hz: tuple[float, float] = (0.3, 80.0)
    """Band of the acceleration spectra over which the levels left ``None``
    (:attr:`road_scale`, :attr:`fd_scale`) are fitted, Hz (:func:`fit_intensities`; bins
    above the Nyquist frequency do not exist, so a band above it ends there)."""
    road_f0_hz: float = 3.0
    """Natural frequency of the ``"second-order"`` road, Hz."""
    road_zeta: float = 0.7
    """Damping ratio of the ``"second-order"`` road (dimensionless)."""
    iso_class: str = "C"
    """ISO 8608 road class A-H of the ``"iso8608"`` road."""
    speed_m_s: float = 20.0
    """Vehicle speed of the ``"iso8608"`` road, m/s."""
    road_scale: float | None = None
    """Level of the road model.  Stationary models: RMS of ``w``, m.
    ``"random-walk"``: intensity of the white noise driving ``w''``,
    m/s^2/sqrt(Hz) (two-sided).  ``None``: fitted to the acceleration spectra."""
    fd: str = "lowpass"
    """Disturbance-force model: ``"lowpass"`` (the thesis's Butterworth low-pass),
    ``"markov"`` (first-order Gauss-Markov), ``"random-walk"`` or ``"none"``
    (ignored when :attr:`fd_filter` is given)."""
    fd_filter: ShapingFilter | None = None
    """An explicit ``F_d`` shaping filter from white noise to ``F_d`` (N); its gain
    is ignored, :attr:`fd_scale` sets it."""
    fd_corner_hz: float = 2.0
    """Corner frequency of the ``"lowpass"`` and ``"markov"`` ``F_d`` models, Hz."""
    fd_order: int = 4
    """Order of the ``"lowpass"`` ``F_d`` model (Butterworth)."""
    fd_scale: float | None = None
    """Level of the ``F_d`` model.  Stationary models: RMS of ``F_d``, N.
    ``"random-walk"``: intensity of the white noise driving ``F_d'``, N/sqrt(s).
    ``None``: fitted to the acceleration spectra."""
    bias: bool = True
    """Estimate a slowly drifting bias on each accelerometer."""
    bias_drift: float = 1e-3
    """Random-walk intensity of each accelerometer bias, m/s^2/sqrt(s)."""
    noise_a_s: float | None = None
    """Standard deviation of the white noise on ``a_s``, m/s^2 (``None``: from the
    record's spectral floor, :func:`noise_floor`)."""
    noise_a_u: float | None = None
    """Standard deviation of the white noise on ``a_u``, m/s^2 (``None``: from the
    record's spectral floor)."""
    w_anchor_m: float | None = None
    """Standard deviation of the pseudo-measurement ``w = 0``, m; ``None``: 0.01 m
    (the wheel pan stays within about a centimetre of its mean) when the road
    model has an integrator (``"random-walk"``), none otherwise; 0: none."""
    fd_anchor_n: float | None = None
    """Standard deviation of the pseudo-measurement ``F_d = 0``, N; ``None``: 1e4 N
    for a random-walk ``F_d``, none otherwise; 0: none."""
    static_load_n: float | None = None
    """Static wheel load for the lift-off flag, N (``None``: ``(m_s + m_u) g``)."""
    lag_s: float = 0.0
    """Fixed-lag smoothing, s: the estimate of each sample also uses the samples up to
    ``lag_s`` later (the streaming form answers ``lag_s`` late); 0: the filter."""

    def __post_init__(self) -> None:
        if self.road_filter is None and self.road not in ROAD_MODELS:
            raise UsageError(f"unknown road model {self.road!r}; use {', '.join(ROAD_MODELS)}")
        if self.fd_filter is None and self.fd not in FD_MODELS:
            raise UsageError(f"unknown F_d model {self.fd!r}; use {', '.join(FD_MODELS)}")
        llo, lhi = self.level_band_hz
        if not (np.isfinite(llo) and np.isfinite(lhi) and 0 < llo < lhi):
            raise UsageError(f"Kalman setting level_band_hz must satisfy 0 < lo < hi Hz, got "
                             f"{self.level_band_hz!r}")
        lo, hi = self.band_hz
        if not (0 < lo < hi):
            raise UsageError(f"Kalman setting band_hz must satisfy 0 < lo < hi Hz, got {self.band_hz!r}")
        if not (isinstance(self.fd_order, int) and 1 <= self.fd_order <= 8):
            raise UsageError(f"Kalman setting fd_order must be an integer 1..8, got {self.fd_order!r}")
        if self.band_order % 2 or self.band_order < 4:
            raise UsageError(f"Kalman setting band_order must be even and >= 4, got {self.band_order!r}")
        _pos("road_f0_hz", self.road_f0_hz, "Hz")
        _pos("road_zeta", self.road_zeta, "")
        _pos("speed_m_s", self.speed_m_s, "m/s")
        _pos("road_scale", self.road_scale, "", allow_none=True)
        _pos("fd_corner_hz", self.fd_corner_hz, "Hz")
        _pos("fd_scale", self.fd_scale, "", allow_none=True, allow_zero=True)
        _pos("bias_drift", self.bias_drift, "m/s^2/sqrt(s)")
        _pos("noise_a_s", self.noise_a_s, "m/s^2", allow_none=True)
        _pos("noise_a_u", self.noise_a_u, "m/s^2", allow_none=True)
        _pos("w_anchor_m", self.w_anchor_m, "m", allow_none=True, allow_zero=True)
        _pos("fd_anchor_n", self.fd_anchor_n, "N", allow_none=True, allow_zero=True)
        _pos("static_load_n", self.static_load_n, "N", allow_none=True)
        _pos("lag_s", self.lag_s, "s", allow_zero=True)
        if self.iso_class.upper() not in "ABCDEFGH" or len(self.iso_class) != 1:
            raise UsageError(f"ISO 8608 road class must be one of A-H, got {self.iso_class!r}")

    def to_dict(self) -> dict[str, Any]:
        """The settings as a plain dict (explicit filters as their matrices)."""
        d = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, ShapingFilter):
                v = {"A": v.A.tolist(), "B": v.B.tolist(), "C": v.C.tolist()}
            elif isinstance(v, tuple):
                v = list(v)
            d[f.name] = v
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> KalmanSettings:
        """:func:`settings_from_dict` (explicit filters from their matrices)."""
        return settings_from_dict(data)

    def describe(self) -> str:
        """One line for reports."""
        road = "fitted road filter" if self.road_filter is not None else {
            "bandpass": f"{self.band_order}-pole band-pass road {self.band_hz[0]:g}-{self.band_hz[1]:g} Hz",
            "second-order": f"second-order road {self.road_f0_hz:g} Hz zeta {self.road_zeta:g}",
            "iso8608": f"ISO 8608 class {self.iso_class.upper()} road at {self.speed_m_s:g} m/s",
            "random-walk": "random-walk w'",
        }[self.road]
        fd = "given F_d filter" if self.fd_filter is not None else {
            "lowpass": f"{self.fd_order}-pole low-pass F_d {self.fd_corner_hz:g} Hz",
            "markov": f"Gauss-Markov F_d {self.fd_corner_hz:g} Hz",
            "random-walk": "random-walk F_d", "none": "no F_d"}[self.fd]
        lag = f", fixed lag {self.lag_s:g} s" if self.lag_s else ""
        return f"Kalman: {road}, {fd}{', bias states' if self.bias else ''}{lag}"


def settings_from_dict(data: dict[str, Any]) -> KalmanSettings:
    """Settings from a plain dict (unknown keys are a :class:`UsageError`).

    Parameters
    ----------
    data : dict
        Field names to values, as :meth:`KalmanSettings.to_dict` gives
        (explicit filters as ``{"A", "B", "C"}`` matrices).

    Returns
    -------
    KalmanSettings
    """
    KalmanSettings.check_keys(data)
    data = dict(data)
    for k in ("road_filter", "fd_filter"):
        if isinstance(data.get(k), dict):
            m = data[k]
            data[k] = ShapingFilter(np.array(m["A"], float), np.array(m["B"], float), np.array(m["C"], float))
    for k in ("band_hz", "level_band_hz"):
        if k in data:
            data[k] = tuple(data[k])
    return KalmanSettings(**data)
