"""``qcar-id info``: what a record file holds."""

from __future__ import annotations

from pathlib import Path

import typer


def info(
    file: Path = typer.Argument(..., help="HDF5 record file."),
    group: str = typer.Option(None, "--group", help="Only this record (group name) of FILE."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON document only."),
) -> None:
    """List the records of FILE: channels, units, length, sample rate, RMS."""
    from ..records import read_record, read_records, records_summary, summary_report

    recs = read_records(file) if group is None else [read_record(file, group)]
    summary = records_summary(file, recs)
    if json_out:
        from .._io import dumps

        typer.echo(dumps(summary))
    else:
        typer.echo(summary_report(summary))
