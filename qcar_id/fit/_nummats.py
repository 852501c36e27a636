"""The time-domain fit's discrete matrices and their exact z-derivatives, in numpy.

:class:`DiscreteMatrices` computes what the CasADi function
``qcar_fit_mats(z, pref) -> (m, dm/dz, Ad, B0, B1, C, D)`` of
:func:`qcar_id.fit.timedomain._matrices_function` computes (the model of
:func:`qcar_id.fit.symbolic.discretize_sx` at ``th = pref * exp(z)``), by the
same formulas, without building that function's large graph in every process
(benchmarks/README.md, "Measurements moved out of the docstrings").

The derivatives are forward mode: every quantity is carried as an array of
shape ``(8, rows, cols)``, *lane* 0 its value and lane ``1 + j`` its derivative
with respect to ``z_j`` (``d th_j / d z_j = th_j``), from the continuous
``A``, ``B``, ``C``, ``D`` of the one definition of the car
(:func:`qcar_id.model.equations.lanes`, forward mode through its equations), through the 24-term
Taylor series of the matrix-exponential integrals (``d A^(k+1) = dA^k A +
A^k dA``), the Hermite gains, the bilinear transform (``M^-1`` by a solve, its
derivative ``-M^-1 dM M^-1``), the AC-coupling high-pass states.  Against the exact
derivatives (rational arithmetic, tests/test_fit_numeric_mats.py) these are
at round-off; CasADi's symbolic solve of the same bilinear model is off by up
to 3e-12 of a matrix and 3e-8 of a small derivative.
"""

from __future__ import annotations

from math import factorial

import numpy as np

from ..model import OUTPUTS
from ..model.equations import lanes

__all__ = ["DiscreteMatrices", "discrete_matrices"]

_NP = 7
_L = _NP + 1  # lanes: the value and its 7 derivatives
_TAYLOR = 24  # the same series as qcar_id.fit.symbolic._TAYLOR
# theta-polynomial coefficients of the Hermite basis h00, h10, h01, h11
_H = np.array([[1, 0, -3, 2], [0, 1, -2, 1], [0, 0, 3, -2], [0, 0, -1, 1]], dtype=float)
_FACT = np.array([float(factorial(i)) for i in range(_TAYLOR + 4)])
_DIAG = np.arange(1, _L)  # the derivative lanes' diagonal blocks
_CHANNELS = ("a_s", "a_u", "x_s", "x_u", "F_t")


def _mul(X, Y):
    """Lane product ``X Y``: value ``X0 Y0``, derivatives ``dX Y0 + X0 dY``.

    Parameters
    ----------
    X : ndarray, shape (..., 8, r, k)
    Y : ndarray, shape (8, k, c)

    Returns
    -------
    ndarray, shape (..., 8, r, c)
    """
    Z = X @ Y[0]
    Z[..., 1:, :, :] += X[..., :1, :, :] @ Y[1:]
    return Z


