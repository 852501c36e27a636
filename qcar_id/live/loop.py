"""The live loop: UDP measurement packets in, one estimator step per sample, estimates out.

:func:`run_live` runs until a stop (a signal sets ``stop``), an idle sender
(``idle_exit_s``), a duration or a sample count; it returns the
:class:`~.faults.LiveSummary`.  Faults never end it (see
:class:`~.faults.LiveSummary` for what each one does).

The log (:class:`LiveLog`) is a ``qcar-id.record/1`` file: the accepted
samples' ``a_s``, ``a_u`` (and ``F_c``) as record channels, beside them the
datasets ``seq``, ``t_rig`` (the rig's time stamps, s), ``w_hat``,
``w_dot_hat`` (m, m/s), ``F_t_hat``, ``F_d_hat`` (N), ``flags`` and
``proc_us`` (which ``read_record`` lists as ignored).  It is appended once a
second and closed in between, so a killed run leaves a file that holds every
chunk written before the kill.
"""

from __future__ import annotations

import json
import math
import socket
from array import array
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UsageError
from .faults import LiveSummary, ProcessingTimes
from .wire import FLAG_LIFTOFF, FLAG_PREDICTED, FLAG_SATURATED, Malformed, WireFormat

__all__ = ["LOG_ESTIMATES", "LiveLog", "Stepper", "open_socket", "run_live"]

#: The estimate datasets of a log, and their units.
LOG_ESTIMATES: dict[str, str] = {"w_hat": "m", "w_dot_hat": "m/s", "F_t_hat": "N",
                                 "F_d_hat": "N"}
_RCVBUF = 4 << 20


class Stepper:
    """An estimator's streaming step with the step of a lost sample.

    ``step(a_s, a_u, F_c)`` is the estimator's own; ``lost(F_c)`` is the Kalman
    filter's prediction without a measurement (``x- <- Ad x- + Bd F_c``, the
    estimates ``H x-``), or for the open-loop inverse model the last estimates held
    (it has no model of the car's motion to predict with; its filters wait).
    """

    def __init__(self, est) -> None:
        self.est = est
        self.kind = est.name
        self.last = (0.0, 0.0, 0.0, 0.0)
        self.step_fn = est.step

    def step(self, a_s: float, a_u: float, F_c: float):
        self.last = out = self.step_fn(a_s, a_u, F_c)
        return out

    def lost(self, F_c: float):
        if self.kind != "kalman":
            return self.last
        self.last = out = self.est.predict(F_c)
        return out

    def reset(self) -> None:
        self.est.reset()
        self.last = (0.0, 0.0, 0.0, 0.0)


class LiveLog:
    """A live run's log: a record file appended in chunks, closed between them.

    Parameters
    ----------
    path : Path
        The file (written in place, not atomically: it must survive a kill).
    fs : float
        The record's sample rate, Hz.
    channels : tuple of str
        The measured channels (``a_s``, ``a_u``, ``F_c``).
    attrs : dict
        Root attributes (JSON-encoded when not scalar).
    """

    def __init__(self, path: Path, fs: float, channels: tuple[str, ...], attrs: dict[str, Any]):
        import h5py

        from .. import __version__
        from ..records import CHANNEL_UNITS, SCHEMA

        self.path = Path(path)
        self.channels = channels
        self.names = (*channels, "seq", "t_rig", *LOG_ESTIMATES, "flags", "proc_us")
        # one flat array of doubles, a row of len(names) per sample: one extend in the loop,
        # 8 bytes a value, its buffer reused chunk after chunk (bounded memory)
        self.rows = array("d")
        self.n = 0
        dtypes = {"seq": "u8", "flags": "u1", "proc_us": "f4"}
        units = {**{c: CHANNEL_UNITS[c] for c in channels}, **LOG_ESTIMATES, "t_rig": "s",
                 "proc_us": "us"}
        with h5py.File(self.path, "w") as f:
            f.attrs["schema"] = SCHEMA
            f.attrs["qcar_id_version"] = __version__
            f.attrs["sample_rate_hz"] = float(fs)
            f.attrs["complete"] = False
            for k, v in attrs.items():
                f.attrs[k] = v if isinstance(v, (str, int, float, bool)) else json.dumps(v)
            for k in self.names:
                ds = f.create_dataset(k, shape=(0,), maxshape=(None,),
                                      dtype=dtypes.get(k, "f8"), chunks=(4096,))
                if k in units:
                    ds.attrs["units"] = units[k]

    def append(self, row: tuple) -> None:
        """One accepted sample: the channels, seq, t_rig, the four estimates, flags, proc_us."""
        self.rows.extend(row)

    def flush(self, **attrs) -> None:
        """Append the buffered samples to the file, set ``attrs`` and close it."""
        import h5py

        k = len(self.rows) // len(self.names)
        if not k and not attrs:
            return
        with h5py.File(self.path, "a") as f:
            if k:
                # float64 holds seq exactly below 2^53 (285 000 years at 1 kHz)
                block = np.frombuffer(self.rows, dtype=np.float64).reshape(k, -1).copy()
                del self.rows[:]
                for j, name in enumerate(self.names):
                    ds = f[name]
                    ds.resize((self.n + k,))
                    ds[self.n:] = block[:, j].astype(ds.dtype)
            for a, v in attrs.items():
                f.attrs[a] = v if isinstance(v, (str, int, float, bool)) else json.dumps(v)
        self.n += k


