"""``qcar-id info``: what a record file holds (and what a rig file holds, if it is not one)."""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import echo_report  # typer only: --help stays fast


def info(
    file: Path = typer.Argument(..., help="HDF5 record file."),
    group: str = typer.Option(None, "--group", help="Only this record (group name) of FILE."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON document only."),
) -> None:
    """List the records of FILE: channels, units, length, sample rate, mean, RMS."""
    from ..errors import RecordError
    from ..records import file_summary, summary_report

    try:  # metadata and statistics read in chunks: never all channels at once
        summary = file_summary(file, group)
    except RecordError as exc:
        raise _not_a_record(file, exc) from None
    if json_out:
        from .._io import dumps

        typer.echo(dumps(summary))
    else:
        echo_report(summary_report(summary))


def _not_a_record(file: Path, exc: Exception) -> Exception:
    """``exc``, told what FILE holds when it is a rig file (text, MAT, TDMS, MDF), not a record."""
    from ..errors import InputError, RecordError
    from ..importers import describe_foreign, sniff

    try:
        kind = sniff(file)
    except InputError:
        return exc
    if kind == "hdf5":  # the record reader lists an HDF5 file's datasets itself
        return exc
    what = describe_foreign(file)
    if what is None:
        return exc
    head = str(exc).split("; make a record with qcar-id import")[0]  # said in full below
    return RecordError(f"{head}; it holds {what}; make a record with 'qcar-id import {file} -o OUT.h5 "
                       "--map CHANNEL=NAME ...' (see 'qcar-id import --help')")
