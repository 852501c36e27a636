"""The quarter-car model in CasADi, symbolic in the seven parameters.

Everything here returns CasADi SX expressions of a parameter vector ``th``
(:data:`~qcar_id.params.PARAM_NAMES` order, SI units):

* :func:`state_space_sx` -- the two-port continuous model of
  :func:`qcar_id.model.state_space` (inputs ``[w, w_dot, F_d, F_c]``).
* :func:`discretize_sx` -- its discretisation at sample period ``dt``:
  ``"hermite"`` (exact for the cubic Hermite spline through the samples of
  ``w`` and ``w_dot``, forces held first-order; the same formulas as
  :func:`qcar_id.model.linear._hermite_discretize`, with the matrix-exponential
  integrals as a Taylor series, accurate to round-off for ``|lambda dt| < 1``),
  or ``"tustin"`` (bilinear, as :func:`scipy.signal.cont2discrete`).
* :func:`frf_sx` -- the exact continuous frequency response at one ``omega``
  as real and imaginary parts (CasADi has no complex type); it lives in
  :mod:`qcar_id.model.spectra` with the car and is re-exported here.
"""

from __future__ import annotations

from math import factorial

import casadi as ca
import numpy as np

from ..model.spectra import frf_sx

__all__ = ["HOLDS", "MOTION", "OUT_ROWS", "discretize_sx", "frf_sx", "state_space_sx"]

#: Input holds of the time-domain model and their error against the continuous model
#: (measured on the 60 s, 1 kHz reference record; see docs/cli/fit.md, --hold).
HOLDS: dict[str, str] = {
    "hermite": "cubic Hermite spline through w and w_dot samples (exact for it): "
    "~1e-5 relative output error at 1 kHz",
    "tustin": "bilinear transform on w and w_dot: ~0.1 % (a_s) / 0.25 % (a_u) at 1 kHz",
}

#: Output channels the fit can use: accelerations (rows of A), positions (states) or the
#: tire force.
OUT_ROWS = ("a_s", "a_u", "x_s", "x_u", "F_t")
#: Motion channels: a constant offset of each is a sensor's (accelerometer bias, encoder zero).
MOTION = ("a_s", "a_u", "x_s", "x_u")

# Taylor order of the exponential-integral series.  With |A dt| (spectral) <= 1
# the truncation error is below 1/25! ~ 1e-25 relative; typical 1 kHz values are 0.15.
_TAYLOR = 24


def state_space_sx(th):
    """``A (4x4), B (4x4)`` of the two-port model, symbolic in ``th``.

    Parameters
    ----------
    th : casadi.SX
        The seven parameters, SI (kg, N/m, N s/m).

    Returns
    -------
    A, B : casadi.SX
        States ``[x_s, v_s, x_u, v_u]`` (m, m/s), inputs ``[w, w_dot, F_d, F_c]``
        (m, m/s, N, N); SI.
    """
    A, B, _, _ = _car_sx(th)
    return A, B


def output_rows_sx(th, A, B, channel: str):
    """``C (1x4), D (1x4)`` of one output channel of the physical state.

    Parameters
    ----------
    th : casadi.SX
        The seven parameters, SI.
    A, B : casadi.SX
        From :func:`state_space_sx`.
    channel : {"a_s", "a_u", "x_s", "x_u", "F_t"}

    Returns
    -------
    C, D : casadi.SX
        Output row in m/s^2 (accelerations), m (positions) or N (``F_t``).
    """
    from ..model import OUTPUTS

    if channel not in OUT_ROWS:
        raise ValueError(channel)
    _, _, C, D = _car_sx(th)
    i = OUTPUTS.index(channel)
    return C[i, :], D[i, :]


def _car_sx(th):
    """The matrices of the one definition of the car
    (:func:`qcar_id.model.equations.matrices`) as CasADi SX."""
    from ..model.equations import matrices

    return tuple(ca.vertcat(*[ca.horzcat(*row) for row in X])
                 for X in matrices([th[i] for i in range(7)]))


