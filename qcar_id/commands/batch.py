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

from . import evaluate as eo  # the single-record commands' options (typer only at import)
from . import fit as fo
from ._common import echo_report  # typer only: --help stays fast

app = typer.Typer(help="Run one job per record on Dask (LocalCluster or --scheduler), resumable; "
                       "exit 5 when some records failed.", no_args_is_help=True)

# the arguments and options every batch command takes (public: `batch montecarlo`, in
# qcar_id/commands/montecarlo.py, shares them)
RECORDS = typer.Argument(..., help="Record files, folders (*.h5 below them) or globs.")
OUT = typer.Option(..., "--out", "-o", help="Output folder (items/, the table, batch.json).")
GROUP = typer.Option(None, "--group", help="Only this group of each file (default: every record).")
WORKERS = typer.Option(None, "--workers", min=1,
                       help="Worker processes of the local cluster, one thread each "
                            "(default: the core count).")
SCHEDULER = typer.Option(None, "--scheduler",
                         help="Address of an existing Dask scheduler (tcp://HOST:PORT); its "
                              "workers must see the record files at the same paths.")
RESUME = typer.Option(False, "--resume", help="Finish a batch in --out: redo only what is missing "
                                              "(same file content and options).")
FORCE = typer.Option(False, "--force", help="Run everything again, replacing earlier items.")
QUIET = typer.Option(False, "--quiet", "-q", help="No progress line on stderr.")
JSON = typer.Option(False, "--json", help="Print a JSON summary of the batch only.")


def _finish(res, json_out: bool) -> None:
    if json_out:
        typer.echo(res.to_json())
    else:
        from ..batch import batch_report

        echo_report(batch_report(res))
    if not res.ok:
        raise typer.Exit(5)


def _run(kind: str, records: list[str], options, *, out: Path, group, workers, scheduler, resume,
         force, quiet, json_out) -> None:
    import sys

    from ..batch import run_records
    from ._common import command_line

    res = run_records(records, kind, options, out, group=group, workers=workers,
                      scheduler=scheduler, resume=resume, force=force,
                      progress=None if quiet else sys.stderr, manifest={"command": command_line()})
    _finish(res, json_out)


@app.command("info")
def info_cmd(
    records: list[str] = RECORDS, out: Path = OUT, group: str = GROUP, workers: int = WORKERS,
    scheduler: str = SCHEDULER, resume: bool = RESUME, force: bool = FORCE,
    quiet: bool = QUIET, json_out: bool = JSON,
) -> None:
    """Summarise every record (as `qcar-id info`): table DIR/summary.parquet + .csv."""
    _run("summary", records, {}, out=out, group=group, workers=workers,
         scheduler=scheduler, resume=resume, force=force, quiet=quiet, json_out=json_out)


@app.command("score")
def score_cmd(
    records: list[str] = RECORDS, out: Path = OUT,
    params: str = typer.Option("thesis", "--params", help="Parameter preset or JSON file to score."),
    channels: str = typer.Option("a_s,a_u", "--channels", help="Channels scored: a_s, a_u, F_t."),
    method: str = typer.Option("hermite", "--method", help="Discretisation: hermite|tustin|zoh|foh."),
    skip: float = eo.SKIP,  # one --skip: the start-up left out, default as in evaluate
    group: str = GROUP, workers: int = WORKERS, scheduler: str = SCHEDULER,
    resume: bool = RESUME, force: bool = FORCE, quiet: bool = QUIET, json_out: bool = JSON,
) -> None:
    """Score a known parameter set on every record: table DIR/scores.parquet + .csv.

    The model is simulated from rest through each record's inputs and compared with its
    channels (Eq. 5.1 dB, Eq. 5.2 %, fit %).
    """
    from ..errors import UsageError
    from ..params import load_params
    from ._common import parse_list

    chans = list(parse_list(channels, "--channels", allowed=("a_s", "a_u", "F_t")))
    if method not in ("hermite", "tustin", "zoh", "foh"):
        raise UsageError(f"--method must be hermite, tustin, zoh or foh, got {method!r}")
    opts = {"params": load_params(params).to_dict(), "channels": chans, "method": method,
            "skip_s": skip}
    _run("score", records, opts, out=out, group=group, workers=workers,
         scheduler=scheduler, resume=resume, force=force, quiet=quiet, json_out=json_out)


# --- fit ------------------------------------------------------------------------------
# the options of `qcar-id fit`, with the same names and defaults, parsed by
# qcar_id.commands.fit.fit_options

def default_fit_options() -> dict:
    """The options of a plain ``qcar-id fit`` as a batch options dict."""
    from ..batch.jobs import fit_options_to_dict
    from .fit import fit_options

    return fit_options_to_dict(fit_options())