class DiscreteMatrices:
    """``(z, pref) -> (m, dm, Ad, B0, B1, C, D)``: the discrete model and its z-derivatives.

    A drop-in for the CasADi function of
    :func:`qcar_id.fit.timedomain._matrices_function`, returning numpy arrays of
    the same shapes: ``xi+ = Ad xi + B0 u_k + B1 u_k+1``, ``y = C xi + D u_k``
    of :func:`qcar_id.fit.symbolic.discretize_sx` at ``th = pref * exp(z)``.

    Parameters
    ----------
    dt : float
        Sample period, s.
    hold : {"hermite", "tustin"}
        Input hold (:data:`qcar_id.fit.symbolic.HOLDS`).
    channels : sequence of str
        Output channels (:data:`qcar_id.fit.symbolic.OUT_ROWS`).
    ac : dict
        ``{"F_t": (b, a, fc)}``: a first-order digital high-pass on that channel
        (one more state), as :func:`~qcar_id.fit.symbolic.discretize_sx`'s
        ``ac_coupling``.
    """

    def __init__(self, dt: float, hold: str, channels, ac=None):
        from .symbolic import HOLDS

        if hold not in HOLDS:
            raise ValueError(f"unknown hold {hold!r}; use {', '.join(HOLDS)}")
        for ch in channels:
            if ch not in _CHANNELS:
                raise ValueError(ch)
        self.dt, self.hold, self.channels = float(dt), hold, tuple(channels)
        self._rows = [OUTPUTS.index(ch) for ch in self.channels]
        self.ac = [(self.channels.index(ch), float(b[0]), float(b[1]), float(a[1]))
                   for ch, (b, a, *_) in (ac or {}).items()]
        dt = self.dt
        if hold == "hermite":
            # E = sum A^k dt^k/k!;  Phi_j = j!/dt^j sum A^k dt^(k+j+1)/(k+j+1)!  (rows 1..4)
            k = np.arange(_TAYLOR)
            W = np.empty((5, _TAYLOR))
            W[0] = dt**k / _FACT[k]
            for j in range(4):
                W[1 + j] = dt ** (k + j + 1) / _FACT[k + j + 1] * (_FACT[j] / dt**j)
            self._W = W
            # the gains' weights of Phi_j B_w and Phi_j B_wdot: columns w and w_dot of G0, G1
            Hw = _H.copy()
            Hwd = np.zeros((4, 4))
            Hwd[:, :3] = _H[:, 1:] * np.arange(1, 4) / dt
            Hw[1::2] *= dt  # the w_dot columns are gain(H[1]) dt and gain(H[3]) dt
            Hwd[1::2] *= dt
            self._Hw, self._Hwd = Hw, Hwd

    def __call__(self, z, pref):
        """The discrete model at ``z``.

        Parameters
        ----------
        z : array_like, shape (7,)
            Log-scaled parameters, ``th = pref * exp(z)`` (dimensionless).
        pref : array_like, shape (7,)
            Reference parameters, SI (kg, N/m, N s/m).

        Returns
        -------
        m : ndarray, shape (nm, 1)
            ``vec(Ad), vec(B0), vec(B1), vec(C), vec(D)`` stacked (column-major vec).
        dm : ndarray, shape (nm, 7)
            ``dm / dz``.
        Ad, B0, B1, C, D : ndarray
            ``(n, n)``, ``(n, 4)``, ``(n, 4)``, ``(ny, n)``, ``(ny, 4)``: states
            ``[x_s, v_s, x_u, v_u]`` (m, m/s) and one per AC-coupled channel (its unit),
            inputs ``[w, w_dot, F_d, F_c]`` (m, m/s, N, N), outputs in m/s^2, m or N.
        """
        th = np.asarray(pref, dtype=float).ravel() * np.exp(np.asarray(z, dtype=float).ravel())
        A, B, C, D = lanes(th)
        C, D = C[:, self._rows], D[:, self._rows]
        if self.hold == "hermite":
            Ad, B0, B1 = self._hermite(A, B)
        else:
            Ad, B0, B1, C, D = self._tustin(A, B, C, D)
        for i, b0, b1, a1 in self.ac:
            Ad, B0, B1, C, D = _high_pass(Ad, B0, B1, C, D, i, b0, b1, a1)
        parts = (Ad, B0, B1, C, D)
        m = np.concatenate([X[0].ravel(order="F") for X in parts])[:, None]
        # row j r + i of the vec of an r x c matrix is its entry (i, j)
        dm = np.concatenate([X[1:].transpose(2, 1, 0).reshape(-1, _NP) for X in parts])
        return (m, dm, *(X[0] for X in parts))

    def _hermite(self, A, B):
        """Lanes of ``Ad, B0, B1`` of the cubic-Hermite hold (``_hermite`` of
        :mod:`qcar_id.fit.symbolic`, the same series)."""
        # the first block row of the powers of [[A, dA_1 .. dA_7], [0, diag(A, .., A)]] is
        # [A^k, d(A^k)/dz_1, ..]; the rows of A^0 .. A^(2^i - 1) times its 2^i-th power give
        # the next 2^i terms: 5 products and 4 squarings for the 24 terms
        M = np.zeros((_L, 4, _L, 4))
        M[0] = A.transpose(1, 0, 2)
        M[_DIAG, :, _DIAG, :] = A[0]
        M = M.reshape(4 * _L, 4 * _L)
        R = np.empty((_TAYLOR * 4, 4 * _L))  # row block k: A^k and its derivatives
        R[:4] = 0.0
        R[:4, :4] = np.eye(4)
        k = 1
        while k < _TAYLOR:
            q = min(k, _TAYLOR - k)
            np.dot(R[:4 * q], M, out=R[4 * k:4 * (k + q)])
            k += q
            if k < _TAYLOR:
                M = M @ M
        S = (self._W @ R.reshape(_TAYLOR, -1)).reshape(5, 4, _L, 4).transpose(0, 2, 1, 3)
        E, Phi = S[0], S[1:]
        Q = _mul(Phi, B)  # (4, 8, 4, 4): Phi_j B, columns w, w_dot, F_d, F_c
        # the w and w_dot columns of G0 (gains of h00, h10 dt) and G1 (h01, h11 dt)
        g = (self._Hw @ Q[..., 0].reshape(4, -1) + self._Hwd @ Q[..., 1].reshape(4, -1))
        g = g.reshape(4, _L, 4)
        G0 = np.empty((_L, 4, 4))
        G1 = np.empty((_L, 4, 4))
        G0[..., 0], G0[..., 1], G0[..., 2:] = g[0], g[1], Q[0, ..., 2:] - Q[1, ..., 2:]
        G1[..., 0], G1[..., 1], G1[..., 2:] = g[2], g[3], Q[1, ..., 2:]
        return E, G0, G1

    def _tustin(self, A, B, C, D):
        """Lanes of the bilinear transform (``discretize_sx``'s ``"tustin"``)."""
        h = self.dt / 2
        # lanes of M^-1, M = I - A dt/2: one solve for the value, d(M^-1) = -M^-1 dM M^-1
        Mi = np.empty((_L, 4, 4))
        Mi[0] = np.linalg.solve(np.eye(4) - h * A[0], np.eye(4))
        Mi[1:] = (Mi[0] @ (h * A[1:])) @ Mi[0]
        R = np.concatenate([h * A, self.dt * B], axis=2)  # [I + A dt/2, B dt]
        R[0, :, :4] += np.eye(4)
        Y = _mul(Mi, R)
        Ad, B0 = Y[..., :4], Y[..., 4:]
        Cn = _mul(C, Mi)
        Dn = D + 0.5 * _mul(C, B0)
        return Ad, B0, np.zeros((_L, 4, 4)), Cn, Dn


