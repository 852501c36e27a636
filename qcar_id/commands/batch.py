"""``qcar-id batch info|score|fit|evaluate|montecarlo``: many records on Dask.

Every batch command takes RECORDS (files, folders, globs) and ``--out DIR``,
runs one job per record on a Dask LocalCluster (``--workers N``, one thread
each) or an existing cluster (``--scheduler ADDRESS``), writes each record's
JSON to ``DIR/items/`` as it arrives and the table ``DIR/<table>.parquet`` +
``.csv``.  ``--resume`` finishes an interrupted batch, redoing only what is
missing.  Exit 0 when every job succeeded, 5 when some failed (their rows say
why), 2/3 for a bad option or when nothing could be planned.
"""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(help="Run one job per record on Dask (LocalCluster or --scheduler), resumable; "
                       "exit 5 when some records failed.", no_args_is_help=True)

_RECORDS = typer.Argument(..., help="Record files, folders (*.h5 below them) or globs.")
_OUT = typer.Option(..., "--out", "-o", help="Output folder (items/, the table, batch.json).")
_GROUP = typer.Option(None, "--group", help="Only this group of each file (default: every record).")
_WORKERS = typer.Option(None, "--workers", min=1,
                        help="Worker processes of the local cluster, one thread each "
                             "(default: the core count).")
_SCHEDULER = typer.Option(None, "--scheduler",
                          help="Address of an existing Dask scheduler (tcp://HOST:PORT); its "
                               "workers must see the record files at the same paths.")
_RESUME = typer.Option(False, "--resume", help="Finish a batch in --out: redo only what is missing "
                                               "(same file content and options).")
_FORCE = typer.Option(False, "--force", help="Run everything again, replacing earlier items.")
_QUIET = typer.Option(False, "--quiet", "-q", help="No progress line on stderr.")
_JSON = typer.Option(False, "--json", help="Print a JSON summary of the batch only.")


def _finish(res, json_out: bool) -> None:
    if json_out:
        typer.echo(res.to_json())
    else:
        from ..batch import batch_report

        typer.echo(batch_report(res))
    if not res.ok:
        raise typer.Exit(5)


def _command_line() -> str:
    import shlex
    import sys

    return " ".join(shlex.quote(a) for a in ["qcar-id", *sys.argv[1:]])


def _run(kind: str, table: str, records: list[str], options: dict, *, out: Path, group, workers,
         scheduler, resume, force, quiet, json_out) -> None:
    import sys

    from ..batch import expand_inputs, plan_jobs, run_batch

    specs = plan_jobs(expand_inputs(records), kind, options, group=group)
    res = run_batch(specs, out, table=table, workers=workers, scheduler=scheduler, resume=resume,
                    force=force, progress=None if quiet else sys.stderr,
                    manifest={"command": _command_line(), "options": options})
    _finish(res, json_out)


@app.command("info")
def info_cmd(
    records: list[str] = _RECORDS, out: Path = _OUT, group: str = _GROUP, workers: int = _WORKERS,
    scheduler: str = _SCHEDULER, resume: bool = _RESUME, force: bool = _FORCE,
    quiet: bool = _QUIET, json_out: bool = _JSON,
) -> None:
    """Summarise every record (as `qcar-id info`): table DIR/summary.parquet + .csv."""
    _run("summary", "summary", records, {}, out=out, group=group, workers=workers,
         scheduler=scheduler, resume=resume, force=force, quiet=quiet, json_out=json_out)


@app.command("score")
def score_cmd(
    records: list[str] = _RECORDS, out: Path = _OUT,
    params: str = typer.Option("thesis", "--params", help="Parameter preset or JSON file to score."),
    channels: str = typer.Option("a_s,a_u", "--channels", help="Channels scored: a_s, a_u, F_t."),
    method: str = typer.Option("hermite", "--method", help="Discretisation: hermite|tustin|zoh|foh."),
    skip: float = typer.Option(0.0, "--skip", help="Start-up seconds left out of the scores, s."),
    group: str = _GROUP, workers: int = _WORKERS, scheduler: str = _SCHEDULER,
    resume: bool = _RESUME, force: bool = _FORCE, quiet: bool = _QUIET, json_out: bool = _JSON,
) -> None:
    """Score a known parameter set on every record: table DIR/scores.parquet + .csv.

    The model is simulated from rest through each record's inputs and compared with its
    channels (Eq. 5.1 dB, Eq. 5.2 %, fit %).
    """
    from ..errors import UsageError
    from ..params import load_params

    chans = [c.strip() for c in channels.split(",") if c.strip()]
    bad = [c for c in chans if c not in ("a_s", "a_u", "F_t")]
    if bad or not chans:
        raise UsageError(f"--channels must list a_s, a_u or F_t, got {channels!r}")
    if method not in ("hermite", "tustin", "zoh", "foh"):
        raise UsageError(f"--method must be hermite, tustin, zoh or foh, got {method!r}")
    opts = {"params": load_params(params).to_dict(), "channels": chans, "method": method,
            "skip_s": skip}
    _run("score", "scores", records, opts, out=out, group=group, workers=workers,
         scheduler=scheduler, resume=resume, force=force, quiet=quiet, json_out=json_out)