@app.command("fit")
def fit_cmd(
    records: list[str] = RECORDS, out: Path = OUT,
    domain: str = fo.DOMAIN, hold: str = fo.HOLD, channels: str = fo.CHANNELS,
    initial: str = fo.INITIAL, bound: list[str] = fo.BOUND, fix: list[str] = fo.FIX,
    wide: bool = fo.WIDE, starts: int = fo.STARTS, seed: int = fo.SEED, detrend: bool = fo.DETREND,
    band: str = fo.BAND, max_iter: int = fo.MAX_ITER,
    group: str = GROUP, workers: int = WORKERS, scheduler: str = SCHEDULER,
    resume: bool = RESUME, force: bool = FORCE, quiet: bool = QUIET, json_out: bool = JSON,
) -> None:
    """Fit every record on its own (all `qcar-id fit` options): table DIR/fits.parquet + .csv.

    One row per record: file, group, SHA-256, the seven parameters, standard errors, 95 %
    intervals, fit quality, solver status, wall time, message; each record's fit JSON in
    DIR/items/. A solve IPOPT does not report as a success is a row with status 'failed'.
    """
    from .fit import fit_options

    opts = fit_options(domain, hold, channels, initial, bound, fix, wide, starts, seed, detrend,
                       band, max_iter)
    _run("fit", records, opts, out=out, group=group, workers=workers,
         scheduler=scheduler, resume=resume, force=force, quiet=quiet, json_out=json_out)


# --- evaluate ----------------------------------------------------------------------------
# the options of `qcar-id evaluate`, parsed by qcar_id.commands.evaluate

@app.command("evaluate")
def evaluate_cmd(
    records: list[str] = RECORDS, out: Path = OUT,
    params: str = eo.PARAMS, estimator: str = eo.ESTIMATOR, integrator: str = eo.INTEGRATOR,
    break_hz: float = eo.BREAK_HZ, zeta: float = eo.ZETA, highpass: str = eo.HIGHPASS,
    hp_hz: float = eo.HP_HZ, hp_zeta: float = eo.HP_ZETA, prewarp: bool = eo.PREWARP,
    far_pole: float = eo.FAR_POLE, skip: float = eo.SKIP, steady: bool = eo.STEADY,
    smooth: bool = typer.Option(False, "--smooth", help="Kalman: score the offline smoother."),
    road: str = eo.ROAD, road_band: str = eo.ROAD_BAND, road_order: int = eo.ROAD_ORDER,
    road_f0: float = eo.ROAD_F0, road_zeta: float = eo.ROAD_ZETA, iso_class: str = eo.ISO_CLASS,
    speed: float = eo.SPEED,
    road_from: Path = typer.Option(None, "--road-from", help="Kalman --road fit: fit to this record's w "
                                                           "instead of each evaluated record's."),
    road_rms: float = eo.ROAD_RMS, fd: str = eo.FD, fd_hz: float = eo.FD_HZ,
    fd_rms: float = eo.FD_RMS, noise_a_s: float = eo.NOISE_A_S, noise_a_u: float = eo.NOISE_A_U,
    bias: bool = eo.BIAS, lag: float = eo.LAG, static_load: float = eo.STATIC_LOAD,
    group: str = GROUP, workers: int = WORKERS, scheduler: str = SCHEDULER,
    resume: bool = RESUME, force: bool = FORCE, quiet: bool = QUIET, json_out: bool = JSON,
) -> None:
    """Run an estimator on every record (`qcar-id evaluate` options): DIR/evaluations.parquet.

    One row per record with the scores of w, w_dot, F_t and F_d and the tire lift-off
    flags (and .csv beside it). --tune and --compare stay single-record (`qcar-id evaluate`).
    """
    from ..errors import UsageError
    from ..params import load_params
    from .evaluate import as_flags, estimator_settings, kalman_options

    settings = estimator_settings(integrator, break_hz, zeta, highpass, hp_hz, hp_zeta, prewarp,
                                  far_pole)
    kalman = None
    if estimator == "kalman":
        from .._io import sha256_file

        kalman = kalman_options(road, road_band, road_order, road_f0, road_zeta, iso_class, speed,
                                road_rms, fd, fd_hz, fd_rms, noise_a_s, noise_a_u, bias,
                                static_load, lag)
        if road_from is not None:  # the library refuses it but with --road fit
            if road == "fit" and not road_from.is_file():
                raise UsageError(f"--road-from {road_from}: no such record file")
            # the path, and its content hash so that a changed file changes the resume key
            kalman.update(road_from=str(road_from.resolve()),
                          road_from_sha256=sha256_file(road_from) if road == "fit" else None)
    opts = {"params": load_params(params).to_dict(), "estimator": estimator,
            "settings": settings.to_dict() if estimator == "open-loop" else None, "skip_s": skip,
            "steady_state": steady, "kalman": kalman, "smooth": smooth,
            "static_load_n": static_load}
    with as_flags():  # the library's checks of `qcar-id evaluate` name the options as typed
        _run("evaluate", records, opts, out=out, group=group, workers=workers,
             scheduler=scheduler, resume=resume, force=force, quiet=quiet, json_out=json_out)
