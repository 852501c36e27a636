"""``qcar-id evaluate``: run the disturbance estimator on a record and score it."""

from __future__ import annotations

import contextlib
from pathlib import Path

import typer

#: How ``qcar-id evaluate`` spells, in error messages, the library parameters it sets.
FLAGS = {
    "compare": "--compare", "csv": "--csv", "estimator": "--estimator", "plot": "--plot",
    "road": "--road", "road_band": "--road-band", "road_from": "--road-from",
    "smooth": "--smooth", "static_load_n": "--static-load", "tune": "--tune",
    "noise_a_s": "--noise-std-a-s", "noise_a_u": "--noise-std-a-u", "road_scale": "--road-rms",
    "fd_scale": "--fd-rms",
}


@contextlib.contextmanager
def as_flags(flags=FLAGS):
    """Re-raise a library error that names parameters with them spelled as ``flags``."""
    from ..errors import QcarIdError

    try:
        yield
    except QcarIdError as exc:
        spelled = exc.respelled(flags)
        if spelled is exc:
            raise
        raise spelled from exc


def estimator_settings(integrator, break_hz, zeta, highpass, hp_hz, hp_zeta, prewarp, far_pole):
    """:class:`qcar_id.estimator.EstimatorSettings` from the ``qcar-id evaluate`` options.

    The one parser of the open-loop options, for ``qcar-id evaluate`` and
    ``qcar-id batch evaluate``; ``far_pole`` 0 selects the exact form (no far poles).
    """
    from ..errors import UsageError
    from ..estimator import EstimatorSettings

    if far_pole < 0 or 0 < far_pole <= 1:
        raise UsageError(f"--far-pole must be 0 (exact form) or > 1 (multiple of k_u/b_u), got {far_pole:g}")
    return EstimatorSettings(integrator=integrator, break_hz=break_hz, zeta=zeta,
                             highpass=highpass, hp_hz=hp_hz, hp_zeta=hp_zeta, prewarp=prewarp,
                             far_pole_factor=far_pole or None)


def kalman_only_given(ctx, estimator: str, compare: bool) -> None:
    """Refuse a Kalman option (its help starts "Kalman") given on the command line without
    the Kalman estimator: it would be ignored, silently (``--smooth`` is refused the same
    way by the library)."""
    from ..errors import UsageError

    if estimator == "kalman" or compare or ctx is None:
        return
    for p in ctx.command.params:
        src = ctx.get_parameter_source(p.name)
        if (p.help or "").startswith("Kalman") and src is not None \
                and src.name == "COMMANDLINE" and p.name != "smooth":
            raise UsageError(f"{p.opts[0]} applies to the Kalman estimator: add --estimator "
                             "kalman or --compare")


def kalman_options(road, road_band, road_order, road_f0, road_zeta, iso_class, speed, road_rms,
                   fd, fd_hz, fd_rms, noise_a_s, noise_a_u, bias, static_load, lag) -> dict:
    """The Kalman options dict of :func:`qcar_id.estimator.kalman.settings_from_options`
    from the ``qcar-id evaluate`` option values (``--road-f0`` is ``road_f0_hz``, ...),
    for ``qcar-id evaluate`` and ``qcar-id batch evaluate``."""
    from ._common import parse_range

    band = parse_range(road_band, "--road-band", legacy_comma=True)
    return dict(road=road, road_band=band, road_order=road_order, road_f0_hz=road_f0,
                road_zeta=road_zeta, iso_class=iso_class, speed_m_s=speed, road_rms=road_rms,
                fd=fd, fd_hz=fd_hz, fd_rms=fd_rms, noise_a_s=noise_a_s, noise_a_u=noise_a_u,
                bias=bias, static_load_n=static_load, lag_s=lag)


