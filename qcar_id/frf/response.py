"""The model side of an FRF and the conventions shared by the estimators.

Responses to ``w`` per metre of ``w`` in SI units, phases in degrees within
(-180, 180]; an AC-coupled ``F_t`` record channel gets the same high-pass in
the model (:func:`model_response`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..params import QuarterCarParams, load_params

__all__ = ["FRF_OUTPUTS", "PER_M", "model_response", "phase_deg", "wrap_deg"]

#: Responses to ``w`` that the FRF reports, in plotting order (when present).
FRF_OUTPUTS: tuple[str, ...] = ("a_s", "a_u", "F_t", "w_dot")
#: SI unit of each response per metre of ``w``.
PER_M = {"a_s": "(m/s^2)/m", "a_u": "(m/s^2)/m", "F_t": "N/m", "w_dot": "(m/s)/m"}
SCHEMA = "qcar-id.frf/1"


def wrap_deg(x):
    """Degrees wrapped into (-180, 180]."""
    return 180.0 - np.mod(180.0 - np.asarray(x, dtype=float), 360.0)


def phase_deg(z) -> float:
    """Phase of the complex ``z`` in degrees, within (-180, 180]."""
    return float(wrap_deg(np.degrees(np.angle(z))))


# --- model ---------------------------------------------------------------------------

def model_response(p: QuarterCarParams, f_hz, output: str, *,
                   ft_ac_coupling_hz: float | None = None) -> np.ndarray:
    """Model response of ``output`` to ``w`` at ``f_hz``, as the record measures it.

    Parameters
    ----------
    p : QuarterCarParams
        The car (SI units).
    f_hz : array_like
        Frequencies, Hz.
    output : str
        ``a_s``, ``a_u``, ``F_t`` (or any :data:`qcar_id.model.OUTPUTS`), or
        ``w_dot`` (``j 2 pi f``: checks the record's ``w_dot`` channel).
    ft_ac_coupling_hz : float, optional
        Corner (Hz) of the first-order high-pass ``s / (s + 2 pi f_c)`` of an
        AC-coupled ``F_t`` record channel; applied to ``F_t`` only.

    Returns
    -------
    ndarray of complex
        Output per metre of ``w`` (SI).
    """
    from ..model import frequency_response

    f = np.asarray(f_hz, dtype=float)
    s = 2j * np.pi * f
    if output == "w_dot":
        return s.astype(complex)
    h = frequency_response(p, f, output, "w")
    if output == "F_t" and ft_ac_coupling_hz:
        h = h * s / (s + 2 * np.pi * ft_ac_coupling_hz)
    return h



def as_params(params) -> QuarterCarParams:
    return load_params("thesis" if params is None else params)


def model_curve(p, f_lo, f_hi, outputs, ac_hz, n=240) -> dict[str, Any]:
    f = np.logspace(np.log10(f_lo), np.log10(f_hi), n)
    d: dict[str, Any] = {"frequency_hz": f}
    for o in outputs:
        d[o] = model_response(p, f, o, ft_ac_coupling_hz=ac_hz)
    return d
