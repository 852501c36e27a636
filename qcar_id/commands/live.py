"""``qcar-id live`` (estimation on a running rig) and ``qcar-id replay`` (a record sent as one)."""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import parse_range  # typer only: --help stays fast
from .evaluate import FD_RMS, NOISE_A_S, NOISE_A_U, ROAD_RMS, STATIC_LOAD, as_flags
from .export import ESTIMATOR, FLAGS, LEVELS_FROM, estimator_options

FORMAT = typer.Option("binary", "--format", help="Packet layout: binary (little-endian u64 seq, f64 t, f64 channels) | text (one CSV line).")
CHANNELS = typer.Option("a_s,a_u", "--channels", help="Channels of a measurement packet, in order: a_s,a_u and optionally F_c.")


def live(
    params: str = typer.Option(..., "--params", help="Fit result (qcar-id fit --out), parameter file or preset."),
    listen: str = typer.Option(..., "--listen", help="udp://HOST:PORT to listen on: loopback or an address of this machine."),
    send: str = typer.Option(None, "--send", help="udp://HOST:PORT for the estimate packets (default: none sent)."),
    log: Path = typer.Option(None, "-o", "--out", help="Log the accepted samples and their estimates to this record (HDF5; default: no log)."),
    estimator: str = ESTIMATOR,
    fs: float = typer.Option(None, "--fs", help="The rig's sample rate, Hz (default: the rate of the fit's records)."),
    fmt: str = FORMAT,
    channels: str = CHANNELS,
    full_scale: float = typer.Option(None, "--full-scale", help="Accelerometer full scale, m/s^2: samples at it are flagged saturated (default: no check)."),
    static_load: float = STATIC_LOAD,
    timeout: float = typer.Option(1.0, "--timeout", help="Silence after which a timeout line is printed (listening goes on), s."),
    idle_exit: float = typer.Option(None, "--idle-exit", help="End after this much silence once packets came, s (default: run until Ctrl-C)."),
    duration: float = typer.Option(None, "--duration", help="End after this wall-clock time, s (default: run until Ctrl-C)."),
    levels_from: Path = LEVELS_FROM,
    noise_a_s: float = NOISE_A_S,
    noise_a_u: float = NOISE_A_U,
    road_rms: float = ROAD_RMS,
    fd_rms: float = FD_RMS,
    as_json: bool = typer.Option(False, "--json", help="Print the summary as a JSON document (qcar-id.live/1)."),
    force: bool = typer.Option(False, "--force", help="Replace an --out file that exists."),
) -> None:
    """Run the estimator live: a step per measurement packet, an estimate packet per sample.

    Faults are counted, never fatal: lost, late, repeated, malformed, NaN, saturated samples,
    a rate other than --fs, a silent sender.  A status line goes to stderr once a second;
    Ctrl-C or SIGTERM ends the run cleanly (log complete, summary printed, exit 130).
    """
    import signal
    import threading

    from ..live import live as run

    stop = threading.Event()
    handlers = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with as_flags(FLAGS):
            settings, rec = estimator_options(estimator, levels_from, noise_a_s, noise_a_u,
                                              road_rms, fd_rms)
            summary = run(params, listen, send=send, log=log, estimator=estimator, fs=fs,
                          fmt=fmt, channels=channels, full_scale=full_scale,
                          static_load_n=static_load, settings=settings, levels_from=rec,
                          timeout_s=timeout, idle_exit_s=idle_exit, duration_s=duration,
                          force=force, stop=stop,
                          on_line=lambda line: typer.echo(line, err=True),
                          on_ready=lambda a: typer.echo(f"live: listening on udp://{a[0]}:{a[1]}",
                                                        err=True))
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    if as_json:
        typer.echo(summary.to_json())
    else:
        from ._common import echo_report

        echo_report(summary.report())
    if summary.stopped == "signal":
        typer.echo("qcar-id: interrupted", err=True)
        raise typer.Exit(130)


def replay(
    record: Path = typer.Argument(..., help="Record file (HDF5) with a_s, a_u (and F_c)."),
    to: str = typer.Option(..., "--to", help="udp://HOST:PORT to send the packets to."),
    speed: float = typer.Option(1.0, "--speed", help="Rate multiplier (2: twice the record's rate; the time stamps stay the record's)."),
    drop: float = typer.Option(0.0, "--drop", help="Probability that a sample is not sent (never the first or last)."),
    jitter: float = typer.Option(0.0, "--jitter", help="Each packet leaves up to this much late (uniform, in order), ms."),
    fmt: str = FORMAT,
    channels: str = CHANNELS,
    malformed: int = typer.Option(0, "--malformed", help="Datagrams of the wrong length, spread over the record."),
    nan_burst: str = typer.Option(None, "--nan-burst", help="START:LENGTH in s: samples sent with a_s NaN (default: none)."),
    pause: str = typer.Option(None, "--pause", help="AT:LENGTH in s: the sender stops for LENGTH after AT (default: none)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the loss and the jitter."),
) -> None:
    """Send a record as a live rig would: one UDP packet per sample at the record's rate.

    Optionally with losses, jitter, malformed packets, a NaN burst and a pause (for tests,
    demonstrations and a first try of qcar-id live without a rig).
    """
    from ..live import replay as run

    burst = parse_range(nan_burst, "--nan-burst", unit="s") if nan_burst else None
    gap = parse_range(pause, "--pause", unit="s") if pause else None
    summary = run(record, to, fmt=fmt, channels=channels, speed=speed, drop=drop,
                  jitter_ms=jitter, malformed=malformed, nan_burst=burst, pause=gap, seed=seed)
    typer.echo(summary.report())
