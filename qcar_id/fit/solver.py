"""IPOPT through CasADi on a least-squares problem given as (cost, J'e, J'J).

The NLP is ``min 0.5 cost(x) / n_obs`` subject to box bounds on ``x``; its
parameter ``p`` (the ``nlpsol`` parameter) is ``[n_obs, p_ref (7)]``.  The
samples of the records do not pass through IPOPT: each :meth:`SolverHandle.solve`
hands the problem's data (one array per record, see ``packed`` of the problem
objects in :mod:`~qcar_id.fit.timedomain` and :mod:`~qcar_id.fit.freqdomain`)
to the evaluator for the duration of that solve, and the evaluator drives the
compiled functions over them where they lie (:meth:`casadi.Function.buffer`).
Passing an hour at 1 kHz (43 M numbers) through ``p`` had CasADi hold several
copies of it (``nlpsol`` work vectors, the Hessian callback's copy): 0.35 GB
of a 0.69 GB peak at 600 s.
:class:`casadi.Callback` objects hand IPOPT the objective, its exact gradient
``J'e`` and the Gauss-Newton Hessian ``J'J``, all from one evaluation of the
problem (memoised per point), so one pass over the data serves every callback
of an iteration.

A solver is built once per problem *structure* (the compiled functions and
the sizes, :meth:`kernel` of the problem; no data) and option set, and then
called for every start and every record of that structure with new data.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections import OrderedDict

import casadi as ca
import numpy as np

from .._io import INTERRUPTED, check_interrupt, deferred_interrupts

__all__ = ["SolverHandle", "get_solver"]


class _Memo:
    """One evaluation of the problem per point ``(x, p)``, shared by the three callbacks.

    Holds the data-free evaluator, the last value and, during a solve only,
    the data of that solve (:meth:`reset` sets them, every
    :meth:`SolverHandle.solve` calls it and drops the data when IPOPT returns).
    The key is ``x`` and ``p`` (eight numbers).
    """

    def __init__(self, kernel):
        self.kernel = kernel
        self.reset()

    def reset(self, on_eval=None, data=None):
        self.key = None
        self.data = data
        self.val = None
        self.raw = None  # (x, cost, J'e, J'J) of the last evaluation, unnormalised
        self.raw_residuals = None
        self.n_evals = 0
        self.t_eval = 0.0
        self.on_eval = on_eval

    def eval(self, xbuf, pbuf):
        x = np.frombuffer(xbuf, dtype=float)
        P = np.frombuffer(pbuf, dtype=float)
        key = (x.tobytes(), P.tobytes())
        if key != self.key:
            if self.data is None:
                raise RuntimeError("the fit's solver was called outside SolverHandle.solve (no data)")
            t = time.perf_counter()
            cost, g, H = self.kernel.evaluate(x.copy(), P.copy(), self.data)
            self.raw = (x.copy(), cost, g, H)
            # what a kernel kept of this evaluation besides (cost, g, H): per record, its
            # residuals (frequency domain) or None
            self.raw_residuals = getattr(self.kernel, "last_residuals", None)
            self.t_eval += time.perf_counter() - t
            self.n_evals += 1
            n = P[0]  # n_obs
            self.val = (0.5 * cost / n, g / n, H / n)
            self.key = key
            if self.on_eval is not None:
                self.on_eval(self.n_evals, self.val[0])
        return self.val


class _Base(ca.Callback):
    def __init__(self, memo, nv, npar):
        ca.Callback.__init__(self)
        self.memo, self.nv, self.npar = memo, nv, npar

    def eval_buffer(self, arg, res):
        return self._eval(arg, res)

    def has_eval_buffer(self):
        return True

    def get_n_out(self):
        return 1


class _F(_Base):
    def __init__(self, memo, nv, npar):
        super().__init__(memo, nv, npar)
        self.construct("qcar_f", {"enable_fd": False})

    def get_n_in(self):
        return 2

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.nv if i == 0 else self.npar, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, 1)

    def _eval(self, arg, res):
        np.frombuffer(res[0], dtype=float)[:] = self.memo.eval(arg[0], arg[1])[0]
        return 0

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _G(self.memo, self.nv, self.npar, name, opts)
        return self._jac


class _G(_Base):
    """Jacobian of the objective: ``J'e / n_obs`` in ``x``; structurally zero in ``p``
    (nothing differentiates the fit with respect to its data)."""

    def __init__(self, memo, nv, npar, name, opts):
        super().__init__(memo, nv, npar)
        self.construct(name, {**opts, "enable_fd": False})

    def get_n_in(self):
        return 3

    def get_n_out(self):
        return 2

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense((self.nv, self.npar, 1)[i], 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, self.nv) if i == 0 else ca.Sparsity(1, self.npar)

    def _eval(self, arg, res):
        np.frombuffer(res[0], dtype=float)[:] = self.memo.eval(arg[0], arg[1])[1]
        return 0


class _H(_Base):
    def __init__(self, memo, nv, npar):
        super().__init__(memo, nv, npar)
        self._tril = np.tril_indices(nv)
        self.construct("qcar_gn_hessian", {"enable_fd": False})

    def get_n_in(self):
        return 2

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.nv if i == 0 else self.npar, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.upper(self.nv)

    def _eval(self, arg, res):
        H = self.memo.eval(arg[0], arg[1])[2]
        # nonzeros of the upper triangle, column-major = lower triangle of H.T row-major
        np.frombuffer(res[0], dtype=float)[:] = np.triu(H).T[self._tril]
        return 0


class _Stop(ca.Callback):
    """IPOPT's iteration callback: a non-zero answer stops the solve (after a Ctrl-C)."""

    def __init__(self, memo, nv, npar):
        ca.Callback.__init__(self)
        self.memo = memo
        self._sp = [ca.Sparsity.dense(nv, 1), ca.Sparsity.dense(1, 1), ca.Sparsity(0, 1),
                    ca.Sparsity.dense(nv, 1), ca.Sparsity(0, 1), ca.Sparsity.dense(npar, 1)]
        self.construct("qcar_stop", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        return self._sp[i]

    def eval(self, arg):
        # the package's one interrupt flag (qcar_id._io): 1 asks IPOPT to stop at once
        return [1.0 if INTERRUPTED[0] else 0.0]


class SolverHandle:
    """A built IPOPT solver for one problem structure; the data come with each solve."""

    def __init__(self, kernel, opts: dict, *, verbose: bool = False):
        self.verbose = verbose
        self.nv = nv = kernel.nv
        self.npar = npar = kernel.npar
        self.memo = _Memo(kernel)
        self._f = _F(self.memo, nv, npar)
        self._h = _H(self.memo, nv, npar)
        x = ca.MX.sym("x", nv)
        p = ca.MX.sym("p", npar)
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", 0, 1)
        hess = ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [lam_f * self._h(x, p)],
                           ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
        self._stop = _Stop(self.memo, nv, npar)
        self.solver = ca.nlpsol("qcar_fit", "ipopt", {"x": x, "p": p, "f": self._f(x, p)},
                                {**opts, "hess_lag": hess, "iteration_callback": self._stop})
        self._in = self.solver.name_in()
        self._out = self.solver.name_out()

    @property
    def n_evals(self) -> int:
        """Problem evaluations of the last solve."""
        return self.memo.n_evals

    @property
    def t_eval(self) -> float:
        """Seconds spent evaluating the problem in the last solve."""
        return self.memo.t_eval

    def evaluated_at(self, x):
        """``(cost, J'e, J'J)`` (unnormalised) of the last solve's last evaluation when it
        was at ``x`` (IPOPT's answer usually is), else ``None``: saves one evaluation."""
        raw = self.memo.raw
        if raw is None or not np.array_equal(raw[0], np.asarray(x, dtype=float)):
            return None
        return raw[1], raw[2].copy(), raw[3].copy()

    def residuals_at(self, x):
        """Per record, the residuals the kernels kept of the last solve's last evaluation
        (``None`` for a record that keeps none) when it was at ``x``, else ``None``."""
        raw = self.memo.raw
        if raw is None or not np.array_equal(raw[0], np.asarray(x, dtype=float)):
            return None
        return self.memo.raw_residuals

    def solve(self, x0, lbx, ubx, p, data, on_eval=None, lam_x0=None):
        """Solve from ``x0`` with the NLP parameter ``p`` and the problem's ``data``.

        ``p`` is ``[n_obs, p_ref (7)]``; ``data`` is what the kernel's ``evaluate``
        takes as its third argument (read where it lies, not copied, dropped when the
        solve returns).  ``lam_x0``: bound multipliers to start from (a solver built
        with ``warm=True``; :attr:`lam_x` of an earlier solve), else zeros.

        Returns
        -------
        x : ndarray
            Solution (scaled variables).
        f : float
            Objective at ``x``.
        stats : dict
            ``solver.stats()`` of this solve.
        wall : float
            Wall time, s.
        """
        p = np.ascontiguousarray(p, dtype=float)
        if p.shape != (self.npar,):
            raise ValueError(f"p has shape {p.shape}, the solver expects ({self.npar},)")
        self.memo.reset(on_eval, data)
        args = {"x0": x0, "lbx": lbx, "ubx": ubx, "p": p}
        if lam_x0 is not None:
            args["lam_x0"] = lam_x0
        arrays = [np.ascontiguousarray(args.get(n, np.zeros(self.solver.nnz_in(i))), dtype=float)
                  for i, n in enumerate(self._in)]
        res = {n: np.zeros(self.solver.nnz_out(i)) for i, n in enumerate(self._out)}
        buf, run = self.solver.buffer()
        for i, a in enumerate(arrays):
            buf.set_arg(i, memoryview(a))
        for i, n in enumerate(self._out):
            buf.set_res(i, memoryview(res[n]))
        t = time.perf_counter()
        try:
            # an interrupt during the solve is only noted; the iteration callback (_Stop)
            # reads the note and IPOPT stops ("User_Requested_Stop"), then it is raised
            with _stdout_to_stderr(self.verbose), deferred_interrupts():
                run()
            wall = time.perf_counter() - t
            st = buf.stats()
        finally:
            del buf, run
            self.memo.key = self.memo.val = self.memo.data = None  # nothing of this solve outlives it
        # a solve stopped by an interrupt is never a result: the interrupt is raised here
        check_interrupt()
        #: the bound multipliers of this solve (a warm start of another solve)
        self.lam_x = res["lam_x"].copy()
        return res["x"].copy(), float(res["f"][0]), st, wall


@contextlib.contextmanager
def _stdout_to_stderr(active: bool):
    """IPOPT writes its log to the C stdout; with ``--json`` stdout holds the result
    document, so the log goes to stderr (file descriptor 2) while it runs."""
    if not active:
        yield
        return
    sys.stdout.flush()
    # CasADi's Python build prints through sys.stdout; a C library may write to fd 1
    with contextlib.redirect_stdout(sys.stderr):
        try:
            out_fd, err_fd = sys.__stdout__.fileno(), sys.__stderr__.fileno()
        except (AttributeError, OSError, ValueError):  # no real descriptors (embedded)
            yield
            return
        saved = os.dup(out_fd)
        try:
            os.dup2(err_fd, out_fd)
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, out_fd)
            os.close(saved)


