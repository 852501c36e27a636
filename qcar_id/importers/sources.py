"""Pick the reader for a source file from its first bytes, then its extension."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from .table import SourceTable

__all__ = ["describe_foreign", "read_source", "sniff"]

_HDF5 = b"\x89HDF\r\n\x1a\n"
_TEXT_EXT = {".csv", ".tsv", ".txt", ".dat", ".lvm", ".asc", ".tab", ".prn"}


def sniff(path: str | Path) -> str:
    """The reader a file needs: ``text``, ``mat``, ``mat73``, ``tdms``, ``mdf`` or ``hdf5``.

    Raises
    ------
    InputError
        Missing, a folder, or empty.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a data file")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: empty file (0 bytes)")
    with open(path, "rb") as fh:
        head = fh.read(1024 + 8)
    if head.startswith(b"MATLAB 7.3"):
        return "mat73"
    if head.startswith(b"MATLAB 5.0") or path.suffix.lower() == ".mat":
        return "mat"
    if head.startswith(b"TDSm"):
        return "tdms"
    if head.startswith((b"MDF ", b"UnFinMF")):
        return "mdf"
    if any(head[o:o + 8] == _HDF5 for o in (0, 512, 1024)):
        return "hdf5"
    return "text"


def read_source(path: str | Path) -> SourceTable:
    """Read any supported source file into a :class:`SourceTable`.

    Formats: text tables (CSV/TSV/LabVIEW ``.lvm``/whitespace), MATLAB
    v4/v5/v7 and v7.3, NI TDMS, ASAM MDF 3/4, HDF5 (any names).
    """
    path = Path(path)
    kind = sniff(path)
    if kind in ("mat", "mat73"):
        from .matlab import read_mat

        return read_mat(path)
    if kind == "tdms":
        from .binary import read_tdms

        return read_tdms(path)
    if kind == "mdf":
        from .binary import read_mdf

        return read_mdf(path)
    if kind == "hdf5":
        from .binary import read_hdf5

        return read_hdf5(path)
    from .text import read_text

    try:
        return read_text(path)
    except InputError as exc:
        if path.suffix.lower() in _TEXT_EXT:
            raise
        raise InputError(f"{exc} (formats read: text tables, MATLAB .mat, NI .tdms, "
                         "ASAM MDF .mdf/.mf4, HDF5)") from None


def describe_foreign(path: str | Path) -> str | None:
    """What a file that is not a record holds, in one phrase, or ``None`` if unreadable.

    For ``qcar-id info`` on a CSV, MAT, TDMS or MDF file: ``"text table
    (comma-separated) data, 5 numeric column(s) of 2000 samples: 'time_s', ..."``.
    """
    try:
        return read_source(path).describe()
    except InputError:
        return None
