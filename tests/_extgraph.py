"""The extended fit's former interpreted CasADi graph of the whole record (MX, ``mapaccum`` of the
RK4 step, the channel operations as CasADi rows): the reference the compiled path of
:mod:`qcar_id.fit.extkernel` is tested against (``monkeypatch`` ``nonlinear._problem`` with
:func:`graph_problem`).  Not product code: no fit runs it."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
from _extops import (
    channel_ops,
    delay_row,
    derivative_matrix,
    hermite_delay,
    sosfiltfilt_row,
)

from qcar_id.extended import run_steps, step_function
from qcar_id.fit.extkernel import stage_inputs as _stage_inputs
from qcar_id.fit.extkernel import state_scale as _state_scale
from qcar_id.fit.nonlinear import _NP, _TAU_REF

_INPUT_COLS = {"w": (0, 1), "F_d": (2,), "F_c": (3,)}


def graph_problem(s0, th_names, fitted, held, scales, pref, prepared, recs, chains, brackets, options, offs,
                  substeps):
    """Drop-in for ``qcar_id.fit.nonlinear._problem``: the interpreted graph (evaluator ``graph``)."""
    ops_all = [channel_ops(rec, options.channels, np.zeros((rec.n, 4)), [], [])[0] for rec in recs]
    nv = _NP + len(fitted) + len(recs) * (4 + len(offs))
    solve, final = _mx_problem(nv, scales, fitted, held, s0, pref, th_names, prepared, recs, ops_all,
                               options, offs, substeps)
    return solve, final, "graph"


def _mx_problem(nv, scales, fitted, held, s0, pref, th_names, prepared, recs, ops_all, options,
                offs, substeps):
    """The interpreted CasADi graph of the whole fit: ``solve(x0, lb, ub)`` and ``final(x)``."""
    ny = len(options.channels)
    X = ca.MX.sym("x", nv)
    th_lin = ca.MX(pref) * ca.exp(X[:_NP])
    ext_sym = {n: scales[n][0] * X[_NP + i] for i, n in enumerate(fitted)}
    th = ca.vertcat(th_lin, *ext_sym.values(), *[ca.MX(s0.values[n]) for n in held])

    def tau_of(ch):  # the delay of a channel, s (an expression when fitted)
        n = f"tau_{ch}"
        return ext_sym[n] if n in ext_sym else (s0.values.get(n, 0.0) if ch in s0.delays else 0.0)

    delayed_in = [c for c in ("w", "F_d", "F_c") if c in s0.delays]
    K = 2 * substeps + 1
    P_parts, P_vals, res, n_obs, sims, steps = [], [], [], 0, [], {}
    for r, (u, y, scale) in enumerate(prepared):
        N = u.shape[0]
        dt = 1.0 / recs[r].sample_rate_hz
        S = max(2, int(math.ceil(max(scales[f"tau_{c}"][2] for c in s0.delays) * _TAU_REF / dt
                                 - 1e-9))) if s0.delays else 0
        srcs = list(dict.fromkeys(op[0] for op in ops_all[r]))
        key = (dt, N, tuple(srcs))
        if key not in steps:
            steps[key] = (step_function(s0, th_names, substeps, dt, srcs), {})
        xsc = _state_scale(u)
        o = _NP + len(fitted) + r * (4 + len(offs))
        x0 = ca.MX(xsc) * X[o:o + 4]
        Pus = ca.MX.sym(f"us{r}", 4 * K, N)
        Py = ca.MX.sym(f"y{r}", ny, N)
        syms, vals = [Pus, Py], [_stage_inputs(u, dt, substeps), y.T]
        Us = Pus
        if delayed_in:
            Pu = ca.MX.sym(f"u{r}", 4, N)
            syms.append(Pu)
            vals.append(u.T)
            rows = []
            for i in range(K):
                q = {ch: tau_of(ch) / dt - i / (K - 1) for ch in delayed_in}
                wq = hermite_delay(Pu[0, :], Pu[1, :], q["w"], S, N, dt) if "w" in q else None
                for c in range(4):
                    ch = next((d for d in delayed_in if c in _INPUT_COLS[d]), None)
                    rows.append(Pus[4 * i + c, :] if ch is None else wq[c] if ch == "w" else
                                delay_row(Pu[c, :], q[ch], S, N))
            Us = ca.vertcat(*rows)
        _, Ysrc = run_steps(steps[key][0], x0, Us, th, N, cache=steps[key][1])
        ym_rows = []
        for j, (c, (src, sos, order)) in enumerate(zip(options.channels, ops_all[r], strict=True)):
            row = Ysrc[srcs.index(src), :]
            if sos is not None:
                row = sosfiltfilt_row(row, sos, N)
            if order:
                row = ca.mtimes(derivative_matrix(N, order, recs[r].sample_rate_hz), row.T).T
            if c in s0.delays:
                row = delay_row(row, tau_of(c) / dt, S, N)
            if c in offs:
                row = row + scale[j] * X[o + 4 + offs.index(c)]
            ym_rows.append(row)
        Ym = ca.vertcat(*ym_rows)
        E = (Ym - Py) / ca.repmat(ca.DM(scale), 1, N)
        res.append(ca.vec(E))
        sims.append(Ym)
        P_parts += syms
        P_vals += vals
        n_obs += N * ny
    R = ca.vertcat(*res)
    Psym = ca.vertcat(*[ca.vec(a) for a in P_parts])
    Pval = np.concatenate([np.asarray(a, dtype=float).ravel(order="F") for a in P_vals])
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
    solver = ca.nlpsol("qcar_ext_fit", "ipopt", {"x": X, "p": Psym, "f": f}, opts)

    def solve(xs_, lb, ub):
        sol = solver(x0=xs_, lbx=lb, ubx=ub, p=Pval)
        st = solver.stats()
        # one evaluation: cost, gradient and Gauss-Newton matrix (IPOPT's callbacks)
        cb = ("nlp_f", "nlp_grad_f", "nlp_hess_l")
        return (np.asarray(sol["x"]).ravel(), float(sol["f"]), st, int(st.get("n_call_nlp_grad_f", 0)),
                float(sum(st.get(f"t_wall_{k}", 0.0) for k in cb)),
                float(sum(st.get(f"t_proc_{k}", 0.0) for k in cb)))

    fJ = ca.Function("qcar_ext_jr", [X, Psym], [J, R, *sims])

    def final(xo):
        outs = fJ(xo, Pval)
        Jn, Rn = np.asarray(outs[0]), np.asarray(outs[1]).ravel()
        return float(Rn @ Rn), Jn.T @ Jn, [np.asarray(outs[2 + r]) for r in range(len(recs))]

    return solve, final