# --- fit ------------------------------------------------------------------------------
# the options of `qcar-id fit`, with the same names and defaults, parsed by
# qcar_id.commands.fit.fit_options

_DOMAIN = typer.Option("time", "--domain", help="time (discretised model over the record) or "
                                                "frequency (exact model at DFT bins).")
_HOLD = typer.Option("hermite", "--hold", help="Time-domain input hold: hermite (uses w_dot) or tustin.")
_FCHANNELS = typer.Option("a_s,a_u", "--channels", help="Channels in the cost: a_s,a_u[,F_t].")
_INITIAL = typer.Option("thesis-initial", "--initial", help="Start: parameter preset or JSON file.")
_BOUND = typer.Option(None, "--bound", help="NAME=LO:HI (SI), NAME=PCT% or NAME=0.1x:10x; repeatable.")
_FIX = typer.Option(None, "--fix", help="Hold NAME at its initial value; repeatable.")
_WIDE = typer.Option(False, "--wide", help="Wide log-scaled bounds for all but m_s (+-2 %), as "
                                           "`qcar-id fit --wide`.")
_STARTS = typer.Option(1, "--starts", help="Multi-start: number of starts (seeded Latin hypercube).")
_FSEED = typer.Option(0, "--seed", help="Seed of the multi-start points.")
_DETREND = typer.Option(False, "--detrend", help="Estimate and remove accelerometer offsets.")
_BAND = typer.Option(None, "--band", help="Frequency domain: LO:HI Hz (default where the input has power).")
_MAXITER = typer.Option(200, "--max-iter", help="IPOPT iteration limit per start.")


def default_fit_options() -> dict:
    """The options of a plain ``qcar-id fit`` as a batch options dict."""
    from ..batch.jobs import fit_options_to_dict
    from .fit import fit_options

    return fit_options_to_dict(fit_options())


@app.command("fit")
def fit_cmd(
    records: list[str] = _RECORDS, out: Path = _OUT,
    domain: str = _DOMAIN, hold: str = _HOLD, channels: str = _FCHANNELS, initial: str = _INITIAL,
    bound: list[str] = _BOUND, fix: list[str] = _FIX, wide: bool = _WIDE, starts: int = _STARTS,
    seed: int = _FSEED, detrend: bool = _DETREND, band: str = _BAND, max_iter: int = _MAXITER,
    group: str = _GROUP, workers: int = _WORKERS, scheduler: str = _SCHEDULER,
    resume: bool = _RESUME, force: bool = _FORCE, quiet: bool = _QUIET, json_out: bool = _JSON,
) -> None:
    """Fit every record on its own (all `qcar-id fit` options): table DIR/fits.parquet + .csv.

    One row per record: file, group, SHA-256, the seven parameters, standard errors, 95 %
    intervals, fit quality, solver status, wall time, message; each record's fit JSON in
    DIR/items/. A solve IPOPT does not report as a success is a row with status 'failed'.
    """
    from ..batch.jobs import fit_options_to_dict
    from .fit import fit_options

    opts = fit_options_to_dict(fit_options(domain, hold, channels, initial, bound, fix, wide,
                                           starts, seed, detrend, band, max_iter))
    _run("fit", "fits", records, opts, out=out, group=group, workers=workers,
         scheduler=scheduler, resume=resume, force=force, quiet=quiet, json_out=json_out)


# --- evaluate ----------------------------------------------------------------------------
# the options of `qcar-id evaluate`, parsed by qcar_id.commands.evaluate

