"""Record files: HDF5 schema ``qcar-id.record/1``.

A record is an HDF5 group (the file root or a named group) with attribute
``sample_rate_hz`` (> 0) and equal-length 1-D numeric datasets named by
channel, each with a string attribute ``units``:

============  =====================  ==========================================
channel       SI unit                also accepted (converted on reading)
============  =====================  ==========================================
``a_s a_u``   ``m/s^2``              ``m/s2``, ``m s^-2``, ``g``, ``mm/s^2``
``x_s x_u``   ``m``                  ``mm``, ``um`` (absolute positions, up +)
``w``         ``m``                  ``mm``, ``um``
``w_dot``     ``m/s``                ``mm/s``
``F_t F_d``   ``N``                  ``kN``
``F_c``
============  =====================  ==========================================

A sine-dwell record also has attribute ``frequency_hz``; a sweep file holds one
record per dwell as groups (``dwell_03Hz``...).  An AC-coupled ``F_t`` carries
the dataset attribute ``ac_coupling_hz`` (first-order high-pass corner, Hz).
Files qcar-id writes have the root attribute ``schema = "qcar-id.record/1"``;
files without it but otherwise valid are read.  Datasets with other names are
ignored (listed in ``Record.ignored``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._io import atomic_path
from ._names import names_hint
from .errors import RecordError, UsageError

__all__ = [
    "CHANNELS",
    "CHANNEL_UNITS",
    "SCHEMA",
    "Record",
    "file_summary",
    "iter_chunks",
    "list_records",
    "read_record",
    "read_records",
    "write_records",
]

SCHEMA = "qcar-id.record/1"

#: Known channels and their SI units.
CHANNEL_UNITS: dict[str, str] = {
    "a_s": "m/s^2",
    "a_u": "m/s^2",
    "x_s": "m",
    "x_u": "m",
    "w": "m",
    "w_dot": "m/s",
    "F_t": "N",
    "F_d": "N",
    "F_c": "N",
}
CHANNELS: tuple[str, ...] = tuple(CHANNEL_UNITS)

G0 = 9.80665
#: Accepted unit spellings per SI unit and the factor to SI.
UNIT_FACTORS: dict[str, dict[str, float]] = {
    "m/s^2": {"m/s^2": 1.0, "m/s2": 1.0, "m s^-2": 1.0, "m/s**2": 1.0, "g": G0, "mm/s^2": 1e-3},
    "m": {"m": 1.0, "mm": 1e-3, "um": 1e-6},
    "m/s": {"m/s": 1.0, "mm/s": 1e-3},
    "N": {"N": 1.0, "kN": 1e3},
}


class RecordInfo:
    """What a record says without its samples; shared by :class:`Record` and
    :class:`~qcar_id.stream.LazyRecord` (which provide ``n``, ``sample_rate_hz``,
    ``attrs``, ``channel_attrs``, ``label`` and ``in``)."""

    __slots__ = ()

    @property
    def dt(self) -> float:
        """Sample period, s."""
        return 1.0 / self.sample_rate_hz

    @property
    def duration_s(self) -> float:
        """Record length ``n / fs``, s."""
        return self.n / self.sample_rate_hz

    @property
    def frequency_hz(self) -> float | None:
        """Dwell frequency of a sine-dwell record, Hz (``None`` otherwise)."""
        f = self.attrs.get("frequency_hz")
        return None if f is None else float(f)

    @property
    def ft_ac_coupling_hz(self) -> float | None:
        """High-pass corner of an AC-coupled ``F_t`` channel, Hz, or ``None``."""
        f = self.channel_attrs.get("F_t", {}).get("ac_coupling_hz")
        return None if f is None else float(f)

    def _check_has(self, names, purpose: str) -> None:
        """A :class:`RecordError` naming the channels of ``names`` the record lacks."""
        missing = [n for n in names if n not in self]
        if missing:
            have = ", ".join(c for c in self.channels) or "none"
            raise RecordError(f"{self.label}: {purpose} needs channel(s) {', '.join(missing)}; "
                              f"the record has {have}")


@dataclass(frozen=True)
class Record(RecordInfo):
    """One measured or simulated record, channels in SI units.

    Attributes
    ----------
    channels : dict of str to ndarray
        Equal-length float arrays keyed by channel name (see :data:`CHANNELS`).
    sample_rate_hz : float
        Sample rate, Hz.
    name : str
        HDF5 group path of the record (``"/"`` for the file root).
    source : str or None
        File the record was read from.
    attrs : dict
        Other record attributes (``frequency_hz``, generator settings...).
    channel_attrs : dict
        Per-channel extra attributes (``{"F_t": {"ac_coupling_hz": 0.1}}``).
    ignored : tuple of str
        Datasets present in the group that are not qcar-id channels.
    """

    channels: dict[str, np.ndarray]
    sample_rate_hz: float
    name: str = "/"
    source: str | None = None
    attrs: dict[str, Any] = field(default_factory=dict)
    channel_attrs: dict[str, dict[str, Any]] = field(default_factory=dict)
    ignored: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        fs = self.sample_rate_hz
        if not (isinstance(fs, (int, float, np.floating)) and np.isfinite(fs) and fs > 0):
            raise RecordError(f"{self.label}: sample_rate_hz must be positive and finite, got {fs!r}")
        lengths = {k: np.shape(v) for k, v in self.channels.items()}
        if len({s for s in lengths.values()}) > 1:
            raise RecordError(f"{self.label}: channels differ in length: {lengths}")

    @property
    def label(self) -> str:
        """``file:group`` for messages."""
        src = self.source or "<memory>"
        return src if self.name in ("/", "") else f"{src}:{self.name}"

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(next(iter(self.channels.values()))) if self.channels else 0

    @property
    def t(self) -> np.ndarray:
        """Sample times from 0, s."""
        return np.arange(self.n) / self.sample_rate_hz

    def __contains__(self, name: str) -> bool:
        return name in self.channels

    def __getitem__(self, name: str) -> np.ndarray:
        return self.require(name)[0]

    def require(self, *names: str, purpose: str = "this command") -> list[np.ndarray]:
        """The named channels, or a :class:`RecordError` naming what is missing."""
        self._check_has(names, purpose)
        return [self.channels[n] for n in names]

    def mean(self) -> dict[str, float]:
        """Mean of each channel, SI units (an offset, gravity or a static load shows here)."""
        return {k: float(np.mean(v)) if v.size else float("nan") for k, v in self.channels.items()}

    def rms(self) -> dict[str, float]:
        """RMS of each channel, SI units."""
        return {k: float(np.sqrt(np.mean(np.square(v)))) if v.size else float("nan")
                for k, v in self.channels.items()}

    def slice(self, start: int = 0, stop: int | None = None) -> Record:
        """A record of samples ``start:stop``."""
        return Record({k: v[start:stop] for k, v in self.channels.items()}, self.sample_rate_hz,
                      self.name, self.source, dict(self.attrs), dict(self.channel_attrs), self.ignored)


# --- reading ----------------------------------------------------------------

def open_record_file(path: Path):
    import h5py

    if not path.exists():
        raise RecordError(f"{path}: no such file")
    if path.is_dir():
        raise RecordError(f"{path}: is a folder, not an HDF5 record file")
    size = path.stat().st_size
    if size == 0:
        raise RecordError(f"{path}: empty file (0 bytes), not an HDF5 record file")
    with open(path, "rb") as fh:
        head = fh.read(8)
    if head != b"\x89HDF\r\n\x1a\n" and not h5py.is_hdf5(str(path)):
        from ._io import wrong_kind

        wrong = wrong_kind(path, "a record", allowed=("record", "binary"))
        if wrong is not None:  # a fit, a CSV where the record belongs: name what it is
            hint = "; make a record with qcar-id import" if "text table" in wrong \
                or "MATLAB" in wrong else ""
            raise RecordError(f"{wrong} (not an HDF5 file){hint}")
        raise RecordError(f"{path}: not an HDF5 file (no HDF5 signature)")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise RecordError(f"{path}: cannot open HDF5 file (truncated or corrupt?): {exc}") from None


def _is_record_group(g) -> bool:
    """A group holding channel datasets, or a leaf group with ``sample_rate_hz``.

    A group with ``sample_rate_hz`` but only subgroups (a sweep file whose
    writer put the rate on the root as well) is a container, not a record.
    """
    import h5py

    items = [g[k] for k in g.keys()]
    if any(k in CHANNEL_UNITS and isinstance(v, h5py.Dataset) for k, v in zip(g.keys(), items,
                                                                                  strict=True)):
        return True
    return "sample_rate_hz" in g.attrs and not any(isinstance(v, h5py.Group) for v in items)


def _record_names(f) -> list[str]:
    import h5py

    names: list[str] = []
    if _is_record_group(f):
        names.append("/")

    def visit(name, obj):
        if isinstance(obj, h5py.Group) and _is_record_group(obj):
            names.append(name)

    f.visititems(visit)
    return names


def _holdings(g, limit: int = 8) -> str:
    """``'name' (shape), ...`` of the datasets under ``g`` (any depth), for messages."""
    import h5py

    found: list[str] = []

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset):
            found.append(f"{name!r} {obj.shape}")

    g.visititems(visit)
    if not found:
        return "no datasets"
    more = len(found) - limit
    return (f"{len(found)} dataset(s): " + ", ".join(found[:limit])
            + (f" (and {more} more)" if more > 0 else ""))


def _attr_str(v) -> str:
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray) and v.shape == ():
        return _attr_str(v[()])
    return str(v)


def _attr_py(v):
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


#: Largest magnitude of a sample in SI units (m/s^2, m, m/s, N): no rig comes near it, and
#: one such sample (a corrupt value, 1e300) would swamp every sum and overflow the squares
#: the fits and scores take, so it is refused where the record is read, by channel, sample
#: and time.
ABSURD_SI = 1e12


def check_absurd(v: np.ndarray, where: str, unit: str, fs: float, start: int = 0) -> None:
    """Refuse a sample of ``v`` (SI) beyond :data:`ABSURD_SI`; ``start``: ``v[0]``'s index."""
    big = np.abs(v) > ABSURD_SI
    if big.any():
        i = int(np.argmax(big))
        raise RecordError(f"{where}: absurd value {float(v[i]):.6g} {unit} at sample {start + i} "
                          f"(t = {(start + i) / fs:.6g} s; |value| over {ABSURD_SI:g} {unit}: a "
                          "corrupt sample)")


