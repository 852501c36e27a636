"""The linear quarter-car model: state space, transfer functions, discretisation.

Equations of motion (thesis Eq. 3.1-3.2, NOTES.md)::

    m_s x_s'' = -(b_s + b_sf) x_s' - k_s x_s + b_s x_u' + k_s x_u + F_d + F_c
    m_u x_u'' = -(b_s + b_u) x_u' - (k_s + k_u) x_u + b_s x_s' + k_s x_s
                - F_c + b_u w' + k_u w

Two state-space forms are provided:

* :func:`appendix_matrices` -- the thesis's appendix exactly: state
  ``[x_s, x_s', x_u, x_u', w]``, control ``F_c``, disturbances ``[F_d, w']``
  (``w`` is a state driven by ``w'``), nine outputs.
* :func:`state_space` -- the same plant with ``w`` and ``w'`` both as inputs
  (state ``[x_s, x_s', x_u, x_u']``, inputs ``[w, w_dot, F_d, F_c]``), the
  form used to simulate a record from its measured ``w`` and ``w_dot``.

Units are SI throughout: m, m/s, m/s^2, N, s; frequencies in Hz unless a name
says ``rad``.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import factorial
from typing import TYPE_CHECKING

import numpy as np

from ..errors import UsageError
from ..params import QuarterCarParams

if TYPE_CHECKING:
    import scipy.signal

__all__ = [
    "INPUTS",
    "OUTPUTS",
    "STATES",
    "AppendixMatrices",
    "DiscreteModel",
    "Mode",
    "appendix_matrices",
    "discretize",
    "frequency_response",
    "lti",
    "modes",
    "simulate",
    "ss_frequency_response",
    "state_space",
    "to_control",
    "transfer_function",
]

#: Outputs of the model, in the appendix's order (``v_s = x_s'``, ``v_u = x_u'``).
OUTPUTS: tuple[str, ...] = ("a_s", "a_u", "x_s", "v_s", "x_u", "v_u", "w", "F_t", "F_s")
#: Inputs of the two-port form :func:`state_space`.
INPUTS: tuple[str, ...] = ("w", "w_dot", "F_d", "F_c")
#: States of the two-port form.
STATES: tuple[str, ...] = ("x_s", "v_s", "x_u", "v_u")
#: SI unit of each output and input.
UNITS: dict[str, str] = {
    "a_s": "m/s^2",
    "a_u": "m/s^2",
    "x_s": "m",
    "v_s": "m/s",
    "x_u": "m",
    "v_u": "m/s",
    "w": "m",
    "w_dot": "m/s",
    "F_t": "N",
    "F_s": "N",
    "F_d": "N",
    "F_c": "N",
}


@dataclass(frozen=True)
class AppendixMatrices:
    """The appendix's matrices: ``x' = A x + B F_c + F [F_d, w']``,
    ``y = C x + D F_c + E [F_d, w']`` with ``x = [x_s, x_s', x_u, x_u', w]``."""

    A: np.ndarray
    B: np.ndarray
    F: np.ndarray
    C: np.ndarray
    D: np.ndarray
    E: np.ndarray


def appendix_matrices(p: QuarterCarParams) -> AppendixMatrices:
    """State-space matrices exactly as in the thesis's appendix.

    The misprints listed in NOTES.md are corrected: the state is
    ``[x_s, x_s', x_u, x_u', w]`` and ``D`` has nine rows.

    Parameters
    ----------
    p : QuarterCarParams

    Returns
    -------
    AppendixMatrices
        ``A`` (5x5), ``B`` (5x1), ``F`` (5x2), ``C`` (9x5), ``D`` (9x1), ``E`` (9x2).
    """
    # the two-port form with the road displacement w moved from the inputs into the state
    A4, B4, C4, D4 = state_space(p)
    A = np.zeros((5, 5))
    A[:4, :4], A[:4, 4] = A4, B4[:, 0]
    B = np.zeros((5, 1))
    B[:4, 0] = B4[:, 3]
    F = np.zeros((5, 2))
    F[:4, 0], F[:4, 1], F[4, 1] = B4[:, 2], B4[:, 1], 1.0
    C = np.column_stack([C4, D4[:, 0]])
    D = D4[:, 3:4].copy()
    E = np.column_stack([D4[:, 2], D4[:, 1]])
    return AppendixMatrices(A, B, F, C, D, E)


def state_space(p: QuarterCarParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Continuous two-port state space with ``w`` and ``w'`` as separate inputs.

    Parameters
    ----------
    p : QuarterCarParams

    Returns
    -------
    A, B, C, D : ndarray
        ``A`` 4x4 on state :data:`STATES`; ``B`` 4x4 and ``D`` 9x4 on inputs
        :data:`INPUTS` (``w`` m, ``w_dot`` m/s, ``F_d`` N, ``F_c`` N);
        ``C`` 9x4 for outputs :data:`OUTPUTS`.

    Notes
    -----
    The matrices of the one definition of the car,
    :func:`qcar_id.model.equations.matrices`.
    """
    from .equations import matrices

    A, B, C, D = (np.array(X, dtype=float) for X in matrices(p.as_array()))
    return A, B, C, D


def _check_names(output: str, input: str) -> None:
    if output not in OUTPUTS:
        raise UsageError(f"unknown output {output!r}; known: {', '.join(OUTPUTS)}")
    if input not in INPUTS:
        raise UsageError(f"unknown input {input!r}; known: {', '.join(INPUTS)}")


def lti(
    p: QuarterCarParams, outputs: tuple[str, ...] | list[str] = OUTPUTS
) -> scipy.signal.StateSpace:
    """The two-port model as a :class:`scipy.signal.StateSpace` (continuous).

    Parameters
    ----------
    p : QuarterCarParams
    outputs : sequence of str
        Output names from :data:`OUTPUTS` to keep, in order.
    """
    from scipy import signal  # here: a fit or a check never pays for importing scipy.signal

    A, B, C, D = state_space(p)
    idx = [OUTPUTS.index(o) for o in outputs]
    return signal.StateSpace(A, B, C[idx], D[idx])


def _trim(c: np.ndarray) -> np.ndarray:
    """``numpy.polynomial.polyutils.trimseq``: no trailing zero coefficients (one kept)."""
    n = c.size
    while n > 1 and c[n - 1] == 0:
        n -= 1
    return c[:n]


class _P:
    """The arithmetic of :class:`numpy.polynomial.Polynomial` that :func:`transfer_function`
    uses (``+``, ``-``, ``*`` with polynomials and scalars, integer powers, ``.coef``): the
    same operations in the same order as numpy's, so the same numbers to the last bit, without
    importing :mod:`numpy.polynomial` (13-16 ms of every ``qcar-id fit`` process, whose data
    checks call :func:`frequency_response`)."""

    __slots__ = ("coef",)
    __array_ufunc__ = None  # numpy scalars defer to __rmul__ etc., as with Polynomial

    def __init__(self, coef):
        self.coef = np.array(coef, dtype=float, ndmin=1)

    @staticmethod
    def _c(x) -> np.ndarray:  # polyutils.as_series: a trimmed float64 copy
        return _trim(np.array(x.coef if isinstance(x, _P) else x, dtype=float, ndmin=1)).copy()

    @staticmethod
    def _add(c1, c2):
        c1, c2 = _P._c(c1), _P._c(c2)
        if c1.size > c2.size:
            c1[:c2.size] += c2
            return _P(_trim(c1))
        c2[:c1.size] += c1
        return _P(_trim(c2))

    @staticmethod
    def _sub(c1, c2):
        c1, c2 = _P._c(c1), _P._c(c2)
        if c1.size > c2.size:
            c1[:c2.size] -= c2
            return _P(_trim(c1))
        c2 = -c2
        c2[:c1.size] += c1
        return _P(_trim(c2))

    def __add__(self, other):
        return _P._add(self, other)

    def __radd__(self, other):
        return _P._add(other, self)

    def __sub__(self, other):
        return _P._sub(self, other)

    def __rsub__(self, other):
        return _P._sub(other, self)

    def __mul__(self, other):
        return _P(_trim(np.convolve(_P._c(self), _P._c(other))))

    def __rmul__(self, other):
        return _P(_trim(np.convolve(_P._c(other), _P._c(self))))

    def __pow__(self, k: int):
        c = _P._c(self)
        if k == 0:
            return _P([1.0])
        prd = c
        for _ in range(2, int(k) + 1):
            prd = np.convolve(prd, c)
        return _P(prd)


def transfer_function(p: QuarterCarParams, output: str, input: str) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form transfer function of Eq. 3.9-3.11 (with Eq. 3.7 corrected).

    Parameters
    ----------
    p : QuarterCarParams
    output : str
        One of :data:`OUTPUTS`.
    input : str
        ``"w"`` -- road displacement, with ``w' = s w`` (the physical input);
        ``"w_dot"`` -- road velocity as the input (``w = w'/s``, Eq. 3.11);
        ``"F_d"`` or ``"F_c"`` (N).

    Returns
    -------
    num, den : ndarray
        Polynomial coefficients in ``s``, highest power first (scipy.signal
        convention).  ``a_u`` from ``w`` is improper (numerator of order 5
        over 4), as the thesis notes.
    """
    _check_names(output, input)
    ms, mu, ks, ku, bs, bu, bsf = p.as_array()
    s = _P([0.0, 1.0])
    Zs = _P([ks, bs])
    Zu = _P([ku, bu])
    Ds = _P([ks, bs + bsf, ms])  # m_s s^2 + b_sf s + Z_s (Eq. 3.7 corrected)
    Du = mu * s**2 + Zu
    Delta = Ds * (Du + Zs) - Zs * Zs
    one, zero = _P([1.0]), _P([0.0])
    src = "w" if input == "w_dot" else input
    # numerators over Delta of x_s and x_u (Eq. 3.9)
    n_xs = {"F_c": Du, "F_d": Du + Zs, "w": Zs * Zu}[src]
    n_xu = {"F_c": Zs - Ds, "F_d": Zs, "w": Ds * Zu}[src]
    nums = {
        "x_s": n_xs,
        "v_s": s * n_xs,
        "a_s": s**2 * n_xs,
        "x_u": n_xu,
        "v_u": s * n_xu,
        "a_u": s**2 * n_xu,
        "F_s": Zs * (n_xu - n_xs),
        # for w: Zu (Delta - Ds Zu) written so its constant term cancels exactly
        # (F_t/w has a zero at s = 0; F_t/w_dot -> b_sf at DC)
        "F_t": Zu * (Ds * (mu * s**2 + Zs) - Zs * Zs) if src == "w" else Zu * (zero - n_xu),
        "w": Delta if src == "w" else zero,
    }
    num, den = nums[output], Delta * one
    if input == "w_dot":  # divide by s, cancelling an exact factor of s
        c = num.coef
        if len(c) > 1 and c[0] == 0.0:
            num = _P(c[1:])
        else:
            den = den * s
    num_c = num.coef[::-1].copy()
    den_c = den.coef[::-1].copy()
    num_c = np.trim_zeros(num_c, "f")
    return (num_c if num_c.size else np.zeros(1)), den_c


def frequency_response(
    p: QuarterCarParams, f_hz, output: str = "a_s", input: str = "w"
) -> np.ndarray:
    """Complex frequency response of ``output`` to ``input`` at ``f_hz``.

    Parameters
    ----------
    p : QuarterCarParams
    f_hz : array_like
        Frequencies, Hz.
    output, input : str
        As in :func:`transfer_function`.

    Returns
    -------
    ndarray of complex
        Output per unit input, SI units (e.g. (m/s^2)/m for ``a_s`` from ``w``).

    Examples
    --------
    >>> p = QuarterCarParams.preset("thesis")
    >>> float(frequency_response(p, [0.0], "F_t", "F_d")[0].real)  # static: all of F_d reaches the tire
    -1.0

    (``F_t`` is positive in compression and ``F_d`` upward, so an upward
    ``F_d`` unloads the tire.)
    """
    num, den = transfer_function(p, output, input)
    s = 2j * np.pi * np.asarray(f_hz, dtype=float)
    return np.polyval(num, s) / np.polyval(den, s)


def ss_frequency_response(A, B, C, D, s) -> np.ndarray:
    """``C (sI - A)^-1 B + D`` at each complex ``s``; shape ``(len(s), ny, nu)``."""
    s = np.atleast_1d(np.asarray(s, dtype=complex))
    n = A.shape[0]
    eye = np.eye(n)
    out = np.empty((s.size, C.shape[0], B.shape[1]), dtype=complex)
    for i, si in enumerate(s):
        out[i] = C @ np.linalg.solve(si * eye - A, B) + D
    return out


@dataclass(frozen=True)
class Mode:
    """A vibration mode of the model."""

    frequency_hz: float
    """Undamped natural frequency ``|lambda| / 2 pi``, Hz."""
    zeta: float
    """Damping ratio ``-Re(lambda) / |lambda|`` (1 for a real pole)."""
    name: str
    """``"sprung"`` (body bounce) or ``"unsprung"`` (wheel hop)."""


def modes(p: QuarterCarParams) -> list[Mode]:
    """Natural frequencies and damping ratios of the two modes.

    The mode whose eigenvector moves the sprung mass more is ``"sprung"``.
    With Table 4-2 they are about 4.2 Hz (zeta 0.39) and 22.6 Hz (zeta 0.66).
    """
    A = state_space(p)[0]
    lam, vec = np.linalg.eig(A)
    out: list[Mode] = []
    for i in np.argsort(np.abs(lam)):
        li = lam[i]
        if li.imag < 0:
            continue
        wn = abs(li)
        share_s = abs(vec[0, i]) / (abs(vec[0, i]) + abs(vec[2, i]))
        out.append(Mode(wn / (2 * np.pi), -li.real / wn, "sprung" if share_s > 0.5 else "unsprung"))
    return out


@dataclass(frozen=True)
class DiscreteModel:
    """A discretised two-port model in standard form.

    ``xi[k+1] = Ad xi[k] + Bd u[k]``, ``y[k] = Cd xi[k] + Dd u[k]`` with
    ``u = [w, w_dot, F_d, F_c]`` and ``y`` the :data:`OUTPUTS`.  For the
    bilinear and the hold-based methods ``xi`` is a transformed state (equal
    to the physical state when the inputs are zero).
    """

    Ad: np.ndarray
    Bd: np.ndarray
    Cd: np.ndarray
    Dd: np.ndarray
    dt: float
    """Sample period, s."""
    method: str
    D: np.ndarray | None = None
    """Continuous feed-through ``D`` (9x4), to find the state of a car at rest."""

    def rest_state(self, u0) -> np.ndarray:
        """Transformed state ``xi[0]`` of a car at rest when the inputs are ``u0``.

        At rest the physical state is zero, so the outputs are ``D u0``; rows
        2-5 of ``Cd`` (the states ``x_s v_s x_u v_u``) are invertible for every
        method, which fixes ``xi[0]``.  (The hold and bilinear methods use a
        state that differs from the physical one by a multiple of ``u``.)
        """
        u0 = np.asarray(u0, dtype=float)
        if self.D is None:
            return np.zeros(self.Ad.shape[0])
        rows = slice(2, 6)
        return np.linalg.solve(self.Cd[rows], (self.D[rows] - self.Dd[rows]) @ u0)


def _hermite_discretize(A, B, dt):
    """Exact discretisation for an input held as a cubic Hermite spline.

    ``w`` between samples is the cubic Hermite spline through ``w[k]``,
    ``w_dot[k]``, ``w[k+1]``, ``w_dot[k+1]``; the model's ``w'`` input is the
    derivative of that same spline, so ``w`` and ``w'`` stay consistent.
    ``F_d`` and ``F_c`` are held first-order (linear).  Returns ``Ad, G0, G1``
    of ``x[k+1] = Ad x[k] + G0 u[k] + G1 u[k+1]``.
    """
    n = A.shape[0]
    # Van Loan: expm of [A I 0 0; 0 0 I 0; 0 0 0 I; 0 0 0 0] dt gives
    # block (0, j+1) = int_0^dt e^{A(dt-tau)} tau^j / j! dtau.
    M = np.zeros((5 * n, 5 * n))
    M[:n, :n] = A * dt
    for j in range(4):
        M[j * n : (j + 1) * n, (j + 1) * n : (j + 2) * n] = np.eye(n) * dt
    from scipy import linalg

    E = linalg.expm(M)
    Ad = E[:n, :n]
    # Phi_j = int e^{A(dt-tau)} (tau/dt)^j dtau
    Phi = [E[:n, (j + 1) * n : (j + 2) * n] * factorial(j) / dt**j for j in range(4)]
    # theta-polynomial coefficients of the Hermite basis h00, h10, h01, h11
    H = np.array([[1, 0, -3, 2], [0, 1, -2, 1], [0, 0, 3, -2], [0, 0, -1, 1]], dtype=float)
    Bw, Bwd, Bf = B[:, 0], B[:, 1], B[:, 2:]

    def gain(coef):  # response to w(theta) = sum coef_j theta^j and its derivative
        g = np.zeros(n)
        for j in range(4):
            g += Phi[j] @ Bw * coef[j]
            if j < 3:
                g += Phi[j] @ Bwd * (j + 1) * coef[j + 1] / dt
        return g

    G0 = np.zeros((n, 4))
    G1 = np.zeros((n, 4))
    G0[:, 0] = gain(H[0])
    G0[:, 1] = gain(H[1]) * dt
    G1[:, 0] = gain(H[2])
    G1[:, 1] = gain(H[3]) * dt
    # first-order hold for forces: F(theta) = F0 (1 - theta) + F1 theta
    G0[:, 2:] = (Phi[0] - Phi[1]) @ Bf
    G1[:, 2:] = Phi[1] @ Bf
    return Ad, G0, G1


def discretize(
    p: QuarterCarParams,
    *,
    fs: float,
    method: str = "hermite",
    prewarp_hz: float | None = None,
) -> DiscreteModel:
    """Discretise the two-port model at sample rate ``fs``.

    Parameters
    ----------
    p : QuarterCarParams
    fs : float
        Sample rate, Hz.
    method : {"hermite", "tustin", "zoh", "foh"}
        ``"hermite"``: exact for ``w`` following the cubic Hermite spline of
        its samples and ``w_dot`` (most accurate for rig records, which
        measure both).  ``"tustin"``: bilinear transform, as the thesis's
        real-time estimator (``scipy.signal.cont2discrete(method="bilinear")``).
        ``"zoh"``/``"foh"``: exact for piecewise-constant / piecewise-linear
        inputs (each input held on its own, so ``w`` and ``w'`` need not agree).
    prewarp_hz : float, optional
        Tustin only: frequency (Hz) at which the bilinear map is made exact.

    Returns
    -------
    DiscreteModel
    """
    if not (fs > 0 and np.isfinite(fs)):
        raise UsageError(f"sample rate fs must be positive and finite, got {fs!r} Hz")
    from scipy import signal

    dt = 1.0 / fs
    A, B, C, D = state_space(p)
    if method == "hermite":
        Ad, G0, G1 = _hermite_discretize(A, B, dt)
        # xi = x - G1 u puts x[k+1] = Ad x + G0 u[k] + G1 u[k+1] in standard form
        return DiscreteModel(Ad, Ad @ G1 + G0, C, D + C @ G1, dt, method, D)
    if method == "tustin":
        dt_eff = dt
        if prewarp_hz is not None:
            w0 = 2 * np.pi * prewarp_hz
            if not (0 < w0 * dt < np.pi):
                raise UsageError(f"prewarp frequency must lie in (0, fs/2) = (0, {fs / 2:g}) Hz, got {prewarp_hz!r}")
            dt_eff = 2 * np.tan(w0 * dt / 2) / w0
        Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), dt_eff, method="bilinear")
        return DiscreteModel(Ad, Bd, Cd, Dd, dt, method, D)
    if method in ("zoh", "foh"):
        Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), dt, method=method)
        return DiscreteModel(Ad, Bd, Cd, Dd, dt, method, D)
    raise UsageError(f"unknown discretisation method {method!r}; use hermite, tustin, zoh or foh")