@app.command("evaluate")
def evaluate_cmd(
    records: list[str] = _RECORDS, out: Path = _OUT,
    params: str = typer.Option("thesis", "--params", help="Parameter preset or JSON file (a fit result works)."),
    estimator: str = typer.Option("open-loop", "--estimator", help="open-loop | kalman | another registered one."),
    integrator: str = typer.Option("complex", "--integrator", help="ideal | single | complex (Table 4-1)."),
    break_hz: float = typer.Option(0.3, "--break-hz", help="Integrator break frequency, Hz."),
    zeta: float = typer.Option(0.7, "--zeta", help="Complex-pole integrator damping ratio."),
    highpass: str = typer.Option("none", "--highpass", help="Acceleration high-pass: none | single | complex."),
    hp_hz: float = typer.Option(0.1, "--hp-hz", help="High-pass break frequency, Hz."),
    hp_zeta: float = typer.Option(0.7, "--hp-zeta", help="Complex-pole high-pass damping ratio."),
    prewarp: bool = typer.Option(False, "--prewarp", help="Pre-warp each filter's Tustin map at its break."),
    far_pole: float = typer.Option(100.0, "--far-pole", help="Z_u' far poles at this multiple of k_u/b_u; 0: exact form."),
    skip: float = typer.Option(None, "--skip", help="Start-up transient excluded from the scores, s "
                                                  "(default 5, or half a record shorter than 10 s)."),
    steady: bool = typer.Option(None, "--steady-state/--from-rest",
                                help="Dwell records: score the periodic steady state (default for "
                                     "whole-cycle dwells) or the run from rest."),
    smooth: bool = typer.Option(False, "--smooth", help="Kalman: score the offline smoother."),
    road: str = typer.Option("bandpass", "--road", help="Kalman road model: bandpass | second-order | "
                                                      "iso8608 | random-walk | fit (to each record's w)."),
    road_band: str = typer.Option(None, "--road-band", help="Kalman band-pass road: LO,HI in Hz."),
    road_order: int = typer.Option(6, "--road-order", help="Kalman band-pass road: total order (even)."),
    road_f0: float = typer.Option(3.0, "--road-f0", help="Kalman second-order road: natural frequency, Hz."),
    road_zeta: float = typer.Option(0.7, "--road-zeta", help="Kalman second-order road: damping ratio."),
    iso_class: str = typer.Option("C", "--iso-class", help="Kalman iso8608 road: class A-H."),
    speed: float = typer.Option(20.0, "--speed", help="Kalman iso8608 road: speed, m/s."),
    road_from: Path = typer.Option(None, "--road-from", help="Kalman --road fit: fit to this record's w "
                                                           "instead of each evaluated record's."),
    road_rms: float = typer.Option(None, "--road-rms", help="Kalman road level (RMS of w, m)."),
    fd: str = typer.Option("lowpass", "--fd", help="Kalman F_d model: lowpass | markov | random-walk | none."),
    fd_hz: float = typer.Option(2.0, "--fd-hz", help="Kalman F_d model corner, Hz."),
    fd_rms: float = typer.Option(None, "--fd-rms", help="Kalman F_d level (RMS, N)."),
    noise_a_s: float = typer.Option(None, "--noise-a-s", help="Kalman: a_s noise std, m/s^2."),
    noise_a_u: float = typer.Option(None, "--noise-a-u", help="Kalman: a_u noise std, m/s^2."),
    bias: bool = typer.Option(True, "--bias/--no-bias", help="Kalman: estimate accelerometer bias states."),
    lag: float = typer.Option(0.0, "--lag", help="Kalman: fixed-lag smoothing, s."),
    static_load: float = typer.Option(None, "--static-load", help="Static wheel load for the lift-off "
                                                                "flags, N (default (m_s + m_u) g)."),
    group: str = _GROUP, workers: int = _WORKERS, scheduler: str = _SCHEDULER,
    resume: bool = _RESUME, force: bool = _FORCE, quiet: bool = _QUIET, json_out: bool = _JSON,
) -> None:
    """Run an estimator on every record (`qcar-id evaluate` options): DIR/evaluations.parquet.

    One row per record with the scores of w, w_dot, F_t and F_d and the tire lift-off
    flags (and .csv beside it). --tune and --compare stay single-record (`qcar-id evaluate`).
    """
    from ..errors import UsageError
    from ..params import load_params
    from .evaluate import estimator_settings, kalman_options

    settings = estimator_settings(integrator, break_hz, zeta, highpass, hp_hz, hp_zeta, prewarp,
                                  far_pole)
    if smooth and estimator != "kalman":
        raise UsageError("--smooth applies to the Kalman estimator: add --estimator kalman")
    if static_load is not None and not static_load > 0:
        raise UsageError(f"--static-load must be > 0 N, got {static_load:g}")
    kalman = None
    if estimator == "kalman":
        from .._io import sha256_file
        from ..kalman import compare as kc

        kalman = kalman_options(road, road_band, road_order, road_f0, road_zeta, iso_class, speed,
                                road_rms, fd, fd_hz, fd_rms, noise_a_s, noise_a_u, bias,
                                static_load, lag)
        if road != "fit":  # check the options here, once, rather than on every record
            kc.settings_from_options(**kalman)
        if road == "fit" and road_from is not None:
            if not road_from.is_file():
                raise UsageError(f"--road-from {road_from}: no such record file")
            # the path, and its content hash so that a changed file changes the resume key
            kalman.update(road_from=str(road_from.resolve()),
                          road_from_sha256=sha256_file(road_from))
    opts = {"params": load_params(params).to_dict(), "estimator": estimator,
            "settings": settings.to_dict() if estimator == "open-loop" else None, "skip_s": skip,
            "steady_state": steady, "kalman": kalman, "smooth": smooth,
            "static_load_n": static_load}
    _run("evaluate", "evaluations", records, opts, out=out, group=group, workers=workers,
         scheduler=scheduler, resume=resume, force=force, quiet=quiet, json_out=json_out)
