"""Tire lift-off: where the estimated total tire force reaches zero (thesis sec. 6.2).

The linear model's ``F_t`` is the *dynamic* tire force, the change from the
static wheel load.  The tire presses on the road with ``static + F_t``; once
that reaches zero the tire leaves the road, the tire spring stops acting and
every linear estimate after that point is invalid (lift-off is a nonlinear
event).  The static load is ``(m_s + m_u) g`` unless the rig's is given
(e.g. with a preloaded or partly counterbalanced sprung mass).

A lift-off is an episode, not a sample: the tire leaves the road for at least
:data:`MIN_EPISODE_S` (a wheel hop lasts a good part of the 10-20 Hz wheel-hop
period).  Shorter dips of the estimated total force below zero (an estimate chattering
about zero, or noise on a force that just touches zero) are counted apart as
``short_episodes`` and not flagged; the result names the threshold it used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import UsageError
from .params import QuarterCarParams

__all__ = ["G0", "MIN_EPISODE_S", "LiftoffResult", "detect_liftoff", "liftoff_from_flags",
           "liftoff_report", "static_load"]

#: Standard gravity, m/s^2.
G0 = 9.80665
#: Shortest lift-off episode flagged, s (at least one sample).
MIN_EPISODE_S = 0.005


def static_load(p: QuarterCarParams, *, g: float = G0) -> float:
    """Static wheel load ``(m_s + m_u) g``, N.

    Parameters
    ----------
    p : QuarterCarParams
        The car; its masses ``m_s``, ``m_u`` in kg.
    g : float
        Gravitational acceleration, m/s^2.

    Returns
    -------
    float
        Static wheel load, N.
    """
    return float((p.m_s + p.m_u) * g)


@dataclass(frozen=True)
class LiftoffResult:
    """Samples where ``static_load_n + F_t <= 0``."""

    static_load_n: float
    """Static wheel load used, N."""
    fs: float
    """Sample rate, Hz."""
    flags: np.ndarray
    """Boolean per sample: the tire is (estimated to be) off the road."""
    min_total_n: float
    """Smallest total tire force ``static + F_t`` over the record, N."""
    handling: str | None = None
    """What the estimator did while the contact was lost (``contact=unilateral``), or ``None``:
    the linear estimates simply run on."""
    min_duration_s: float = 0.0
    """Shortest episode flagged, s (:data:`MIN_EPISODE_S` by default in :func:`detect_liftoff`)."""
    short_episodes: int = 0
    """Episodes of ``static + F_t <= 0`` shorter than :attr:`min_duration_s`, not flagged."""
    short_samples: int = 0
    """Samples of those short episodes."""

    @property
    def min_samples(self) -> int:
        """Shortest episode flagged, samples."""
        return _min_samples(self.min_duration_s, self.fs)

    @property
    def chattering(self) -> bool:
        """Mostly one-sample-scale dips: more short episodes than flagged ones, and at least
        1 % of the samples in them (an estimate chattering about zero tire force)."""
        n = self.flags.size
        return bool(n and self.short_episodes > len(self.intervals_s)
                    and self.short_samples >= 0.01 * n)

    @property
    def count(self) -> int:
        """Number of flagged samples."""
        return int(np.count_nonzero(self.flags))

    @property
    def fraction(self) -> float:
        """Share of flagged samples (0..1)."""
        return self.count / self.flags.size if self.flags.size else 0.0

    @property
    def intervals_s(self) -> list[tuple[float, float]]:
        """Lift-off episodes as ``(start, end)`` times from the record start, s (end exclusive)."""
        f = self.flags.astype(np.int8)
        edges = np.diff(np.concatenate([[0], f, [0]]))
        starts = np.flatnonzero(edges == 1)
        ends = np.flatnonzero(edges == -1)
        return [(float(a / self.fs), float(b / self.fs)) for a, b in zip(starts, ends, strict=True)]

    @property
    def first_s(self) -> float | None:
        """Time of the first flagged sample, s (``None`` without lift-off)."""
        i = np.flatnonzero(self.flags)
        return float(i[0] / self.fs) if i.size else None

    @classmethod
    def from_dict(cls, doc: dict[str, Any], *, fs: float, samples: int) -> LiftoffResult:
        """The flags a :meth:`to_dict` summary describes, for a record of ``samples`` at ``fs`` Hz.

        The flags come back from ``episodes_samples`` (every episode, exact); in a document
        before it, from the ``intervals_s`` listed.
        """
        flags = np.zeros(int(samples), dtype=bool)
        if "episodes_samples" in doc:
            for a, b in doc["episodes_samples"]:
                flags[a:b] = True
        else:  # documents before episodes_samples: the listed episodes only
            for a, b in doc.get("intervals_s") or ():
                flags[int(round(a * fs)):int(round(b * fs))] = True
        return cls(static_load_n=doc["static_load_n"], fs=float(fs), flags=flags,
                   min_total_n=doc["min_total_force_n"], handling=doc.get("handling"),
                   min_duration_s=doc.get("min_duration_s", 0.0),
                   short_episodes=doc.get("short_episodes", 0),
                   short_samples=doc.get("short_samples", 0))

    def to_dict(self, max_intervals: int = 100) -> dict[str, Any]:
        """JSON-able summary.

        Parameters
        ----------
        max_intervals : int
            Most episodes listed.

        Returns
        -------
        dict
            ``static_load_n`` (N), ``samples``, ``fraction`` (0..1), ``episodes``,
            ``first_s`` (s or None), ``min_total_force_n`` (N), ``intervals_s``
            (the first ``max_intervals`` ``[start, end]`` pairs, s), ``min_duration_s``,
            ``min_samples``, ``short_episodes``, ``short_samples``, ``episodes_samples``
            (every episode, ``[start, end)`` sample indices), ``handling`` when set.
        """
        iv = self.intervals_s
        return {"static_load_n": self.static_load_n, "samples": self.count,
                "fraction": self.fraction, "episodes": len(iv), "first_s": self.first_s,
                "min_total_force_n": self.min_total_n,
                "intervals_s": [list(x) for x in iv[:max_intervals]],
                "min_duration_s": self.min_duration_s, "min_samples": self.min_samples,
                "short_episodes": self.short_episodes, "short_samples": self.short_samples,
                "episodes_samples": self.episodes_samples(),
                **({"handling": self.handling} if self.handling else {})}

    def episodes_samples(self) -> list[list[int]]:
        """Every flagged episode as ``[start, end)`` sample indices (the flags, exactly)."""
        edges = np.diff(np.concatenate([[0], self.flags.astype(np.int8), [0]]))
        return [[int(a), int(b)] for a, b in zip(np.flatnonzero(edges == 1),
                                                  np.flatnonzero(edges == -1), strict=True)]


def _min_samples(min_duration_s: float, fs: float) -> int:
    return max(1, int(math.ceil(min_duration_s * fs - 1e-9)))


def liftoff_from_flags(raw, *, static_load_n: float, fs: float, min_total_n: float,
                       min_duration_s: float = MIN_EPISODE_S) -> LiftoffResult:
    """A :class:`LiftoffResult` from per-sample flags ``static + F_t <= 0``: the episodes of at
    least ``min_duration_s`` (s) flagged, the shorter ones counted apart."""
    raw = np.asarray(raw, dtype=bool)
    m = _min_samples(min_duration_s, fs)
    edges = np.diff(np.concatenate([[0], raw.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    keep = (ends - starts) >= m
    flags = np.zeros_like(raw)
    for a, b in zip(starts[keep], ends[keep], strict=True):
        flags[a:b] = True
    short = ~keep
    return LiftoffResult(float(static_load_n), float(fs), flags, float(min_total_n),
                         min_duration_s=float(min_duration_s), short_episodes=int(short.sum()),
                         short_samples=int((ends[short] - starts[short]).sum()))


def detect_liftoff(F_t, *, static_load_n: float, fs: float,
                   min_duration_s: float = MIN_EPISODE_S) -> LiftoffResult:
    """Flag the episodes where the total tire force ``static_load_n + F_t`` is <= 0.

    Parameters
    ----------
    F_t : array_like
        Dynamic tire force (estimated), N, positive when the tire is compressed more.
    static_load_n : float
        Static wheel load, N (> 0), e.g. :func:`static_load`.
    fs : float
        Sample rate, Hz.
    min_duration_s : float
        Shortest episode flagged, s (at least one sample); shorter ones are counted in
        ``short_episodes``.

    Returns
    -------
    LiftoffResult

    Examples
    --------
    >>> r = detect_liftoff([0.0, -3000.0, -2000.0], static_load_n=2500.0, fs=1000.0,
    ...                    min_duration_s=0.0)
    >>> r.flags.tolist(), r.min_total_n
    ([False, True, False], -500.0)
    >>> detect_liftoff([0.0, -3000.0, -2000.0], static_load_n=2500.0, fs=1000.0).short_episodes
    1
    """
    if not (isinstance(static_load_n, (int, float)) and math.isfinite(static_load_n) and static_load_n > 0):
        raise UsageError(f"static wheel load must be positive and finite, got {static_load_n!r} N")
    if not (isinstance(fs, (int, float)) and math.isfinite(fs) and fs > 0):
        raise UsageError(f"sample rate fs must be positive and finite, got {fs!r} Hz")
    F = np.asarray(F_t, dtype=float)
    if F.ndim != 1:
        raise UsageError(f"F_t must be 1-D, got shape {F.shape}")
    if not (math.isfinite(min_duration_s) and min_duration_s >= 0):
        raise UsageError(f"lift-off minimum duration must be >= 0 s, got {min_duration_s!r} s")
    total = static_load_n + F
    return liftoff_from_flags(total <= 0.0, static_load_n=static_load_n, fs=fs,
                              min_total_n=float(total.min()) if total.size else math.inf,
                              min_duration_s=min_duration_s)


def liftoff_report(lo: LiftoffResult) -> str:
    """One line for the evaluate table (pure).

    Parameters
    ----------
    lo : LiftoffResult

    Returns
    -------
    str
        ``tire lift-off: none (...)`` or the flagged samples, share, episodes,
        first time (s) and static load (N).
    """
    thr = f"episodes of at least {1e3 * lo.min_duration_s:g} ms ({lo.min_samples} samples)"
    short = (f"; {lo.short_episodes} shorter dips ({lo.short_samples} samples) not flagged"
             if lo.short_episodes else "")
    if lo.chattering:
        short += " (the estimate chatters about zero tire force)"
    if not lo.count:
        return (f"tire lift-off: none (static load {lo.static_load_n:.0f} N; smallest total tire "
                f"force {lo.min_total_n:.0f} N; {thr}{short})")
    what = f"; {lo.handling}" if lo.handling else ": linear estimates invalid there"
    return (f"tire lift-off: {lo.count} samples ({100 * lo.fraction:.2f} %) in "
            f"{len(lo.intervals_s)} episodes, first at {lo.first_s:.3f} s (static load "
            f"{lo.static_load_n:.0f} N + estimated F_t <= 0; {thr}{short}){what}")