def _dss_run(Ad, Bd, Cd, Dd, u, x0=None):
    """Run a discrete state space over inputs ``u`` (N x nu); returns y (N x ny)."""
    n = Ad.shape[0]
    Bu = u @ Bd.T
    X = np.empty((u.shape[0], n))
    x = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float)
    for k in range(u.shape[0]):
        X[k] = x
        x = Ad @ x + Bu[k]
    return X @ Cd.T + u @ Dd.T


def simulate(
    p: QuarterCarParams,
    *,
    fs: float,
    w,
    w_dot,
    F_d=None,
    F_c=None,
    method: str = "hermite",
) -> dict[str, np.ndarray]:
    """Simulate the model from rest with measured inputs.

    Parameters
    ----------
    p : QuarterCarParams
    fs : float
        Sample rate of the inputs, Hz.
    w : array_like
        Road (wheel-pan) displacement, m.
    w_dot : array_like
        Its rate, m/s (must be the derivative of ``w``; see
        :func:`qcar_id.excitation.derivative` when a record lacks it).
    F_d, F_c : array_like, optional
        Disturbance and control force on the sprung mass, N (default zero).
    method : str
        Discretisation, see :func:`discretize` (default ``"hermite"``).

    Returns
    -------
    dict of str to ndarray
        Every output of :data:`OUTPUTS`, SI units, same length as ``w``.
    """
    w = np.asarray(w, dtype=float)
    n = w.size
    cols = [w, np.asarray(w_dot, dtype=float)]
    for f in (F_d, F_c):
        cols.append(np.zeros(n) if f is None else np.asarray(f, dtype=float))
    if any(c.shape != (n,) for c in cols):
        raise UsageError("inputs w, w_dot, F_d, F_c must be 1-D arrays of one length")
    dm = discretize(p, fs=fs, method=method)
    u = np.column_stack(cols)
    # start at rest: physical state zero (the transformed state is not, when u[0] != 0)
    y = _dss_run(dm.Ad, dm.Bd, dm.Cd, dm.Dd, u, dm.rest_state(u[0]))
    return {name: y[:, i].copy() for i, name in enumerate(OUTPUTS)}



