"""NI TDMS (npTDMS), ASAM MDF 3/4 (asammdf) and HDF5 with foreign names (h5py).

Quirks handled:

* TDMS (LabVIEW rigs): channels live in groups; a channel is named by itself
  and by ``group/channel``; its unit is the ``unit_string`` property; a
  waveform channel's time is ``wf_start_offset + k * wf_increment`` (npTDMS
  ``time_track``), otherwise a channel named like ``Time`` carries it;
* MDF 3 and 4 (the automotive measurement standard): each channel group has
  its own master (time) channel; every other channel comes with those time
  stamps and its unit; a name that occurs in several groups is read as
  ``name (group N)`` beside the first;
* HDF5 from other tools: every numeric vector dataset at any depth, named by
  its path, ``units``/``unit``/``Unit`` attribute taken as its unit, a
  ``sample_rate_hz``/``fs`` attribute as the rate; (1, N) and (N, 1) are vectors.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .table import Column, SourceTable

__all__ = ["read_hdf5", "read_mdf", "read_tdms"]


def _s(v) -> str | None:
    if isinstance(v, bytes):
        v = v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray) and v.size == 1:
        return _s(v.reshape(-1)[0])
    return (v.strip() or None) if isinstance(v, str) else None


def read_tdms(path: str | Path) -> SourceTable:
    """Read an NI TDMS file (every group's channels)."""
    from nptdms import TdmsFile

    path = Path(path)
    try:
        f = TdmsFile.read(path)
    except Exception as exc:  # noqa: BLE001 - npTDMS raises many kinds on a bad file
        raise InputError(f"{path}: cannot read as a TDMS file: {type(exc).__name__}: {exc}") from None
    cols: list[Column] = []
    aliases: dict[str, str] = {}
    notes: list[str] = []
    taken: set[str] = set()
    for g in f.groups():
        for ch in g.channels():
            data = ch[:]
            if data.dtype.kind not in "fiu" or data.size == 0:
                notes.append(f"channel {g.name}/{ch.name} skipped (dtype {data.dtype}, "
                             f"{data.size} samples)")
                continue
            props = ch.properties
            t = None
            if "wf_increment" in props and float(props["wf_increment"]) > 0:
                t = ch.time_track()
            name = ch.name if ch.name not in taken else f"{g.name}/{ch.name}"
            taken.add(name)
            cols.append(Column(name, np.asarray(data, dtype=float), _s(props.get("unit_string")), t))
            if name == ch.name:
                aliases[f"{g.name}/{ch.name}"] = name
    if not cols:
        raise InputError(f"{path}: cannot read: the TDMS file holds no numeric channels")
    return SourceTable(path, "NI TDMS", tuple(cols), None, aliases, tuple(notes))


def read_mdf(path: str | Path) -> SourceTable:
    """Read an ASAM MDF 3 or 4 file (every non-master channel with its group's time)."""
    from asammdf import MDF

    path = Path(path)
    try:
        mdf = MDF(path)
    except Exception as exc:  # noqa: BLE001 - asammdf raises many kinds on a bad file
        raise InputError(f"{path}: cannot read as an MDF file: {type(exc).__name__}: {exc}") from None
    cols: list[Column] = []
    notes: list[str] = []
    try:
        version = str(mdf.version)
        masters = mdf.masters_db
        entries = sorted((gi, ci, name) for name, where in mdf.channels_db.items()
                         for gi, ci in where)
        taken: set[str] = set()
        for gi, ci, name in entries:
            if masters.get(gi) == ci:
                continue
            sig = mdf.get(name, group=gi, index=ci)
            data = np.asarray(sig.samples)
            if data.dtype.kind not in "fiu" or data.ndim != 1 or data.size == 0:
                notes.append(f"channel {name!r} of group {gi} skipped (dtype {data.dtype}, "
                             f"shape {data.shape})")
                continue
            label = name if name not in taken else f"{name} (group {gi})"
            taken.add(label)
            cols.append(Column(label, data.astype(float), _s(sig.unit),
                               np.asarray(sig.timestamps, dtype=float)))
    finally:
        mdf.close()
    if not cols:
        raise InputError(f"{path}: cannot read: the MDF file holds no numeric channels")
    return SourceTable(path, f"ASAM MDF {version}", tuple(cols), None, {}, tuple(notes))


def read_hdf5(path: str | Path) -> SourceTable:
    """Read every numeric vector of an HDF5 file, named by its path."""
    import h5py

    path = Path(path)
    cols: list[Column] = []
    notes: list[str] = []
    rate: list[float] = []
    try:
        with h5py.File(path, "r") as f:
            def visit(name, obj):
                if isinstance(obj, h5py.Group) or obj is f:
                    for key in ("sample_rate_hz", "fs", "sample_rate"):
                        if key in obj.attrs and not rate:
                            try:
                                v = float(np.asarray(obj.attrs[key]).reshape(-1)[0])
                            except (TypeError, ValueError):
                                continue
                            if np.isfinite(v) and v > 0:
                                rate.append(v)
                    return
                shape = obj.shape
                if obj.dtype.kind not in "fiu" or not (
                        len(shape) == 1 or (len(shape) == 2 and 1 in shape)) or obj.size < 2:
                    notes.append(f"dataset {name!r} {shape} {obj.dtype} skipped (not a "
                                 "numeric vector)")
                    return
                unit = None
                for key in ("units", "unit", "Unit", "Units"):
                    if key in obj.attrs:
                        unit = _s(obj.attrs[key])
                        break
                ac = obj.attrs.get("ac_coupling_hz")
                ac = float(np.asarray(ac).reshape(-1)[0]) if ac is not None else None
                cols.append(Column(name, np.asarray(obj[()], dtype=float).reshape(-1), unit,
                                   ac_coupling_hz=ac))

            visit("/", f)
            f.visititems(visit)
    except OSError as exc:
        raise InputError(f"{path}: cannot read HDF5 file (truncated or corrupt?): {exc}") from None
    if not cols:
        raise InputError(f"{path}: cannot read: the HDF5 file holds no numeric vectors")
    return SourceTable(path, "HDF5", tuple(cols), rate[0] if rate else None, {}, tuple(notes))
