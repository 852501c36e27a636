"""What every reader returns: the named numeric columns of one source file."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._names import names_hint
from ..errors import InputError

__all__ = ["Column", "SourceTable"]


@dataclass(frozen=True)
class Column:
    """One numeric signal of a source file, as stored (file units, file sign).

    Attributes
    ----------
    name : str
        The column's name in the file (header cell, variable, channel).
    data : ndarray
        1-D float samples.
    units : str or None
        Units the file states for it (MDF/TDMS unit, HDF5 attribute), if any.
    time : ndarray or None
        Its own time stamps, s, when the format attaches them to the signal
        (MDF master channel, TDMS waveform, dSpace ``X``).
    ac_coupling_hz : float or None
        AC-coupling corner the file states (a record's ``F_t`` attribute), Hz.
    """

    name: str
    data: np.ndarray
    units: str | None = None
    time: np.ndarray | None = None
    ac_coupling_hz: float | None = None


@dataclass(frozen=True)
class SourceTable:
    """The numeric columns of one source file, in file order.

    Attributes
    ----------
    path : Path
        The source file.
    format : str
        What the reader took it for (``"text (comma-separated)"``, ``"MATLAB v5"``...).
    columns : tuple of Column
        Every numeric signal found, in file order.
    sample_rate_hz : float or None
        A rate the file states (HDF5 attribute, LabVIEW ``Delta_X``), Hz.
    aliases : dict
        Other names that reach a column (a dSpace signal's last path part,
        a TDMS channel as ``group/channel``), alias to column name.
    notes : tuple of str
        What the reader did that a user should know (columns dropped...).
    """

    path: Path
    format: str
    columns: tuple[Column, ...]
    sample_rate_hz: float | None = None
    aliases: dict[str, str] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    @property
    def names(self) -> list[str]:
        """Column names in file order."""
        return [c.name for c in self.columns]

    def find(self, name: str) -> Column | None:
        """The column called ``name`` (exact, then alias, then ``#N``), or ``None``."""
        for c in self.columns:
            if c.name == name:
                return c
        if name in self.aliases:
            return self.find(self.aliases[name])
        if name.startswith("#") and name[1:].isdigit():
            i = int(name[1:])
            if 1 <= i <= len(self.columns):
                return self.columns[i - 1]
        return None

    def column(self, name: str, *, what: str = "column") -> Column:
        """The column ``name`` or an :class:`InputError` listing the names there, closest first."""
        c = self.find(name)
        if c is not None:
            return c
        if name.startswith("#") and name[1:].isdigit():
            raise InputError(f"{self.path}: no {what} {name}: the file has {len(self.columns)} "
                             f"column(s) (#1 to #{len(self.columns)})")
        raise InputError(f"{self.path}: no {what} {name!r}; columns, closest first: "
                         f"{names_hint(name, self.names + list(self.aliases))}")

    def describe(self, limit: int = 8) -> str:
        """One line: format, number of columns and samples, the first names."""
        n = {c.data.size for c in self.columns}
        rows = f"{n.pop()} samples" if len(n) == 1 else "samples " + "/".join(map(str, sorted(n)))
        shown = ", ".join(repr(c) for c in self.names[:limit])
        more = len(self.columns) - limit
        return (f"{self.format} data, {len(self.columns)} numeric column(s) of {rows}: {shown}"
                + (f" (and {more} more)" if more > 0 else ""))
