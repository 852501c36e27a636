"""``qcar-id import``: rig files (CSV, MAT, TDMS, MDF, HDF5) to a record."""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import echo_report  # typer only: --help stays fast


def import_(
    ctx: typer.Context,
    sources: list[Path] = typer.Argument(..., metavar="SOURCE...", help="Source files: text table (CSV/TSV/LabVIEW), "
                                         "MATLAB .mat, NI .tdms, ASAM MDF .mdf/.mf4, HDF5."),
    out: Path = typer.Option(..., "-o", "--out", help="Output record file (HDF5)."),
    config: Path = typer.Option(None, "--config", help="TOML channel map (tables time and channels.NAME)."),
    maps: list[str] = typer.Option(None, "--map", help="CHANNEL=NAME: column by exact name, #N "
                                   "(1-based position) or K:NAME (SOURCE K). Repeatable."),
    units: list[str] = typer.Option(None, "--unit", help="CHANNEL=UNIT in the file (g, mm, kN...)."),
    scales: list[str] = typer.Option(None, "--scale", help="CHANNEL=FACTOR after the units "
                                     "(-1: sensor upside down)."),
    derives: list[str] = typer.Option(None, "--derive", help="CHANNEL=FROM: differentiate "
                                      "(w_dot=w, a_s=x_s)."),
    lowpass: list[str] = typer.Option(None, "--lowpass", help="CHANNEL=HZ: zero-phase low-pass."),
    fs: float = typer.Option(None, "--fs", help="Sample rate, Hz, where the files have no time "
                             "column (one that disagrees by over 1 % is an error)."),
    force_fs: bool = typer.Option(False, "--force-fs", help="Use --fs even where a time "
                                  "column gives another rate."),
    resample: float = typer.Option(None, "--resample", help="Interpolate onto a uniform grid at "
                                   "this rate, Hz."),
    start: float = typer.Option(None, "--start", help="Keep from this time, s."),
    stop: float = typer.Option(None, "--stop", help="Keep up to this time, s."),
    force: bool = typer.Option(False, "--force", help="Replace OUT if it exists."),
) -> None:
    """Make a qcar-id record from rig files; columns mapped to channels, units to SI.

    Columns named like a channel (a_s, w, F_t...) map themselves; others need
    --map or --config.  The record keeps the sources (SHA-256), the map, every
    derivation and filter and this command line (attribute provenance).
    """
    from .._io import check_output
    from ..importers import import_record
    from ..records import write_records
    from ._common import command_line

    check_output(out, force=force, option="-o")
    res = import_record(sources, config, resample_hz=resample, start_s=start, stop_s=stop,
                        overrides=dict(maps=maps, units=units, scales=scales, derives=derives,
                                       lowpass=lowpass, fs=fs),
                        command=command_line(ctx), force_fs=force_fs)
    write_records(out, res.record, force=force)
    echo_report(res.report())  # warning:/note: lines to stderr
    typer.echo(f"wrote {out}")
