"""The linear quarter car, written once: every matrix of it comes from :func:`car`.

:func:`car` is the right-hand side of the equations of motion (thesis Eq. 3.1-3.2),
written with ``+ - * /`` only, so the same code runs on floats, numpy arrays, CasADi
expressions and the forward-mode numbers of :class:`Lanes`.  The model is linear in the
state and the inputs, so its matrices are exact evaluations at unit vectors
(:func:`matrices`): column ``j`` of ``A`` is ``car(e_j, 0)``.  Every consumer takes
them from here:

* :func:`qcar_id.model.state_space` and :func:`qcar_id.model.appendix_matrices` (numpy),
* :func:`qcar_id.fit.symbolic.state_space_sx` and ``output_rows_sx`` (CasADi SX),
* the derivative lanes of :mod:`qcar_id.fit._nummats` (:func:`lanes`: the matrices and
  their exact derivatives with respect to ``z = log(th / pref)``, forward mode).

The nonlinear car (:func:`qcar_id.extended.rhs`) writes the same forces with its
extensions; with none it is this car (tests/test_model.py ties the two).

Units are SI: m, m/s, m/s^2, N, kg, N/m, N s/m.
"""

from __future__ import annotations

import numpy as np

__all__ = ["M_S", "M_U", "K_S", "K_U", "B_S", "B_U", "B_SF", "Lanes", "car", "lanes", "matrices"]

#: Positions of the seven parameters in ``th`` (:data:`qcar_id.params.PARAM_NAMES` order).
M_S, M_U, K_S, K_U, B_S, B_U, B_SF = range(7)


def car(x, u, th):
    """State derivative and outputs of the linear car.

    Parameters
    ----------
    x : sequence of 4
        ``x_s`` (m), ``v_s`` (m/s), ``x_u`` (m), ``v_u`` (m/s).
    u : sequence of 4
        ``w`` (m), ``w_dot`` (m/s), ``F_d``, ``F_c`` (N).
    th : sequence of 7
        ``m_s m_u k_s k_u b_s b_u b_sf`` (kg, N/m, N s/m): numbers, CasADi expressions or
        :class:`Lanes`.

    Returns
    -------
    xdot : tuple of 4
        ``v_s, a_s, v_u, a_u`` (m/s, m/s^2).
    y : tuple of 9
        The outputs :data:`qcar_id.model.OUTPUTS`: ``a_s a_u`` (m/s^2), ``x_s v_s x_u v_u``
        (m, m/s), ``w`` (m), ``F_t`` (dynamic tire force, compression +, N) and ``F_s``
        (suspension force on the sprung mass, N).
    """
    xs, vs, xu, vu = x
    w, wd, Fd, Fc = u
    F_s = th[K_S] * (xu - xs) + th[B_S] * (vu - vs)
    F_t = th[K_U] * (w - xu) + th[B_U] * (wd - vu)
    a_s = (F_s - th[B_SF] * vs + Fd + Fc) / th[M_S]
    a_u = (-F_s + F_t - Fc) / th[M_U]
    return (vs, a_s, vu, a_u), (a_s, a_u, xs, vs, xu, vu, w, F_t, F_s)


def matrices(th):
    """``A (4x4), B (4x4), C (9x4), D (9x4)`` of :func:`car` as lists of rows.

    ``x' = A x + B u``, ``y = C x + D u`` with the states ``x_s v_s x_u v_u``, the inputs
    ``w w_dot F_d F_c`` and the outputs :data:`qcar_id.model.OUTPUTS`.  The car is linear,
    so column ``j`` is :func:`car` at the ``j``-th unit vector of ``(x, u)``: exact (each
    entry is the equations' own arithmetic on ones and zeros).

    Parameters
    ----------
    th : sequence of 7
        As in :func:`car`; entries of the result are of its type.
    """
    cols_a, cols_c = [], []
    for j in range(8):
        v = [0.0] * 8
        v[j] = 1.0
        xdot, y = car(v[:4], v[4:], th)
        cols_a.append(xdot)
        cols_c.append(y)
    A = [[cols_a[j][i] for j in range(4)] for i in range(4)]
    B = [[cols_a[4 + j][i] for j in range(4)] for i in range(4)]
    C = [[cols_c[j][i] for j in range(4)] for i in range(9)]
    D = [[cols_c[4 + j][i] for j in range(4)] for i in range(9)]
    return A, B, C, D


class Lanes:
    """A number with its derivatives (forward mode): ``v`` its value, ``d[j]`` its
    derivative with respect to ``z_j``.  Only the arithmetic :func:`car` uses."""

    __slots__ = ("v", "d")
    __array_ufunc__ = None  # numpy scalars defer to __rmul__ etc.

    def __init__(self, v, d):
        self.v, self.d = v, d

    @staticmethod
    def _vd(o):
        return (o.v, o.d) if isinstance(o, Lanes) else (o, 0.0)

    def __add__(self, o):
        v, d = Lanes._vd(o)
        return Lanes(self.v + v, self.d + d)

    __radd__ = __add__

    def __sub__(self, o):
        v, d = Lanes._vd(o)
        return Lanes(self.v - v, self.d - d)

    def __rsub__(self, o):
        v, d = Lanes._vd(o)
        return Lanes(v - self.v, d - self.d)

    def __neg__(self):
        return Lanes(-self.v, -self.d)

    def __mul__(self, o):
        v, d = Lanes._vd(o)
        return Lanes(self.v * v, self.d * v + self.v * d)

    __rmul__ = __mul__

    def __truediv__(self, o):
        v, d = Lanes._vd(o)
        q = self.v / v
        return Lanes(q, (self.d - q * d) / v)

    def __rtruediv__(self, o):
        v, d = Lanes._vd(o)
        q = v / self.v
        return Lanes(q, (d - q * self.d) / self.v)


def lanes(th):
    """``A, B, C, D`` of :func:`matrices` and their derivatives with respect to
    ``z = log(th / pref)`` (``d th_j / d z_j = th_j``), by forward mode through :func:`car`.

    Parameters
    ----------
    th : array_like, shape (7,)
        The parameters, SI.

    Returns
    -------
    A, B, C, D : ndarray, shapes (8, 4, 4), (8, 4, 4), (8, 9, 4), (8, 9, 4)
        Lane 0 the value, lane ``1 + j`` the derivative with respect to ``z_j``.
    """
    th = np.asarray(th, dtype=float)
    eye = np.eye(7)
    # all eight unit vectors at once: x and u entries are rows of the identity
    E = np.eye(8)
    p = [Lanes(th[j], eye[:, j:j + 1] * th[j]) for j in range(7)]
    xdot, y = car(list(E[:4]), list(E[4:]), p)

    def stack(rows, cols):
        out = np.zeros((8, len(rows), 8))
        for i, r in enumerate(rows):
            if isinstance(r, Lanes):
                out[0, i] = r.v
                out[1:, i] = r.d
            else:
                out[0, i] = r
        return out[:, :, cols]

    ad, y = stack(xdot, slice(None)), stack(y, slice(None))
    return ad[:, :, :4], ad[:, :, 4:], y[:, :, :4], y[:, :, 4:]
