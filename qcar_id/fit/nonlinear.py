"""Output-error fit of the extended quarter car (:mod:`qcar_id.extended`) in the time domain.

The model is the RK4 step of :func:`qcar_id.extended.rhs` with ``substeps``
equal steps per sample, inputs held as the simulator holds them (``w`` on
the cubic Hermite spline through ``w`` and ``w_dot``, forces linear), so
CasADi differentiates the discretised nonlinear model exactly.  IPOPT gets
the exact gradient and the Gauss-Newton Hessian ``J'J`` of the residuals,
with box bounds, and is solved once.  Every structure runs compiled code
(:mod:`qcar_id.fit.extkernel`, CasADi-generated C through the cache of
:mod:`qcar_id.fit._compile`; ``solver.evaluator`` says ``compiled``, ``cached`` or,
without a compiler, ``interpreted``: the same functions run by CasADi's virtual
machine, same numbers, several times slower).  When no operation acts on a fitted
channel and no input is delayed, the cost, ``J'e`` and ``J'J`` come from the
compiled sums kernel (state, forward sensitivities and the three sums, one pass);
otherwise the compiled pass emits per sample the model outputs the records'
measurement chains need (:class:`qcar_id.chain.MeasurementChain`) and their
sensitivities, the chain acts on both in numpy (low-pass, derivative, output
delay with its derivative in ``tau``), and the sums follow in numpy.

Decision variables, all of order 1: the seven linear parameters as
``z = log(p / p_ref)`` (as the linear fit), the extension parameters in
units of a reference (friction levels in units of 1 % of the static weight
``(m_s + m_u) g``, ``b_sr`` in units of ``b_s``, cubic terms in units of
``k / d^2`` with ``d`` the RMS of ``w``, ``F_static`` in units of the static
weight), and per record the initial state (units of the input RMS) and, with
``detrend``, the offsets of the motion channels (units of the channel RMS).
``v_eps`` is held at its value unless freed (``ext_free=("v_eps",)``, ``qcar-id fit
--free v_eps``, or a ``--bound v_eps=LO:HI``; then in units of its start value,
within 0.05x..20x).  The data of the records reach the solver as the NLP parameter.

Delays (``delay=CH``) are fitted as ``tau_CH`` (s, in units of 1 ms, within
``0 .. 10 ms`` by default or the ``--bound``): a delayed input is read at
``t - tau`` at every RK4 stage (the road on the cubic Hermite spline through ``w``
and ``w_dot``, a force by a Lagrange polynomial; computed in numpy for the current
``tau`` with their slope in ``tau``, which the compiled pass carries as one more
sensitivity direction), a delayed output channel is the model output at ``t - tau``
by the chain's Lagrange polynomial, both on a fixed bracket of samples
(``solver.delay_bracket_s``, recorded for ``validate``), so the cost is smooth in ``tau``.

A channel that was low-pass filtered or derived on import (its attributes
``lowpass_hz``, ``lowpass_method``, ``derived_from``, ``derivative_order``, written by
``qcar-id import``) is compared with the model output after the same operation (the
import's zero-phase Butterworth, its five-point derivative of the model's source
channel); an input is never filtered: a filtered ``w``, ``F_d`` or ``F_c`` is refused, a
filtered ``w_dot`` derived from ``w`` is derived again from ``w``.  A filter the record
does not describe is refused.

The result shares the linear fit's judgement: parameters at a bound
(:func:`qcar_id.fit.result.bound_side`), residual whiteness and the verdict
(:func:`qcar_id.fit.verdict.judge`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import TYPE_CHECKING

import numpy as np

from ..chain import MeasurementChain
from ..errors import RecordError, UsageError
from ..extended import SUBSTEPS
from ..params import PARAM_NAMES, PARAM_UNITS, QuarterCarParams
from ..structure import G, ModelStructure, parse_extensions
from .options import FitOptions, resolve_bounds

if TYPE_CHECKING:
    from .result import FitResult

__all__ = ["DELAY_MAX_S", "ext_scales", "fit_extended"]

_NP = 7
_MOTION = ("a_s", "a_u", "x_s", "x_u")
#: Largest delay bracket, samples: a Lagrange polynomial of higher degree on equispaced nodes
#: amplifies rounding near its ends.
MAX_DELAY_SAMPLES = 24
#: Default upper bound of a fitted delay, s (at most MAX_DELAY_SAMPLES samples).
DELAY_MAX_S = 0.01
#: Reference of a fitted delay (its unit in the decision variables), s.
_TAU_REF = 1e-3
#: Fit channels no operation acts on with the compiled sums kernel (:mod:`qcar_id.fit.extkernel`);
#: False: always the per-sample outputs through the chain (tested to give the same numbers).
_USE_KERNEL = True
#: A freed v_eps within these factors of its start value.
_VEPS_RANGE = (0.05, 20.0)


def ext_scales(structure: ModelStructure, p: QuarterCarParams, w_rms: float, *,
               free=(), tau_max: float = DELAY_MAX_S):
    """Reference value and scaled bounds of each fitted extension parameter.

    Parameters
    ----------
    structure, p : the start
    w_rms : float
        RMS of the road input, m (the scale of the cubic terms).
    free : sequence of str
        Parameters held by default that are fitted (``v_eps``).
    tau_max : float
        Upper bound of the delays, s.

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
        elif n.startswith("tau_") and n != "tau_act":
            out[n] = (_TAU_REF, 0.0, tau_max / _TAU_REF)
        elif n == "v_eps" and "v_eps" in free:
            out[n] = (structure.values[n], *_VEPS_RANGE)
        else:  # the extensions of qcar_id.fit.search's library (qcar_id.structure)
            from .libscales import search_scales

            sc = search_scales(n, structure, p, w_rms, free)
            if sc is not None:
                out[n] = sc
    return out


