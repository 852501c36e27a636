"""The actuator lag of ``actuator=lag``: the applied force from the logged command ``F_c``.

``F_a' = (g_act F_c - F_a) / tau_act`` is linear and ``F_c`` a known input, so the
applied force is an operation on the input, not a state of the model: with ``F_c``
linear between samples (as every force input is held), the lag has the exact solution
between samples ``k`` and ``k + 1`` (``t`` in s from sample ``k``, ``r_k`` the command's
slope in N/s)::

    F_a(t) = g_act (F_c(t) - tau r_k) + (F_a(t_k) - g_act (F_c_k - tau r_k)) exp(-t / tau)

so the values at the RK4 stage times are exact, the sample values a first-order
recursion (``scipy.signal.lfilter``), the actuator starting in equilibrium
``F_a(0) = g_act F_c(0)``.  ``dF_a / dtau_act`` is the complex-step derivative of the
same formulas (exact to rounding), ``dF_a / dg_act = F_a / g_act``.  ``tau_act`` below
:data:`TAU_MIN` is taken as ``TAU_MIN`` (the lag is then the command to rounding, its
slope in ``tau`` ``-dF_c/dt``, the delay's).
"""

from __future__ import annotations

import numpy as np

__all__ = ["TAU_MIN", "lag_stage_values", "lag_with_derivatives"]

#: Smallest time constant used, s (a smaller one is this one).
TAU_MIN = 1e-7


def _lag(Fc: np.ndarray, dt: float, s: np.ndarray, tau):
    """``F_a / g_act`` at positions ``s`` (samples; real or complex ``tau``)."""
    from scipy.signal import lfilter

    Fc = np.asarray(Fc, dtype=float)
    N = Fc.size
    r = np.diff(Fc) / dt  # slope of each interval, N/s
    a = np.exp(-dt / tau)
    # z_k = F_a(t_k) - F_c(t_k): z_{k+1} = a z_k - tau (1 - a) r_k, z_0 = 0
    z = np.zeros(N, dtype=np.result_type(tau, float))
    if N > 1:
        z[1:] = lfilter([1.0], [1.0, -a], -tau * (1 - a) * r)
    ss = np.clip(s, 0.0, N - 1)
    k = np.minimum(np.floor(ss).astype(int), max(N - 2, 0))
    t = (ss - k) * dt
    rk = r[k] if N > 1 else np.zeros_like(t)
    fc_t = Fc[k] + rk * t
    return fc_t - tau * rk + (z[k] + tau * rk) * np.exp(-t / tau)


def lag_stage_values(Fc, dt: float, s, tau_act: float, g_act: float = 1.0) -> np.ndarray:
    """The applied force ``F_a`` (N) at positions ``s`` (samples, any shape) of a record.

    Parameters
    ----------
    Fc : array_like, shape (N,)
        The logged command, N, at the samples.
    dt : float
        Sample interval, s.
    s : array_like
        Positions in samples (``k + j / (2 substeps)`` at the RK4 stages); held outside.
    tau_act : float
        Time constant, s.
    g_act : float
        Static gain, 1.
    """
    tau = max(float(tau_act), TAU_MIN)
    return float(g_act) * np.real(_lag(Fc, dt, np.asarray(s, dtype=float), tau))


def lag_with_derivatives(Fc, dt: float, s, tau_act: float, g_act: float = 1.0):
    """``F_a`` at ``s`` and its derivatives in ``tau_act`` (N/s) and ``g_act`` (N)."""
    tau = max(float(tau_act), TAU_MIN)
    h = 1e-30 * tau
    v = _lag(Fc, dt, np.asarray(s, dtype=float), complex(tau, h))
    g = float(g_act)
    return g * v.real, g * v.imag / h, v.real
