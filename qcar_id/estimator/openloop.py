"""The open-loop disturbance estimator of thesis sec. 3.2 (an inverse model).

From the two accelerations ``a_s``, ``a_u`` (and the control force ``F_c``)
it estimates the suspension force ``F_s``, the disturbance force ``F_d``, the
dynamic tire force ``F_t``, the road input ``w`` and its rate ``w'``
(NOTES.md, "Estimator")::

    a_s', a_u' = H a_s, H a_u                     optional high-pass (Table 5-2)
    v_s = I a_s',  x_s = I v_s,  v_u = I a_u',  x_u = I v_u
    F_s = b_s (v_u - v_s) + k_s (x_u - x_s)       (Eq. 3.12)
    F_d = m_s a_s' + b_sf v_s - F_s - F_c         (Eq. 3.13 corrected)
    F_t = m_u a_u' + F_s + F_c                    (unsprung force balance)
    w   = Z_u^-1 F_t + x_u,   Z_u = b_u s + k_u   (Eq. 3.15)
    w'  = (F_t + Z_u' x_u - k_u w) / b_u          (Eq. 3.16)

``I`` is one of the integrators of Table 4-1 (``a`` the break frequency in
rad/s): ideal ``1/s``, single pole ``1/(s + a)``, complex pole
``s/(s^2 + 2 zeta a s + a^2)``.  ``H`` is none, ``s/(s + a)`` or
``s^2/(s^2 + 2 zeta a s + a^2)``.

``Z_u x_u`` is improper as a block of its own.  As in the thesis (block
``Z_u'`` of Fig. 3-4) it is made proper by two far real poles,
``Z_u' = (b_u s + k_u) / (1 + s/p)^2`` with ``p = far_pole_factor * k_u/b_u``
rad/s: two orders of magnitude above the tire zero by default (``p`` is
58 353 rad/s, 9.3 kHz, for Table 4-2).  The poles cost ``w'`` an error of
about ``(1 - (1 + s/p)^-2) Z_u x_u / b_u ~ (2/far_pole_factor) v_u`` (2 % of
``v_u``, a floor near -38 dB on ``w'``).  With ``far_pole_factor=None`` the product is
formed exactly instead: ``Z_u x_u = b_u (s I) v_u + k_u x_u``, where ``s I`` (the
last integrator times ``s``: ``1``, ``s/(s+a)`` or
``s^2/(s^2+2 zeta a s+a^2)``) is proper.  Then, with the ideal integrator,
the estimator is the exact inverse of the Tustin-discretised plant.

Every block is discretised on its own with the Tustin (bilinear) map at the
record's sample rate (``scipy.signal.bilinear_zpk``), as on the thesis's
real-time target, and run in second-order sections (``scipy.signal.sosfilt``
in the batch form; the same transposed direct form II, sample by sample, in
the streaming form).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._settings import Settings
from ..errors import UsageError
from ..params import QuarterCarParams
from .base import SCORED, check_inputs

__all__ = [
    "ESTIMATE_NAMES",
    "HIGHPASSES",
    "INTEGRATORS",
    "SCORED",
    "EstimatorSettings",
    "OpenLoopEstimator",
    "highpass_tf",
    "integrator_tf",
]

#: Integrator types of Table 4-1.
INTEGRATORS: tuple[str, ...] = ("ideal", "single", "complex")
#: Acceleration high-pass types of Table 5-2.
HIGHPASSES: tuple[str, ...] = ("none", "single", "complex")
#: Every series the batch form returns.
ESTIMATE_NAMES: tuple[str, ...] = (
    "w", "w_dot", "F_t", "F_d", "F_s", "a_s", "a_u", "v_s", "x_s", "v_u", "x_u",
)


@dataclass(frozen=True)
class EstimatorSettings(Settings):
    """Settings of the open-loop estimator.

    The defaults are the rig's choice of the thesis (complex-pole integrator,
    sec. 4.6 and 5.2) with a break frequency and damping found by
    ``qcar-id evaluate --tune`` on rig-like records (1 % accelerometer noise,
    +-0.05 m/s^2 bias): 0.3 Hz and zeta 0.7, no extra high-pass.  A lower
    break frequency keeps more phase at the 4.2 Hz sprung mode but lets the
    bias and the noise's low-frequency content drift into ``w``; higher
    costs phase and magnitude near 1 Hz where the road input still has
    power.  See docs/estimators.md, "The open-loop
    estimator" (Defaults, Tuning).
    """

    _what = "estimator setting"

    integrator: str = "complex"
    """``"ideal"`` (1/s), ``"single"`` (1/(s+a)) or ``"complex"`` (s/(s^2+2 zeta a s+a^2))."""
    break_hz: float = 0.3
    """Break frequency ``a/(2 pi)`` of the single- and complex-pole integrators, Hz."""
    zeta: float = 0.7
    """Damping ratio of the complex-pole integrator (dimensionless)."""
    highpass: str = "none"
    """Acceleration high-pass: ``"none"``, ``"single"`` (s/(s+a)) or
    ``"complex"`` (s^2/(s^2+2 zeta a s+a^2))."""
    hp_hz: float = 0.1
    """Break frequency of the high-pass, Hz."""
    hp_zeta: float = 0.7
    """Damping ratio of the complex-pole high-pass (dimensionless)."""
    prewarp: bool = False
    """Pre-warp the Tustin map of each pseudo-integrator and high-pass at its own
    break frequency (the ideal integrator and the tire blocks are never warped)."""
    far_pole_factor: float | None = 100.0
    """Placement of the two far poles of ``Z_u'``: ``far_pole_factor * k_u / b_u``
    rad/s (100: two orders of magnitude above the tire zero, as the thesis).
    ``None``: no far poles; ``Z_u x_u`` formed exactly as ``b_u (s I) v_u + k_u x_u``."""

    def __post_init__(self) -> None:
        if self.integrator not in INTEGRATORS:
            raise UsageError(f"unknown integrator {self.integrator!r}; use {', '.join(INTEGRATORS)}")
        if self.highpass not in HIGHPASSES:
            raise UsageError(f"unknown high-pass {self.highpass!r}; use {', '.join(HIGHPASSES)}")
        for name, unit in (("break_hz", "Hz"), ("zeta", ""), ("hp_hz", "Hz"), ("hp_zeta", "")):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise UsageError(f"estimator setting {name} must be positive and finite{' ' + unit if unit else ''}, got {v!r}")
        f = self.far_pole_factor
        if f is not None and not (math.isfinite(f) and f > 1):
            raise UsageError(f"far_pole_factor must be > 1 (multiple of k_u/b_u) or None, got {f!r}")

    def describe(self) -> str:
        """One line for reports, e.g. ``complex integrator 0.3 Hz zeta 0.7, no high-pass``."""
        if self.integrator == "ideal":
            s = "ideal integrator"
        elif self.integrator == "single":
            s = f"single-pole integrator {self.break_hz:g} Hz"
        else:
            s = f"complex-pole integrator {self.break_hz:g} Hz zeta {self.zeta:g}"
        if self.highpass == "none":
            s += ", no high-pass"
        elif self.highpass == "single":
            s += f", single-pole high-pass {self.hp_hz:g} Hz"
        else:
            s += f", complex-pole high-pass {self.hp_hz:g} Hz zeta {self.hp_zeta:g}"
        if self.prewarp:
            s += ", pre-warped"
        return s


# --- continuous blocks ------------------------------------------------------

def integrator_tf(kind: str, break_hz: float = 0.1, zeta: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Continuous transfer function of an integrator of Table 4-1.

    Parameters
    ----------
    kind : {"ideal", "single", "complex"}
    break_hz : float
        Break frequency ``a/(2 pi)``, Hz (not used by ``ideal``).
    zeta : float
        Damping ratio (``complex`` only).

    Returns
    -------
    num, den : ndarray
        Coefficients in ``s``, highest power first.
    """
    a = 2 * np.pi * break_hz
    if kind == "ideal":
        return np.array([1.0]), np.array([1.0, 0.0])
    if kind == "single":
        return np.array([1.0]), np.array([1.0, a])
    if kind == "complex":
        return np.array([1.0, 0.0]), np.array([1.0, 2 * zeta * a, a * a])
    raise UsageError(f"unknown integrator {kind!r}; use {', '.join(INTEGRATORS)}")


