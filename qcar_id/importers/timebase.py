"""Time bases: spacing, jitter and gap checks, agreement of sources, resampling."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["UNIFORM_TOL", "TimeBase", "check_uniform", "describe_time", "same_time"]

#: Largest deviation of one interval from the median interval, as a fraction of it,
#: still taken as a uniform grid (text exports round the time column).
UNIFORM_TOL = 0.01


@dataclass(frozen=True)
class TimeBase:
    """A checked uniform time base.

    Attributes
    ----------
    t : ndarray
        Sample times as in the source, s.
    sample_rate_hz : float
        ``(n - 1) / (t[-1] - t[0])``, rounded to 10 significant digits, Hz.
    jitter_percent : float
        RMS deviation of the intervals from their median, % of the median.
    """

    t: np.ndarray
    sample_rate_hz: float
    jitter_percent: float


def describe_time(t: np.ndarray) -> str:
    """``N samples from T0 to T1 s (about F Hz)`` for messages."""
    if t.size < 2:
        return f"{t.size} sample(s)"
    fs = (t.size - 1) / (t[-1] - t[0]) if t[-1] != t[0] else float("nan")
    return f"{t.size} samples from {t[0]:.9g} s to {t[-1]:.9g} s ({fs:.6g} Hz)"


def _rate(t: np.ndarray) -> float:
    return float(f"{(t.size - 1) / (t[-1] - t[0]):.10g}")


def check_uniform(t: np.ndarray, *, what: str, allow_nonuniform: bool = False) -> TimeBase:
    """Check a time vector: finite, increasing, uniform within :data:`UNIFORM_TOL`.

    Parameters
    ----------
    t : ndarray
        Time stamps, s.
    what : str
        Its name for messages (``"rig.csv: time column 'time_s'"``).
    allow_nonuniform : bool
        Accept gaps and uneven spacing (the caller resamples).

    Raises
    ------
    InputError
        Non-finite, not increasing (index given), or a gap / uneven spacing
        (the worst interval, where, and the nominal one), suggesting ``--resample``.
    """
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        raise InputError(f"{what}: {t.size} sample(s); need at least 2")
    bad = ~np.isfinite(t)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{what}: non-finite time {t[i]!r} at sample {i}")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0))
        raise InputError(f"{what}: time does not increase at sample {i + 1} "
                         f"({t[i]:.9g} s, then {t[i + 1]:.9g} s)")
    med = float(np.median(d))
    dev = np.abs(d - med) / med
    worst = int(np.argmax(dev))
    jitter = float(np.sqrt(np.mean((d - med) ** 2)) / med * 100)
    if dev[worst] > UNIFORM_TOL and not allow_nonuniform:
        kind = "a gap" if d[worst] > med else "uneven spacing"
        raise InputError(
            f"{what}: {kind}: worst interval {d[worst]:.6g} s at {t[worst]:.9g} s against the "
            f"nominal {med:.6g} s ({1 / med:.6g} Hz; jitter {jitter:.3g} % RMS); give "
            "--resample HZ to interpolate onto a uniform grid"
        )
    return TimeBase(t, _rate(t), jitter)


def same_time(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two time vectors are one grid (same length, within a tenth of a sample)."""
    if a is b:
        return True
    if a.size != b.size:
        return False
    dt = (a[-1] - a[0]) / max(a.size - 1, 1)
    return bool(np.max(np.abs(a - b)) <= 0.1 * abs(dt))
