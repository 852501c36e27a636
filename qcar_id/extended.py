"""The extended (nonlinear) quarter car: equations of motion and a fixed-step RK4 simulator.

Equations of motion, with ``d = x_u - x_s`` (suspension compression) and
``e = w - x_u`` (tire compression), all forces in N::

    F_s = k_s d + k3_s d^3 + b(d') d'                 suspension (spring + damper)
    F_t = k_u e + k3_u e^3 + b_u e'                   dynamic tire force
    m_s x_s'' = F_s - b_sf x_s' + F_d + F_c - Ff_s T(x_s') + Ff_su T(d')
    m_u x_u'' = -F_s + F_t' - F_c - Ff_u T(x_u') - Ff_su T(d')

with ``T(v) = tanh(v / v_eps)`` (smooth Coulomb friction), ``b(d') = b_s``
(or, with ``damper=asymmetric``, ``b_s`` in compression ``d' > 0`` and
``b_sr`` in rebound, blended by ``(1 + T(d')) / 2``) and ``F_t' = F_t``, or
with ``contact=unilateral`` ``F_t' = max_eps(F_static + F_t, 0) - F_static``
(the tire cannot pull; ``max_eps`` a smooth maximum of width ``1e-4 F_static``).
Without extensions these are the linear equations of :mod:`qcar_id.model`.

More extensions (:mod:`qcar_id.structure`): ``stribeck=PLACE`` makes the friction
level at ``PLACE`` ``Ff + Fst exp(-(v / vst)^2)``; ``freeplay=suspension`` (``tire``)
replaces ``d`` (``e``) in the linear spring term by the smoothed dead zone
``D(d) = d - (sqrt((d + g)^2 + eps^2) - sqrt((d - g)^2 + eps^2)) / 2`` of half-width
``g = gap_s`` (``gap_u``), ``eps =`` :data:`FREEPLAY_EPS` (``D = d`` at ``g = 0``);
``inerter`` adds the force ``b_in (x_u'' - x_s'')`` on the sprung mass and its opposite
on the unsprung one, so the accelerations solve the 2 x 2 system
``[[m_s + b_in, -b_in], [-b_in, m_u + b_in]] [x_s'', x_u''] = [f_s, f_u]``;
``actuator=lag`` acts on the input: the force ``F_c`` in ``u`` is then the applied
force ``F_a`` of :func:`qcar_id.actuator.lag_stage_values`.  ``hysteresis=PLACE`` adds a
state per place (after ``x_s v_s x_u v_u``, in the order sprung, unsprung, suspension):
the Dahl bristle ``z`` with ``z' = (v - v T(v) z) / xh`` (``v T(v)`` the smooth ``|v|``) and
the force ``Fh z`` where the friction of ``PLACE`` acts (``v`` its velocity); ``z = 0`` at
the start of a record (:attr:`~qcar_id.structure.ModelStructure.n_states` states in all).

:func:`rhs` is written once for numbers (``math``) and CasADi expressions,
and :func:`step_function` builds from it the CasADi function of one sample's RK4
step, which the simulator here runs over a record (``mapaccum`` in chunks of
:data:`CHUNK` samples, 0.2 s of CPU for 10 s at 1 kHz, bit for bit the former numpy
loop) and the fit (:mod:`qcar_id.fit.nonlinear`) differentiates: one model.  The integrator is the classical fourth-order Runge-Kutta method with
``substeps`` equal steps per sample; inputs between samples are held as the
linear simulator holds them: ``w`` the cubic Hermite spline through the
samples of ``w`` and ``w_dot`` (and ``w_dot`` its derivative), ``F_d`` and
``F_c`` linear between samples.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from .errors import UsageError
from .model import OUTPUTS
from .params import QuarterCarParams
from .structure import ModelStructure

__all__ = ["SUBSTEPS", "delay_output", "rhs", "run_steps", "simulate_extended", "step_function"]

#: Default RK4 steps per sample (local error ~ (|lambda| dt / 4)^5 / 120: ~1e-9 at 1 kHz).
SUBSTEPS = 4
#: Width of the smooth maximum of the unilateral contact, as a fraction of the static load.
CONTACT_EPS = 1e-4
#: Corner width of the smoothed free-play dead zone, m.
FREEPLAY_EPS = 1e-5


def _exp_neg(z, ops):
    """``exp(-z)`` from ``ops.tanh`` alone (any number type with a tanh)."""
    t = ops.tanh(0.5 * z)
    return (1 - t) / (1 + t)


def dead_zone(d, gap, ops=None):
    """Smoothed dead zone of half-width ``gap`` (m): ``d - clip(d, -gap, gap)`` with corners
    rounded over :data:`FREEPLAY_EPS`; exactly ``d`` at ``gap = 0``."""
    sq = (ops or _MathOps).sqrt
    e2 = FREEPLAY_EPS * FREEPLAY_EPS
    return d - 0.5 * (sq((d + gap) * (d + gap) + e2) - sq((d - gap) * (d - gap) + e2))


class _MathOps:
    tanh = staticmethod(math.tanh)
    sqrt = staticmethod(math.sqrt)


@functools.lru_cache(maxsize=64)
def _flags(extensions: tuple[str, ...]) -> tuple[bool, ...]:
    return ("friction=sprung" in extensions, "friction=unsprung" in extensions,
            "friction=suspension" in extensions, "damper=asymmetric" in extensions,
            "spring=cubic" in extensions, "contact=unilateral" in extensions)


@functools.lru_cache(maxsize=64)
def _flags2(extensions: tuple[str, ...]) -> tuple[bool, ...]:
    return ("stribeck=sprung" in extensions, "stribeck=unsprung" in extensions,
            "stribeck=suspension" in extensions, "inerter=on" in extensions,
            "freeplay=suspension" in extensions, "freeplay=tire" in extensions)


@functools.lru_cache(maxsize=64)
def _hyst(extensions: tuple[str, ...]) -> tuple[str, ...]:
    """Parameter suffixes of the Dahl states, in state order."""
    return tuple({"sprung": "s", "unsprung": "u", "suspension": "su"}[e.split("=")[1]]
                 for e in extensions if e.startswith("hysteresis="))


def rhs(x, u, th: dict, structure: ModelStructure, ops=_MathOps):
    """State derivative and force outputs of the extended car.

    Parameters
    ----------
    x : sequence of ``structure.n_states``
        ``x_s`` (m), ``v_s`` (m/s), ``x_u`` (m), ``v_u`` (m/s), then the Dahl states ``z_*``
        (1) of ``structure.hystereses``; numbers or CasADi expressions.
    u : sequence of 4
        ``w`` (m), ``w_dot`` (m/s), ``F_d``, ``F_c`` (N).
    th : dict
        Every parameter by name: the seven linear ones and the structure's (SI).
    structure : ModelStructure
        Which extensions are on (values are read from ``th``).
    ops : object
        ``tanh`` and ``sqrt`` for the number type (``math`` or ``casadi``).

    Returns
    -------
    xdot : tuple of ``structure.n_states``
        ``v_s, a_s, v_u, a_u`` (m/s, m/s^2), then the ``z_*'`` (1/s).
    F_t, F_s : number or expression
        Dynamic tire force (compression +) and suspension force on the sprung mass, N.
    """
    xs, vs, xu, vu = x[:4]
    w, wd, Fd, Fc = u
    fr_s, fr_u, fr_su, asym, cubic, contact = _flags(structure.extensions)
    st_s, st_u, st_su, inerter, fp_s, fp_u = _flags2(structure.extensions)
    hyst = _hyst(structure.extensions)
    d, dd = xu - xs, vu - vs
    e, ed = w - xu, wd - vu
    veps = th["v_eps"] if (fr_s or fr_u or fr_su or hyst) else 1e-3
    if asym:  # b_s in compression (dd > 0), b_sr in rebound, blended over v_eps
        Fdamp = (th["b_sr"] + (th["b_s"] - th["b_sr"]) * (0.5 * (1 + ops.tanh(dd / veps)))) * dd
    else:
        Fdamp = th["b_s"] * dd
    Fspring = th["k_s"] * (dead_zone(d, th["gap_s"], ops) if fp_s else d)
    Ftire = th["k_u"] * (dead_zone(e, th["gap_u"], ops) if fp_u else e) + th["b_u"] * ed
    if cubic:
        Fspring = Fspring + th["k3_s"] * d * d * d
        Ftire = Ftire + th["k3_u"] * e * e * e
    Fs = Fspring + Fdamp
    Ft = Ftire
    if contact:  # the tire cannot pull: smooth max(F_static + F_t, 0) - F_static
        F0 = th["F_static"]
        z = F0 + Ftire
        eps = CONTACT_EPS * F0
        Ft = 0.5 * (z + ops.sqrt(z * z + eps * eps)) - F0
    fs_ = Fs - th["b_sf"] * vs + Fd + Fc
    fu = -Fs + Ft - Fc
    def level(place, st, v):  # the friction level, with the Stribeck excess at low speed
        if not st:
            return th[f"Ff_{place}"]
        r = v / th[f"vst_{place}"]
        return th[f"Ff_{place}"] + th[f"Fst_{place}"] * _exp_neg(r * r, ops)

    if fr_s:
        fs_ = fs_ - level("s", st_s, vs) * ops.tanh(vs / veps)
    if fr_u:
        fu = fu - level("u", st_u, vu) * ops.tanh(vu / veps)
    if fr_su:
        f = level("su", st_su, dd) * ops.tanh(dd / veps)
        fs_ = fs_ + f
        fu = fu - f
        Fs = Fs + f
    zdot = []
    for i, place in enumerate(hyst):  # Dahl bristles: the force Fh z where that friction acts
        v = {"s": vs, "u": vu, "su": dd}[place]
        z = x[4 + i]
        zdot.append((v - v * ops.tanh(v / veps) * z) / th[f"xh_{place}"])
        f = th[f"Fh_{place}"] * z
        if place == "s":
            fs_ = fs_ - f
        elif place == "u":
            fu = fu - f
        else:
            fs_ = fs_ + f
            fu = fu - f
            Fs = Fs + f
    if inerter:  # the mass matrix [[m_s + b, -b], [-b, m_u + b]], solved in closed form
        b, ms, mu = th["b_in"], th["m_s"], th["m_u"]
        det = ms * mu + b * (ms + mu)
        a_s = ((mu + b) * fs_ + b * fu) / det
        a_u = (b * fs_ + (ms + b) * fu) / det
        return (vs, a_s, vu, a_u, *zdot), Ft, Fs + b * (a_u - a_s)
    return (vs, fs_ / th["m_s"], vu, fu / th["m_u"], *zdot), Ft, Fs


def _hermite_eval(w0, w1, d0, d1, f0, f1, t, dt_over_sample):
    """Hermite road and linear forces at ``t`` in [0, 1] of a sample (numpy)."""
    t2, t3 = t * t, t * t * t
    h00, h10, h01, h11 = 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2
    g00, g10, g01, g11 = 6 * t2 - 6 * t, 3 * t2 - 4 * t + 1, -6 * t2 + 6 * t, 3 * t2 - 2 * t
    out = np.empty(np.shape(t) + (4,))
    # t is in samples: the spline's tangents are w_dot * dt and its derivative in t over dt
    # is the road rate in m/s
    out[..., 0] = h00 * w0 + h10 * d0 * dt_over_sample + h01 * w1 + h11 * d1 * dt_over_sample
    out[..., 1] = (g00 * w0 + g10 * d0 * dt_over_sample + g01 * w1 + g11 * d1 * dt_over_sample) \
        / dt_over_sample
    out[..., 2:] = f0 * (1 - t)[..., None] + f1 * t[..., None]
    return out


def _inputs_at(u, s, dt, structure, th):
    """Inputs at positions ``s`` (samples) with the input delays of ``structure``."""
    out = _inputs_at_plain(u, np.asarray(s, dtype=float), dt)
    for ch, cols in (("w", (0, 1)), ("F_d", (2,)), ("F_c", (3,))):
        if ch in structure.delays and th[f"tau_{ch}"] > 0:
            shifted = _inputs_at_plain(u, np.asarray(s, dtype=float) - th[f"tau_{ch}"] / dt, dt)
            for c in cols:
                out[..., c] = shifted[..., c]
    if structure.has("actuator=lag"):  # the applied force of the lagged actuator
        from .actuator import lag_stage_values

        out[..., 3] = lag_stage_values(u[:, 3], dt, np.asarray(s, dtype=float),
                                       th["tau_act"], th["g_act"])
    return out


def _inputs_at_plain(u, s, dt):
    """Inputs at positions ``s`` (samples): road on the Hermite spline, forces linear; held
    outside the record."""
    N = u.shape[0]
    ss = np.clip(s, 0.0, N - 1)
    k = np.minimum(np.floor(ss).astype(int), N - 2)
    t = ss - k
    return _hermite_eval(u[k, 0], u[k + 1, 0], u[k, 1], u[k + 1, 1], u[k, 2:], u[k + 1, 2:], t, dt)


#: the public name of :func:`_inputs_at_plain` (the compiled extended fit shares it)
inputs_at_plain = _inputs_at_plain


def delay_output(y: np.ndarray, tau_samples: float) -> np.ndarray:
    """``y`` delayed by a fractional number of samples (cubic spline; held before the start)."""
    if tau_samples == 0:
        return np.asarray(y, dtype=float).copy()
    from scipy.interpolate import CubicSpline

    n = len(y)
    k = np.arange(n, dtype=float)
    return CubicSpline(k, y)(np.clip(k - tau_samples, 0.0, n - 1))


def step_function(structure: ModelStructure, names, substeps: int, dt: float, outputs):
    """``(x, u_stages, theta) -> (x_k+1, y_k)``: one sample of RK4 with sub-steps (CasADi SX).

    ``u_stages`` holds the four inputs ``w, w_dot, F_d, F_c`` at the ``2 substeps + 1``
    stage times ``j / (2 substeps)`` of the sample, stage after stage; ``theta`` the
    parameters ``names``; ``y_k`` the ``outputs`` (any of ``a_s a_u x_s v_s x_u v_u F_t F_s``)
    at the start of the sample.  The simulator runs it over a record by ``mapaccum`` and
    the fit (:mod:`qcar_id.fit.nonlinear`) differentiates it.
    """
    import casadi as ca

    class ops:
        tanh = staticmethod(ca.tanh)
        sqrt = staticmethod(ca.sqrt)

    nx = structure.n_states
    x = ca.SX.sym("x", nx)
    us = ca.SX.sym("us", 4 * (2 * substeps + 1))
    th_v = ca.SX.sym("th", len(names))
    th = {n: th_v[i] for i, n in enumerate(names)}

    def U(i):
        return tuple(us[4 * i + c] for c in range(4))

    def f(xx, uu):
        return ca.vertcat(*rhs(tuple(xx[i] for i in range(nx)), uu, th, structure, ops)[0])

    d0, Ft, Fs = rhs(tuple(x[i] for i in range(nx)), U(0), th, structure, ops)
    outs = {"a_s": d0[1], "a_u": d0[3], "x_s": x[0], "v_s": x[1], "x_u": x[2], "v_u": x[3],
            "F_t": Ft, "F_s": Fs}
    y = ca.vertcat(*[outs[c] for c in outputs])
    h = dt / substeps
    xx = x
    for j in range(substeps):
        ua, um, ub = U(2 * j), U(2 * j + 1), U(2 * j + 2)
        k1 = ca.vertcat(*d0) if j == 0 else f(xx, ua)
        k2 = f(xx + 0.5 * h * k1, um)
        k3 = f(xx + 0.5 * h * k2, um)
        k4 = f(xx + h * k3, ub)
        xx = xx + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("qcar_ext_step", [x, us, th_v], [xx, y])


_SIM_OUTPUTS = ("a_s", "a_u", "x_s", "v_s", "x_u", "v_u", "F_t", "F_s")


#: Samples per ``mapaccum`` of the step: building one grows faster than linearly with its
#: length (0.02 s for 256 samples, 9 s for 10 000), so a record is run in chunks.
CHUNK = 256


@functools.lru_cache(maxsize=16)
def _sim_step(extensions: tuple[str, ...], names: tuple[str, ...], substeps: int, dt: float):
    """The simulator's step and its cache of chunk functions."""
    return step_function(ModelStructure(extensions, {}), names, substeps, dt, _SIM_OUTPUTS), {}