def open_socket(host: str, port: int, *, option: str = "--listen") -> socket.socket:
    """A UDP socket bound to ``host:port`` (a large receive buffer: bursts queue in the kernel).

    Raises
    ------
    UsageError
        The port is in use, or the address cannot be bound (exit 2).
    """
    import errno

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF)
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise UsageError(f"{option} udp://{host}:{port}: port {port} is in use (another "
                             "qcar-id live, or another program, listens on it); pick another "
                             "port") from None
        raise UsageError(f"{option} udp://{host}:{port}: cannot listen: {exc.strerror}") from None
    return sock


def run_live(stepper: Stepper, sock: socket.socket, *, fs: float, wire: WireFormat,
             send: tuple[str, int] | None = None, log: LiveLog | None = None,
             full_scale: float | None = None, static_load_n: float, timeout_s: float = 1.0,
             idle_exit_s: float | None = None, duration_s: float | None = None,
             max_samples: int | None = None, stop=None, on_line=None,
             max_predict: int | None = None) -> LiveSummary:
    """Run the estimator on the packets arriving at ``sock`` until a stop.

    Parameters
    ----------
    stepper : Stepper
        The estimator's step (built at ``fs``).
    sock : socket.socket
        A bound UDP socket (:func:`open_socket`).
    fs : float
        The rate the estimator runs at, Hz.
    wire : WireFormat
        The packet layout and the channels' order.
    send : (host, port), optional
        Where each estimate packet goes.
    log : LiveLog, optional
        Appended once a second; completed at the end.
    full_scale : float, optional
        Full scale of the accelerometers, m/s^2: a sample at ``|a| >= full_scale`` is
        flagged saturated.
    static_load_n : float
        Static wheel load for the lift-off flag (``static + F_t <= 0``), N.
    timeout_s : float
        Silence after which a timeout line is printed (the run keeps listening), s.
    idle_exit_s : float, optional
        End the run after this much silence following the first packet, s.
    duration_s : float, optional
        End the run after this wall-clock time, s.
    max_samples : int, optional
        End the run after this many accepted samples.
    stop : threading.Event, optional
        Set by a signal handler: the run ends at the next packet or within 0.1 s.
    on_line : callable, optional
        Gets each status and timeout line (stderr in the CLI).
    max_predict : int, optional
        Longest gap bridged by prediction, samples (default one second); after a
        longer one the estimator is reset to rest.

    Returns
    -------
    LiveSummary
    """
    from time import monotonic, perf_counter

    S = LiveSummary(fs=float(fs), log=str(log.path) if log is not None else None)
    times = ProcessingTimes()
    say = on_line or (lambda line: None)
    chans = wire.channels
    i_as, i_au = chans.index("a_s"), chans.index("a_u")
    i_fc = chans.index("F_c") if "F_c" in chans else None
    unpack, pack_est = wire.unpack, wire.pack_estimate
    out_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if send else None
    sendto = out_sock.sendto if out_sock else None
    append = log.rows.extend if log is not None else None
    fsc = math.inf if full_scale is None else float(full_scale)
    max_predict = int(fs) if max_predict is None else int(max_predict)
    isfinite = math.isfinite
    step, lost = stepper.step, stepper.lost
    sock.settimeout(0.1)
    recv = sock.recvfrom
    start = monotonic()
    next_tick = start + 1.0
    last_packet = None
    silent = False
    last_seq = -1
    first = None                     # (seq, t) of the first accepted sample of the stream
    last_acc = None                  # (seq, t) of the last accepted one
    F_c_last = 0.0

    def emit(seq, t, est, us, flags):
        if sendto is not None:
            try:
                sendto(pack_est(seq, t, est[0], est[1], est[2], est[3], us, flags), send)
            except OSError:  # a full send buffer or an unreachable network: never fatal
                S.send_errors += 1

    def tick(now):
        S.elapsed_s = now - start
        S.p50_us, S.p99_us, S.max_us = times.percentile(50), times.percentile(99), times.max_us
        if first is not None and last_acc is not None and last_acc[1] > first[1]:
            S.rate_hz = (last_acc[0] - first[0]) / (last_acc[1] - first[1])
        if log is not None:
            log.flush()
        say(S.status_line())

    try:
        while True:
            if stop is not None and stop.is_set():
                S.stopped = "signal"
                break
            now = monotonic()
            if now >= next_tick:
                tick(now)
                next_tick += 1.0 * max(1, math.floor((now - next_tick) / 1.0) + 1)
            if duration_s is not None and now - start >= duration_s:
                S.stopped = "duration"
                break
            try:
                data, _ = recv(65536)
            except TimeoutError:
                now = monotonic()
                quiet = now - (last_packet if last_packet is not None else start)
                if last_packet is not None and not silent and quiet >= timeout_s:
                    silent = True
                    S.timeouts += 1
                    say(f"live: timeout: no packet for {timeout_s:g} s; still listening")
                if idle_exit_s is not None and last_packet is not None and quiet >= idle_exit_s:
                    S.stopped = "idle"
                    break
                continue
            t0 = perf_counter()
            S.received += 1
            was_silent = silent
            last_packet = monotonic()
            silent = False
            try:
                seq, t, vals = unpack(data)
            except Malformed:
                S.malformed += 1
                continue
            if seq <= last_seq:
                if was_silent:   # a sender that began again: a new stream
                    S.restarts += 1
                    stepper.reset()
                    last_seq = seq - 1
                    first = None
                elif seq == last_seq:
                    S.repeated += 1
                    continue
                else:
                    S.late += 1
                    continue
            F_c = vals[i_fc] if i_fc is not None else 0.0
            gap = seq - last_seq - 1 if last_seq >= 0 else 0
            if gap:
                S.lost += gap
                if gap > max_predict:
                    stepper.reset()
                else:
                    for j in range(gap):
                        emit(seq - gap + j, math.nan, lost(F_c_last), 0.0, FLAG_PREDICTED)
            last_seq = seq
            if not (isfinite(t) and isfinite(vals[i_as]) and isfinite(vals[i_au])
                    and isfinite(F_c)):
                S.nonfinite += 1
                est = lost(F_c_last)
                emit(seq, t, est, (perf_counter() - t0) * 1e6, FLAG_PREDICTED)
                continue
            a_s, a_u = vals[i_as], vals[i_au]
            flags = 0
            if abs(a_s) >= fsc or abs(a_u) >= fsc:
                flags = FLAG_SATURATED
                S.saturated += 1
            est = step(a_s, a_u, F_c)
            F_c_last = F_c
            if static_load_n + est[2] <= 0.0:
                flags |= FLAG_LIFTOFF
            S.accepted += 1
            if first is None:
                first = (seq, t)
            last_acc = (seq, t)
            us = (perf_counter() - t0) * 1e6
            emit(seq, t, est, us, flags)
            if append is not None:
                append((*vals, seq, t, *est, flags, us))
            times.add(us)
            if max_samples is not None and S.accepted >= max_samples:
                S.stopped = "samples"
                break
    finally:
        if out_sock is not None:
            out_sock.close()
        now = monotonic()
        S.elapsed_s = now - start
        S.p50_us, S.p99_us, S.max_us = times.percentile(50), times.percentile(99), times.max_us
        if first is not None and last_acc is not None and last_acc[1] > first[1]:
            S.rate_hz = (last_acc[0] - first[0]) / (last_acc[1] - first[1])
        if not S.stopped:
            S.stopped = "error"
        if log is not None:
            log.flush(complete=S.stopped != "error", summary=S.to_dict())
    return S