# the options `qcar-id batch evaluate` shares with `qcar-id evaluate` (same names and defaults)
PARAMS = typer.Option("thesis", "--params", help="Parameter preset or JSON file (a fit result works).")
ESTIMATOR = typer.Option("open-loop", "--estimator", help="Estimator to run: open-loop (thesis sec. 3.2) | kalman (closed loop, sec. 6.2) | another registered one.")
INTEGRATOR = typer.Option("complex", "--integrator", help="ideal | single | complex (Table 4-1).")
BREAK_HZ = typer.Option(0.3, "--break-hz", help="Integrator break frequency, Hz.")
ZETA = typer.Option(0.7, "--zeta", help="Complex-pole integrator damping ratio.")
HIGHPASS = typer.Option("none", "--highpass", help="Acceleration high-pass: none | single | complex (Table 5-2).")
HP_HZ = typer.Option(0.1, "--hp-hz", help="High-pass break frequency, Hz.")
HP_ZETA = typer.Option(0.7, "--hp-zeta", help="Complex-pole high-pass damping ratio.")
PREWARP = typer.Option(False, "--prewarp", help="Pre-warp each filter's Tustin map at its break.")
FAR_POLE = typer.Option(100.0, "--far-pole", help="Z_u' far poles at this multiple of k_u/b_u; 0: exact form, no far poles.")
SKIP = typer.Option(None, "--skip", help="Start-up transient excluded from the scores, s (default 5, or half a record shorter than 10 s).")
STEADY = typer.Option(None, "--steady-state/--from-rest", help="Dwell records: score the periodic steady state (default for whole-cycle dwells) or the run from rest.")
ROAD = typer.Option("bandpass", "--road", help="Kalman road model: bandpass | second-order | iso8608 | random-walk | fit (band-pass fitted to the spectrum of w).")
ROAD_BAND = typer.Option(None, "--road-band", help="Kalman band-pass road: LO:HI in Hz (default 0.5:15).")
ROAD_ORDER = typer.Option(6, "--road-order", help="Kalman band-pass road: total order (even).")
ROAD_F0 = typer.Option(3.0, "--road-f0", help="Kalman second-order road: natural frequency, Hz.")
ROAD_ZETA = typer.Option(0.7, "--road-zeta", help="Kalman second-order road: damping ratio.")
ISO_CLASS = typer.Option("C", "--iso-class", help="Kalman iso8608 road: class A-H.")
SPEED = typer.Option(20.0, "--speed", help="Kalman iso8608 road: speed, m/s.")
ROAD_RMS = typer.Option(None, "--road-rms", help="Kalman road level (RMS of w, m; random-walk: w'' intensity); default: fitted to the acceleration spectra.")
FD = typer.Option("lowpass", "--fd", help="Kalman F_d model: lowpass (4-pole) | markov (first order) | random-walk | none.")
FD_HZ = typer.Option(2.0, "--fd-hz", help="Kalman F_d model corner, Hz (10 with markov: absorbs model error).")
FD_RMS = typer.Option(None, "--fd-rms", help="Kalman F_d level (RMS, N); default: fitted to the acceleration spectra.")
# an absolute std: `--noise` is a fraction of the channel RMS in simulate and study montecarlo
NOISE_A_S = typer.Option(None, "--noise-std-a-s", help="Kalman: a_s noise standard deviation, m/s^2 (absolute; default: from the spectral floor).")
NOISE_A_U = typer.Option(None, "--noise-std-a-u", help="Kalman: a_u noise standard deviation, m/s^2 (absolute; default: from the spectral floor).")
BIAS = typer.Option(True, "--bias/--no-bias", help="Kalman: estimate accelerometer bias states.")
LAG = typer.Option(0.0, "--lag", help="Kalman: fixed-lag smoothing, s (estimates use samples up to LAG later; a real-time loop answers LAG late).")
STATIC_LOAD = typer.Option(None, "--static-load", help="Static wheel load for the tire lift-off flags, N (default (m_s + m_u) g).")