def run_steps(step, x0, U, th, n: int, chunk: int = CHUNK, cache: dict | None = None):
    """``step`` (:func:`step_function`) over ``n`` samples in chunks of ``mapaccum``.

    ``U`` holds the stage inputs, one column per sample (numpy or CasADi MX); returns the
    state after the last sample and the outputs, one column per sample (CasADi).
    ``cache`` keeps the chunk functions of this ``step`` between calls.
    """
    import casadi as ca

    cache = {} if cache is None else cache
    x, ys = x0, []
    cuts = list(range(0, n, chunk)) + [n]
    # one split node: a slice per chunk would make the reverse sweep add up n / chunk adjoints
    # of the whole matrix (quadratic in the length)
    parts = ca.horzsplit(U, cuts) if isinstance(U, ca.MX) else [U[:, a:b] for a, b in zip(cuts, cuts[1:], strict=False)]
    for Uc in parts:
        L = Uc.shape[1]
        if L not in cache:
            cache[L] = step.mapaccum(L)
        x, y = cache[L](x, Uc, th)
        x = x[:, -1]
        ys.append(y)
    return x, ca.horzcat(*ys)


def simulate_extended(p: QuarterCarParams, structure: ModelStructure, *, fs: float, w, w_dot,
                      F_d=None, F_c=None, substeps: int = SUBSTEPS, x0=None) -> dict[str, np.ndarray]:
    """Simulate the extended car from its measured inputs (RK4 with sub-steps).

    Parameters
    ----------
    p : QuarterCarParams
        The linear part, SI.
    structure : ModelStructure
        Extensions and their parameter values (SI); the empty structure is the linear car.
    fs : float
        Sample rate, Hz.
    w, w_dot : array_like
        Road displacement (m) and its rate (m/s), the exact derivative of ``w``.
    F_d, F_c : array_like, optional
        Disturbance and control force on the sprung mass, N (default zero).
    substeps : int
        RK4 steps per sample.
    x0 : sequence of 4, optional
        Initial state ``x_s, v_s, x_u, v_u`` (m, m/s); default rest.  The Dahl states of
        ``hysteresis=...`` start at 0 (no pre-sliding force).

    Returns
    -------
    dict of str to ndarray
        Every output of :data:`qcar_id.model.OUTPUTS` (SI), delayed output channels
        delayed, same length as ``w``.

    Raises
    ------
    UsageError
        Inputs of different lengths, fewer than 2 samples, ``substeps < 1``.
    """
    w = np.asarray(w, dtype=float)
    n = w.size
    cols = [w, np.asarray(w_dot, dtype=float)]
    for f in (F_d, F_c):
        cols.append(np.zeros(n) if f is None else np.asarray(f, dtype=float))
    if any(c.shape != (n,) for c in cols) or n < 2:
        raise UsageError("inputs w, w_dot, F_d, F_c must be 1-D arrays of one length >= 2")
    if not (isinstance(substeps, (int, np.integer)) and substeps >= 1):
        raise UsageError(f"substeps must be an integer >= 1, got {substeps!r}")
    if not (fs > 0 and np.isfinite(fs)):
        raise UsageError(f"sample rate fs must be positive and finite, got {fs!r} Hz")
    u = np.column_stack(cols)
    dt = 1.0 / fs
    th = {**p.to_dict(), **structure.values}
    M = substeps
    # inputs at every stage time of every sample: sub-step j of sample k starts at
    # k + j / M, its midpoint at k + (j + 1/2) / M; the last end is the next sample's start
    K = 2 * M + 1
    grid = np.arange(n)[:, None] + np.arange(K)[None, :] / (2 * M)
    U = _inputs_at(u, grid, dt, structure, th)  # (n, K, 4)
    names = tuple(th)
    step, cache = _sim_step(structure.extensions, names, M, float(dt))
    x = np.zeros(structure.n_states)
    if x0 is not None:
        x[:4] = np.asarray(x0, dtype=float).reshape(4)
    _, Y = run_steps(step, x, U.reshape(n, 4 * K).T, np.array([th[k] for k in names]), n, cache=cache)
    Y = np.asarray(Y)
    out = dict(zip(_SIM_OUTPUTS, Y, strict=True))
    out["w"] = U[:, 0, 0]
    for ch in structure.delays:
        if ch in OUTPUTS and th[f"tau_{ch}"] > 0:
            out[ch] = delay_output(out[ch], th[f"tau_{ch}"] / dt)
    return {k: np.ascontiguousarray(out[k]) for k in OUTPUTS}
