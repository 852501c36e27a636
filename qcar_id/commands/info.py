"""``qcar-id info``: what a record file holds (and what a rig file holds, if it is not one), or
with ``--cache`` what the compiled-code cache holds."""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import echo_report  # typer only: --help stays fast


def info(
    file: Path = typer.Argument(None, help="HDF5 record file (not with --cache)."),
    group: str = typer.Option(None, "--group", help="Only this record (group name) of FILE."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON document only."),
    cache: bool = typer.Option(False, "--cache",
                               help="List the compiled-code cache instead of a record: "
                                    "folder, objects, failed markers, total size."),
    clear: bool = typer.Option(False, "--clear",
                               help="With --cache: remove the files qcar-id made there."),
) -> None:
    """List the records of FILE: channels, units, length, sample rate, mean, RMS.

    With --cache, the compiled-code cache instead (docs/cli/info.md).
    """
    from ..errors import UsageError
    from ..info import describe

    if cache and (file is not None or group is not None):
        raise UsageError("--cache lists the compiled-code cache: give no FILE or --group with it")
    if clear and not cache:
        raise UsageError("--clear empties the compiled-code cache: give it with --cache")
    if file is None and not cache:
        raise UsageError("give a record FILE (or --cache for the compiled-code cache)")
    res = describe(file, group, cache=cache, clear=clear)
    if json_out:
        typer.echo(res.to_json())
    else:
        echo_report(res.report())