def _take_all(obj, where: str, factor: float, fs: float = 1.0,
              unit: str = "") -> tuple[np.ndarray, int]:
    """A channel dataset's data in SI (``factor`` times the stored values), checked finite
    and not absurd (:data:`ABSURD_SI`)."""
    try:
        data = np.asarray(obj[()], dtype=float).reshape(-1)
    except OSError as exc:
        raise RecordError(f"{where}: cannot read data (truncated file?): {exc}") from None
    bad = ~np.isfinite(data)
    if bad.any():
        i = int(np.argmax(bad))
        raise RecordError(f"{where}: non-finite value {float(data[i])!r} at index {i} (first of {int(bad.sum())})")
    data = data * factor
    check_absurd(data, where, unit, fs)
    return data, data.size


#: Samples read at once by the streaming readers (8 MB of float64).
CHUNK_SAMPLES = 1 << 20


def iter_chunks(obj, chunk: int | None = None):
    """``(start, values)`` of a 1-D (or ``(1, N)``/``(N, 1)``) dataset, ``chunk`` samples
    (default :data:`CHUNK_SAMPLES`) at a time (rounded to the dataset's HDF5 chunks, so each is decompressed once), as float64."""
    n = obj.size
    chunk = CHUNK_SAMPLES if chunk is None else chunk
    if obj.chunks:
        c = int(np.prod(obj.chunks))
        chunk = max(c, chunk // c * c)
    axis = 0 if obj.ndim == 1 or obj.shape[1] == 1 else 1
    for a in range(0, n, chunk):
        sl = slice(a, min(n, a + chunk))
        raw = obj[sl] if obj.ndim == 1 else (obj[sl, 0] if axis == 0 else obj[0, sl])
        yield a, np.asarray(raw, dtype=float).reshape(-1)


def _take_stats(obj, where: str, factor: float, fs: float = 1.0,
                unit: str = "") -> tuple[dict[str, float], int]:
    """Mean and RMS (SI) of a channel dataset, read in chunks and checked finite."""
    n = obj.size
    total = 0.0
    total_sq = 0.0
    first = None
    nbad = 0
    try:
        for a, x in iter_chunks(obj):
            bad = ~np.isfinite(x)
            if bad.any():
                if first is None:
                    i = int(np.argmax(bad))
                    first = (a + i, float(x[i]))
                nbad += int(bad.sum())
                continue
            v = x * factor
            check_absurd(v, where, unit, fs, a)
            total += float(np.sum(v))
            total_sq += float(np.sum(np.square(v)))
    except OSError as exc:
        raise RecordError(f"{where}: cannot read data (truncated file?): {exc}") from None
    if first is not None:
        raise RecordError(f"{where}: non-finite value {first[1]!r} at index {first[0]} (first of {nbad})")
    return {"mean": total / n, "rms": float(np.sqrt(total_sq / n))}, n


def _read_group(path: Path, f, name: str, take=_take_all):
    """The record in group ``name``, every schema rule checked.

    ``take(dataset, where, factor, fs, si_unit) -> (value, samples)`` reads each channel:
    :func:`_take_all` (the data, a :class:`Record` is returned) or
    :func:`_take_stats` (mean and RMS read in chunks; a dict of the record's
    fields is returned, ``channels`` holding the statistics).
    """
    import h5py

    g = f if name in ("/", "") else f[name]
    label = str(path) if name in ("/", "") else f"{path}:{name}"
    if "sample_rate_hz" not in g.attrs:
        raise RecordError(f"{label}: missing attribute sample_rate_hz (Hz)")
    fs_raw = g.attrs["sample_rate_hz"]
    try:
        fs = float(np.asarray(fs_raw).reshape(-1)[0]) if np.size(fs_raw) == 1 else float("nan")
    except (TypeError, ValueError):
        raise RecordError(f"{label}: sample_rate_hz must be a number, got {fs_raw!r}") from None
    if not (np.isfinite(fs) and fs > 0):
        raise RecordError(f"{label}: sample_rate_hz must be positive and finite, got {fs!r}")
    if fs < 1.0:  # as import's range (qcar_id.importers.build.RATE_RANGE_HZ)
        raise RecordError(
            f"{label}: sample_rate_hz {fs:g}: did you write the sample interval? A rig samples "
            f"at 1 Hz to 1 MHz; if {fs:g} s is the interval, the rate is {1 / fs:g} Hz")
    if fs > 1e6:
        raise RecordError(f"{label}: sample_rate_hz {fs:.6g} Hz is outside 1 Hz to 1e+06 Hz")
    channels: dict[str, np.ndarray] = {}
    chattrs: dict[str, dict[str, Any]] = {}
    ignored: list[str] = []
    length: tuple[str, int] | None = None
    # schema order (a_s a_u x_s x_u w w_dot F_t F_d F_c), then other datasets by name
    for key in sorted(g.keys(), key=lambda k: (CHANNELS.index(k) if k in CHANNELS else len(CHANNELS), k)):
        obj = g[key]
        if not isinstance(obj, h5py.Dataset):
            continue
        if key not in CHANNEL_UNITS:
            ignored.append(key)
            continue
        where = f"{label}: channel {key}"
        # MATLAB and other column-major writers store vectors as (1, N) or (N, 1)
        if not (obj.ndim == 1 or (obj.ndim == 2 and 1 in obj.shape)):
            raise RecordError(f"{where}: must be 1-D, has shape {obj.shape}")
        if obj.dtype.kind not in "fiu":
            raise RecordError(f"{where}: must be numeric, has dtype {obj.dtype}")
        if obj.size == 0:
            raise RecordError(f"{where}: is empty (0 samples)")
        if "units" not in obj.attrs:
            raise RecordError(f"{where}: missing string attribute 'units' (expected {CHANNEL_UNITS[key]})")
        unit = _attr_str(obj.attrs["units"]).strip()
        si = CHANNEL_UNITS[key]
        factors = UNIT_FACTORS[si]
        if unit not in factors:
            raise RecordError(
                f"{where}: unknown units {unit!r}; accepted: {', '.join(factors)}"
            )
        got, size = take(obj, where, factors[unit], fs, si)
        if length is None:
            length = (key, size)
        elif size != length[1]:
            raise RecordError(
                f"{label}: channel lengths differ: {length[0]} has {length[1]} samples, "
                f"{key} has {size}"
            )
        channels[key] = got
        extra = {k: _attr_py(v) for k, v in obj.attrs.items() if k != "units"}
        if extra:
            chattrs[key] = extra
    if not channels:
        raise RecordError(
            f"{label}: record has no channel datasets; it holds {_holdings(g)}; known channels: "
            f"{', '.join(CHANNELS)}; map foreign names with 'qcar-id import'"
        )
    attrs = {k: _attr_py(v) for k, v in g.attrs.items() if k not in ("sample_rate_hz", "schema")}
    if "frequency_hz" in attrs:
        fr = attrs["frequency_hz"]
        if not (isinstance(fr, (int, float)) and np.isfinite(fr) and fr > 0):
            raise RecordError(f"{label}: frequency_hz must be positive and finite, got {fr!r}")
    if take is not _take_all:
        return {"name": "/" if name in ("/", "") else name, "sample_rate_hz": fs,
                "samples": length[1], "channels": channels, "attrs": attrs,
                "channel_attrs": chattrs, "ignored": tuple(ignored)}
    return Record(channels, fs, "/" if name in ("/", "") else name, str(path), attrs, chattrs,
                  tuple(ignored))


def list_records(path: str | Path) -> list[str]:
    """Group names of the records in a file (``"/"`` for a root record)."""
    path = Path(path)
    with open_record_file(path) as f:
        try:
            names = _record_names(f)
        except (OSError, RuntimeError, KeyError) as exc:
            raise RecordError(f"{path}: cannot read HDF5 structure (truncated or corrupt?): {exc}") from None
    return names


def read_records(path: str | Path) -> list[Record]:
    """Every record in a file, validated.

    Raises
    ------
    RecordError
        Not an HDF5 file, truncated or empty, no record, or any schema rule
        broken (the message names file, record, channel, rule and value).
    """
    path = Path(path)
    with open_record_file(path) as f:
        try:
            names = _record_names(f)
            if not names:
                raise RecordError(
                    f"{path}: no record found (a record is a group with attribute sample_rate_hz "
                    f"and channel datasets {', '.join(CHANNELS)}); it holds {_holdings(f)}; "
                    f"map foreign names with 'qcar-id import'"
                )
            return [_read_group(path, f, n) for n in names]
        except RecordError:
            raise
        except (OSError, RuntimeError, KeyError) as exc:
            raise RecordError(f"{path}: cannot read HDF5 data (truncated or corrupt?): {exc}") from None


def scan_record(path: Path, group: str | None, take):
    """What :func:`read_records` (``group=None``) or :func:`read_record` reads, through ``take``."""
    with open_record_file(path) as f:
        try:
            names = _record_names(f)
            if group is None:
                if not names:
                    raise RecordError(
                        f"{path}: no record found (a record is a group with attribute "
                        f"sample_rate_hz and channel datasets {', '.join(CHANNELS)}); it holds "
                        f"{_holdings(f)}; map foreign names with 'qcar-id import'")
                return [_read_group(path, f, n, take) for n in names]
            key = group.strip("/") or "/"
            if key != "/" and key not in f:
                raise RecordError(f"{path}: no group {group!r}; records, closest first: "
                                  f"{names_hint(group, names)}")
            return [_read_group(path, f, key, take)]
        except RecordError:
            raise
        except (OSError, RuntimeError, KeyError) as exc:
            raise RecordError(f"{path}: cannot read HDF5 data (truncated or corrupt?): {exc}") from None


def file_summary(path: str | Path, group: str | None = None) -> dict[str, Any]:
    """:func:`records_summary` of a file's records (or one group), read in chunks.

    Only the metadata and :data:`CHUNK_SAMPLES` samples of one channel are in
    memory at a time; every schema rule of :func:`read_records` is checked
    (the same errors), and the means and RMS agree with the whole-record ones
    to rounding.

    Parameters
    ----------
    path : str or Path
        HDF5 file.
    group : str, optional
        Only this record.

    Returns
    -------
    dict
        As :func:`records_summary`.
    """
    path = Path(path)
    found = scan_record(path, group, _take_stats)
    with open_record_file(path) as f:
        schema = _attr_py(f.attrs.get("schema", None))
    out: dict[str, Any] = {"file": str(path), "schema": schema, "records": []}
    for r in found:
        fr = r["attrs"].get("frequency_hz")
        out["records"].append({
            "name": r["name"],
            "sample_rate_hz": r["sample_rate_hz"],
            "samples": r["samples"],
            "duration_s": r["samples"] / r["sample_rate_hz"],
            "frequency_hz": None if fr is None else float(fr),
            "channels": {k: {"units": CHANNEL_UNITS[k], "mean": st["mean"], "rms": st["rms"],
                             **({"ac_coupling_hz": r["channel_attrs"][k]["ac_coupling_hz"]}
                                if "ac_coupling_hz" in r["channel_attrs"].get(k, {}) else {})}
                         for k, st in r["channels"].items()},
            "ignored": list(r["ignored"]),
        })
    return out


def only_group(path: Path, group: str | None) -> str:
    """``group``, or the file's only record when it is ``None`` (errors when none or several)."""
    if group is not None:
        return group
    names = list_records(path)
    if not names:
        raise RecordError(f"{path}: no record found (need attribute sample_rate_hz and channels)")
    if len(names) > 1:
        raise UsageError(
            f"{path}: holds {len(names)} records ({', '.join(names[:6])}"
            f"{', ...' if len(names) > 6 else ''}); choose one with --group"
        )
    return names[0]




def read_record(path: str | Path, group: str | None = None) -> Record:
    """One record from a file.

    Parameters
    ----------
    path : str or Path
        HDF5 file.
    group : str, optional
        Group of the record; needed when the file holds several.
    """
    path = Path(path)
    group = only_group(path, group)
    with open_record_file(path) as f:
        key = group.strip("/") or "/"
        if key != "/" and key not in f:
            raise RecordError(f"{path}: no group {group!r}; records, closest first: "
                              f"{names_hint(group, _record_names(f))}")
        try:
            return _read_group(path, f, key)
        except RecordError:
            raise
        except (OSError, RuntimeError, KeyError) as exc:
            raise RecordError(f"{path}: cannot read HDF5 data (truncated or corrupt?): {exc}") from None


# --- writing ----------------------------------------------------------------

def _write_group(g, rec: Record) -> None:
    g.attrs["sample_rate_hz"] = float(rec.sample_rate_hz)
    for k, v in rec.attrs.items():
        if isinstance(v, (dict, list, tuple)) and not (
            isinstance(v, (list, tuple)) and all(isinstance(x, (int, float)) for x in v)
        ):
            v = json.dumps(v)
        elif v is None:
            continue
        g.attrs[k] = v
    for ch, data in rec.channels.items():
        if ch not in CHANNEL_UNITS:
            raise UsageError(f"cannot write unknown channel {ch!r}; known: {', '.join(CHANNELS)}")
        data = np.asarray(data, dtype=np.float64)
        # never write a file that read_record would reject
        if data.ndim != 1 or data.size == 0:
            raise UsageError(f"{rec.label}: channel {ch} must be 1-D and non-empty, has shape {data.shape}")
        if not np.all(np.isfinite(data)):
            i = int(np.argmax(~np.isfinite(data)))
            raise UsageError(f"{rec.label}: channel {ch}: non-finite value {float(data[i])!r} at index {i}")
        ds = g.create_dataset(ch, data=data, compression="gzip",
                              compression_opts=4, shuffle=True)
        ds.attrs["units"] = CHANNEL_UNITS[ch]
        for k, v in rec.channel_attrs.get(ch, {}).items():
            ds.attrs[k] = v


def write_records(
    path: str | Path,
    records: Record | list[Record],
    *,
    force: bool = False,
    root_attrs: dict[str, Any] | None = None,
) -> Path:
    """Write one record at the root, or several as groups, atomically.

    Parameters
    ----------
    path : str or Path
        Output file; never replaced unless ``force``.
    records : Record or list of Record
        A single record goes to the file root; a list goes to groups named by
        each record's ``name``.
    force : bool
        Replace an existing file.
    root_attrs : dict, optional
        Extra root attributes (JSON-encoded when not scalar).

    Returns
    -------
    Path
    """
    import h5py

    from . import __version__

    path = Path(path)
    with atomic_path(path, force=force) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["schema"] = SCHEMA
            f.attrs["qcar_id_version"] = __version__
            for k, v in (root_attrs or {}).items():
                f.attrs[k] = v if isinstance(v, (str, int, float)) else json.dumps(v)
            if isinstance(records, Record):
                _write_group(f, records)
            else:
                seen = set()
                for rec in records:
                    name = rec.name.strip("/")
                    if not name or name in seen:
                        raise UsageError(f"records written as groups need unique names, got {rec.name!r}")
                    seen.add(name)
                    _write_group(f.create_group(name), rec)
    return path


# --- summary ----------------------------------------------------------------

def records_summary(path: str | Path, records: list[Record]) -> dict[str, Any]:
    """A JSON-ready summary of a file's records (channels, units, length, mean, RMS)."""
    import h5py

    with h5py.File(path, "r") as f:
        schema = _attr_py(f.attrs.get("schema", None))
    out: dict[str, Any] = {"file": str(path), "schema": schema, "records": []}
    for r in records:
        means = r.mean()
        out["records"].append({
            "name": r.name,
            "sample_rate_hz": r.sample_rate_hz,
            "samples": r.n,
            "duration_s": r.duration_s,
            "frequency_hz": r.frequency_hz,
            "channels": {k: {"units": CHANNEL_UNITS[k], "mean": means[k], "rms": v,
                             **({"ac_coupling_hz": r.channel_attrs[k]["ac_coupling_hz"]}
                                if "ac_coupling_hz" in r.channel_attrs.get(k, {}) else {})}
                         for k, v in r.rms().items()},
            "ignored": list(r.ignored),
        })
    return out


def summary_report(summary: dict[str, Any]) -> str:
    """Plain-text table of :func:`records_summary`."""
    lines = [f"file: {summary['file']}",
             f"schema: {summary['schema'] or '(none; read as qcar-id.record/1)'}",
             f"records: {len(summary['records'])}"]
    for r in summary["records"]:
        head = (f"\nrecord {r['name']}: {r['samples']} samples at {r['sample_rate_hz']:g} Hz "
                f"({r['duration_s']:g} s)")
        if r["frequency_hz"] is not None:
            head += f", dwell at {r['frequency_hz']:g} Hz"
        lines.append(head)
        lines.append(f"  {'channel':<8}{'units':<8}{'mean':>12}{'RMS':>12}")
        for k, c in r["channels"].items():
            note = f"  (AC-coupled, {c['ac_coupling_hz']:g} Hz)" if "ac_coupling_hz" in c else ""
            lines.append(f"  {k:<8}{c['units']:<8}{c['mean']:>12.5g}{c['rms']:>12.5g}{note}")
        if r["ignored"]:
            lines.append(f"  ignored datasets: {', '.join(r['ignored'])}")
    return "\n".join(lines)