def __getattr__(name: str):
    # the extended fit's result class before one FitResult served every structure
    if name == "ExtendedFitResult":
        import warnings

        from .result import FitResult

        warnings.warn("qcar_id.fit.nonlinear.ExtendedFitResult is qcar_id.FitResult now (one "
                      "result for every structure: result.structure, result.is_extended)",
                      DeprecationWarning, stacklevel=2)
        return FitResult
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _split_bounds(ext_bounds, ext_fixed, structure, scales, held):
    """Scaled bounds of the extension parameters after ``--bound``/``--fix``."""
    from .options import parse_bound

    lo = {n: scales[n][1] for n in scales}
    hi = {n: scales[n][2] for n in scales}
    known = " ".join(structure.param_names()) or "(none)"
    for name, spec in ext_bounds:
        if name not in scales:
            raise UsageError(f"--bound {name}=...: the model has no fitted parameter {name!r}; "
                             f"extension parameters: {known}")
        v = structure.values[name]
        if not isinstance(spec, str):  # (lo, hi) in SI, from the library (qcar_id.fit)
            spec = ":".join(repr(float(t)) for t in spec)
        if spec.strip().endswith("%") or "x" in spec:
            if not v > 0:
                raise UsageError(f"--bound {name}={spec}: its start is {v:g}; give LO:HI (SI units)")
            a, b = parse_bound(spec, v, name)
        else:
            try:
                a, b = (float(t) for t in spec.split(":"))
            except ValueError:
                raise UsageError(f"--bound {name}={spec}: use LO:HI (SI units)") from None
            if not (a <= v <= b):
                raise UsageError(f"--bound {name}={spec}: the initial value {v:g} lies outside [{a:g}, {b:g}]")
        lo[name], hi[name] = a / scales[name][0], b / scales[name][0]
    for name in ext_fixed:
        if name in held:
            continue  # held already
        if name not in scales:
            raise UsageError(f"--fix {name}: the model has no fitted parameter {name!r}; "
                             f"extension parameters: {known}")
        lo[name] = hi[name] = structure.values[name] / scales[name][0]
    return lo, hi