_CACHE: dict[tuple, DiscreteMatrices] = {}


def discrete_matrices(dt: float, hold: str, channels, ac=None) -> DiscreteMatrices:
    """The :class:`DiscreteMatrices` of a model, one object per model in this process (so
    the time-domain fit, its kernel's signature and the frequency-domain fit's simulation
    share it).

    Parameters
    ----------
    dt : float
        Sample period, s.
    hold : {"hermite", "tustin"}
        Input hold.
    channels : sequence of str
        Output channels.
    ac : dict, optional
        ``{"F_t": (b, a, fc)}`` for an AC-coupled channel.

    Returns
    -------
    DiscreteMatrices
    """
    key = (float(dt), hold, tuple(channels),
           tuple(sorted((k, tuple(map(float, v[0])), tuple(map(float, v[1])))
                        for k, v in (ac or {}).items())))
    f = _CACHE.get(key)
    if f is None:
        f = _CACHE[key] = DiscreteMatrices(dt, hold, channels, ac)
    return f


def _high_pass(Ad, B0, B1, C, D, i, b0, b1, a1):
    """Lanes of the model with the first-order high-pass ``(b0 + b1 q^-1) / (1 + a1 q^-1)``
    on output ``i``: one more state (``discretize_sx``'s ``ac_coupling``)."""
    n = Ad.shape[1]
    ny = C.shape[1]
    Cf, Df = C[:, i].copy(), D[:, i].copy()
    Ad2 = np.zeros((_L, n + 1, n + 1))
    Ad2[:, :n, :n] = Ad
    Ad2[:, n, :n] = (b1 - a1 * b0) * Cf
    Ad2[0, n, n] = -a1
    B02 = np.concatenate([B0, ((b1 - a1 * b0) * Df)[:, None, :]], axis=1)
    B12 = np.concatenate([B1, np.zeros((_L, 1, 4))], axis=1)
    C2 = np.zeros((_L, ny, n + 1))
    C2[:, :, :n] = C
    C2[:, i, :n] = b0 * Cf
    C2[0, i, n] = 1.0
    D2 = D.copy()
    D2[:, i] = b0 * Df
    return Ad2, B02, B12, C2, D2
