"""What ``qcar-id info`` reports: a record file's summary, or the compiled-code cache.

:func:`describe` is the library side of the command (the CLI parses and prints): a
:class:`InfoResult` with the JSON document of ``--json`` and the report text.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["InfoResult", "describe"]


@dataclass(frozen=True)
class InfoResult:
    """What :func:`describe` found: ``document`` (JSON-ready) and its report ``text``."""

    document: dict[str, Any] = field(default_factory=dict)
    text: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The JSON document (``qcar-id info --json``)."""
        return dict(self.document)

    def to_json(self) -> str:
        from ._io import dumps

        return dumps(self.document)

    def report(self) -> str:
        """The text ``qcar-id info`` prints."""
        return self.text


def describe(file: str | Path | None = None, group: str | None = None, *, cache: bool = False,
             clear: bool = False) -> InfoResult:
    """A record file's records (channels, units, length, sample rate, mean, RMS), or with
    ``cache`` the compiled-code cache.

    Parameters
    ----------
    file : str or Path, optional
        An HDF5 record file (read in chunks: never all channels at once).
    group : str, optional
        Only this record of ``file``.
    cache : bool
        Describe the compiled-code cache instead (folder, objects, failed markers, size).
    clear : bool
        With ``cache``: remove the files qcar-id made there first.

    Returns
    -------
    InfoResult

    Raises
    ------
    RecordError
        ``file`` is not a record; for a rig file (text, MAT, TDMS, MDF) the message says what
        it holds and how to make a record of it (``qcar-id import``).
    """
    from .errors import RecordError, UsageError

    if cache:
        from .fit._compile import cache_dir, cache_entries, cache_report, clear_cache, toolchain

        folder = cache_dir()
        entries = clear_cache(folder) if clear else cache_entries(folder)
        doc = {"schema": "qcar-id.cache/1", "folder": str(folder), "toolchain": toolchain(),
               "removed": clear, "total_bytes": sum(e.size for e in entries),
               "entries": [e.to_dict() for e in entries]}
        return InfoResult(doc, cache_report(entries, folder, removed=clear))
    if file is None:
        raise UsageError("give a record file (or cache=True for the compiled-code cache)")
    from .records import file_summary, summary_report

    try:
        summary = file_summary(file, group)
    except RecordError as exc:
        raise _not_a_record(Path(file), exc) from None
    return InfoResult(summary, summary_report(summary))


def _not_a_record(file: Path, exc: Exception) -> Exception:
    """``exc``, told what ``file`` holds when it is a rig file (text, MAT, TDMS, MDF)."""
    from .errors import InputError, RecordError
    from .importers import describe_foreign, sniff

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