def _check_model_input(recs, exts, options, ext_free):
    """One-line refusals of a structure the records or the options cannot serve."""
    from .options import FIT_CHANNELS

    names = ModelStructure(exts, {}).param_names()
    for n in ext_free:
        if n not in ("v_eps", "g_act") or n not in names:
            raise UsageError(f"--free {n}: only v_eps (with a friction extension) is held by "
                             f"default; the model's parameters: {' '.join(names) or '(none)'}")
    for e in exts:
        if e == "actuator=lag":
            for rec in recs:
                if "F_c" not in rec:
                    raise RecordError(f"{rec.label}: --model actuator=lag: the record has no F_c "
                                      f"command (channels: {', '.join(rec.channels)})")
        if not e.startswith("delay="):
            continue
        ch = e.split("=", 1)[1]
        for rec in recs:
            if ch not in rec:
                raise RecordError(f"{rec.label}: --model {e}: the record has no {ch} channel to delay "
                                  f"(channels: {', '.join(rec.channels)})")
        if ch in FIT_CHANNELS and ch not in options.channels:
            raise UsageError(f"--model {e}: {ch} is not among the fitted --channels "
                             f"{','.join(options.channels)}; add it or drop the delay")
        if ch in ("F_d", "F_c") and not options.use_fd:
            raise UsageError(f"--model {e}: {ch} is not used as an input (use_fd is off)")


def _problem(s0, th_names, fitted, held, scales, pref, prepared, recs, chains, brackets, options,
             offs, substeps):
    """The fit's ``solve(x0, lb, ub)``, ``final(x)`` and evaluator
    (:func:`qcar_id.fit.extkernel.ext_problem`: the compiled sums kernel when every chain is
    the identity and no input is delayed, else the compiled per-sample outputs through the
    chains)."""
    cvec = np.concatenate([pref, [scales[n][0] for n in fitted], [s0.values[n] for n in held]])
    from .extkernel import ext_problem, state_scale

    kin = [(u, y, scale, state_scale(u), 1.0 / rec.sample_rate_hz, chain, S)
           for (u, y, scale), rec, chain, S in zip(prepared, recs, chains, brackets, strict=True)]
    return ext_problem(s0, th_names, len(fitted), len(held), substeps, kin, tuple(offs), cvec,
                       options, sums=None if _USE_KERNEL else False)


def delay_bracket(structure: ModelStructure, tau_hi: dict, dt: float) -> int:
    """Samples ``S`` of the Lagrange delay bracket (nodes ``-2 .. S + 2``) of a record of sample
    interval ``dt`` (s), from the delays' upper bounds ``tau_hi`` (s): 0 without delays."""
    if not structure.delays:
        return 0
    return max(2, int(math.ceil(max(tau_hi[f"tau_{c}"] for c in structure.delays) / dt - 1e-9)))


