"""Output spectra of the linear car at one angular frequency, in impedance form.

The frequency-domain fit's model (:func:`frf_sx`) on ``(re, im)`` pairs of any number
type (CasADi expressions, where there is no complex type; floats), with the impedances
``Z_s = k_s + j omega b_s``, ``Z_u = k_u + j omega b_u`` of the equations of
:func:`qcar_id.model.equations.car` (the compiled bin pass ``fit/csrc/fdpass.c`` is the
same formulas in C with their derivatives; tests/test_fit_fdpass.py ties both to the
state space of :func:`qcar_id.model.state_space`).
"""

from __future__ import annotations

__all__ = ["frf_sx"]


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
