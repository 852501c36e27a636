"""The extended car (:mod:`qcar_id.extended`) simulated from a record's inputs, for validation.

:func:`simulate_record_extended` does for a model with extensions what
:mod:`qcar_id.fit.validate` does for the linear car: it simulates the model
from the record's measured inputs (``w``, ``w_dot``, ``F_d``, ``F_c``) with the
discretisation the fit used (RK4 with ``substeps`` steps per sample, inputs
held as :func:`qcar_id.extended.simulate_extended` holds them), and estimates
only what the fit estimated besides the parameters: the initial state and,
when the fit did, a constant offset per motion channel, by least squares with
the channels weighted by their RMS.  The model is nonlinear in its initial
state, so the least squares is solved by Gauss-Newton on the exact
sensitivity of the simulated outputs to the initial state (CasADi forward
derivatives of the discretised model), from rest.

Delays: an input delay ``tau_CH`` shifts the input samples (the road on its
cubic Hermite spline through ``w`` and ``w_dot``), an output delay delays the
simulated channel (:func:`qcar_id.extended.delay_output`).
"""

from __future__ import annotations

import functools

import numpy as np

from ..errors import RecordError
from ..params import PARAM_NAMES, QuarterCarParams
from ..structure import ModelStructure

__all__ = ["simulate_record_extended"]

_MOTION = ("a_s", "a_u", "x_s", "x_u")
#: Gauss-Newton iterations on the initial state (the sensitivity is nearly constant:
#: the first step lands within round-off for the linear car).
_GN_ITER = 4


class _CaOps:
    @staticmethod
    def tanh(x):
        import casadi as ca

        return ca.tanh(x)

    @staticmethod
    def sqrt(x):
        import casadi as ca

        return ca.sqrt(x)


@functools.lru_cache(maxsize=16)
def _simulator(extensions: tuple[str, ...], names: tuple[str, ...], dt: float, substeps: int,
               channels: tuple[str, ...], N: int):
    """``(x0, U, U1, theta) -> (Y, dY/dx0)``: the record simulated by RK4 (CasADi, SX step)."""
    import casadi as ca

    from ..extended import rhs

    structure = ModelStructure(extensions, {})
    x = ca.SX.sym("x", 4)
    uk = ca.SX.sym("uk", 4)
    u1 = ca.SX.sym("u1", 4)
    th_v = ca.SX.sym("th", len(names))
    th = {n: th_v[i] for i, n in enumerate(names)}

    def u_at(t):  # the simulator's input hold at t in [0, 1] of the sample
        t2, t3 = t * t, t * t * t
        h = (2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2)
        g = (6 * t2 - 6 * t, 3 * t2 - 4 * t + 1, -6 * t2 + 6 * t, 3 * t2 - 2 * t)
        w = h[0] * uk[0] + h[1] * dt * uk[1] + h[2] * u1[0] + h[3] * dt * u1[1]
        wd = (g[0] * uk[0] + g[1] * dt * uk[1] + g[2] * u1[0] + g[3] * dt * u1[1]) / dt
        return (w, wd, uk[2] * (1 - t) + u1[2] * t, uk[3] * (1 - t) + u1[3] * t)

    def f(xx, uu):
        return ca.vertcat(*rhs(tuple(xx[i] for i in range(4)), uu, th, structure, _CaOps)[0])

    d0, Ft, _ = rhs(tuple(x[i] for i in range(4)), tuple(uk[i] for i in range(4)), th, structure, _CaOps)
    outs = {"a_s": d0[1], "a_u": d0[3], "x_s": x[0], "x_u": x[2], "F_t": Ft}
    h = dt / substeps
    xx = x
    for j in range(substeps):
        ua, um, ub = u_at(j / substeps), u_at((j + 0.5) / substeps), u_at((j + 1) / substeps)
        k1 = f(xx, ua)
        k2 = f(xx + 0.5 * h * k1, um)
        k3 = f(xx + 0.5 * h * k2, um)
        k4 = f(xx + h * k3, ub)
        xx = xx + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("qcar_ext_vstep", [x, uk, u1, th_v],
                       [xx, ca.vertcat(*[outs[c] for c in channels])])
    F = step.mapaccum(N)
    X0 = ca.MX.sym("x0", 4)
    U = ca.MX.sym("U", 4, N)
    U1 = ca.MX.sym("U1", 4, N)
    TH = ca.MX.sym("TH", len(names))
    _, Y = F(X0, U, U1, TH)
    Yv = ca.vec(Y.T)  # column-major of (N, ny): channel after channel
    return ca.Function("qcar_ext_vsim", [X0, U, U1, TH], [Yv, ca.jacobian(Yv, X0)])