def evaluate(
    ctx: typer.Context,
    data: Path = typer.Argument(..., help="Record file (HDF5) with a_s, a_u and what to score against."),
    params: str = PARAMS,
    group: str = typer.Option(None, "--group", help="Record group, when the file holds several."),
    estimator: str = ESTIMATOR,
    integrator: str = INTEGRATOR,
    break_hz: float = BREAK_HZ,
    zeta: float = ZETA,
    highpass: str = HIGHPASS,
    hp_hz: float = HP_HZ,
    hp_zeta: float = HP_ZETA,
    prewarp: bool = PREWARP,
    far_pole: float = FAR_POLE,
    skip: float = SKIP,
    steady: bool = STEADY,
    tune: bool = typer.Option(False, "--tune", help="Search break frequency, zeta and high-pass; report the best."),
    out: Path = typer.Option(None, "-o", "--out", help="Write the JSON document (metrics, settings) to this file."),
    as_json: bool = typer.Option(False, "--json", help="Print only a JSON document (metrics, settings)."),
    csv: Path = typer.Option(None, "--csv", help="Write time series of estimates next to measurements (CSV)."),
    plot: Path = typer.Option(None, "--plot", help="Write actual vs estimated w, w', F_t, F_d (PNG, PDF or SVG by extension)."),
    force: bool = typer.Option(False, "--force", help="Replace --csv / --plot outputs that exist."),
    compare: bool = typer.Option(False, "--compare", help="Run open-loop and kalman on the record; print both scores side by side."),
    smooth: bool = typer.Option(False, "--smooth", help="Kalman: score the offline smoother (uses future samples; not real time). With --compare: an extra column."),
    road: str = ROAD,
    road_band: str = ROAD_BAND,
    road_order: int = ROAD_ORDER,
    road_f0: float = ROAD_F0,
    road_zeta: float = ROAD_ZETA,
    iso_class: str = ISO_CLASS,
    speed: float = SPEED,
    road_from: Path = typer.Option(None, "--road-from", help="Kalman --road fit: fit to this record's w instead of DATA's."),
    road_rms: float = ROAD_RMS,
    fd: str = FD,
    fd_hz: float = FD_HZ,
    fd_rms: float = FD_RMS,
    noise_a_s: float = NOISE_A_S,
    noise_a_u: float = NOISE_A_U,
    bias: bool = BIAS,
    lag: float = LAG,
    static_load: float = STATIC_LOAD,
) -> None:
    """Estimate w, w', F_t, F_d from a_s, a_u and score them (Eq. 5.1/5.2, Table 5-3).

    --estimator kalman runs the closed-loop Kalman estimator; --compare runs both
    side by side.  Every run flags tire lift-off (static load + estimated F_t <= 0).
    """
    from ..checks import checks_report
    from ..evaluation import run_evaluate
    from ._common import check_outputs

    # one name each, a figure format, writable: before any work
    check_outputs(("--out", out), ("--csv", csv), ("--plot", plot), force=force)

    def show_checks(findings):
        # on stderr, before the estimate, so the --json document stays run_evaluate's own
        if findings:
            typer.echo(checks_report(findings), err=True)

    kalman_only_given(ctx, estimator, compare)
    settings = estimator_settings(integrator, break_hz, zeta, highpass, hp_hz, hp_zeta, prewarp,
                                  far_pole)
    kalman = kalman_options(road, road_band, road_order, road_f0, road_zeta, iso_class, speed,
                            road_rms, fd, fd_hz, fd_rms, noise_a_s, noise_a_u, bias, static_load,
                            lag)
    from .._progress import Steps

    # the tuner's three stages: a bar on a terminal, a line per stage otherwise
    with as_flags(), Steps("evaluate --tune", 3) if tune else contextlib.nullcontext() as steps:
        run = run_evaluate(data, params, group=group, estimator=estimator, settings=settings,
                           kalman_options=kalman, road_from=road_from, tune=tune,
                           compare=compare, smooth=smooth, skip_s=skip, steady_state=steady,
                           static_load_n=static_load, csv=csv, plot=plot, force=force,
                           progress=steps, on_checks=show_checks)
    for note in run.notes:  # what the estimators do with a fitted structure: never silently
        typer.echo(f"note: {note}", err=True)
    from ._emit import emit

    # --csv and --plot were written during the run (the CSV streamed): its report names them
    emit(run, out=out, json=as_json, force=force)
