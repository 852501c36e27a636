"""``qcar-id replay``: a record sent as a live rig would send it, faults included on request.

:func:`replay_record` sends one packet per sample at the record's rate (times
``speed``), in sequence order, each delayed by up to ``jitter_ms`` (never
overtaking the one before: a rig's logger sends in order), and injects on
request: random loss, malformed datagrams, a burst of NaN samples, a pause.
It returns what it did (:class:`ReplaySummary`), which is what the live side
must count.
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import UsageError
from .wire import WireFormat

__all__ = ["ReplaySummary", "replay_record"]


@dataclass(frozen=True)
class ReplaySummary:
    """What a replay sent.

    Attributes
    ----------
    samples : int
        Samples of the record.
    sent : int
        Sample packets sent (every sample but the dropped ones).
    dropped : int
        Samples not sent (``drop``); never the first or the last.
    malformed : int
        Extra datagrams of the wrong length sent between samples.
    nonfinite : int
        Sample packets sent with NaN for ``a_s`` (the burst, less its dropped samples).
    paused_s : float
        Length of the pause, s (0: none).
    duration_s : float
        Wall-clock time of the replay, s.
    """

    samples: int
    sent: int
    dropped: int
    malformed: int
    nonfinite: int
    paused_s: float
    duration_s: float

    def to_dict(self) -> dict:
        return asdict(self)

    def report(self) -> str:
        return (f"replay: {self.sent} of {self.samples} samples sent in {self.duration_s:.1f} s"
                f" ({self.dropped} dropped, {self.malformed} malformed, {self.nonfinite} NaN, "
                f"pause {self.paused_s:g} s)")


def _window(spec, n: int, fs: float, what: str) -> tuple[int, int] | None:
    if spec is None:
        return None
    start_s, length_s = spec
    if not (math.isfinite(start_s) and math.isfinite(length_s) and start_s >= 0 and length_s > 0):
        raise UsageError(f"{what} must be START:LENGTH in s, both finite, LENGTH > 0; got "
                         f"{start_s}:{length_s}")
    a = int(round(start_s * fs))
    if a >= n - 1:
        raise UsageError(f"{what} starts at {start_s:g} s, after the record ends "
                         f"({(n - 1) / fs:g} s)")
    return a, min(n - 1, a + max(1, int(round(length_s * fs))))


def replay_record(record, to: tuple[str, int], *, wire: WireFormat | None = None,
                  speed: float = 1.0, drop: float = 0.0, jitter_ms: float = 0.0,
                  malformed: int = 0, nan_burst: tuple[float, float] | None = None,
                  pause: tuple[float, float] | None = None, seed: int = 0,
                  stop=None) -> ReplaySummary:
    """Send ``record`` to ``to`` one UDP packet per sample, as a rig's logger would.

    Parameters
    ----------
    record : Record
        Needs the channels of ``wire`` (``a_s``, ``a_u``, optionally ``F_c``).
    to : (host, port)
        Where the packets go.
    wire : WireFormat, optional
        Layout and channel order (default binary, ``a_s,a_u``).
    speed : float
        Rate multiplier (2: twice the record's rate; the time stamps stay the record's).
    drop : float
        Probability that a sample is not sent (0 to 1; never the first or the last).
    jitter_ms : float
        Each packet leaves up to this much later than its time (uniform), ms.
    malformed : int
        Datagrams of the wrong length, spread evenly over the record.
    nan_burst : (start_s, length_s), optional
        Samples sent with ``a_s`` NaN.
    pause : (at_s, length_s), optional
        The sender stops for ``length_s`` (wall clock) after the sample at ``at_s``;
        sequence numbers and time stamps continue.
    seed : int
        Seed of the random loss and jitter.
    stop : threading.Event, optional
        Ends the replay early when set.

    Returns
    -------
    ReplaySummary
    """
    wire = wire if wire is not None else WireFormat()
    if not (math.isfinite(speed) and speed > 0):
        raise UsageError(f"--speed must be positive, got {speed!r}")
    if not 0 <= drop < 1:
        raise UsageError(f"--drop must be a probability in [0, 1), got {drop!r}")
    if not (math.isfinite(jitter_ms) and jitter_ms >= 0):
        raise UsageError(f"--jitter must be >= 0 ms, got {jitter_ms!r}")
    if malformed < 0:
        raise UsageError(f"--malformed must be >= 0, got {malformed!r}")
    cols = record.require(*wire.channels, purpose="replay")
    data = np.column_stack([np.asarray(c, dtype=float) for c in cols])
    n, fs = data.shape[0], float(record.sample_rate_hz)
    if n < 2:
        raise UsageError(f"{record.label}: {n} sample(s); replay needs at least 2")
    burst = _window(nan_burst, n, fs, "--nan-burst")
    paused = _window(pause, n, fs, "--pause")
    rng = np.random.default_rng(seed)
    keep = rng.random(n) >= drop
    keep[0] = keep[-1] = True
    delay = rng.random(n) * jitter_ms * 1e-3
    bad_at = set(np.linspace(0, n - 1, malformed + 2)[1:-1].astype(int).tolist()) if malformed else set()
    bad_bytes = b"\x00\x01garbage" if wire.fmt == "binary" else b"not,a,packet\n"
    i_as = wire.channels.index("a_s")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pack, sendto = wire.pack, sock.sendto
    dt = 1.0 / (fs * speed)
    sent = nonfinite = bad_sent = 0
    offset = 0.0
    t_prev = 0.0
    start = time.monotonic()
    try:
        for k in range(n):
            if stop is not None and stop.is_set():
                break
            # the packet's time, jittered, never before the one sent before it
            t_send = max(t_prev, start + offset + k * dt + delay[k])
            wait = t_send - time.monotonic()
            if wait > 2e-4:
                time.sleep(wait)
            t_prev = t_send
            if k in bad_at:
                sendto(bad_bytes, to)
                bad_sent += 1
            if keep[k]:
                row = data[k].tolist()
                if burst is not None and burst[0] <= k < burst[1]:
                    row[i_as] = math.nan
                    nonfinite += 1
                sendto(pack(k, k / fs, row), to)
                sent += 1
            if paused is not None and k == paused[0]:
                length = pause[1]
                time.sleep(length)
                offset += length
    finally:
        sock.close()
    return ReplaySummary(n, sent, int(n - keep.sum()), bad_sent, nonfinite,
                         float(pause[1]) if paused is not None else 0.0,
                         time.monotonic() - start)