_SOLVERS: OrderedDict[tuple, SolverHandle] = OrderedDict()
_MAX_SOLVERS = 16


def get_solver(kernel, *, tol: float, max_iter: int, verbose: bool, warm: bool = False) -> SolverHandle:
    """The cached solver for the problem structure ``kernel`` (built on first use).

    Parameters
    ----------
    kernel : object
        Data-free evaluator: ``nv`` variables, ``npar`` parameters, a hashable
        ``signature`` and ``evaluate(x, p, data) -> (cost, J'e, J'J)`` (dimensionless).
    tol : float
        IPOPT tolerance on the normalised objective.
    max_iter : int
        IPOPT iteration limit per solve.
    verbose : bool
        Show IPOPT's output.
    warm : bool
        Start from a given point and bound multipliers (``lam_x0`` of
        :meth:`SolverHandle.solve`) near the solution: IPOPT's warm start, the
        point pushed off its bounds by 1e-6 instead of 1e-2 (of the bound or the
        interval), so it does not step back from where it already is; the barrier
        parameter starts at the cold solve's 1e-9, so a parameter on its bound ends
        at the same barrier point as in a cold solve.

    Returns
    -------
    SolverHandle
    """
    key = (kernel.signature, tol, max_iter, verbose, warm)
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
            # CasADi's own "NaN detected" lines; fit_records says in words which start failed
            "show_eval_warnings": bool(verbose),
        }
        if warm:
            # the given point and multipliers, pushed 1e-6 off the bounds, and the barrier
            # parameter starting where a cold solve's starts (1e-9): a parameter on its bound
            # ends at the cold solve's last barrier point (0 difference on the shipped
            # records); mu 1e-11 took 3 instead of 5 iterations but ended up to 3e-8 from it
            opts.update({"ipopt.warm_start_init_point": "yes",
                         "ipopt.warm_start_bound_push": 1e-6, "ipopt.warm_start_bound_frac": 1e-6,
                         "ipopt.warm_start_mult_bound_push": 1e-6})
        h = SolverHandle(kernel, opts, verbose=verbose)
        _SOLVERS[key] = h
        while len(_SOLVERS) > _MAX_SOLVERS:  # bounded: one entry per record length and shape
            _SOLVERS.popitem(last=False)
    else:
        _SOLVERS.move_to_end(key)
    return h
