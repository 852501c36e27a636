"""The augmented continuous model of the Kalman estimator and its observability check.

The quarter car (:func:`qcar_id.model.state_space`) with the road shaping
filter, the ``F_d`` model and the accelerometer bias states appended, driven
by unit-intensity white noise; see :mod:`qcar_id.estimator.kalman`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from ...errors import UsageError
from ...excitation import ShapingFilter, fd_lowpass, iso8608_road, w_bandpass
from ...model import OUTPUTS, state_space
from ...params import QuarterCarParams
from .settings import KalmanSettings, UnobservableError

# --- disturbance models -----------------------------------------------------

def _unit_filter(f: ShapingFilter, stationary: bool) -> ShapingFilter:
    """Scale ``B`` so unit-intensity white noise gives unit output RMS (stationary)."""
    B = np.asarray(f.B, dtype=float).reshape(-1, 1)
    A = np.asarray(f.A, dtype=float)
    C = np.asarray(f.C, dtype=float).reshape(1, -1)
    if not stationary:
        return ShapingFilter(A, B / np.abs(B).max(), C)
    if np.max(np.linalg.eigvals(A).real) >= 0:
        raise UsageError("a stationary shaping filter must be stable")
    P = linalg.solve_continuous_lyapunov(A, -B @ B.T)
    return ShapingFilter(A, B / math.sqrt(float((C @ P @ C.T).item())), C)


def _road_filter(s: KalmanSettings, fs: float) -> tuple[ShapingFilter, bool]:
    """Unit-level road filter and whether it is stationary."""
    if s.road_filter is not None:
        f = s.road_filter
        stationary = bool(np.max(np.linalg.eigvals(np.asarray(f.A)).real) < 0)
    elif s.road == "bandpass":
        f, stationary = w_bandpass(s.band_hz, s.band_order), True
    elif s.road == "second-order":
        w0 = 2 * np.pi * s.road_f0_hz
        f = ShapingFilter(np.array([[0.0, 1.0], [-w0 * w0, -2 * s.road_zeta * w0]]),
                          np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]))
        stationary = True
    elif s.road == "iso8608":
        f, _ = iso8608_road(s.iso_class, s.speed_m_s, fs=fs)
        stationary = True
    else:  # random-walk w'
        f = ShapingFilter(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),
                          np.array([[1.0, 0.0]]))
        stationary = False
    if not f.relative_degree_ok:
        raise UsageError("the road shaping filter must have relative degree >= 2 so w' = C A x")
    return _unit_filter(f, stationary), stationary


def _fd_filter(s: KalmanSettings) -> tuple[ShapingFilter | None, bool]:
    if s.fd_filter is not None:
        f = s.fd_filter
        stationary = bool(np.max(np.linalg.eigvals(np.asarray(f.A)).real) < 0)
    elif s.fd == "none":
        return None, True
    elif s.fd == "lowpass":
        f, stationary = fd_lowpass(s.fd_corner_hz, s.fd_order), True
    elif s.fd == "markov":
        a = 2 * np.pi * s.fd_corner_hz
        f, stationary = ShapingFilter(np.array([[-a]]), np.array([[1.0]]), np.array([[1.0]])), True
    else:
        f, stationary = ShapingFilter(np.array([[0.0]]), np.array([[1.0]]), np.array([[1.0]])), False
    return _unit_filter(f, stationary), stationary


# --- the augmented continuous model ---------------------------------------

@dataclass(frozen=True)
class Augmented:
    A: np.ndarray           # n x n
    G: np.ndarray           # n x m, unit-intensity white noise inputs [road, F_d, bias_s, bias_u]
    Bc: np.ndarray          # n x 1, F_c
    Cm: np.ndarray          # 2 x n, accelerometers a_s, a_u
    Dm: np.ndarray          # 2 x 1, F_c feedthrough
    H: np.ndarray           # 4 x n, estimates w, w_dot, F_t, F_d
    Ca: np.ndarray          # k x n, pseudo-measurement rows
    anchor_names: tuple[str, ...]
    anchor_std: tuple[float, ...]
    states: tuple[str, ...]
    noise_names: tuple[str, ...]


def augment(p: QuarterCarParams, s: KalmanSettings, fs: float, road_scale: float,
             fd_scale: float) -> Augmented:
    A4, B4, C4, D4 = state_space(p)
    rf, road_stat = _road_filter(s, fs)
    ff, fd_stat = _fd_filter(s)
    nr = rf.A.shape[0]
    nf = 0 if ff is None else ff.A.shape[0]
    nb = 2 if s.bias else 0
    n = 4 + nr + nf + nb
    sr, sf, sb = slice(4, 4 + nr), slice(4 + nr, 4 + nr + nf), slice(4 + nr + nf, n)
    A = np.zeros((n, n))
    A[:4, :4] = A4
    A[sr, sr] = rf.A
    U = np.zeros((3, n))   # augmented state -> car inputs [w, w_dot, F_d]
    U[0, sr] = rf.C
    U[1, sr] = rf.C @ rf.A
    noise = ["road"]
    G = np.zeros((n, 1 + (ff is not None) + nb))
    G[sr, 0:1] = rf.B * road_scale
    if ff is not None:
        A[sf, sf] = ff.A
        U[2, sf] = ff.C
        G[sf, 1:2] = ff.B * fd_scale
        noise.append("F_d")
    A[:4, :] += B4[:, :3] @ U
    if nb:
        G[sb.start, -2] = G[sb.start + 1, -1] = s.bias_drift
        noise += ["bias_a_s", "bias_a_u"]
    Bc = np.zeros((n, 1))
    Bc[:4, 0] = B4[:, 3]
    car_out = np.zeros((len(OUTPUTS), n))
    car_out[:, :4] = C4
    car_out += D4[:, :3] @ U
    iy = [OUTPUTS.index("a_s"), OUTPUTS.index("a_u")]
    Cm = car_out[iy].copy()
    if nb:
        Cm[0, sb.start] = Cm[1, sb.start + 1] = 1.0
    Dm = D4[iy, 3:4].copy()
    H = np.vstack([U[0], U[1], car_out[OUTPUTS.index("F_t")], U[2]])
    anchors, stds, rows = [], [], []
    wa = s.w_anchor_m if s.w_anchor_m is not None else (0.0 if road_stat else 0.01)
    if wa > 0:
        anchors.append("w")
        stds.append(float(wa))
        rows.append(U[0])
    fa = s.fd_anchor_n if s.fd_anchor_n is not None else (0.0 if fd_stat else 1e4)
    if fa > 0 and ff is not None:
        anchors.append("F_d")
        stds.append(float(fa))
        rows.append(U[2])
    Ca = np.array(rows).reshape(len(rows), n)
    states = (("x_s", "v_s", "x_u", "v_u") + tuple(f"road_{i}" for i in range(nr))
              + tuple(f"F_d_{i}" for i in range(nf)) + (("bias_a_s", "bias_a_u") if nb else ()))
    return Augmented(A, G, Bc, Cm, Dm, H, Ca, tuple(anchors), tuple(stds), states, tuple(noise))


def check_observable(A: np.ndarray, C: np.ndarray, states: tuple[str, ...]) -> None:
    """Eigenvector (PBH) test on the marginal and unstable modes of ``(A, C)``.

    A mode is unobservable when some eigenvector ``v`` of ``A`` has ``C v = 0``.
    Only modes with ``Re(lambda) >= -1e-6 |lambda|_max`` are tested: stable
    unobservable modes are harmless (the pair stays detectable).  Eigenvalues
    within ``1e-6 |lambda|_max`` of each other are tested together (the
    smallest singular value of ``C`` on an orthonormal basis of their
    eigenspace), which also covers Jordan blocks (a random walk's
    integrators: the eigenspace is the null space of ``A - lambda I``).
    The state is equilibrated first (columns of ``[A; C]``
    scaled to unit norm) so m, N and m/s^2 compare alike; the limit is
    ``1e-9`` of ``||C||``.
    """
    scale = np.linalg.norm(np.vstack([A, C]), axis=0)
    scale[scale == 0] = 1.0
    As = A / scale[None, :] * scale[:, None]
    Cs = C / scale[None, :]
    lam, V = np.linalg.eig(As)
    rate = np.abs(lam).max()
    cnorm = np.linalg.norm(Cs, 2)
    done = np.zeros(lam.size, dtype=bool)
    for k in np.argsort(-lam.real):
        if done[k] or lam[k].real < -1e-6 * rate:
            continue
        idx = np.flatnonzero(np.abs(lam - lam[k]) <= 1e-6 * rate)
        done[idx] = True
        # the eigenspace: null space of As - lambda I (a Jordan block has one vector)
        _, s, vh = np.linalg.svd(As - lam[k] * np.eye(lam.size))
        Q = vh[s <= 1e-13 * s[0]].conj().T  # exact integrators: ~1e-16 or 0
        if Q.shape[1] == 0:
            Q = V[:, [k]] / np.linalg.norm(V[:, k])
        _, sv, wh = np.linalg.svd(Cs @ Q)
        smin = sv[-1] if sv.size == Q.shape[1] else 0.0
        if smin > 1e-9 * cnorm:
            continue
        v = np.abs(Q @ wh[-1].conj())  # equilibrated: comparable across units
        names = [states[i] for i in np.argsort(v)[::-1][:5] if v[i] > 1e-3 * v.max()]
        hints = []
        if any(s.startswith("road") for s in names):
            hints.append("a constant w moves the whole car rigidly: set w_anchor_m > 0 "
                         "or use a stationary road model")
        if any(s.startswith("F_d") for s in names):
            hints.append("a constant F_d only deflects the springs: set fd_anchor_n > 0 "
                         "or use a stationary F_d model")
        li = lam[k]
        raise UnobservableError(
            "Kalman estimator: the augmented model has a mode at "
            f"{li.real:.3g}{li.imag:+.3g}j rad/s that a_s and a_u cannot see "
            f"(states {', '.join(names)}; |C v| = {smin / cnorm:.2g} of |C|, limit 1e-9)"
            + (": " + "; ".join(hints) if hints else "") + ".")
