"""The quarter-car model in CasADi, symbolic in the seven parameters.

Everything here returns CasADi SX expressions of a parameter vector ``th``
(:data:`~qcar_id.params.PARAM_NAMES` order, SI units):

* :func:`state_space_sx` -- the two-port continuous model of
  :func:`qcar_id.model.state_space` (inputs ``[w, w_dot, F_d, F_c]``).
* :func:`discretize_sx` -- its discretisation at sample period ``dt``:
  ``"hermite"`` (exact for the cubic Hermite spline through the samples of
  ``w`` and ``w_dot``, forces held first-order; the same formulas as
  :func:`qcar_id.model._hermite_discretize`, with the matrix-exponential
  integrals as a Taylor series, accurate to round-off for ``|lambda dt| < 1``),
  or ``"tustin"`` (bilinear, as :func:`scipy.signal.cont2discrete`).
* :func:`frf_sx` -- the exact continuous frequency response at one ``omega``
  as real and imaginary parts (CasADi has no complex type).
"""

from __future__ import annotations

from math import factorial

import casadi as ca
import numpy as np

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
    ms, mu, ks, ku, bs, bu, bsf = (th[i] for i in range(7))
    A = ca.vertcat(
        ca.horzcat(0, 1, 0, 0),
        ca.horzcat(-ks / ms, -(bs + bsf) / ms, ks / ms, bs / ms),
        ca.horzcat(0, 0, 0, 1),
        ca.horzcat(ks / mu, bs / mu, -(ks + ku) / mu, -(bs + bu) / mu),
    )
    B = ca.vertcat(
        ca.horzcat(0, 0, 0, 0),
        ca.horzcat(0, 0, 1 / ms, 1 / ms),
        ca.horzcat(0, 0, 0, 0),
        ca.horzcat(ku / mu, bu / mu, 0, -1 / mu),
    )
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
    if channel == "a_s":
        return A[1, :], B[1, :]
    if channel == "a_u":
        return A[3, :], B[3, :]
    if channel in ("x_s", "x_u"):  # the states themselves, no feed-through
        i = 0 if channel == "x_s" else 2
        C = ca.SX.zeros(1, 4)
        C[0, i] = 1
        return C, ca.SX.zeros(1, 4)
    if channel == "F_t":
        ku, bu = th[3], th[5]
        return ca.horzcat(0, 0, -ku, -bu), ca.horzcat(ku, bu, 0, 0)
    raise ValueError(channel)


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


class _Cx:
    """Minimal complex arithmetic on (re, im) pairs of CasADi expressions."""

    __slots__ = ("re", "im")

    def __init__(self, re, im=0.0):
        self.re, self.im = re, im

    def __add__(self, o):
        o = o if isinstance(o, _Cx) else _Cx(o)
        return _Cx(self.re + o.re, self.im + o.im)

    __radd__ = __add__

    def __sub__(self, o):
        o = o if isinstance(o, _Cx) else _Cx(o)
        return _Cx(self.re - o.re, self.im - o.im)

    def __mul__(self, o):
        o = o if isinstance(o, _Cx) else _Cx(o)
        return _Cx(self.re * o.re - self.im * o.im, self.re * o.im + self.im * o.re)

    __rmul__ = __mul__

    def __truediv__(self, o):
        o = o if isinstance(o, _Cx) else _Cx(o)
        d = o.re * o.re + o.im * o.im
        return _Cx((self.re * o.re + self.im * o.im) / d, (self.im * o.re - self.re * o.im) / d)


def frf_sx(th, omega, inputs, channels):
    """Exact continuous output spectra at one angular frequency.

    Parameters
    ----------
    th : casadi.SX
        Parameters.
    omega : casadi.SX
        Angular frequency, rad/s.
    inputs : dict of str to (re, im)
        Spectra of ``w``, ``w_dot``, ``F_d``, ``F_c`` at ``omega`` (m, m/s, N,
        N times the spectrum's unit).
    channels : sequence of str
        Output channels from :data:`OUT_ROWS`.

    Returns
    -------
    dict of str to _Cx
        Output spectra of each channel, and ``"den"``: the model denominator
        ``Delta(j omega)`` normalised to ``Delta(0) = k_s k_u``.
    """
    ms, mu, ks, ku, bs, bu, bsf = (th[i] for i in range(7))
    s = _Cx(0.0, omega)
    Zs = _Cx(ks, bs * omega)
    Zu = _Cx(ku, bu * omega)
    Ds = s * s * ms + s * bsf + Zs
    Du = s * s * mu + Zu
    Delta = Ds * (Du + Zs) - Zs * Zs
    W, Wd, Fd, Fc = (_Cx(*inputs[k]) for k in ("w", "w_dot", "F_d", "F_c"))
    Q = W * ku + Wd * bu  # road force k_u w + b_u w'
    xs = (Zs * Q + (Du + Zs) * Fd + Du * Fc) / Delta
    xu = (Ds * Q + Zs * Fd + (Zs - Ds) * Fc) / Delta
    out = {}
    for c in channels:
        if c == "a_s":
            out[c] = s * s * xs
        elif c == "a_u":
            out[c] = s * s * xu
        elif c == "x_s":
            out[c] = xs
        elif c == "x_u":
            out[c] = xu
        elif c == "F_t":
            out[c] = Q - Zu * xu
        else:
            raise ValueError(c)
    out["den"] = Delta / (ks * ku)
    return out
