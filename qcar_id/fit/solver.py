"""IPOPT through CasADi on a least-squares problem given as (cost, J'e, J'J).

The NLP is ``min 0.5 cost(V) / n_obs`` subject to box bounds on ``V``.  CasADi
:class:`casadi.Callback` objects hand IPOPT the objective, its exact gradient
``J'e`` and the Gauss-Newton Hessian ``J'J``, all from one evaluation of the
problem (memoised per point), so one pass over the data serves every callback
of an iteration.  One solver is built per number of variables and option set
and reused: the data live in the problem object that the solver's callbacks
point to (:meth:`SolverHandle.bind`).
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

__all__ = ["SolverHandle", "get_solver"]


class _Holder:
    def __init__(self):
        self.problem = None
        self.key = None
        self.val = None
        self.n_evals = 0
        self.t_eval = 0.0
        self.on_eval = None

    def eval(self, V):
        V = np.asarray(V, dtype=float).ravel()
        k = V.tobytes()
        if k != self.key:
            t = time.perf_counter()
            cost, g, H = self.problem.evaluate(V)
            self.t_eval += time.perf_counter() - t
            self.n_evals += 1
            n = self.problem.n_obs
            self.val = (0.5 * cost / n, g / n, H / n)
            self.key = k
            if self.on_eval is not None:
                self.on_eval(self.n_evals, self.val[0])
        return self.val


class _F(ca.Callback):
    def __init__(self, h, nv):
        ca.Callback.__init__(self)
        self.h, self.nv = h, nv
        self.construct("qcar_f", {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.nv, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, 1)

    def eval(self, args):
        return [self.h.eval(args[0])[0]]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _G(self.h, self.nv, name, opts)
        return self._jac


class _G(ca.Callback):
    def __init__(self, h, nv, name, opts):
        ca.Callback.__init__(self)
        self.h, self.nv = h, nv
        self.construct(name, {**opts, "enable_fd": False})

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.nv, 1) if i == 0 else ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, self.nv)

    def eval(self, args):
        return [ca.DM(self.h.eval(args[0])[1]).T]


class _H(ca.Callback):
    def __init__(self, h, nv):
        ca.Callback.__init__(self)
        self.h, self.nv = h, nv
        self.construct("qcar_gn_hessian", {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.nv, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.upper(self.nv)

    def eval(self, args):
        H = self.h.eval(args[0])[2]
        return [ca.DM(ca.Sparsity.upper(self.nv), np.triu(H).T[np.tril_indices(self.nv)])]


class SolverHandle:
    """A built IPOPT solver and the holder its callbacks read the problem from."""

    def __init__(self, nv: int, opts: dict):
        self.nv = nv
        self.holder = _Holder()
        self._f = _F(self.holder, nv)
        self._h = _H(self.holder, nv)
        x = ca.MX.sym("x", nv)
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", 0, 1)
        p = ca.MX.sym("p", 0, 1)
        hess = ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [lam_f * self._h(x)],
                           ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
        self.solver = ca.nlpsol("qcar_fit", "ipopt", {"x": x, "f": self._f(x)},
                                {**opts, "hess_lag": hess})

    def bind(self, problem, on_eval=None):
        h = self.holder
        h.problem, h.key, h.val, h.n_evals, h.t_eval, h.on_eval = problem, None, None, 0, 0.0, on_eval

    def solve(self, x0, lbx, ubx):
        t = time.perf_counter()
        sol = self.solver(x0=x0, lbx=lbx, ubx=ubx)
        wall = time.perf_counter() - t
        st = self.solver.stats()
        return np.asarray(sol["x"]).ravel(), float(sol["f"]), st, wall


_SOLVERS: dict[tuple, SolverHandle] = {}


def get_solver(nv: int, *, tol: float, max_iter: int, verbose: bool) -> SolverHandle:
    """The cached solver for ``nv`` variables (built on first use)."""
    key = (nv, tol, max_iter, verbose)
    h = _SOLVERS.get(key)
    if h is None:
        opts = {
            "ipopt.print_level": 5 if verbose else 0,
            "print_time": bool(verbose),
            "ipopt.sb": "yes",
            "ipopt.tol": tol,
            "ipopt.acceptable_tol": max(tol * 100, 1e-8),
            "ipopt.max_iter": max_iter,
            # barrier start: a small mu and bound multipliers mu/slack (not 1) let the first
            # steps be Gauss-Newton steps; measured 6-8 instead of 16 iterations from 10 % off
            "ipopt.mu_init": 1e-9,
            "ipopt.bound_mult_init_method": "mu-based",
            "ipopt.hessian_constant": "no",
            "error_on_fail": False,
        }
        h = SolverHandle(nv, opts)
        _SOLVERS[key] = h
    return h
