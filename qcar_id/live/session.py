"""The two calls behind ``qcar-id live`` and ``qcar-id replay``: every check, then the loop."""

from __future__ import annotations

from pathlib import Path

from ..errors import UsageError
from .faults import LiveSummary
from .replay import ReplaySummary, replay_record
from .wire import WireFormat, check_local, parse_channels, parse_udp

__all__ = ["live", "replay"]


def live(fit, listen: str, *, send: str | None = None, log: str | Path | None = None,
         estimator: str = "open-loop", fs: float | None = None, fmt: str = "binary",
         channels: str | None = None, full_scale: float | None = None,
         static_load_n: float | None = None, settings=None, levels_from=None,
         timeout_s: float = 1.0, idle_exit_s: float | None = None,
         duration_s: float | None = None, max_samples: int | None = None, force: bool = False,
         stop=None, on_line=None, on_ready=None) -> LiveSummary:
    """Listen for a rig's measurement packets and run the estimator's step on each sample.

    Parameters
    ----------
    fit : str or Path
        Fit result, parameter file or preset (a fit with extensions: its linear part).
    listen : str
        ``udp://HOST:PORT``, ``HOST`` loopback or an address of this machine (port 0:
        any free port, named by ``on_ready``).
    send : str, optional
        ``udp://HOST:PORT`` for the estimate packets.
    log : str or Path, optional
        The log record file (:class:`~.loop.LiveLog`).
    estimator : {"open-loop", "kalman"}
    fs : float, optional
        Sample rate, Hz (default: the rate of the fit's records).
    fmt : {"binary", "text"}
    channels : str, optional
        ``a_s,a_u[,F_c]`` in packet order (default ``a_s,a_u``).
    full_scale : float, optional
        Accelerometer full scale, m/s^2 (samples at it are flagged saturated).
    static_load_n : float, optional
        Static wheel load of the lift-off flag, N (default ``(m_s + m_u) g``).
    settings, levels_from
        As :func:`qcar_id.export.streaming_estimator` (the Kalman levels).
    timeout_s, idle_exit_s, duration_s, max_samples, stop, on_line
        As :func:`~.loop.run_live`.
    force : bool
        Replace an existing log.
    on_ready : callable, optional
        Called with ``(host, port)`` once the socket listens.

    Returns
    -------
    LiveSummary

    Raises
    ------
    UsageError
        A bad address, a port in use, bad channels or format, a log that exists (exit 2).
    ParameterError
        A file that is no fit or parameter set (exit 3).
    """
    from .._io import check_output
    from ..export import fit_sample_rate, linear_model, streaming_estimator
    from ..liftoff import static_load
    from .loop import LiveLog, Stepper, open_socket, run_live

    wire = WireFormat(fmt, parse_channels(channels))
    host, port = parse_udp(listen, option="--listen")
    addr = check_local(host, option="--listen")
    dest = None
    if send is not None:
        h, port_out = parse_udp(send, option="--send")
        import socket

        try:
            dest = (socket.gethostbyname(h), port_out)
        except OSError as exc:
            raise UsageError(f"--send {send!r}: cannot resolve {h!r}: {exc}") from None
    for name, v in (("--timeout", timeout_s), ("--idle-exit", idle_exit_s),
                    ("--duration", duration_s), ("--full-scale", full_scale)):
        if v is not None and not v > 0:
            raise UsageError(f"{name} must be positive, got {v!r}")
    if log is not None:
        check_output(log, force=force, option="--out")
    p, note = linear_model(fit, use="the estimator runs its linear part (the seven "
                                    "parameters); the extensions are left out")
    fs = fs if fs is not None else fit_sample_rate(fit)
    if fs is None:
        raise UsageError.naming("give the rig's sample rate {fs} (the fit file does not name "
                                "the rate of its records)", "fs")
    est = streaming_estimator(p, estimator, fs=fs, settings=settings, levels_from=levels_from)
    sock = open_socket(addr, port)
    try:
        bound = sock.getsockname()
        lg = None
        if log is not None:
            lg = LiveLog(Path(log), fs, wire.channels,
                         {"source": f"qcar-id live on udp://{bound[0]}:{bound[1]}",
                          "estimator": est.name, "estimator_settings": est.settings_dict(),
                          "parameters": p.to_dict()})
        if on_ready is not None:
            on_ready(bound)
        summary = run_live(Stepper(est), sock, fs=fs, wire=wire, send=dest, log=lg,
                           full_scale=full_scale,
                           static_load_n=static_load_n if static_load_n is not None
                           else static_load(p),
                           timeout_s=timeout_s, idle_exit_s=idle_exit_s, duration_s=duration_s,
                           max_samples=max_samples, stop=stop, on_line=on_line)
    finally:
        sock.close()
    if note:
        summary.notes.append(note)
    if est.name == "open-loop" and summary.lost + summary.nonfinite:
        summary.notes.append("the open-loop estimator held its estimates over the lost samples "
                             "(it has no model to predict them with)")
    return summary


def replay(record, to: str, *, fmt: str = "binary", channels: str | None = None,
           **kwargs) -> ReplaySummary:
    """:func:`~.replay.replay_record` of a record file (or :class:`~qcar_id.records.Record`)
    to ``udp://HOST:PORT``.

    Raises
    ------
    UsageError
        A bad address or options (exit 2).
    RecordError
        An unreadable record, or one without the channels (exit 3).
    """
    from ..records import Record, read_record

    wire = WireFormat(fmt, parse_channels(channels))
    host, port = parse_udp(to, option="--to")
    if not isinstance(record, Record):
        record = read_record(record)
    return replay_record(record, (host, port), wire=wire, **kwargs)