def fit_extended(records, model: str, options: FitOptions = FitOptions(), *, ext_bounds=(),
                 ext_fixed=(), ext_free=(), substeps: int = SUBSTEPS,
                 linear=None, evaluate_start: bool = False) -> FitResult:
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
        ``starts > 1`` adds seeded Latin-hypercube starts inside the (finite) bounds.
    ext_bounds : sequence of (name, spec)
        Bounds of extension parameters: ``LO:HI`` (SI), ``PCT%`` or ``Fx:Gx``; a bound on
        ``v_eps`` frees it.
    ext_fixed : sequence of str
        Extension parameters held at their start value.
    ext_free : sequence of str
        Parameters held by default that are fitted: ``v_eps``.
    substeps : int
        RK4 steps per sample.
    evaluate_start : bool
        Solve nothing: return a dict of the cost, ``J'e`` and ``J'J`` at the start
        (``names`` of the first parameters, ``x``, ``cost``, ``g``, ``H``, ``lb``, ``ub``,
        ``n_obs``; scaled variables), for the score test (:mod:`qcar_id.fit.score`).
    linear : FitResult, optional
        The linear fit of these records with these options (``starts=1``), when the caller
        has it (:func:`~qcar_id.fit.compare.compare_structures`): used, not solved again,
        when the start has no model.

    Returns
    -------
    FitResult
        Its :attr:`~qcar_id.fit.FitResult.structure` the extensions with their fitted values;
        check ``result.success``: a failed IPOPT solve is returned, not raised.

    Raises
    ------
    UsageError
        A bad extension list, the frequency domain, an AC-coupled ``F_t`` in the cost,
        bounds on parameters the model lacks, a delayed output not among the channels.
    RecordError
        A missing channel, a delayed input the record lacks, a filtered input, a filter the
        record does not describe.
    """
    from ..metrics import fit_percent, rms_error_db, rms_error_percent
    from ..records import Record
    from ..structure import load_model
    from .core import fit_records, latin_hypercube
    from .inputs import prepare_inputs
    from .result import FitResult, bound_side, interval95, residual_whiteness
    from .verdict import judge, verdict_line

    t0 = time.perf_counter()
    recs = [records] if isinstance(records, Record) else list(records)
    if not recs:
        raise UsageError("fit needs at least one record")
    exts = parse_extensions(model)
    if not exts:
        raise UsageError("--model: give at least one extension (the linear car is the fit without --model)")
    if options.domain != "time":
        raise UsageError("--model fits the time domain only; drop --domain frequency")
    for rec in recs:
        rec.require("w", *options.channels, purpose="fit")
    free_names = tuple(dict.fromkeys(list(ext_free) + [n for n, _ in ext_bounds if n == "v_eps"]))
    _check_model_input(recs, exts, options, free_names)
    notes: list[str] = []
    warnings: list[str] = []
    prepared, chains = [], []
    exts_delays = [e.split("=", 1)[1] for e in exts if e.startswith("delay=")]
    for rec in recs:
        # an AC-coupled F_t: the chain puts the model's F_t through the coupling
        u, y, scale, _, nts = prepare_inputs(rec, options)
        notes += nts
        chain = MeasurementChain.from_record(rec, tuple(options.channels), delays=tuple(exts_delays))
        if "w_dot" in chain.rederived_inputs:  # derived again from the measured w
            from ..excitation import derivative

            u = u.copy()
            u[:, 1] = derivative(u[:, 0], fs=rec.sample_rate_hz)
        notes += chain.notes
        warnings += chain.warnings
        chains.append(chain)
        prepared.append((u, y, scale))
    p_init, s_init = load_model(options.initial)
    lin_opts = dataclasses.replace(options, starts=1)
    if not s_init.is_linear:
        linear = None
    if s_init.is_linear:
        linear = fit_records(recs, lin_opts) if linear is None else linear
        if not linear.success:
            raise UsageError(f"the linear fit run first did not succeed ({linear.status}); "
                             "start the extended fit from a parameter file that has a \"model\"")
        p0 = linear.params
        notes.append("the linear problem was solved first; the extensions started from their defaults")
        start_vals = {}
        checks = tuple(linear.checks)
    else:
        from ..checks import check_records

        p0 = p_init
        start_vals = dict(s_init.values)
        checks = tuple(f.to_dict() for f in check_records(recs, p0, options.channels,
                                                          detrend=options.detrend))
    s0 = ModelStructure.from_spec(exts, p0, {k: v for k, v in start_vals.items()
                                             if k in ModelStructure.defaults(exts, p0)})
    w_rms = float(np.sqrt(np.mean(np.concatenate([pp[0][:, 0] for pp in prepared]) ** 2)))
    dt_min = min(1.0 / r.sample_rate_hz for r in recs)
    tau_hi = {n: float(spec.split(":")[1]) for n, spec in ext_bounds
              if n.startswith("tau_") and n != "tau_act" and spec.count(":") == 1 and "x" not in spec}
    tau_max = min(DELAY_MAX_S, MAX_DELAY_SAMPLES * dt_min)
    scales = ext_scales(s0, p0, w_rms, free=free_names, tau_max=tau_max)
    for n, hi_s in tau_hi.items():
        if n in scales and math.isfinite(hi_s):
            if hi_s > MAX_DELAY_SAMPLES * dt_min * (1 + 1e-9):
                raise UsageError(f"--bound {n}=...: {hi_s:g} s is more than {MAX_DELAY_SAMPLES} samples "
                                 f"({MAX_DELAY_SAMPLES * dt_min:g} s) of the fastest record")
            scales[n] = (_TAU_REF, 0.0, max(hi_s, 0.0) / _TAU_REF)
    fitted = list(scales)
    held = [n for n in s0.param_names() if n not in scales]  # v_eps unless freed
    pref = p0.as_array()
    lin_bounds = resolve_bounds(options, p0)
    elo, ehi = _split_bounds(ext_bounds, ext_fixed, s0, scales, held)
    ny = len(options.channels)
    offs = [c for c in options.channels if c in _MOTION] if options.detrend else []
    nrec = len(recs)
    # per record the initial state, the offsets and each chain's AC couplings' initial states
    nv = _NP + len(fitted) + nrec * (4 + len(offs)) + sum(
        sum(c.applies_ac for c in ch.channels) for ch in chains)
    th_names = PARAM_NAMES + tuple(fitted) + tuple(held)
    lb, ub, xstart = np.zeros(nv), np.zeros(nv), np.zeros(nv)
    for i, n in enumerate(PARAM_NAMES):
        lo, hi = lin_bounds[n]
        lb[i], ub[i] = np.log(lo / pref[i]), np.log(hi / pref[i])
    for i, n in enumerate(fitted):
        lb[_NP + i], ub[_NP + i] = elo[n], ehi[n]
        xstart[_NP + i] = min(max(s0.values[n] / scales[n][0], elo[n]), ehi[n])
    lb[_NP + len(fitted):] = -np.inf
    ub[_NP + len(fitted):] = np.inf
    tau_hi = {n: scales[n][2] * _TAU_REF for n in fitted if n.startswith("tau_") and n != "tau_act"}
    # the delays' bracket, samples, per record (the chain's output delays and the input delays)
    brackets = [delay_bracket(s0, tau_hi, 1.0 / rec.sample_rate_hz) for rec in recs]
    chains = [dataclasses.replace(ch, delay_samples=S) if ch.delays else ch
              for ch, S in zip(chains, brackets, strict=True)]
    t_build = time.perf_counter()
    solve_one, final, evaluator = _problem(s0, th_names, fitted, held, scales, pref, prepared, recs,
                                           chains, brackets, options, offs, substeps)
    build_s = time.perf_counter() - t_build
    if evaluate_start:  # no solve: cost, J'e and J'J at the start (qcar_id.fit.score)
        cost, g, H = final.evaluate(xstart)[:3]
        return {"names": list(PARAM_NAMES) + fitted, "x": xstart, "cost": float(cost), "g": g,
                "H": H, "lb": lb, "ub": ub, "n_obs": sum(pp[1].size for pp in prepared),
                "build_s": build_s}
    # multi-start: the start plus seeded Latin-hypercube points inside the parameters' bounds
    starts = [xstart]
    if options.starts > 1:
        npar = _NP + len(fitted)
        for row in latin_hypercube(options.starts - 1, npar, np.random.default_rng(options.seed)):
            xs_ = xstart.copy()
            xs_[:npar] = lb[:npar] + row * (ub[:npar] - lb[:npar])
            starts.append(xs_)
    runs = []
    t_solve = time.perf_counter()
    for xs_ in starts:
        runs.append(solve_one(xs_, lb, ub))
    solve_s = time.perf_counter() - t_solve
    ok = [rr for rr in runs if rr[2].get("success")]
    xo, f_best, st, n_evals, eval_s, eval_cpu_s = min(ok or runs, key=lambda rr: rr[1])
    params = QuarterCarParams.from_array(pref * np.exp(xo[:_NP]))
    fitted_vals = {n: float(scales[n][0] * xo[_NP + i]) for i, n in enumerate(fitted)}
    structure = s0.replace_values(**fitted_vals)
    # uncertainty: sigma^2 (J'J)^-1 in the scaled variables, mapped to SI
    rss, JtJ, sims_num = final(xo)
    n_obs = sum(pp[1].shape[0] for pp in prepared) * ny
    free = np.array([ub[i] > lb[i] for i in range(nv)])
    sigma2 = float(rss / max(n_obs - int(free.sum()), 1))
    se = np.full(nv, np.nan)
    idx = np.flatnonzero(free)
    try:
        cov = sigma2 * np.linalg.pinv(JtJ[np.ix_(idx, idx)])
        se[idx] = np.sqrt(np.maximum(np.diag(cov), 0))
    except np.linalg.LinAlgError:
        pass
    std_errors: dict[str, float | None] = {}
    at_bound: dict[str, str | None] = {}
    for i, n in enumerate(PARAM_NAMES):  # p = pref exp(z): dp = p dz
        std_errors[n] = float(getattr(params, n) * se[i]) if free[i] else None
        at_bound[n] = bound_side(xo[i], lb[i], ub[i]) if free[i] else None
    for i, n in enumerate(fitted):
        std_errors[n] = float(scales[n][0] * se[_NP + i]) if free[_NP + i] else None
        at_bound[n] = bound_side(xo[_NP + i], lb[_NP + i], ub[_NP + i]) if free[_NP + i] else None
    ratios = {k: v for k, v in params.ratios().items()}
    for n in fitted:
        if n.startswith("Ff_"):
            ratios[f"{n}/m_s"] = fitted_vals[n] / params.m_s
    quality, outputs, whiteness, data = [], [], [], {}
    for r, rec in enumerate(recs):
        Ym = sims_num[r]
        u, y = prepared[r][0], prepared[r][1]
        outputs.append({c: Ym[j].copy() for j, c in enumerate(options.channels)})
        for j, c in enumerate(options.channels):
            quality.append({"record": rec.label, "channel": c,
                            "db": rms_error_db(Ym[j], y[:, j]),
                            "percent": rms_error_percent(Ym[j], y[:, j]),
                            "fit_percent": fit_percent(Ym[j], y[:, j])})
            whiteness.append({"record": rec.label, "channel": c, **residual_whiteness(y[:, j] - Ym[j])})
            data[(rec.label, c)] = (y[:, j], Ym[j])
        data[(rec.label, "inputs")] = {n for i, n in ((2, "F_d"), (3, "F_c")) if np.any(u[:, i])}
    # the linear fit's judgement: bounds, whiteness, data checks
    for n, side in at_bound.items():
        if side:
            v = getattr(params, n) if n in PARAM_NAMES else structure.values[n]
            unit = PARAM_UNITS.get(n) or structure.units()[n]
            warnings.append(f"{n} ended on its {side} bound ({v:g} {unit}); the optimum may lie "
                            "outside the bounds (widen with --bound" + (")" if options.wide else " or --wide)"))
    verdict = judge(quality, whiteness, at_bound=at_bound, checks=list(checks), channel_data=data,
                    given={"detrend": options.detrend, "wide": options.wide,
                           "channels": options.channels}, params=params, initial=p0,
                    fs_hz=min(rec.sample_rate_hz for rec in recs))
    line = verdict_line(verdict)
    if line:
        warnings.append(line)
    solver_doc = {"success": bool(st.get("success")), "status": st.get("return_status"),
                  "iterations": int(st.get("iter_count", -1)), "cost": f_best,
                  "channels": list(options.channels), "hold": "rk4", "substeps": substeps,
                  "build_s": build_s, "solve_s": solve_s, "total_s": time.perf_counter() - t0,
                  "sigma2": sigma2, "n_obs": int(n_obs),
                  "fixed": [n for i, n in enumerate(PARAM_NAMES + tuple(fitted))
                            if not free[i]] + held,
                  "starts": len(runs), "starts_converged": len(ok),
                  # one evaluation: cost, gradient and Gauss-Newton matrix (IPOPT's callbacks)
                  "n_evals": n_evals, "eval_s": eval_s, "eval_cpu_s": eval_cpu_s,
                  "evaluator": evaluator,
                  # the output and input delays' Lagrange/Hermite bracket (validate rebuilds it)
                  "delay_bracket_s": max(tau_hi.values()) if tau_hi else None,
                  "delay_samples": brackets}
    if not solver_doc["success"]:
        warnings.append(f"IPOPT did not succeed: {solver_doc['status']} after "
                        f"{solver_doc['iterations']} iterations")
    # FitOptions.to_document() and the structure (DOCUMENT_ONLY_KEYS): FitOptions.from_provenance
    prov = {"options": {**options.to_document(), "model": list(exts), "free": list(free_names)},
            "records": [r.label for r in recs], **({"extra": options.extra} if options.extra else {}),
            # per record, the operations the model outputs went through (qcar_id.chain)
            "chain": [ch.to_dict() for ch in chains]}
    return FitResult(
        params=params, initial=p0, bounds={}, fixed=tuple(solver_doc["fixed"]), at_bound=at_bound,
        std_errors=std_errors, ci95=interval95({**params.to_dict(), **structure.values}, std_errors),
        ratios=ratios, ratio_std_errors={}, correlation=np.empty((0, 0)),
        condition_number=float("nan"), scale_identified=None, sigma2=sigma2, quality=quality,
        whiteness=whiteness, offsets=[], solver=solver_doc, provenance=prov,
        warnings=tuple(warnings), notes=tuple(notes), domain="time", outputs=outputs,
        checks=checks, verdict=verdict, structure=structure, initial_model=s0, linear=linear,
        records=recs)