def _hermite(A, B, dt):
    n = 4
    Ak = ca.SX.eye(n)
    E = ca.SX.zeros(n, n)
    G = [ca.SX.zeros(n, n) for _ in range(4)]
    # Phi_j = int_0^dt e^{A(dt-tau)} (tau/dt)^j dtau = j!/dt^j sum_k A^k dt^(k+j+1)/(k+j+1)!
    for k in range(_TAYLOR):
        E += Ak * (dt**k / factorial(k))
        for j in range(4):
            G[j] += Ak * (dt ** (k + j + 1) / factorial(k + j + 1))
        Ak = ca.mtimes(Ak, A)
    Phi = [G[j] * (factorial(j) / dt**j) for j in range(4)]
    # theta-polynomial coefficients of the Hermite basis h00, h10, h01, h11
    H = np.array([[1, 0, -3, 2], [0, 1, -2, 1], [0, 0, 3, -2], [0, 0, -1, 1]], dtype=float)
    Bw, Bwd, Bf = B[:, 0], B[:, 1], B[:, 2:]

    def gain(coef):
        g = ca.SX.zeros(n, 1)
        for j in range(4):
            g += ca.mtimes(Phi[j], Bw) * coef[j]
            if j < 3:
                g += ca.mtimes(Phi[j], Bwd) * ((j + 1) * coef[j + 1] / dt)
        return g

    G0 = ca.horzcat(gain(H[0]), gain(H[1]) * dt, ca.mtimes(Phi[0] - Phi[1], Bf))
    G1 = ca.horzcat(gain(H[2]), gain(H[3]) * dt, ca.mtimes(Phi[1], Bf))
    return E, G0, G1


def discretize_sx(th, dt: float, hold: str, channels, ac_coupling=None):
    """Discrete model ``xi+ = Ad xi + B0 u_k + B1 u_k+1``, ``y = C xi + D u_k``.

    Parameters
    ----------
    th : casadi.SX
        The seven parameters (SI).
    dt : float
        Sample period, s.
    hold : {"hermite", "tustin"}
        Input hold between samples (:data:`HOLDS`).
    channels : sequence of str
        Output channels from :data:`OUT_ROWS`.
    ac_coupling : dict, optional
        ``{"F_t": (b, a, fc)}``: a first-order digital high-pass (``scipy.signal``
        ``butter(1, fc, "highpass", fs=fs)``) applied to that model output, as
        the AC-coupled load cells do; it adds one state per filtered channel.

    Returns
    -------
    Ad, B0, B1, C, D : casadi.SX
        Discrete model with the states and inputs of :func:`state_space_sx`
        (plus one state per filtered channel) and outputs in m/s^2, m or N.
    """
    A, B = state_space_sx(th)
    rows = [output_rows_sx(th, A, B, c) for c in channels]
    C = ca.vertcat(*[r[0] for r in rows])
    D = ca.vertcat(*[r[1] for r in rows])
    if hold == "hermite":
        Ad, B0, B1 = _hermite(A, B, dt)
    elif hold == "tustin":
        ima = ca.SX.eye(4) - A * (dt / 2)
        Ad = ca.solve(ima, ca.SX.eye(4) + A * (dt / 2))
        B0 = ca.solve(ima, B * dt)
        B1 = ca.SX.zeros(4, 4)
        C_new = ca.solve(ima.T, C.T).T
        D = D + 0.5 * ca.mtimes(C, B0)
        C = C_new
    else:
        raise ValueError(f"unknown hold {hold!r}; use {', '.join(HOLDS)}")
    for ch, (b, a, *_) in (ac_coupling or {}).items():
        i = list(channels).index(ch)
        b0, b1 = float(b[0]), float(b[1])
        a1 = float(a[1])
        n = Ad.shape[0]
        Cf, Df = C[i, :], D[i, :]
        Ad = ca.vertcat(ca.horzcat(Ad, ca.SX.zeros(n, 1)), ca.horzcat((b1 - a1 * b0) * Cf, -a1))
        B0 = ca.vertcat(B0, (b1 - a1 * b0) * Df)
        B1 = ca.vertcat(B1, ca.SX.zeros(1, 4))
        C = ca.horzcat(C, ca.SX.zeros(C.shape[0], 1))
        C[i, :] = ca.horzcat(b0 * Cf, 1)
        D[i, :] = b0 * Df
    return Ad, B0, B1, C, D
