"""Independent references for the tests: the quarter-car written out by hand.

Nothing here imports :mod:`qcar_id.model`; the matrices are typed from the
thesis appendix (with the NOTES.md corrections) and from the equations of
motion, so a test comparing the package against them compares two separate
derivations.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

# Table 4-2 of the thesis (the "thesis" preset), typed again here on purpose.
THESIS = {"m_s": 250.0, "m_u": 34.0, "k_s": 286716.0, "k_u": 423645.0, "b_s": 5220.0,
          "b_u": 726.0, "b_sf": 3173.0}
# Initial column of Table 5-1 ("thesis-initial").
THESIS_INITIAL = {"m_s": 246.0, "m_u": 45.0, "k_s": 33000.0, "k_u": 385000.0, "b_s": 1400.0,
                  "b_u": 100.0, "b_sf": 10.0}

OUT = ("a_s", "a_u", "x_s", "v_s", "x_u", "v_u", "w", "F_t", "F_s")


def appendix(d):
    """Appendix matrices A B F C D E, state [x_s, x_s', x_u, x_u', w],
    control F_c, disturbances [F_d, w'], nine outputs (D with nine rows)."""
    ms, mu, ks, ku = d["m_s"], d["m_u"], d["k_s"], d["k_u"]
    bs, bu, bsf = d["b_s"], d["b_u"], d["b_sf"]
    A = np.array([
        [0, 1, 0, 0, 0],
        [-ks / ms, -(bs + bsf) / ms, ks / ms, bs / ms, 0],
        [0, 0, 0, 1, 0],
        [ks / mu, bs / mu, -(ks + ku) / mu, -(bs + bu) / mu, ku / mu],
        [0, 0, 0, 0, 0],
    ])
    B = np.array([[0], [1 / ms], [0], [-1 / mu], [0]])
    F = np.array([[0, 0], [1 / ms, 0], [0, 0], [0, bu / mu], [0, 1]])
    C = np.array([
        [-ks / ms, -(bs + bsf) / ms, ks / ms, bs / ms, 0],
        [ks / mu, bs / mu, -(ks + ku) / mu, -(bs + bu) / mu, ku / mu],
        [1, 0, 0, 0, 0],
        [0, 1, 0, 0, 0],
        [0, 0, 1, 0, 0],
        [0, 0, 0, 1, 0],
        [0, 0, 0, 0, 1],
        [0, 0, -ku, -bu, ku],
        [-ks, -bs, ks, bs, 0],
    ])
    D = np.array([[1 / ms], [-1 / mu], [0], [0], [0], [0], [0], [0], [0]])
    E = np.array([[1 / ms, 0], [0, bu / mu], [0, 0], [0, 0], [0, 0], [0, 0], [0, 0],
                  [0, bu], [0, 0]])
    return A, B, F, C, D, E


def two_port(d):
    """Equations of motion written as x' = A x + B u, y = C x + D u with
    x = [x_s, v_s, x_u, v_u], u = [w, w_dot, F_d, F_c] (built from M, B, K, not
    from the appendix)."""
    ms, mu, ks, ku = d["m_s"], d["m_u"], d["k_s"], d["k_u"]
    bs, bu, bsf = d["b_s"], d["b_u"], d["b_sf"]
    M = np.diag([ms, mu])
    Cm = np.array([[bs + bsf, -bs], [-bs, bs + bu]])
    K = np.array([[ks, -ks], [-ks, ks + ku]])
    # generalised forces per input [w, w_dot, F_d, F_c] on [sprung, unsprung]
    Fu = np.array([[0, 0, 1, 1], [ku, bu, 0, -1]], dtype=float)
    Mi = np.linalg.inv(M)
    A = np.zeros((4, 4))
    A[0, 1] = A[2, 3] = 1
    acc_x = -Mi @ K  # accelerations from positions
    acc_v = -Mi @ Cm
    A[1, [0, 2]] = acc_x[0]
    A[1, [1, 3]] = acc_v[0]
    A[3, [0, 2]] = acc_x[1]
    A[3, [1, 3]] = acc_v[1]
    B = np.zeros((4, 4))
    B[1] = (Mi @ Fu)[0]
    B[3] = (Mi @ Fu)[1]
    C = np.zeros((9, 4))
    D = np.zeros((9, 4))
    C[0], D[0] = A[1], B[1]
    C[1], D[1] = A[3], B[3]
    C[2:6] = np.eye(4)
    D[6, 0] = 1
    C[7] = [0, 0, -ku, -bu]
    D[7, :2] = [ku, bu]  # F_t = k_u (w - x_u) + b_u (w' - x_u')
    C[8] = [-ks, -bs, ks, bs]  # F_s = k_s (x_u - x_s) + b_s (v_u - v_s)
    return A, B, C, D


def char_poly(d):
    """det(M s^2 + C s + K), highest power first."""
    ms, mu, ks, ku = d["m_s"], d["m_u"], d["k_s"], d["k_u"]
    bs, bu, bsf = d["b_s"], d["b_u"], d["b_sf"]
    return np.polysub(np.polymul([ms, bs + bsf, ks], [mu, bs + bu, ks + ku]),
                      np.polymul([bs, ks], [bs, ks]))


def ss_freq(A, B, C, D, s):
    """C (sI - A)^-1 B + D at each complex s, shape (len(s), ny, nu)."""
    n = A.shape[0]
    return np.array([C @ np.linalg.solve(si * np.eye(n) - A, B) + D for si in np.atleast_1d(s)])


def rel_rms(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2) / np.mean(b**2)))


def ode_check(rec, p, t_end=None, over=20):
    """Accelerations and F_t of a record against the hand-written equations of
    motion, driven by the record's own w (the cubic Hermite spline through its
    w and w_dot samples), w' (that spline's derivative) and F_d, F_c (linear
    between samples), from rest, integrated by scipy.signal.lsim on a grid
    ``over`` times finer than the record.

    Returns the relative RMS error of a_s, a_u, F_t.
    """
    from scipy.interpolate import CubicHermiteSpline

    fs = rec.sample_rate_hz
    n = rec.n if t_end is None else int(round(t_end * fs))
    t = rec.t[:n]
    tf = np.arange((n - 1) * over + 1) / (fs * over)
    w = CubicHermiteSpline(t, rec["w"][:n], rec["w_dot"][:n])
    zero = np.zeros(n)
    U = np.column_stack([w(tf), w.derivative()(tf),
                         np.interp(tf, t, rec["F_d"][:n] if "F_d" in rec else zero),
                         np.interp(tf, t, rec["F_c"][:n] if "F_c" in rec else zero)])
    _, Y, _ = signal.lsim(signal.StateSpace(*two_port(p.to_dict())), U, tf)
    Y = Y[::over]
    return {ch: rel_rms(rec[ch][:n], Y[:, i]) for ch, i in (("a_s", 0), ("a_u", 1), ("F_t", 7))}


def derivative_mismatch(w, w_dot, fs, f_lp):
    """Relative RMS of d/dt w - w_dot after the same zero-phase low-pass at f_lp
    on both (filtering commutes with d/dt; the spline slope is then accurate)."""
    from scipy.interpolate import CubicSpline

    sos = signal.butter(4, f_lp, fs=fs, output="sos")
    wf, wdf = signal.sosfiltfilt(sos, w), signal.sosfiltfilt(sos, w_dot)
    t = np.arange(w.size) / fs
    k = int(2 * fs / f_lp) + 10  # away from the filter's edge transients
    return rel_rms(CubicSpline(t, wf)(t, 1)[k:-k], wdf[k:-k])