def highpass_tf(kind: str, hp_hz: float = 0.1, zeta: float = 0.7) -> tuple[np.ndarray, np.ndarray]:
    """Continuous transfer function of an acceleration high-pass of Table 5-2.

    Parameters
    ----------
    kind : {"none", "single", "complex"}
    hp_hz : float
        Break frequency ``a/(2 pi)``, Hz (not used by ``none``).
    zeta : float
        Damping ratio (``complex`` only).

    Returns
    -------
    num, den : ndarray
        Coefficients in ``s``, highest power first.
    """
    a = 2 * np.pi * hp_hz
    if kind == "none":
        return np.array([1.0]), np.array([1.0])
    if kind == "single":
        return np.array([1.0, 0.0]), np.array([1.0, a])
    if kind == "complex":
        return np.array([1.0, 0.0, 0.0]), np.array([1.0, 2 * zeta * a, a * a])
    raise UsageError(f"unknown high-pass {kind!r}; use {', '.join(HIGHPASSES)}")


def _tustin_sos(num, den, fs: float, prewarp_hz: float | None = None) -> np.ndarray:
    """Tustin discretisation of a proper continuous block as second-order sections."""
    from scipy import signal
    fs_map = fs
    if prewarp_hz is not None:
        w0 = 2 * np.pi * prewarp_hz
        if not w0 / fs < np.pi:
            raise UsageError(f"pre-warp frequency {prewarp_hz:g} Hz must lie below fs/2 = {fs / 2:g} Hz")
        fs_map = w0 / (2 * np.tan(w0 / (2 * fs)))
    z, p, k = signal.tf2zpk(num, den)
    zd, pd, kd = signal.bilinear_zpk(z, p, k, fs_map)
    if len(pd) == 0:  # a pure gain
        return np.array([[kd, 0.0, 0.0, 1.0, 0.0, 0.0]])
    return signal.zpk2sos(zd, pd, kd)


