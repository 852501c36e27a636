"""Output spectra of the linear car at one angular frequency.

The frequency-domain fit's model (:func:`frf_sx`) on ``(re, im)`` pairs of any number
type (CasADi expressions, where there is no complex type; floats), from the matrices of
the one definition (:func:`qcar_id.model.equations.matrices`): the car's two second-order
rows solved at ``s = j omega``.  The compiled bin pass takes its model from here too: CasADi
generates the C of these spectra and their derivatives (``qcar_id.fit._fdpass``
``physics_function``), which the loop ``fit/csrc/fdpass.c`` calls; tests/test_fit_fdpass.py
ties both to the state space of :func:`qcar_id.model.state_space`.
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
    from .equations import matrices
    from .linear import INPUTS, OUTPUTS

    A, B, C, D = matrices([th[i] for i in range(7)])
    s = _Cx(0.0, omega)
    U = [_Cx(*inputs[k]) for k in INPUTS]

    def dot(row, vec):  # sum row_j vec_j, skipping the structural zeros
        out = _Cx(0.0)
        for r, v in zip(row, vec, strict=True):
            if not (isinstance(r, float) and r == 0.0):
                out = out + v * r
        return out

    # the car is second order (x_s' = v_s, x_u' = v_u): rows 1 and 3 of x' = A x + B u give
    # (s^2 - A_10 - s A_11) X_s - (A_12 + s A_13) X_u = B_1 U, and the same for X_u
    m11 = s * s - (s * A[1][1] + A[1][0])
    m12 = _Cx(0.0) - (s * A[1][3] + A[1][2])
    m21 = _Cx(0.0) - (s * A[3][1] + A[3][0])
    m22 = s * s - (s * A[3][3] + A[3][2])
    r1, r2 = dot(B[1], U), dot(B[3], U)
    det = m11 * m22 - m12 * m21  # Delta / (m_s m_u)
    xs = (m22 * r1 - m12 * r2) / det
    xu = (m11 * r2 - m21 * r1) / det
    state = [xs, s * xs, xu, s * xu]
    out = {}
    for c in channels:
        if c not in ("a_s", "a_u", "x_s", "x_u", "F_t"):
            raise ValueError(c)
        i = OUTPUTS.index(c)
        # an output that is a state derivative (a_s = v_s') is s times that state: the row
        # sum would cancel to it at low frequency, losing digits
        r = [r for r in range(4) if all(C[i][j] is A[r][j] and D[i][j] is B[r][j]
                                       for j in range(4))]
        out[c] = s * state[r[0]] if r else dot(C[i], state) + dot(D[i], U)
    out["den"] = det / (A[1][0] * A[3][2] - A[1][2] * A[3][0])  # Delta(0) = k_s k_u
    return out