def _delayed_inputs(u: np.ndarray, structure: ModelStructure, dt: float) -> np.ndarray:
    """The input samples with the structure's input delays applied."""
    from ..extended import _inputs_at_plain

    out = u.copy()
    k = np.arange(u.shape[0], dtype=float)
    for ch, cols in (("w", (0, 1)), ("F_d", (2,)), ("F_c", (3,))):
        tau = structure.values.get(f"tau_{ch}", 0.0)
        if ch in structure.delays and tau > 0:
            shifted = _inputs_at_plain(u, k - tau / dt, dt)
            for c in cols:
                out[:, c] = shifted[:, c]
    return out


def simulate_record_extended(rec, p: QuarterCarParams, structure: ModelStructure, channels, *,
                             offsets: bool, substeps: int = 4):
    """Outputs of the extended car from ``rec``'s inputs, initial state (and offsets) fitted.

    Parameters
    ----------
    rec : Record
        Needs ``w`` (m) and ``channels``; ``w_dot`` is derived when absent, a recorded
        ``F_d``/``F_c`` (N) is an input.
    p : QuarterCarParams
        The linear part, SI.
    structure : ModelStructure
        Extensions and their values, SI.
    channels : sequence of str
        Channels to simulate (``a_s``, ``a_u``, ``x_s``, ``x_u``, ``F_t``).
    offsets : bool
        Estimate a constant offset per motion channel.
    substeps : int
        RK4 steps per sample (the fit's).

    Returns
    -------
    u : ndarray, shape (N, 4)
        The inputs (SI).
    y, ym : ndarray, shape (N, ny)
        Measured and simulated channels (SI).
    offsets : dict of str to float
        Estimated offsets by channel (channel unit).
    notes : list of str

    Raises
    ------
    RecordError
        A record without ``w`` or a channel, an AC-coupled ``F_t`` among the channels.
    """
    from ..extended import delay_output
    from .core import prepare_inputs
    from .options import FitOptions

    chans = tuple(channels)
    u, y, scale, ac, notes = prepare_inputs(rec, FitOptions(channels=chans))
    if ac:
        raise RecordError(f"{rec.label}: F_t is AC-coupled; a model with extensions cannot be "
                          "validated on it yet (leave F_t out of --channels)")
    N = u.shape[0]
    dt = 1.0 / rec.sample_rate_hz
    names = PARAM_NAMES + structure.param_names()
    th = np.array([*p.as_array(), *(structure.values[n] for n in structure.param_names())])
    ud = _delayed_inputs(u, structure, dt)
    u1 = np.vstack([ud[1:], ud[-1:]])
    sim = _simulator(structure.extensions, names, dt, int(substeps), chans, N)
    off_ch = [c for c in chans if c in _MOTION] if offsets else []
    rms_u = np.sqrt(np.mean(u**2, axis=0))
    xsc = np.array([rms_u[0], rms_u[1], rms_u[0], rms_u[1]])
    xsc[xsc <= 0] = 1.0
    wv = np.repeat(1.0 / scale, N)
    target = y.ravel(order="F")
    Off = np.zeros((N * len(chans), len(off_ch)))
    for i, c in enumerate(off_ch):
        j = chans.index(c)
        Off[j * N:(j + 1) * N, i] = 1.0
    x0 = np.zeros(4)
    coef_off = np.zeros(len(off_ch))

    def outputs(x):
        Yv, J = sim(x, ud.T, u1.T, th)
        Yv, J = np.asarray(Yv).ravel(), np.asarray(J)
        for ch in structure.delays:  # output delays, as the simulator applies them
            tau = structure.values.get(f"tau_{ch}", 0.0)
            if ch in chans and tau > 0:
                j = chans.index(ch)
                Yv[j * N:(j + 1) * N] = delay_output(Yv[j * N:(j + 1) * N], tau / dt)
                J[j * N:(j + 1) * N] = np.column_stack(
                    [delay_output(J[j * N:(j + 1) * N, i], tau / dt) for i in range(4)])
        return Yv, J

    for _ in range(_GN_ITER):
        Yv, J = outputs(x0)
        A = np.column_stack([J * xsc[None, :], Off])
        r = target - Yv - Off @ coef_off
        step, *_ = np.linalg.lstsq(A * wv[:, None], r * wv, rcond=None)
        x0 = x0 + xsc * step[:4]
        coef_off = coef_off + step[4:]
        if np.max(np.abs(step[:4])) < 1e-10:
            break
    Yv, _ = outputs(x0)
    ym = (Yv + Off @ coef_off).reshape(N, -1, order="F")
    return u, y, ym, dict(zip(off_ch, (float(v) for v in coef_off), strict=True)), notes
