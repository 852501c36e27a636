"""Text tables: CSV, TSV, semicolon and whitespace-separated, as rig software writes them.

Quirks handled (each one seen in real exports):

* comment lines starting with ``#``, ``%`` or ``//`` anywhere, and blank lines;
* a header block above the column-name row (LabVIEW "Write To Measurement
  File" ``.lvm`` with ``***End_of_Header***`` blocks, or ``key, value`` lines
  of a logger); the data start at the first run of numeric rows and the names
  are the row just above them;
* names in double quotes holding the delimiter (``"Time - Wheel pan, LVDT (m)"``);
* one time column per plot, as LabVIEW's "Export to CSV" writes them;
* a trailing delimiter (an empty last column) and an empty ``Comment`` column;
* a decimal comma in tab- or semicolon-separated files.
"""

from __future__ import annotations

import csv
import re
import shlex
from pathlib import Path

import numpy as np

from ..errors import InputError
from .table import Column, SourceTable

__all__ = ["read_text"]

_COMMENT = ("#", "%", "//")
_DELIMS = {"\t": "tab-separated", ",": "comma-separated", ";": "semicolon-separated"}


def _number(s: str, decimal_comma: bool) -> bool:
    s = s.strip()
    if decimal_comma:
        s = s.replace(",", ".")
    try:
        float(s)
    except ValueError:
        return False
    return True


def _split(line: str, delim: str | None) -> list[str]:
    if delim is None:
        try:
            return shlex.split(line, posix=True)
        except ValueError:
            return line.split()
    return next(csv.reader([line], delimiter=delim, skipinitialspace=True))


def _fields(line: str, delim: str | None) -> list[str]:
    f = _split(line, delim)
    while f and f[-1].strip() == "" and delim is not None:
        f.pop()  # a trailing delimiter
    return f


def _numeric_row(line: str, delim: str | None) -> int:
    """Field count if every field of ``line`` is a number, else 0."""
    f = _fields(line, delim)
    dec = delim in ("\t", ";")
    return len(f) if f and all(_number(x, dec) for x in f) else 0


def _decode(path: Path) -> str:
    raw = path.read_bytes()
    # Windows tools (Excel's "Unicode text", PowerShell) write UTF-16 with a byte-order mark;
    # without one, a text of ASCII digits has every other byte zero
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        enc = "utf-16"
    elif len(raw) >= 4 and raw[1:4096:2].count(0) > 0.9 * len(raw[1:4096:2]) and 0 not in raw[0:4096:2]:
        enc = "utf-16-le"
    elif len(raw) >= 4 and raw[0:4096:2].count(0) > 0.9 * len(raw[0:4096:2]) and 0 not in raw[1:4096:2]:
        enc = "utf-16-be"
    else:
        enc = None
    if enc is not None:
        try:
            return raw.decode(enc)
        except UnicodeDecodeError as exc:
            raise InputError(f"{path}: cannot read: a UTF-16 text ({enc}) with a bad byte at "
                             f"{exc.start}") from None
    if b"\x00" in raw[:4096]:
        raise InputError(f"{path}: cannot read: binary file of a format qcar-id does not import "
                         "(text tables, MATLAB .mat, NI .tdms, ASAM MDF .mdf/.mf4, HDF5)")
    for enc in ("utf-8-sig", "cp1252", "latin-1"):
        try:
            return raw.decode(enc)
        except UnicodeDecodeError:
            continue
    raise InputError(f"{path}: cannot read: not a text file")  # pragma: no cover (latin-1 decodes all)


