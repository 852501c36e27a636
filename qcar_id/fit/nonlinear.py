"""Output-error fit of the extended quarter car (:mod:`qcar_id.extended`) in the time domain.

The model is the RK4 step of :func:`qcar_id.extended.rhs` with ``substeps``
equal steps per sample, inputs held as the simulator holds them (``w`` on
the cubic Hermite spline through ``w`` and ``w_dot``, forces linear), written
as one CasADi SX :class:`~casadi.Function` and run over each record by
``mapaccum``, so CasADi differentiates the discretised nonlinear model
exactly.  IPOPT gets the exact gradient and the Gauss-Newton Hessian ``J'J``
of the residuals, with box bounds, and is solved once.

Decision variables, all of order 1: the seven linear parameters as
``z = log(p / p_ref)`` (as the linear fit), the extension parameters in
units of a reference (friction levels in units of 1 % of the static weight
``(m_s + m_u) g``, ``b_sr`` in units of ``b_s``, cubic terms in units of
``k / d^2`` with ``d`` the RMS of ``w``, ``F_static`` in units of the static
weight), and per record the initial state (units of the input RMS) and, with
``detrend``, the offsets of the motion channels (units of the channel RMS).
``v_eps`` is held at its value.  The data of the records reach the solver as
the NLP parameter.

Delays (``delay=CH``) are simulated (:func:`qcar_id.extended.simulate_extended`)
but not yet fitted here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ..errors import UsageError
from ..extended import SUBSTEPS, rhs
from ..params import PARAM_NAMES, PARAM_UNITS, QuarterCarParams
from ..structure import G, ModelStructure, parse_extensions
from .options import FitOptions, resolve_bounds

__all__ = ["ExtendedFitResult", "ext_scales", "fit_extended"]

_NP = 7
_MOTION = ("a_s", "a_u", "x_s", "x_u")


class _CaOps:
    tanh = staticmethod(ca.tanh)
    sqrt = staticmethod(ca.sqrt)


def ext_scales(structure: ModelStructure, p: QuarterCarParams, w_rms: float):
    """Reference value and scaled bounds of each fitted extension parameter.

    Returns
    -------
    dict of str to (ref, lo, hi)
        The parameter is ``ref * e`` (SI) with ``lo <= e <= hi``.
    """
    weight = (p.m_s + p.m_u) * G
    d = max(w_rms, 1e-6)
    out = {}
    for n in structure.param_names():
        if n.startswith("Ff_"):
            out[n] = (0.01 * weight, 0.0, 100.0)
        elif n == "b_sr":
            out[n] = (p.b_s, 1e-3, 1e3)
        elif n == "k3_s":
            out[n] = (p.k_s / d**2, -1e3, 1e3)
        elif n == "k3_u":
            out[n] = (p.k_u / d**2, -1e3, 1e3)
        elif n == "F_static":
            out[n] = (weight, 0.1, 10.0)
    return out


def _step_function(structure: ModelStructure, names, dt: float, substeps: int, channels):
    """``(x, u_k, u_k+1, theta) -> (x_k+1, y_k)``: one sample of RK4 with sub-steps (SX)."""
    x = ca.SX.sym("x", 4)
    uk = ca.SX.sym("uk", 4)
    u1 = ca.SX.sym("u1", 4)
    th_v = ca.SX.sym("th", len(names))
    th = {n: th_v[i] for i, n in enumerate(names)}

    def u_at(t):  # t in [0, 1] of the sample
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
    y = ca.vertcat(*[outs[c] for c in channels])
    h = dt / substeps
    xx = x
    for j in range(substeps):
        ua, um, ub = u_at(j / substeps), u_at((j + 0.5) / substeps), u_at((j + 1) / substeps)
        k1 = f(xx, ua)
        k2 = f(xx + 0.5 * h * k1, um)
        k3 = f(xx + 0.5 * h * k2, um)
        k4 = f(xx + h * k3, ub)
        xx = xx + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("qcar_ext_step", [x, uk, u1, th_v], [xx, y])


@dataclass(frozen=True)
class ExtendedFitResult:
    """Outcome of :func:`fit_extended`; values SI."""

    params: QuarterCarParams
    """Fitted linear part."""
    structure: ModelStructure
    """Extensions with the fitted values."""
    initial: QuarterCarParams
    initial_model: ModelStructure
    std_errors: dict[str, float | None]
    """Gauss-Newton standard errors of every parameter (``None``: fixed), SI."""
    ratios: dict[str, float]
    """``p / m_s`` for the six other linear parameters and every friction level."""
    quality: list[dict[str, Any]]
    """Per record and channel: ``percent`` (Eq. 5.2), ``db`` (Eq. 5.1), ``fit_percent``."""
    solver: dict[str, Any]
    provenance: dict[str, Any] = field(default_factory=dict)
    linear: Any = None
    """The linear fit run first (a :class:`~qcar_id.fit.FitResult`), when the start had no model."""
    notes: tuple[str, ...] = ()
    outputs: list[dict[str, np.ndarray]] = field(default_factory=list, repr=False)

    @property
    def success(self) -> bool:
        return bool(self.solver.get("success"))

    @property
    def status(self) -> str:
        return str(self.solver.get("status"))

    def to_dict(self) -> dict[str, Any]:
        """The fit document: a parameter file with ``"model"`` (load with
        :func:`qcar_id.structure.load_model`)."""
        doc = {
            "schema": "qcar-id.fit/1",
            "parameters": self.params.to_dict(),
            "units": PARAM_UNITS,
            "model": self.structure.to_dict(),
            "initial": {**self.initial.to_dict(), **self.initial_model.values},
            "std_errors": self.std_errors,
            "ratios": self.ratios,
            "quality": {"channels": self.quality},
            "solver": self.solver,
            "notes": list(self.notes),
            "domain": "time",
            "provenance": self.provenance,
        }
        if self.linear is not None:
            doc["linear_fit"] = {"parameters": self.linear.params.to_dict(),
                                 "quality": self.linear.quality, "solver": self.linear.solver}
        return doc

    def to_json(self) -> str:
        from .._io import dumps

        return dumps(self.to_dict())

    def report(self) -> str:
        """Plain-text summary (parameters, quality against the linear fit)."""
        s = self.solver
        lines = [f"qcar-id fit (time domain, model {','.join(self.structure.extensions)}, RK4 "
                 f"x{s['substeps']}, channels {','.join(s['channels'])}): "
                 f"{'converged' if self.success else 'NOT CONVERGED'} ({self.status}, "
                 f"{s['iterations']} iterations, {s['solve_s']:.3f} s)", "",
                 f"{'parameter':<10}{'initial':>12}{'fitted':>13}{'+-95 %':>12}  unit"]
        units = {**PARAM_UNITS, **self.structure.units()}
        init = {**self.initial.to_dict(), **self.initial_model.values}
        vals = {**self.params.to_dict(), **self.structure.values}
        for n, v in vals.items():
            se = self.std_errors.get(n)
            pm = f"{1.959963984540054 * se:.6g}" if se is not None and np.isfinite(se) else "-"
            lines.append(f"{n:<10}{init.get(n, float('nan')):>12.6g}{v:>13.6g}{pm:>12}  {units[n]}")
        lines += ["", "fit quality (Eq. 5.2 %):"]
        lin = {(q["record"], q["channel"]): q for q in (self.linear.quality if self.linear else [])}
        for q in self.quality:
            lq = lin.get((q["record"], q["channel"]))
            extra = f"   (linear fit: {lq['percent']:.4f} %)" if lq else ""
            lines.append(f"  {q['record']}: {q['channel']:<4} {q['percent']:9.4f} %{extra}")
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


def _split_bounds(options: FitOptions, ext_bounds, ext_fixed, structure, p0, scales):
    """Scaled bounds of the extension parameters after ``--bound``/``--fix``."""
    from .options import parse_bound

    lo = {n: scales[n][1] for n in scales}
    hi = {n: scales[n][2] for n in scales}
    for name, spec in ext_bounds:
        if name not in scales:
            raise UsageError(f"--bound {name}=...: the model has no fitted parameter {name!r}; "
                             f"extension parameters: {' '.join(scales) or '(none)'}")
        v = structure.values[name]
        if spec.strip().endswith("%") or "x" in spec:
            a, b = parse_bound(spec, v, name) if v > 0 else (0.0, 0.0)
        else:
            try:
                a, b = (float(t) for t in spec.split(":"))
            except ValueError:
                raise UsageError(f"--bound {name}={spec}: use LO:HI (SI units)") from None
            if not (a <= v <= b):
                raise UsageError(f"--bound {name}={spec}: the initial value {v:g} lies outside [{a:g}, {b:g}]")
        lo[name], hi[name] = a / scales[name][0], b / scales[name][0]
    for name in ext_fixed:
        if name not in scales:
            raise UsageError(f"--fix {name}: the model has no fitted parameter {name!r}; "
                             f"extension parameters: {' '.join(scales) or '(none)'}")
        lo[name] = hi[name] = structure.values[name] / scales[name][0]
    return lo, hi


def fit_extended(records, model: str, options: FitOptions = FitOptions(), *, ext_bounds=(),
                 ext_fixed=(), substeps: int = SUBSTEPS) -> ExtendedFitResult:
    """Fit the linear car plus the extensions ``model`` to records, output error in time.

    Parameters
    ----------
    records : Record or list of Record
        Each needs ``w`` (m) and the channels of ``options``; ``w_dot`` (m/s) as for the
        linear fit (derived when absent); a recorded ``F_d``/``F_c`` (N) is an input.
    model : str
        ``EXT[,EXT...]`` (:func:`qcar_id.structure.parse_extensions`).
    options : FitOptions
        As for :func:`~qcar_id.fit.fit_records` (time domain only; ``initial`` may be a
        file with a ``"model"``; with only the seven linear parameters the linear problem is
        solved first and the extensions start from their documented defaults).
    ext_bounds : sequence of (name, spec)
        Bounds of extension parameters: ``LO:HI`` (SI), ``PCT%`` or ``Fx:Gx``.
    ext_fixed : sequence of str
        Extension parameters held at their start value.
    substeps : int
        RK4 steps per sample.

    Returns
    -------
    ExtendedFitResult
        Check ``result.success``: a failed IPOPT solve is returned, not raised.

    Raises
    ------
    UsageError
        A bad extension list, the frequency domain, a delay (not yet fitted), an AC-coupled
        ``F_t`` in the cost, bounds on parameters the model lacks.
    """
    from ..metrics import fit_percent, rms_error_db, rms_error_percent
    from ..records import Record
    from ..structure import load_model
    from .core import fit_records, prepare_inputs

    t0 = time.perf_counter()
    recs = [records] if isinstance(records, Record) else list(records)
    if not recs:
        raise UsageError("fit needs at least one record")
    exts = parse_extensions(model)
    if not exts:
        raise UsageError("--model: give at least one extension (the linear car is the fit without --model)")
    if options.domain != "time":
        raise UsageError("--model fits the time domain only; drop --domain frequency")
    delays = [e for e in exts if e.startswith("delay=")]
    if delays:
        raise UsageError(f"--model {delays[0]}: delays are simulated (qcar-id simulate) but not yet "
                         "fitted; fit without the delay")
    notes: list[str] = []
    for rec in recs:
        rec.require("w", *options.channels, purpose="fit")
    p_init, s_init = load_model(options.initial)
    linear = None
    if s_init.is_linear:
        linear = fit_records(recs, options)
        if not linear.success:
            raise UsageError(f"the linear fit run first did not succeed ({linear.status}); "
                             "start the extended fit from a parameter file that has a \"model\"")
        p0 = linear.params
        notes.append("the linear problem was solved first; the extensions started from their defaults")
        start_vals = {}
    else:
        p0 = p_init
        start_vals = {k: v for k, v in s_init.values.items()}
    s0 = ModelStructure.from_spec(exts, p0, {k: v for k, v in start_vals.items()
                                             if k in ModelStructure.defaults(exts, p0)})
    prepared = []
    for rec in recs:
        u, y, scale, ac, nts = prepare_inputs(rec, options)
        if ac:
            raise UsageError(f"{rec.label}: F_t is AC-coupled; --model cannot fit it yet (leave F_t out "
                             "of --channels)")
        notes += nts
        prepared.append((u, y, scale))
    w_rms = float(np.sqrt(np.mean(np.concatenate([pp[0][:, 0] for pp in prepared]) ** 2)))
    scales = ext_scales(s0, p0, w_rms)
    fitted = list(scales)
    pref = p0.as_array()
    lin_bounds = resolve_bounds(options, p0)
    elo, ehi = _split_bounds(options, ext_bounds, ext_fixed, s0, p0, scales)
    ny = len(options.channels)
    offs = [c for c in options.channels if c in _MOTION] if options.detrend else []
    nrec = len(recs)
    nv = _NP + len(fitted) + nrec * (4 + len(offs))
    X = ca.MX.sym("x", nv)
    z = X[:_NP]
    th_lin = ca.MX(pref) * ca.exp(z)
    th_ext = [scales[n][0] * X[_NP + i] for i, n in enumerate(fitted)]
    fixed_other = [n for n in s0.param_names() if n not in scales]  # v_eps: held
    th = ca.vertcat(th_lin, *th_ext, *[ca.MX(s0.values[n]) for n in fixed_other])
    th_names = PARAM_NAMES + tuple(fitted) + tuple(fixed_other)
    P_parts, res, n_obs = [], [], 0
    steps = {}
    sims = []
    for r, (u, y, scale) in enumerate(prepared):
        N = u.shape[0]
        dt = 1.0 / recs[r].sample_rate_hz
        key = (dt, N)
        if key not in steps:
            steps[key] = _step_function(s0, th_names, dt, substeps, options.channels).mapaccum(N)
        F = steps[key]
        rms_u = np.sqrt(np.mean(u**2, axis=0))
        xsc = np.array([rms_u[0], rms_u[1], rms_u[0], rms_u[1]])
        xsc[xsc <= 0] = 1.0
        o = _NP + len(fitted) + r * (4 + len(offs))
        x0 = ca.MX(xsc) * X[o:o + 4]
        Pu = ca.MX.sym(f"u{r}", 4, N)
        Pu1 = ca.MX.sym(f"u1_{r}", 4, N)
        Py = ca.MX.sym(f"y{r}", ny, N)
        _, Ym = F(x0, Pu, Pu1, th)
        for i, c in enumerate(offs):
            j = options.channels.index(c)
            Ym[j, :] = Ym[j, :] + scale[j] * X[o + 4 + i]
        E = (Ym - Py) / ca.repmat(ca.DM(scale), 1, N)
        res.append(ca.vec(E))
        sims.append(Ym)
        u1 = np.vstack([u[1:], u[-1:]])
        P_parts.append((Pu, Pu1, Py, u.T, u1.T, y.T))
        n_obs += N * ny
    R = ca.vertcat(*res)
    Psym = ca.vertcat(*[ca.vec(a) for part in P_parts for a in part[:3]])
    Pval = np.concatenate([np.asarray(a, dtype=float).ravel(order="F") for part in P_parts for a in part[3:]])
    f = 0.5 * ca.sumsqr(R) / n_obs
    J = ca.jacobian(R, X)
    lam_f = ca.MX.sym("lam_f")
    hess = ca.Function("nlp_hess_l", [X, Psym, lam_f, ca.MX.sym("lam_g", 0, 1)],
                       [lam_f * ca.triu(ca.mtimes(J.T, J)) / n_obs],
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    opts = {"ipopt.print_level": 5 if options.verbose else 0, "print_time": bool(options.verbose),
            "ipopt.sb": "yes", "ipopt.tol": options.tol, "ipopt.acceptable_tol": max(options.tol * 100, 1e-8),
            "ipopt.max_iter": options.max_iter, "ipopt.mu_init": 1e-9,
            "ipopt.bound_mult_init_method": "mu-based", "error_on_fail": False, "hess_lag": hess,
            "show_eval_warnings": bool(options.verbose)}
    t_build = time.perf_counter()
    solver = ca.nlpsol("qcar_ext_fit", "ipopt", {"x": X, "p": Psym, "f": f}, opts)
    lb, ub, xstart = np.zeros(nv), np.zeros(nv), np.zeros(nv)
    for i, n in enumerate(PARAM_NAMES):
        lo, hi = lin_bounds[n]
        lb[i], ub[i] = np.log(lo / pref[i]), np.log(hi / pref[i])
    for i, n in enumerate(fitted):
        lb[_NP + i], ub[_NP + i] = elo[n], ehi[n]
        xstart[_NP + i] = min(max(s0.values[n] / scales[n][0], elo[n]), ehi[n])
    lb[_NP + len(fitted):] = -np.inf
    ub[_NP + len(fitted):] = np.inf
    build_s = time.perf_counter() - t_build
    t_solve = time.perf_counter()
    sol = solver(x0=xstart, lbx=lb, ubx=ub, p=Pval)
    solve_s = time.perf_counter() - t_solve
    st = solver.stats()
    xo = np.asarray(sol["x"]).ravel()
    params = QuarterCarParams.from_array(pref * np.exp(xo[:_NP]))
    fitted_vals = {n: float(scales[n][0] * xo[_NP + i]) for i, n in enumerate(fitted)}
    structure = s0.replace_values(**fitted_vals)
    # uncertainty: sigma^2 (J'J)^-1 in the scaled variables, mapped to SI
    fJ = ca.Function("qcar_ext_jr", [X, Psym], [J, R, *sims])
    outs = fJ(xo, Pval)
    Jn, Rn = np.asarray(outs[0]), np.asarray(outs[1]).ravel()
    free = np.array([ub[i] > lb[i] for i in range(nv)])
    sigma2 = float(Rn @ Rn / max(n_obs - int(free.sum()), 1))
    se = np.full(nv, np.nan)
    JtJ = Jn.T @ Jn
    idx = np.flatnonzero(free)
    try:
        cov = sigma2 * np.linalg.pinv(JtJ[np.ix_(idx, idx)])
        se[idx] = np.sqrt(np.maximum(np.diag(cov), 0))
    except np.linalg.LinAlgError:
        pass
    std_errors: dict[str, float | None] = {}
    for i, n in enumerate(PARAM_NAMES):  # p = pref exp(z): dp = p dz
        std_errors[n] = float(getattr(params, n) * se[i]) if free[i] else None
    for i, n in enumerate(fitted):
        std_errors[n] = float(scales[n][0] * se[_NP + i]) if free[_NP + i] else None
    ratios = {k: v for k, v in params.ratios().items()}
    for n in fitted:
        if n.startswith("Ff_"):
            ratios[f"{n}/m_s"] = fitted_vals[n] / params.m_s
    quality, outputs = [], []
    for r, rec in enumerate(recs):
        Ym = np.asarray(outs[2 + r])
        y = prepared[r][1]
        outputs.append({c: Ym[j].copy() for j, c in enumerate(options.channels)})
        for j, c in enumerate(options.channels):
            quality.append({"record": rec.label, "channel": c,
                            "db": rms_error_db(Ym[j], y[:, j]),
                            "percent": rms_error_percent(Ym[j], y[:, j]),
                            "fit_percent": fit_percent(Ym[j], y[:, j])})
    solver_doc = {"success": bool(st.get("success")), "status": st.get("return_status"),
                  "iterations": int(st.get("iter_count", -1)), "cost": float(sol["f"]),
                  "channels": list(options.channels), "hold": "rk4", "substeps": substeps,
                  "build_s": build_s, "solve_s": solve_s, "total_s": time.perf_counter() - t0,
                  "sigma2": sigma2, "n_obs": int(n_obs), "fixed": [n for i, n in enumerate(PARAM_NAMES + tuple(fitted))
                                              if not free[i]]}
    prov = {"options": {"channels": list(options.channels), "detrend": options.detrend,
                        "wide": options.wide, "initial": str(options.initial), "model": list(exts)},
            "records": [r.label for r in recs], **({"extra": options.extra} if options.extra else {})}
    return ExtendedFitResult(params, structure, p0, s0, std_errors, ratios, quality, solver_doc,
                             prov, linear, tuple(notes), outputs)
