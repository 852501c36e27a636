"""The extended Kalman filter of a fitted model structure (:class:`ExtendedKalman`).

Split from :mod:`qcar_id.estimator.extended` (which re-exports it); the equations are in the
class docstring, the measured behaviour with friction in docs/extensions.md.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..structure import ModelStructure
from .base import check_inputs

__all__ = ["FRICTION_SLOPES", "ExtendedKalman"]


def _shift(x: np.ndarray, tau_samples: float) -> np.ndarray:
    """``x`` delayed by ``tau_samples`` (negative: advanced), held at the ends."""
    from ..extended import delay_output

    return delay_output(np.asarray(x, dtype=float), tau_samples)


#: Where the EKF uses the slope of the friction: nowhere (default), in the measurement
#: Jacobian, or also in the covariance prediction.
FRICTION_SLOPES = ("none", "measurement", "full")
#: Largest friction slope over one sample (``sum F_f / (m v_eff) / fs``) the filter runs with:
#: a friction held over the sample (explicit in it) is stable below 2 (on the tabletop rig of
#: issue 27, 2.2-2.3 at 60-80 Hz scored 4 dB worse on ``F_t`` than the linear filter).
FRICTION_STEP_MAX = 2.0
#: Compiled EKF steps by (kind, extensions' flags, [friction slope,] n states, m measurements).
_STEPS: dict = {}
#: The extension parameters in a compiled step's parameter vector.
_NAMES = ("Ff_s", "Ff_u", "Ff_su", "b_sr", "k3_s", "k3_u", "b_s", "v_eps")
#: The steady-state filter's friction velocity scales (prior, posterior), m/s.
_VEFF = ("ve0_s", "ve0_u", "ve0_su", "ve1_s", "ve1_u", "ve1_su")
#: Samples per call of a compiled chunk (the loop over them in C).
CHUNK = 1024


def _pattern(masks: dict) -> tuple:
    """A hashable key of the nonzero patterns ``masks`` (boolean arrays)."""
    return tuple((k, v.shape, np.packbits(v).tobytes()) for k, v in masks.items())


class _Steps:
    """A per-sample step ``(x, u, par) -> (x_next, z)`` and its loop over a record.

    The loop over :data:`CHUNK` samples (``mapaccum``) is generated as C with the step and
    compiled through the cache of :mod:`qcar_id.fit._compile`, so the samples of a chunk run
    without returning to CasADi's virtual machine (the last chunk padded).  Without a
    compiler (or with ``QCAR_ID_NO_COMPILE=1``) it is the interpreted function: same
    numbers, slower (one warning line per process says so,
    :func:`qcar_id.fit._compile.warn_interpreted`).
    """

    def __init__(self, step) -> None:
        self.step = step
        self._chunk = None
        self.how = None

    def _build(self) -> None:
        import casadi as ca

        from ..fit._compile import compiled

        st = self.step
        x, U, par = ca.MX.sym("x", st.size1_in(0)), ca.MX.sym("u", st.size1_in(1), CHUNK), \
            ca.MX.sym("par", st.size1_in(2))
        # the parameters repeated per sample inside the compiled code (mapaccum maps every input
        # it does not accumulate; a column broadcast at the call costs 10x the step)
        inner = st.mapaccum(CHUNK)(x, U, ca.repmat(par, 1, CHUNK))
        self._chunk, self.how = compiled(ca.Function(f"{st.name()}_chunk", [x, U, par], inner))

    def run(self, x0: np.ndarray, U: np.ndarray, par: np.ndarray) -> np.ndarray:
        """The estimates ``z`` of every sample (N x nz) from state ``x0`` over inputs ``U``
        (one column per sample)."""
        if self._chunk is None:
            self._build()
        N = U.shape[1]
        # the last chunk padded with zeros: the filter is causal, so its first samples' outputs
        # do not see the padding (one compiled function for every record length)
        Up = np.zeros((U.shape[0], -(-N // CHUNK) * CHUNK))
        Up[:, :N] = U
        x, out = x0, []
        for a in range(0, N, CHUNK):
            xs, z = self._chunk(x, Up[:, a:a + CHUNK], par)
            x = xs[:, -1]
            out.append(np.asarray(z))
        return np.hstack(out)[:, :N].T


def _sech2(z: float) -> float:
    """``1 / cosh(z)^2``, safe for large ``|z|``."""
    return 0.0 if abs(z) > 350.0 else 1.0 / math.cosh(z) ** 2


def _friction(F: float, v: float, ve: float) -> tuple[float, float]:
    """Smooth Coulomb friction ``F tanh(v / ve)`` (N) and its slope in ``v`` (N s/m)."""
    z = v / ve
    return F * math.tanh(z), F * _sech2(z) / ve


class ExtendedKalman:
    """The Kalman estimator with the extensions of a fitted structure: an extended Kalman filter.

    The continuous model is the linear design's augmented model (car, road and ``F_d``
    shaping filters, biases) plus the forces the extensions add on the sprung and on the
    unsprung mass, ``f(x) = [f_s, f_u]`` (N): friction ``-Ff_s T(v_s)``, ``-Ff_u T(v_u)``,
    ``+-Ff_su T(v_u - v_s)`` (``T(v) = tanh(v / v_eps)``), the asymmetric damper and the
    cubic suspension spring (``+-dF_s``), the cubic tire term ``k3_u e^3`` on the unsprung
    mass and in ``F_t`` (``e = w - x_u`` with ``w`` the road state).  Per sample, with the
    record's accelerations ``y`` (and the pseudo-measurements of the design)::

        H_k  = C + D2 J(x_k|k-1)                 measurement Jacobian
        K_k  = P_k|k-1 H_k' (H_k P_k|k-1 H_k' + R)^-1
        x_k|k = x_k|k-1 + K_k (y_k - C x - D F_c - D2 f(x_k|k-1))
        P_k|k = (I - K_k H_k) P_k|k-1 (I - K_k H_k)' + K_k R K_k'     (Joseph form)
        x_k+1|k = Ad x_k|k + Bd F_c + Bd2 f(x_k|k)                    (forces held over the sample)
        P_k+1|k = F_k P_k|k F_k' + Qd,   F_k = Ad + Bd2 J(x_k|k)

    with ``J = df/dx`` at the estimate (``Ad, Bd, C, D, Qd, R`` the linear design's, ``Bd2``,
    ``D2`` the zero-order-hold and feedthrough columns of the two forces).  Each friction
    and the blend of the asymmetric damper are evaluated at their mean over the estimate's
    error: for ``v ~ N(v_hat, sigma^2)`` the mean of ``tanh(v / v_eps)`` is close to
    ``tanh(v_hat / v_eff)``, ``v_eff = sqrt(v_eps^2 + (pi/2) sigma^2)`` (equal slopes at zero of
    erf and tanh), ``sigma`` from the current covariance (prior in the measurement,
    posterior in the prediction).  The slope of that averaged friction, ``F_f / v_eff`` at
    ``v = 0`` (about 20 kN s/m for 1 % of the static load), is by default kept out of ``J``
    (``friction_slope="none"``): in the gain it makes the filter believe a stiff switching
    damper at every velocity reversal and drives ``w`` and ``F_t`` adrift below 0.5 Hz
    (docs/extensions.md, numbers per band); ``"measurement"`` puts it into ``H_k``,
    ``"full"`` also into ``F_k``.  The smooth extensions (asymmetric damper, cubic springs,
    cubic tire) are always in ``J``.  The filter starts at rest with the linear design's
    steady-state covariance (``P0`` to give another), so without extension forces (and for
    friction alone with ``"none"``) the gain stays the linear design's steady-state gain.

    ``relinearise=False`` gives the former filter: the forces as known inputs at the state
    estimate with the linear design's steady-state gain (averaging with the steady-state
    covariance).  Measured channels delayed by the structure (``delay=a_s``,
    ``delay=a_u``) are advanced first, as in :class:`ExtendedOpenLoop`.  Batch form only
    (a per-sample step).

    Parameters
    ----------
    est : KalmanEstimator
        The linear design (its levels derived from the record as usual).
    structure : ModelStructure
        Extensions and their values, SI.
    relinearise : bool
        Time-varying gain from the covariance propagated with the Jacobian (default), or
        the linear design's steady-state gain.
    P0 : ndarray, optional
        Initial prior covariance (state units); default the design's steady-state ``P``.
    friction_slope : {"none", "measurement", "full"}
        Where the friction's slope enters the Jacobian (see above).
    backend : {"casadi", "numpy"}
        The compiled CasADi step over the record (default; the loop over each chunk of
        :data:`CHUNK` samples generated as C with the step, see :class:`_Steps`) or a numpy
        loop (same numbers to 1e-9; the one with ``keep_gain``).
    """

    name = "kalman"

    def __init__(self, est, structure: ModelStructure, *, relinearise: bool = True,
                 P0: np.ndarray | None = None, friction_slope: str = "none",
                 backend: str = "casadi") -> None:
        from scipy.signal import cont2discrete

        from ..model import OUTPUTS, state_space
        from .kalman.model import augment

        if structure.hystereses:  # its state is x_s v_s x_u v_u and the road's: no bristle
            from ..errors import ParameterError

            raise ParameterError(
                f"{','.join(e for e in structure.extensions if e.startswith('hysteresis='))}: the "
                "Kalman estimator has no Dahl bristle state; evaluate this model with --estimator "
                "open-loop (it integrates the bristle along its velocity estimate)")
        self.est, self.structure = est, structure
        self.relinearise = bool(relinearise)
        if friction_slope not in FRICTION_SLOPES:
            raise ValueError(f"friction_slope must be one of {', '.join(FRICTION_SLOPES)}, "
                             f"got {friction_slope!r}")
        self.friction_slope = friction_slope
        if backend not in ("casadi", "numpy"):
            raise ValueError(f"backend must be 'casadi' or 'numpy', got {backend!r}")
        self.backend = backend
        self.settings = est.settings
        d = est.design
        p = est.params
        s = d.settings
        aug = augment(p, s, d.fs, float(s.road_scale), float(s.fd_scale))
        _, B4, _, D4 = state_space(p)
        n = d.Ad.shape[0]
        # known forces on the sprung mass alone (the F_d column) and on the unsprung mass alone
        # (F_d minus F_c: F_c pushes the sprung mass up and the unsprung mass down)
        B2 = np.zeros((n, 2))
        B2[:4, 0] = B4[:, 2]
        B2[:4, 1] = B4[:, 2] - B4[:, 3]
        self._Bd2 = cont2discrete((aug.A, B2, d.C, np.zeros((d.C.shape[0], 2))), 1.0 / d.fs,
                                  method="zoh")[1]
        iy = [OUTPUTS.index("a_s"), OUTPUTS.index("a_u")]
        self._D2 = np.zeros((d.C.shape[0], 2))
        self._D2[:2, 0] = D4[iy, 2]
        self._D2[:2, 1] = D4[iy, 2] - D4[iy, 3]
        self._Hw = np.asarray(d.H[0], dtype=float)  # the road w from the state
        self.liftoff_handling = None
        self.P0 = np.array(d.P if P0 is None else P0, dtype=float)
        self._P0_is_steady = P0 is None
        if self.P0.shape != (n, n):
            raise ValueError(f"P0 must be {n} x {n}, got {self.P0.shape}")
        th = structure.values
        self._veps = th.get("v_eps", 1e-3)
        self._cubic_tire = structure.has("spring=cubic") and th.get("k3_u", 0.0) != 0.0
        fr = structure.frictions
        self._flags = ("sprung" in fr, "unsprung" in fr, "suspension" in fr,
                       structure.has("damper=asymmetric"), structure.has("spring=cubic"),
                       self._cubic_tire)
        self._const = {**{k: float(v) for k, v in th.items()}, "b_s": float(p.b_s)}
        # the steady-state filter averages over the steady-state covariances
        Ppost = (np.eye(n) - d.K @ d.C) @ d.P
        self._veff_ss = [self.veff(P) for P in (d.P, Ppost)]
        self.friction_step = max(self._friction_rate(v) for v in self._veff_ss) / d.fs
        if self.friction_step > FRICTION_STEP_MAX:
            from ..errors import ParameterError

            v = self._veff_ss[1]
            raise ParameterError(
                f"{','.join(structure.extensions)}: the averaged friction's slope over one sample, "
                f"sum of F_f / (m v_eff) / fs, is {self.friction_step:.2f} at {d.fs:g} Hz (v_eff "
                f"{1e3 * v['u']:.2g} mm/s unsprung, {1e3 * v['su']:.2g} mm/s across the "
                f"suspension), above {FRICTION_STEP_MAX:g}, the stability limit of the friction held "
                "over each sample in the extended Kalman filter: its estimate is not trusted; record "
                "at a higher rate")

    def _friction_rate(self, v: dict[str, float]) -> float:
        """Largest rate the frictions add to the velocities (their slopes over the masses), 1/s:
        the friction held over a sample is stable below 2 / dt of it."""
        th, p, fr = self._const, self.est.params, self.structure.frictions
        r = 0.0
        if "sprung" in fr:
            r += th["Ff_s"] / (p.m_s * v["s"])
        if "unsprung" in fr:
            r += th["Ff_u"] / (p.m_u * v["u"])
        if "suspension" in fr:
            r += th["Ff_su"] / v["su"] * (1.0 / p.m_s + 1.0 / p.m_u)
        return r

    def veff(self, P: np.ndarray) -> dict[str, float]:
        """Velocity scales of the friction averaged over the error of covariance ``P`` (m/s)."""
        return dict(zip(("s", "u", "su"), self._veff3(P), strict=True))

    def _veff3(self, P) -> tuple[float, float, float]:
        c, ve2 = 0.5 * math.pi, self._veps ** 2
        p11, p33 = P[1, 1], P[3, 3]
        return (math.sqrt(ve2 + c * max(p11, 0.0)), math.sqrt(ve2 + c * max(p33, 0.0)),
                math.sqrt(ve2 + c * max(p11 + p33 - 2 * P[1, 3], 0.0)))

    def forces(self, x, veff: dict[str, float] | None = None, jacobian: bool = False,
               friction_only: bool = False):
        """Extension forces on the sprung and unsprung mass at state ``x`` (N), and ``df/dx``.

        Parameters
        ----------
        x : ndarray
            The augmented state (``x_s, v_s, x_u, v_u`` first; m, m/s).
        veff : dict, optional
            Velocity scales ``s``, ``u``, ``su`` of the frictions (m/s); default ``v_eps``.
        jacobian : bool
            Also return the 2 x n Jacobian.
        friction_only : bool
            The frictions' part alone.

        Returns
        -------
        f : ndarray of 2
        J : ndarray of 2 x n (with ``jacobian``)
        """
        ve = (self._veps,) * 3 if veff is None else (veff["s"], veff["u"], veff["su"])
        f, J, Jfr, ffr = self._terms(np.asarray(x, dtype=float), ve)
        if friction_only:
            f, J = ffr, Jfr
        return (f, J) if jacobian else f

    def _terms(self, x, ve):
        """``f``, ``df/dx`` and the frictions' part of both (``Jfr``, ``ffr``) at ``x``."""
        fl, c = self._flags, self._const
        ve_s, ve_u, ve_su = ve
        xs, vs, xu, vu = x[0], x[1], x[2], x[3]
        dd, d = vu - vs, xu - xs
        J = np.zeros((2, x.size))
        # suspension force beyond the linear one (on the sprung mass +) and its slopes in the
        # suspension velocity dd = v_u - v_s and compression d = x_u - x_s
        fr_su = fr_su_dd = ex = ex_dd = ex_d = 0.0
        if fl[2]:
            fr_su, fr_su_dd = _friction(c["Ff_su"], dd, ve_su)
        if fl[3]:
            z = dd / ve_su
            g = 0.5 * (1 + math.tanh(z))
            db = c["b_s"] - c["b_sr"]
            ex += (c["b_sr"] + db * g - c["b_s"]) * dd
            ex_dd += c["b_sr"] + db * g - c["b_s"] + dd * db * 0.5 * _sech2(z) / ve_su
        if fl[4]:
            ex += c["k3_s"] * d ** 3
            ex_d += 3 * c["k3_s"] * d * d
        fr_s = fr_s_v = fr_u = fr_u_v = 0.0
        if fl[0]:
            fr_s, fr_s_v = _friction(c["Ff_s"], vs, ve_s)
        if fl[1]:
            fr_u, fr_u_v = _friction(c["Ff_u"], vu, ve_u)
        ffr = np.array([fr_su - fr_s, -fr_su - fr_u])
        Jfr = np.zeros((2, x.size))
        Jfr[0, 1], Jfr[0, 3] = -fr_su_dd - fr_s_v, fr_su_dd
        Jfr[1, 1], Jfr[1, 3] = fr_su_dd, -fr_su_dd - fr_u_v
        f = ffr + (ex, -ex)
        J[:, :4] = Jfr[:, :4]
        J[0, 0] -= ex_d
        J[0, 2] += ex_d
        J[0, 1] -= ex_dd
        J[0, 3] += ex_dd
        J[1, 0] += ex_d
        J[1, 2] -= ex_d
        J[1, 1] += ex_dd
        J[1, 3] -= ex_dd
        if fl[5]:  # k3_u e^3 on the unsprung mass, e = w - x_u
            e = self._Hw @ x - xu
            f[1] += c["k3_u"] * e ** 3
            g = 3 * c["k3_u"] * e * e
            J[1] += g * self._Hw
            J[1, 2] -= g
        return f, J, Jfr, ffr

    def _advance(self, a_s, a_u, F_c):
        s, th = self.structure, self.structure.values
        fs = self.est.fs
        if "a_s" in s.delays and th["tau_a_s"] > 0:
            a_s = _shift(a_s, -th["tau_a_s"] * fs)
        if "a_u" in s.delays and th["tau_a_u"] > 0:
            a_u = _shift(a_u, -th["tau_a_u"] * fs)
        if F_c is not None and "F_c" in s.delays and th["tau_F_c"] > 0:
            F_c = _shift(F_c, th["tau_F_c"] * fs)
        return a_s, a_u, F_c

    def run(self, a_s, a_u, F_c=None, *, keep_gain: bool = False):
        """The filter over a record: estimates ``Z`` (N x 4: ``w, w_dot, F_t, F_d``) and, with
        ``keep_gain``, the gains (N x n x m) of each sample."""
        N = a_s.size
        Fc = np.zeros(N) if F_c is None else np.asarray(F_c, dtype=float)
        # friction alone, its slope out of the gain, from the steady state: the covariance stays
        # at the design's fixed point, so the gain is the steady-state gain (the steady step)
        steady = (self.relinearise and self.friction_slope == "none" and not any(self._flags[3:])
                  and self._P0_is_steady)
        if self.backend == "casadi" and not keep_gain:
            a_s, a_u = np.asarray(a_s, dtype=float), np.asarray(a_u, dtype=float)
            if steady or not self.relinearise:
                return self._run_steady_compiled(a_s, a_u, Fc), None
            return self._run_casadi(a_s, a_u, Fc), None
        if steady or not self.relinearise:
            return self._run_steady(a_s, a_u, Fc, keep_gain)
        return self._run_ekf(a_s, a_u, Fc, keep_gain)

    def _run_steady(self, a_s, a_u, Fc, keep_gain):
        """The forces as known inputs with the design's steady-state gain."""
        d = self.est.design
        Ad, Bd, C, D, H, K = d.Ad, d.Bd[:, 0], d.C, d.D[:, 0], d.H, d.K
        Bd2, D2, Hw, forces = self._Bd2, self._D2, self._Hw, self.forces
        N, n = a_s.size, Ad.shape[0]
        k3u = self.structure.values.get("k3_u", 0.0) if self._cubic_tire else 0.0
        y = np.zeros(C.shape[0])
        x = np.zeros(n)
        Z = np.empty((N, H.shape[0]))
        gains = np.empty((N, n, C.shape[0])) if keep_gain else None
        ve0, ve1 = self._veff_ss
        for k in range(N):
            y[0], y[1] = a_s[k], a_u[k]
            xp = x + K @ (y - C @ x - D * Fc[k] - D2 @ forces(x, ve0))
            Z[k] = H @ xp
            if k3u:
                Z[k, 2] += k3u * (Hw @ xp - xp[2]) ** 3
            if keep_gain:
                gains[k] = K
            x = Ad @ xp + Bd * Fc[k] + Bd2 @ forces(xp, ve1)
        return Z, gains

    def _run_ekf(self, a_s, a_u, Fc, keep_gain):
        """The relinearised filter, a numpy loop."""
        d = self.est.design
        Ad, Bd, C, D, R, Qd, H = d.Ad, d.Bd[:, 0], d.C, d.D[:, 0], d.R, d.Qd, d.H
        Bd2, D2, Hw = self._Bd2, self._D2, self._Hw
        N, n = a_s.size, Ad.shape[0]
        k3u = self.structure.values.get("k3_u", 0.0) if self._cubic_tire else 0.0
        y = np.zeros(C.shape[0])
        x = np.zeros(n)
        Z = np.empty((N, H.shape[0]))
        gains = np.empty((N, n, C.shape[0])) if keep_gain else None
        P = self.P0.copy()
        slope_h = self.friction_slope != "none"
        slope_f = self.friction_slope == "full"
        terms, veff3 = self._terms, self._veff3
        D2c = D2[:2]  # the forces reach the accelerometers only
        m = C.shape[0]
        for k in range(N):
            y[0], y[1] = a_s[k], a_u[k]
            f, J, Jfr, _ = terms(x, veff3(P))
            if not slope_h:
                J = J - Jfr
            Hk = C.copy()
            Hk[:2] += D2c @ J
            PHt = P @ Hk.T
            S = Hk @ PHt + R
            if m == 2:  # the closed-form inverse of a 2 x 2
                det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
                Si = np.array([[S[1, 1], -S[0, 1]], [-S[1, 0], S[0, 0]]]) / det
            else:
                Si = np.linalg.inv(S)
            K = PHt @ Si
            r = y - C @ x - D * Fc[k]
            r[:2] -= D2c @ f
            xp = x + K @ r
            Pp = P - K @ PHt.T
            Z[k] = H @ xp
            if k3u:
                Z[k, 2] += k3u * (Hw @ xp - xp[2]) ** 3
            if keep_gain:
                gains[k] = K
            f, J, Jfr, _ = terms(xp, veff3(Pp))
            if not slope_f:  # the covariance sees the smooth terms' slopes only
                J = J - Jfr
            F = Ad + Bd2 @ J
            x = Ad @ xp + Bd * Fc[k] + Bd2 @ f
            P = F @ Pp @ F.T + Qd
            P = 0.5 * (P + P.T)
        return Z, gains

    # --- the compiled per-sample steps ---------------------------------------------
    def _ca_model(self, sizes: dict, extra: tuple = (), masks: dict | None = None):
        """The symbolic parameter vector of a compiled step and what it holds.

        ``par`` is the design's matrices of ``sizes`` (column-major), the extension
        parameters :data:`_NAMES` and the ``extra`` scalars, so one compiled object serves every
        record of a structure whose design has the same nonzeros (``masks``, boolean arrays of
        the matrices' nonzeros: only those are in ``par``, and the products skip the design's
        structural zeros).  Returns ``par``, the matrices ``M``, the scalars ``th`` and the
        extension forces ``forces(x, ve) -> (f, f_friction)`` (N on the sprung and unsprung
        mass; the same equations as :meth:`_terms`).
        """
        import casadi as ca

        masks = masks or {}
        nnz = {k: int(masks[k].sum()) if k in masks else a * b for k, (a, b) in sizes.items()}
        par = ca.SX.sym("par", sum(nnz.values()) + len(_NAMES) + len(extra))
        M, i = {}, 0
        for k, (a, b) in sizes.items():
            if k in masks:  # column-major nonzeros, as :meth:`_par` lays them out
                r, c = np.nonzero(masks[k].T)[::-1]
                M[k] = ca.SX(ca.Sparsity.triplet(a, b, r.tolist(), c.tolist()), par[i:i + nnz[k]])
            else:
                M[k] = ca.reshape(par[i:i + a * b], a, b)
            i += nnz[k]
        th = {k: par[i + j] for j, k in enumerate(_NAMES + tuple(extra))}
        fl = self._flags

        def forces(x, ve):
            vs, vu, dd, dx = x[1], x[3], x[3] - x[1], x[2] - x[0]
            fr_s = th["Ff_s"] * ca.tanh(vs / ve[0]) if fl[0] else 0
            fr_u = th["Ff_u"] * ca.tanh(vu / ve[1]) if fl[1] else 0
            fr_su = th["Ff_su"] * ca.tanh(dd / ve[2]) if fl[2] else 0
            ex = 0
            if fl[3]:
                g = 0.5 * (1 + ca.tanh(dd / ve[2]))
                ex = ex + (th["b_sr"] + (th["b_s"] - th["b_sr"]) * g - th["b_s"]) * dd
            if fl[4]:
                ex = ex + th["k3_s"] * dx ** 3
            fu = -fr_su - fr_u - ex
            if fl[5]:
                fu = fu + th["k3_u"] * (ca.mtimes(M["Hw"], x) - x[2]) ** 3
            ffr = ca.vertcat(fr_su - fr_s, -fr_su - fr_u)
            return ca.vertcat(fr_su - fr_s + ex, fu), ffr

        return par, M, th, forces

    def _masks(self, sizes: dict) -> dict:
        """The nonzeros of the design's matrices: the augmented design's structural zeros (the
        road, ``F_d`` and bias blocks: 60 % of ``Ad``) are left out of the compiled products; a
        record whose design has another pattern gets its own object."""
        mats = self._mats()
        return {k: np.asarray(mats[k], dtype=float).reshape(sizes[k]) != 0 for k in sizes}

    def _par(self, sizes: dict, mats: dict, extra=(), masks: dict | None = None) -> np.ndarray:
        """The numbers of :meth:`_ca_model`'s ``par`` for this filter."""
        th = {**self._const, "v_eps": self._veps}
        masks = masks or {}
        cols = []
        for k in sizes:
            v = np.asarray(mats[k], dtype=float).reshape(sizes[k])
            cols.append(v.T[masks[k].T] if k in masks else v.ravel(order="F"))
        return np.concatenate(cols + [np.array([th.get(k, 0.0) for k in _NAMES]),
                                      np.asarray(extra, dtype=float)])

    def _step_function(self):
        """The EKF step as one CasADi function ``(xa, u, par) -> (xa_next, z)``.

        ``xa`` is the prior mean and covariance ``[x; vec(P)]``, ``u`` the sample's
        ``a_s, a_u, F_c``, ``par`` the design's matrices and the extension parameters
        (:meth:`_ca_model`), ``z`` the estimates
        ``w, w_dot, F_t, F_d`` from the posterior mean.  Same equations as the numpy loop of
        :meth:`run` (``backend="numpy"``).
        """
        import casadi as ca

        d = self.est.design
        n, m = d.Ad.shape[0], d.C.shape[0]
        sizes = {"Ad": (n, n), "Bd": (n, 1), "Bd2": (n, 2), "C": (m, n), "D": (m, 1),
                 "D2": (2, 2), "R": (m, m), "Qd": (n, n), "H": (4, n), "Hw": (1, n)}
        masks = self._masks(sizes)
        key = ("ekf", self._flags, self.friction_slope, n, m, _pattern(masks))
        cached = _STEPS.get(key)
        if cached is not None:
            return cached
        par, M, th, forces = self._ca_model(sizes, (), masks)
        fl = self._flags
        xs_ = ca.SX.sym("x", n)
        ve_ = ca.SX.sym("ve", 3)
        f_, ffr_ = forces(xs_, ve_)
        ffun = ca.Function("f", [xs_, ve_, par], [f_, ca.jacobian(f_, xs_), ca.jacobian(ffr_, xs_)])

        def veff(P):
            c, ve2 = 0.5 * math.pi, th["v_eps"] ** 2
            return ca.vertcat(ca.sqrt(ve2 + c * ca.fmax(P[1, 1], 0)), ca.sqrt(ve2 + c * ca.fmax(P[3, 3], 0)),
                              ca.sqrt(ve2 + c * ca.fmax(P[1, 1] + P[3, 3] - 2 * P[1, 3], 0)))

        xa = ca.SX.sym("xa", n + n * n)
        u = ca.SX.sym("u", 3)
        x, P = xa[:n], ca.reshape(xa[n:], n, n)
        pad = ca.SX(m - 2, 2)
        D2 = ca.vertcat(M["D2"], pad)
        f, J, Jfr = ffun(x, veff(P), par)
        if self.friction_slope == "none":
            J = J - Jfr
        Hk = M["C"] + ca.mtimes(D2, J)
        PHt = ca.mtimes(P, Hk.T)
        S = ca.mtimes(Hk, PHt) + M["R"]
        K = ca.mtimes(PHt, ca.inv(S))
        y = ca.vertcat(u[0], u[1], ca.SX(m - 2, 1))
        xp = x + ca.mtimes(K, y - ca.mtimes(M["C"], x) - M["D"] * u[2] - ca.mtimes(D2, f))
        Pp = P - ca.mtimes(K, PHt.T)
        z = ca.mtimes(M["H"], xp)
        if fl[5]:
            z[2] = z[2] + th["k3_u"] * (ca.mtimes(M["Hw"], xp) - xp[2]) ** 3
        f, J, Jfr = ffun(xp, veff(Pp), par)
        if self.friction_slope != "full":
            J = J - Jfr
        F = M["Ad"] + ca.mtimes(M["Bd2"], J)
        xn = ca.mtimes(M["Ad"], xp) + M["Bd"] * u[2] + ca.mtimes(M["Bd2"], f)
        Pn = ca.mtimes(ca.mtimes(F, Pp), F.T) + M["Qd"]
        Pn = 0.5 * (Pn + Pn.T)
        step = ca.Function("qcar_ekf_step", [xa, u, par], [ca.vertcat(xn, ca.reshape(Pn, n * n, 1)), z])
        _STEPS[key] = (_Steps(step), sizes, masks)
        return _STEPS[key]

    def _steady_function(self):
        """The steady-state-gain step as one CasADi function ``(x, u, par) -> (x_next, z)``.

        The equations of :meth:`_run_steady` (the forces as known inputs at the estimate, the
        design's gain ``K``; the friction averaged with the steady-state ``v_eff`` of the
        prior and of the posterior, the six ``extra`` scalars of ``par``).  Friction alone
        with its slope out of the gain runs this (the relinearised covariance stays at the
        design's fixed point, so its gain is ``K``).
        """
        import casadi as ca

        d = self.est.design
        n, m = d.Ad.shape[0], d.C.shape[0]
        sizes = {"Ad": (n, n), "Bd": (n, 1), "Bd2": (n, 2), "C": (m, n), "D": (m, 1),
                 "D2": (2, 2), "K": (n, m), "H": (4, n), "Hw": (1, n)}
        masks = self._masks(sizes)
        key = ("steady", self._flags, n, m, _pattern(masks))
        cached = _STEPS.get(key)
        if cached is not None:
            return cached
        par, M, th, forces = self._ca_model(sizes, _VEFF, masks)
        ve0 = ca.vertcat(*(th[k] for k in _VEFF[:3]))
        ve1 = ca.vertcat(*(th[k] for k in _VEFF[3:]))
        x = ca.SX.sym("x", n)
        u = ca.SX.sym("u", 3)
        D2 = ca.vertcat(M["D2"], ca.SX(m - 2, 2))
        y = ca.vertcat(u[0], u[1], ca.SX(m - 2, 1))
        xp = x + ca.mtimes(M["K"], y - ca.mtimes(M["C"], x) - M["D"] * u[2]
                           - ca.mtimes(D2, forces(x, ve0)[0]))
        z = ca.mtimes(M["H"], xp)
        if self._flags[5]:
            z[2] = z[2] + th["k3_u"] * (ca.mtimes(M["Hw"], xp) - xp[2]) ** 3
        xn = ca.mtimes(M["Ad"], xp) + M["Bd"] * u[2] + ca.mtimes(M["Bd2"], forces(xp, ve1)[0])
        step = ca.Function("qcar_ekf_steady", [x, u, par], [xn, z], {"cse": True})
        _STEPS[key] = (_Steps(step), sizes, masks)
        return _STEPS[key]

    def _mats(self) -> dict:
        d = self.est.design
        return {"Ad": d.Ad, "Bd": d.Bd[:, :1], "Bd2": self._Bd2, "C": d.C, "D": d.D[:, :1],
                "D2": self._D2[:2], "R": d.R, "Qd": d.Qd, "H": d.H, "Hw": self._Hw[None, :], "K": d.K}

    def _run_casadi(self, a_s, a_u, Fc):
        steps, sizes, masks = self._step_function()
        par = self._par(sizes, self._mats(), (), masks)
        n = self.est.design.Ad.shape[0]
        xa0 = np.concatenate([np.zeros(n), self.P0.ravel(order="F")])
        return steps.run(xa0, np.vstack([a_s, a_u, Fc]), par)

    def _run_steady_compiled(self, a_s, a_u, Fc):
        steps, sizes, masks = self._steady_function()
        ve0, ve1 = self._veff_ss
        par = self._par(sizes, self._mats(), [v[k] for v in (ve0, ve1) for k in ("s", "u", "su")],
                        masks)
        n = self.est.design.Ad.shape[0]
        U = np.vstack([np.asarray(a_s, dtype=float), np.asarray(a_u, dtype=float), Fc])
        return steps.run(np.zeros(n), U, par)

    def estimate(self, a_s, a_u, F_c=None) -> dict[str, np.ndarray]:
        """Whole records from the posterior mean: ``w``, ``w_dot``, ``F_t``, ``F_d`` (SI)."""
        a_s, a_u, F_c = check_inputs(a_s, a_u, F_c)
        a_s, a_u, F_c = self._advance(a_s, a_u, F_c)
        Z, _ = self.run(a_s, a_u, F_c)
        s, th, fs = self.structure, self.structure.values, self.est.fs
        out = {name: Z[:, i].copy() for i, name in enumerate(("w", "w_dot", "F_t", "F_d"))}
        for ch in ("w", "F_d", "F_t"):
            tau = th.get(f"tau_{ch}", 0.0)
            if ch in s.delays and tau > 0:
                out[ch] = _shift(out[ch], tau * fs)
                if ch == "w":
                    out["w_dot"] = _shift(out["w_dot"], tau * fs)
        return out

    def settings_dict(self) -> dict[str, Any]:
        how = ("extended Kalman filter relinearised per sample (Jacobian of the extension forces "
               "at the estimate, covariance propagated)" if self.relinearise else
               "extensions as known inputs at the state estimate; steady-state gain of the linear design")
        d = {**self.est.settings_dict(), "model": self.structure.to_dict(), "extended": how}
        if self.structure.frictions:
            d["friction_step"] = self.friction_step
        return d

    def describe(self) -> str:
        how = "extended, relinearised" if self.relinearise else "extended, steady-state gain"
        return f"{self.est.describe()}; model {','.join(self.structure.extensions)} ({how})"