def read_text(path: str | Path) -> SourceTable:
    """Read a text table.

    Parameters
    ----------
    path : str or Path
        CSV, TSV, LabVIEW ``.lvm``, or whitespace-separated columns.

    Returns
    -------
    SourceTable
        One column per field of the header row (``#N`` names without one).

    Raises
    ------
    InputError
        No numeric rows, a row with the wrong number of fields, or a cell that
        is not a number (line and column given).
    """
    path = Path(path)
    lines = _decode(path).splitlines()
    notes: list[str] = []
    rate = None
    start = 0
    ends = [i for i, ln in enumerate(lines) if ln.strip().startswith("***End_of_Header***")]
    if ends:  # LabVIEW measurement file: header blocks, the data after the last one
        for ln in lines[:ends[-1]]:
            parts = ln.split("\t")
            if parts[0].strip() == "Delta_X":
                vals = [p for p in parts[1:] if p.strip()]
                if vals and _number(vals[0], True) and float(vals[0].replace(",", ".")) > 0:
                    rate = 1.0 / float(vals[0].replace(",", "."))
        start = ends[-1] + 1
        notes.append(f"LabVIEW header block of {start} line(s) read for Delta_X and skipped")
    body = [(i, ln) for i, ln in enumerate(lines) if i >= start and ln.strip()
            and not ln.lstrip().startswith(_COMMENT)]
    # the first run of three numeric rows (or fewer at the end) fixes delimiter and width
    delim, first, width = None, None, 0
    for j, (_, ln) in enumerate(body):
        if not re.match(r"\s*[-+.\d]", ln) and not ln.lstrip().lower().startswith(("nan", "inf")):
            continue
        for d in (*_DELIMS, None):
            k = _numeric_row(ln, d)
            if k and all(_numeric_row(b, d) == k for _, b in body[j + 1:j + 3]):
                if k > 1 or d is None:
                    delim, first, width = d, j, k
                    break
        if first is not None:
            break
    if first is None:
        raise InputError(f"{path}: cannot read: no rows of numbers found in the text")
    names: list[str]
    head = body[first - 1][1] if first > 0 else None
    hf = _fields(head, delim) if head is not None else []
    if head is not None and len(hf) >= width and not all(_number(h, delim in ("\t", ";"))
                                                         for h in hf):
        # more names than numbers: trailing columns empty in the first rows (LabVIEW's Comment)
        names = [h.strip() for h in hf]
        skipped = first - 1
    else:
        names = [f"#{i + 1}" for i in range(width)]
        skipped = first
    if skipped:
        notes.append(f"{skipped} header line(s) above the column names skipped")
    seen: dict[str, int] = {}
    for i, n in enumerate(names):
        if not n:
            names[i] = n = f"#{i + 1}"
        if n in seen:
            seen[n] += 1
            names[i] = f"{n} ({seen[n]})"
            notes.append(f"column #{i + 1}: repeated name {n!r} read as {names[i]!r}")
        else:
            seen[n] = 1
    ncol = len(names)
    cells: list[list[str]] = [[] for _ in range(ncol)]
    rows: list[int] = []
    for lineno, ln in body[first:]:
        f = _fields(ln, delim)
        if len(f) > ncol or len(f) < width:
            raise InputError(f"{path}: line {lineno + 1}: {len(f)} field(s), the header has {ncol}")
        f += [""] * (ncol - len(f))
        for c, x in zip(cells, f, strict=True):
            c.append(x)
        rows.append(lineno + 1)
    dec = delim in ("\t", ";")
    cols = []
    for ci, (name, c) in enumerate(zip(names, cells, strict=True)):
        if all(not x.strip() for x in c):
            notes.append(f"column {name!r} is empty, dropped")
            continue
        try:
            data = np.array(c, dtype=float)
        except ValueError:
            data = None
            if dec:
                try:
                    data = np.array([x.replace(",", ".") for x in c], dtype=float)
                except ValueError:
                    data = None
            if data is None:
                for r, x in zip(rows, c, strict=True):
                    if not _number(x, dec):
                        bad = f"not a number: {x.strip()!r}" if x.strip() else "empty cell"
                        raise InputError(f"{path}: line {r}, column {ci + 1} ({name!r}): "
                                         f"{bad}") from None
        cols.append(Column(name, data))
    kind = "whitespace-separated" if delim is None else _DELIMS[delim]
    fmt = f"LabVIEW measurement file ({kind})" if ends else f"text table ({kind})"
    return SourceTable(path, fmt, tuple(cols), rate, {}, tuple(notes))
