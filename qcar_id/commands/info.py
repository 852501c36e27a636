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
    from ..errors import RecordError, UsageError

    if cache:
        if file is not None or group is not None:
            raise UsageError("--cache lists the compiled-code cache: give no FILE or --group "
                             "with it")
        _cache(clear, json_out)
        return
    if clear:
        raise UsageError("--clear empties the compiled-code cache: give it with --cache")
    if file is None:
        raise UsageError("give a record FILE (or --cache for the compiled-code cache)")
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


def _cache(clear: bool, json_out: bool) -> None:
    """``--cache [--clear]``: list (or empty) the compiled-code cache."""
    from ..fit._compile import cache_dir, cache_entries, cache_report, clear_cache, toolchain

    folder = cache_dir()
    entries = clear_cache(folder) if clear else cache_entries(folder)
    if json_out:
        from .._io import dumps

        typer.echo(dumps({"schema": "qcar-id.cache/1", "folder": str(folder),
                          "toolchain": toolchain(), "removed": clear,
                          "total_bytes": sum(e.size for e in entries),
                          "entries": [e.to_dict() for e in entries]}))
    else:
        echo_report(cache_report(entries, folder, removed=clear))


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