def to_control(p: QuarterCarParams, fs: float | None = None):
    """The two-port model as a python-control ``StateSpace`` with named signals.

    python-control is a test dependency only: imported here, a clean
    :class:`~qcar_id.errors.UsageError` when it is missing.  (``qcar-id export
    --to control`` writes a file that rebuilds it; :func:`qcar_id.export.to_control`
    also takes a fit file.)

    Parameters
    ----------
    p : QuarterCarParams
    fs : float, optional
        Sample rate, Hz: the discrete system (zero-order hold on every input,
        MATLAB's ``c2d`` default; ``dt = 1/fs``); ``None``: continuous.

    Returns
    -------
    control.StateSpace
        Inputs :data:`INPUTS` (``w`` m, ``w_dot`` m/s, ``F_d`` N, ``F_c`` N),
        outputs :data:`OUTPUTS`, states :data:`STATES`, named ``quarter_car``.

    Raises
    ------
    UsageError
        python-control is not installed, or a bad ``fs`` (exit 2).
    """
    try:
        import control
    except ImportError:
        raise UsageError("python-control is not installed (pip install control): "
                         "to_control returns one of its StateSpace objects") from None
    A, B, C, D = state_space(p)
    names = dict(inputs=list(INPUTS), outputs=list(OUTPUTS), states=list(STATES),
                 name="quarter_car")
    if fs is None:
        return control.ss(A, B, C, D, **names)
    if not (isinstance(fs, (int, float)) and np.isfinite(fs) and fs > 0):
        raise UsageError(f"sample rate fs must be positive and finite, got {fs!r} Hz")
    from scipy import signal

    Ad, Bd, Cd, Dd, dt = signal.cont2discrete((A, B, C, D), 1.0 / fs, method="zoh")
    return control.ss(Ad, Bd, Cd, Dd, dt, **names)
