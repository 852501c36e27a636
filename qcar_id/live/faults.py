"""What a live run counts: samples, faults, processing time; the status line and the summary."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = ["LiveSummary", "ProcessingTimes"]


class ProcessingTimes:
    """Per-sample processing times in a fixed histogram (1 us bins to 10 ms): bounded memory
    over any run length, percentiles to the microsecond."""

    BINS = 10_000

    def __init__(self) -> None:
        self.counts = [0] * (self.BINS + 1)  # the last bin: 10 ms and more
        self.n = 0
        self.max_us = 0.0

    def add(self, us: float) -> None:
        i = int(us)
        self.counts[i if i < self.BINS else self.BINS] += 1
        self.n += 1
        if us > self.max_us:
            self.max_us = us

    def percentile(self, q: float) -> float:
        """The ``q`` percentile (0-100), us: the upper edge of the bin it falls in
        (NaN before the first sample)."""
        if not self.n:
            return math.nan
        import numpy as np

        i = int(np.searchsorted(np.cumsum(self.counts), q / 100.0 * self.n))
        return float(i + 1) if i < self.BINS else self.max_us


@dataclass
class LiveSummary:
    """The counts of a live run (``qcar-id live``'s status line and summary).

    Attributes
    ----------
    received : int
        Datagrams read from the socket.
    accepted : int
        Measurement samples run through the estimator's step (and logged).
    lost : int
        Samples missing from the sequence (a gap): the Kalman filter predicted them
        without a measurement, the open-loop filter held its estimates.
    late, repeated : int
        Packets whose sequence number was behind, or equal to, the last one: dropped.
    malformed : int
        Datagrams of the wrong length or with bad bytes: dropped.
    nonfinite : int
        Samples with a NaN or infinite channel: treated as lost (predicted / held).
    saturated : int
        Accepted samples with a channel at the stated full scale: flagged.
    timeouts : int
        Times the sender fell silent for the timeout (the run kept listening).
    restarts : int
        Streams that began again (a sequence number behind after a silence): the
        estimator was reset to rest.
    send_errors : int
        Estimate packets the system refused to send (full buffer, unreachable network).
    rate_hz : float
        The rig's sample rate from its time stamps (NaN before two samples).
    fs : float
        The rate the estimator runs at (``--fs``), Hz.
    elapsed_s : float
        Wall-clock run time, s.
    p50_us, p99_us, max_us : float
        Per-sample processing time (receive to estimate sent), us.
    stopped : str
        Why the run ended: ``"signal"``, ``"idle"``, ``"duration"``, ``"samples"``.
    log : str or None
        The log file.
    notes : list of str
    """

    fs: float
    received: int = 0
    accepted: int = 0
    lost: int = 0
    late: int = 0
    repeated: int = 0
    malformed: int = 0
    nonfinite: int = 0
    saturated: int = 0
    timeouts: int = 0
    restarts: int = 0
    send_errors: int = 0
    rate_hz: float = math.nan
    elapsed_s: float = 0.0
    p50_us: float = math.nan
    p99_us: float = math.nan
    max_us: float = math.nan
    stopped: str = ""
    log: str | None = None
    notes: list[str] = field(default_factory=list)

    COUNTS = ("accepted", "lost", "late", "repeated", "malformed", "nonfinite", "saturated",
              "timeouts", "restarts", "send_errors")

    @property
    def rate_mismatch(self) -> bool:
        """The rig's rate differs from ``fs`` by more than 0.5 %."""
        return math.isfinite(self.rate_hz) and abs(self.rate_hz - self.fs) > 0.005 * self.fs

    def status_line(self) -> str:
        """One line for stderr, once a second."""
        rate = (f"rate {self.rate_hz:.6g} Hz" + (f" (not the --fs {self.fs:g} Hz)"
                                                 if self.rate_mismatch else "")
                if math.isfinite(self.rate_hz) else "rate -")
        counts = ", ".join(f"{k} {getattr(self, k)}" for k in self.COUNTS[1:])
        p = (f"p50 {self.p50_us:.0f} us, p99 {self.p99_us:.0f} us"
             if math.isfinite(self.p50_us) else "p50 -, p99 -")
        return f"live: {self.elapsed_s:.1f} s, {self.accepted} samples, {counts}, {rate}, {p}"

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["rate_mismatch"] = self.rate_mismatch
        return {"schema": "qcar-id.live/1", **{k: (None if isinstance(v, float) and
                                                    not math.isfinite(v) else v)
                                                for k, v in d.items()}}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def report(self) -> str:
        """The final summary, one count a line."""
        lines = [f"live summary ({self.stopped or 'ended'} after {self.elapsed_s:.1f} s)"]
        lines += [f"  {k:<10} {getattr(self, k)}" for k in ("received", *self.COUNTS)]
        lines.append(f"  {'rate':<10} " + (f"{self.rate_hz:.6g} Hz (--fs {self.fs:g} Hz)"
                                           if math.isfinite(self.rate_hz) else "-"))
        if math.isfinite(self.p50_us):
            lines.append(f"  {'time':<10} p50 {self.p50_us:.0f} us, p99 {self.p99_us:.0f} us, "
                         f"max {self.max_us:.0f} us per sample")
        if self.log:
            lines.append(f"  {'log':<10} {self.log}")
        if self.rate_mismatch:
            lines.append(f"warning: the rig's time stamps say {self.rate_hz:.6g} Hz, the "
                         f"estimator runs at {self.fs:g} Hz (--fs): its estimates are wrong")
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)
