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
        from .._io import dumps

        typer.echo(dumps(res.to_json()))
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
    """Score a known parameter set on every record (model simulated from rest through the
    record's inputs; Eq. 5.1 dB, Eq. 5.2 %, fit %): table DIR/scores.parquet + .csv."""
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