@dataclass(frozen=True)
class _Blocks:
    hp: np.ndarray
    integ: np.ndarray
    zu_inv: np.ndarray
    zu_far: np.ndarray | None
    s_integ: np.ndarray | None


# --- the estimator ----------------------------------------------------------

class OpenLoopEstimator:
    """Open-loop inverse model from ``a_s``, ``a_u``, ``F_c`` to ``w``, ``w'``, ``F_t``, ``F_d``.

    Parameters
    ----------
    params : QuarterCarParams
        The estimator's model of the car.
    fs : float
        Sample rate of the accelerations, Hz.
    settings : EstimatorSettings, optional

    Notes
    -----
    Two forms, one truth: :meth:`estimate` runs whole arrays from rest through
    ``scipy.signal.sosfilt``; :meth:`step` advances one sample in pure Python
    (O(1), for a real-time loop) and :meth:`process` a chunk with ``sosfilt``
    from the streaming state.  All use the same sections in transposed direct
    form II and agree to round-off.

    Examples
    --------
    >>> import numpy as np
    >>> from qcar_id.params import QuarterCarParams
    >>> est = OpenLoopEstimator(QuarterCarParams.preset("thesis"), fs=1000.0)
    >>> out = est.estimate(np.zeros(10), np.zeros(10))
    >>> sorted(out)[:4]
    ['F_d', 'F_s', 'F_t', 'a_s']
    >>> est.step(0.0, 0.0)
    (0.0, 0.0, 0.0, 0.0)
    """

    name = "open-loop"

    def __init__(self, params: QuarterCarParams, *, fs: float,
                 settings: EstimatorSettings | None = None) -> None:
        if not (isinstance(fs, (int, float)) and math.isfinite(fs) and fs > 0):
            raise UsageError(f"sample rate fs must be positive and finite, got {fs!r} Hz")
        self.params = params
        self.fs = float(fs)
        self.settings = settings if settings is not None else EstimatorSettings()
        s = self.settings
        pw = s.prewarp
        ib = None if s.integrator == "ideal" else s.break_hz
        if ib is not None and ib >= fs / 2:
            raise UsageError(f"integrator break {ib:g} Hz must lie below fs/2 = {fs / 2:g} Hz")
        if s.highpass != "none" and s.hp_hz >= fs / 2:
            raise UsageError(f"high-pass break {s.hp_hz:g} Hz must lie below fs/2 = {fs / 2:g} Hz")
        hp = _tustin_sos(*highpass_tf(s.highpass, s.hp_hz, s.hp_zeta), fs,
                         s.hp_hz if pw and s.highpass != "none" else None)
        inum, iden = integrator_tf(s.integrator, s.break_hz, s.zeta)
        integ = _tustin_sos(inum, iden, fs, ib if pw else None)
        p = params
        zu_inv = _tustin_sos([1.0], [p.b_u, p.k_u], fs)
        zu_far = s_integ = None
        if s.far_pole_factor is not None:
            pole = s.far_pole_factor * p.k_u / p.b_u
            zu_far = _tustin_sos([p.b_u, p.k_u], [1 / pole**2, 2 / pole, 1.0], fs)
        else:
            # s*I: the last integrator times s, proper for every integrator type
            s_integ = _tustin_sos(np.polymul(inum, [1.0, 0.0]), iden, fs, ib if pw else None)
        self._blocks = _Blocks(hp, integ, zu_inv, zu_far, s_integ)
        self._compile_stream()
        self.reset()

    @property
    def sections(self) -> dict[str, np.ndarray]:
        """The discrete blocks as second-order sections (copies), by name.

        ``highpass`` (H), ``integrator`` (I, used four times), ``zu_inv``
        (``1/(b_u s + k_u)``) and either ``zu_far`` (``Z_u'`` with its far
        poles) or ``s_integrator`` (``s I``, the exact form).
        """
        b = self._blocks
        out = {"highpass": b.hp.copy(), "integrator": b.integ.copy(), "zu_inv": b.zu_inv.copy()}
        if b.zu_far is not None:
            out["zu_far"] = b.zu_far.copy()
        else:
            out["s_integrator"] = b.s_integ.copy()
        return out

    # --- batch --------------------------------------------------------
    def _check(self, a_s, a_u, F_c):
        return check_inputs(a_s, a_u, F_c)

    def _run(self, a_s, a_u, F_c, zi: dict[str, np.ndarray] | None):
        from scipy import signal
        b = self._blocks
        p = self.params
        zf: dict[str, np.ndarray] = {}

        def filt(key, sos, x):
            # one section (every block here is of order <= 2): lfilter runs the same
            # transposed direct form II as sosfilt with less overhead
            if sos.shape[0] == 1:
                if zi is None:
                    return signal.lfilter(sos[0, :3], sos[0, 3:], x, axis=-1)
                y, z = signal.lfilter(sos[0, :3], sos[0, 3:], x, axis=-1, zi=zi[key][0])
                zf[key] = z[np.newaxis]
                return y
            if zi is None:
                return signal.sosfilt(sos, x, axis=-1)
            y, zf[key] = signal.sosfilt(sos, x, axis=-1, zi=zi[key])
            return y

        acc = np.vstack([a_s, a_u])
        # the identity high-pass ("none") is skipped; its state stays zero
        if self.settings.highpass == "none":
            accf = acc
            if zi is not None:
                zf["hp"] = zi["hp"]
        else:
            accf = filt("hp", b.hp, acc)
        vel = filt("i1", b.integ, accf)
        pos = filt("i2", b.integ, vel)
        af_s, af_u = accf
        v_s, v_u = vel
        x_s, x_u = pos
        # in-place arithmetic: the batch form is memory-bound
        F_s = v_u - v_s
        F_s *= p.b_s
        dx = x_u - x_s
        dx *= p.k_s
        F_s += dx
        F_d = p.m_s * af_s
        F_d += p.b_sf * v_s
        F_d -= F_s
        F_t = p.m_u * af_u
        F_t += F_s
        if F_c is not None:
            F_d -= F_c
            F_t += F_c
        w = filt("zinv", b.zu_inv, F_t)
        w += x_u
        if b.zu_far is not None:
            zx = filt("zfar", b.zu_far, x_u)
        else:
            zx = filt("sint", b.s_integ, v_u)
            zx *= p.b_u
            zx += p.k_u * x_u
        w_dot = F_t + zx
        w_dot -= p.k_u * w
        w_dot /= p.b_u
        out = {"w": w, "w_dot": w_dot, "F_t": F_t, "F_d": F_d, "F_s": F_s, "a_s": af_s,
               "a_u": af_u, "v_s": v_s, "x_s": x_s, "v_u": v_u, "x_u": x_u}
        return out, zf

    def estimate(self, a_s, a_u, F_c=None) -> dict[str, np.ndarray]:
        """Run whole records from rest (batch form; the streaming state is untouched).

        Parameters
        ----------
        a_s, a_u : array_like
            Sprung and unsprung mass accelerations, m/s^2, 1-D of one length.
        F_c : array_like, optional
            Control force, N (default zero).

        Returns
        -------
        dict of str to ndarray
            :data:`ESTIMATE_NAMES`: ``w`` (m), ``w_dot`` (m/s), ``F_t``,
            ``F_d``, ``F_s`` (N), the high-passed accelerations ``a_s``,
            ``a_u`` (m/s^2), velocities ``v_s``, ``v_u`` (m/s) and
            displacements ``x_s``, ``x_u`` (m).
        """
        out, _ = self._run(*self._check(a_s, a_u, F_c), None)
        return out

    def process(self, a_s, a_u, F_c=None) -> dict[str, np.ndarray]:
        """Run a chunk from the streaming state and advance it (like :meth:`step` per sample).

        Parameters
        ----------
        a_s, a_u : array_like
            Sprung and unsprung mass accelerations of the chunk, m/s^2.
        F_c : array_like, optional
            Control force, N (default zero).

        Returns
        -------
        dict of str to ndarray
            As :meth:`estimate`, for the chunk's samples.
        """
        a_s, a_u, F_c = self._check(a_s, a_u, F_c)
        self._push_state()
        out, zf = self._run(a_s, a_u, F_c, self._zi)
        self._zi = zf
        self._pull_state()
        return out

    # --- streaming ----------------------------------------------------
    def _compile_stream(self) -> None:
        b = self._blocks

        def secs(sos):
            return tuple(tuple(float(c) for c in (r[0], r[1], r[2], r[4], r[5])) for r in sos)

        self._s_hp = secs(b.hp)
        self._s_i = secs(b.integ)
        self._s_zinv = secs(b.zu_inv)
        self._s_last = secs(b.zu_far if b.zu_far is not None else b.s_integ)
        p = self.params
        self._k = (p.m_s, p.m_u, p.b_s, p.k_s, p.b_sf, p.b_u, p.k_u, b.zu_far is not None)

    @property
    def stream_sections(self) -> dict[str, tuple[tuple[float, ...], ...]]:
        """The streaming form's second-order sections, ``(b0, b1, b2, a1, a2)`` each:
        ``"hp"`` the acceleration high-pass, ``"i"`` one integrator (velocity, then
        position), ``"zinv"`` the inverse of the unsprung dynamics, ``"last"`` its far
        pole's filter (or the sprung integrator)."""
        return {"hp": self._s_hp, "i": self._s_i, "zinv": self._s_zinv, "last": self._s_last}

    @property
    def stream_constants(self) -> tuple:
        """``(m_s, m_u, b_s, k_s, b_sf, b_u, k_u, far)`` of the streaming form: the
        parameters (SI) and whether the inverse has a far pole (``"last"`` section)."""
        return self._k

    def reset(self) -> None:
        """Return the streaming state to rest (all filter states zero)."""
        n_hp, n_i = len(self._s_hp), len(self._s_i)
        n_z, n_l = len(self._s_zinv), len(self._s_last)
        # one flat list [z1, z2, z1, z2, ...] per filter instance
        self._st = {"hp_s": [0.0] * 2 * n_hp, "hp_u": [0.0] * 2 * n_hp,
                    "i1_s": [0.0] * 2 * n_i, "i1_u": [0.0] * 2 * n_i,
                    "i2_s": [0.0] * 2 * n_i, "i2_u": [0.0] * 2 * n_i,
                    "zinv": [0.0] * 2 * n_z, "last": [0.0] * 2 * n_l}
        self._zi = None

    @staticmethod
    def _sec(secs, st, x):
        i = 0
        for b0, b1, b2, a1, a2 in secs:
            y = b0 * x + st[i]
            st[i] = b1 * x - a1 * y + st[i + 1]
            st[i + 1] = b2 * x - a2 * y
            x = y
            i += 2
        return x

    def step(self, a_s: float, a_u: float, F_c: float = 0.0) -> tuple[float, float, float, float]:
        """Advance one sample (streaming form, O(1), pure Python).

        Parameters
        ----------
        a_s, a_u : float
            Accelerations of this sample, m/s^2.
        F_c : float
            Control force, N.

        Returns
        -------
        (w, w_dot, F_t, F_d) : tuple of float
            m, m/s, N, N.
        """
        st = self._st
        sec = self._sec
        m_s, m_u, b_s, k_s, b_sf, b_u, k_u, far = self._k
        af_s = sec(self._s_hp, st["hp_s"], a_s)
        af_u = sec(self._s_hp, st["hp_u"], a_u)
        v_s = sec(self._s_i, st["i1_s"], af_s)
        v_u = sec(self._s_i, st["i1_u"], af_u)
        x_s = sec(self._s_i, st["i2_s"], v_s)
        x_u = sec(self._s_i, st["i2_u"], v_u)
        F_s = b_s * (v_u - v_s) + k_s * (x_u - x_s)
        F_d = m_s * af_s + b_sf * v_s - F_s - F_c
        F_t = m_u * af_u + F_s + F_c
        w = sec(self._s_zinv, st["zinv"], F_t) + x_u
        if far:
            zx = sec(self._s_last, st["last"], x_u)
        else:
            zx = b_u * sec(self._s_last, st["last"], v_u) + k_u * x_u
        w_dot = (F_t + zx - k_u * w) / b_u
        return w, w_dot, F_t, F_d

    # state exchange between the streaming lists and sosfilt's zi arrays
    _PAIRS = (("hp", "hp_s", "hp_u"), ("i1", "i1_s", "i1_u"), ("i2", "i2_s", "i2_u"))

    def _push_state(self) -> None:
        st = self._st
        zi = {}
        for key, a, b in self._PAIRS:
            n = len(st[a]) // 2
            z = np.empty((n, 2, 2))
            z[:, 0, :] = np.reshape(st[a], (n, 2))
            z[:, 1, :] = np.reshape(st[b], (n, 2))
            zi[key] = z
        zi["zinv"] = np.reshape(st["zinv"], (-1, 2)).copy()
        zi["zfar" if self._k[-1] else "sint"] = np.reshape(st["last"], (-1, 2)).copy()
        self._zi = zi

    def _pull_state(self) -> None:
        zi = self._zi
        st = self._st
        for key, a, b in self._PAIRS:
            st[a] = [float(v) for v in zi[key][:, 0, :].ravel()]
            st[b] = [float(v) for v in zi[key][:, 1, :].ravel()]
        st["zinv"] = [float(v) for v in zi["zinv"].ravel()]
        st["last"] = [float(v) for v in zi["zfar" if self._k[-1] else "sint"].ravel()]

    def settings_dict(self) -> dict[str, Any]:
        """The settings, for result documents."""
        return self.settings.to_dict()

    def describe(self) -> str:
        """One line for reports."""
        return self.settings.describe()
