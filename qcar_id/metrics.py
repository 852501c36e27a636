"""Scores of an estimate against a measurement (thesis Eq. 5.1, 5.2).

``dB = 10 log10(mean(e^2) / mean(p^2))`` and
``% = 100 sqrt(mean(e^2) / mean(p^2))`` with ``e = p - estimate`` and ``p``
the measured signal, so ``% = 100 * 10**(dB/20)``.  Table 5-3 of the thesis
lists -9.8/-15.4/-21.8 dB beside 61.3/46.3/33.6 %, which do not follow from
each other (Eq. 5.2 gives 32.4/17.0/8.1 %); qcar-id implements the equations.
"""

from __future__ import annotations

import numpy as np

from .errors import UsageError

__all__ = ["fit_percent", "rms_error_db", "rms_error_percent", "score", "skip_samples"]


def _pair(estimate, measured):
    e = np.asarray(estimate, dtype=float)
    p = np.asarray(measured, dtype=float)
    if e.shape != p.shape or e.ndim != 1:
        raise UsageError(f"estimate and measurement must be 1-D of one length, got {e.shape} and {p.shape}")
    if e.size == 0:
        raise UsageError("cannot score an empty signal")
    return e, p


def rms_error_db(estimate, measured) -> float:
    """Eq. 5.1: ``10 log10(mean(e^2)/mean(p^2))``, dB (lower is better).

    Parameters
    ----------
    estimate : array_like
        The estimate, 1-D, in the measurement's SI unit (m, m/s or N).
    measured : array_like
        The measured signal ``p``, same length and unit.

    Returns
    -------
    float
        RMS error relative to the measurement's power, dB (``-inf`` for an
        exact estimate, ``inf``/NaN when ``p`` has no power).

    Raises
    ------
    UsageError
        Shapes that differ, not 1-D, or empty.
    """
    e, p = _pair(estimate, measured)
    # the documented -inf / inf / NaN of an exact estimate or a silent channel, without
    # numpy's divide warnings (an exact fit of a noise-free record is a result, not a fault)
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(10 * np.log10(np.mean((p - e) ** 2) / np.mean(p**2)))


def rms_error_percent(estimate, measured) -> float:
    """Eq. 5.2: ``100 sqrt(mean(e^2)/mean(p^2))``, percent (lower is better).

    Parameters
    ----------
    estimate : array_like
        The estimate, 1-D, in the measurement's SI unit (m, m/s or N).
    measured : array_like
        The measured signal ``p``, same length and unit.

    Returns
    -------
    float
        RMS error relative to the measurement's RMS, percent (``100 * 10**(dB/20)``).
    """
    e, p = _pair(estimate, measured)
    return float(100 * np.sqrt(np.mean((p - e) ** 2) / np.mean(p**2)))


def fit_percent(estimate, measured) -> float:
    """MATLAB ``compare``-style fit, ``100 (1 - ||p - e|| / ||p - mean(p)||)``, percent.

    Parameters
    ----------
    estimate : array_like
        The estimate, 1-D, in the measurement's SI unit (m, m/s or N).
    measured : array_like
        The measured signal ``p``, same length and unit.

    Returns
    -------
    float
        Fit, percent (100 for an exact estimate, 0 for the mean of ``p``,
        negative when worse than the mean).
    """
    e, p = _pair(estimate, measured)
    return float(100 * (1 - np.linalg.norm(p - e) / np.linalg.norm(p - p.mean())))


def skip_samples(skip_s: float, *, fs: float, n: int) -> int:
    """Samples to drop for a start-up transient of ``skip_s`` seconds.

    Parameters
    ----------
    skip_s : float
        Start-up transient, s (>= 0).
    fs : float
        Sample rate, Hz.
    n : int
        Record length, samples.

    Returns
    -------
    int
        ``round(skip_s * fs)``.

    Raises
    ------
    UsageError
        A negative or non-finite skip, or one that leaves fewer than two samples.
    """
    if not (np.isfinite(skip_s) and skip_s >= 0):
        raise UsageError(f"skip must be >= 0 s, got {skip_s!r}")
    k = int(round(skip_s * fs))
    if k >= n - 1:
        raise UsageError(f"skip of {skip_s:g} s leaves no samples of a {n / fs:g} s record")
    return k


def score(estimate, measured, *, fs: float | None = None, skip_s: float = 0.0) -> dict[str, float]:
    """All three scores after skipping ``skip_s`` seconds.

    Parameters
    ----------
    estimate : array_like
        The estimate, 1-D, in the measurement's SI unit (m, m/s or N).
    measured : array_like
        The measured signal ``p``, same length and unit.
    fs : float, optional
        Sample rate, Hz (needed when ``skip_s`` > 0).
    skip_s : float
        Start-up transient excluded from the scores, s.

    Returns
    -------
    dict of str to float
        ``db`` (Eq. 5.1, dB), ``percent`` (Eq. 5.2, %), ``fit_percent`` (%),
        over samples ``round(skip_s * fs):``.
    """
    e, p = _pair(estimate, measured)
    k = 0
    if skip_s:
        if fs is None:
            raise UsageError("skip_s needs the sample rate fs")
        k = skip_samples(skip_s, fs=fs, n=e.size)
    e, p = e[k:], p[k:]
    return {"db": rms_error_db(e, p), "percent": rms_error_percent(e, p), "fit_percent": fit_percent(e, p)}
