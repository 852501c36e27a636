"""The channel map: which source column becomes which channel, with units, sign and filters.

Written once per rig as TOML (``--config rig.toml``) or given on the command
line (``--map``, ``--unit``, ``--scale``...); the command line wins.  See
``docs/cli/import.md`` for the keys.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from .._names import names_hint
from ..errors import InputError, UsageError
from ..records import CHANNEL_UNITS, CHANNELS, UNIT_FACTORS

__all__ = ["ChannelMap", "ChannelSpec", "TimeSpec", "load_map", "parse_assignments",
           "time_factor", "unit_factor", "units_from_name"]

#: Other spellings of the record's units, normalised before the look-up.
_ALIASES = {"µm": "um", "μm": "um", "m/s²": "m/s^2", "m/s/s": "m/s^2", "ms^-2": "m/s^2",
            "mm/s²": "mm/s^2", "mm/s/s": "mm/s^2"}
#: Units of a time column and their factor to s.
TIME_UNITS = {"s": 1.0, "sec": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "μs": 1e-6}


def _norm(unit: str) -> str:
    u = unit.strip()
    return _ALIASES.get(u, u)


def unit_factor(channel: str, unit: str, *, where: str) -> float:
    """Factor from ``unit`` to the SI unit of ``channel``, or an :class:`InputError`."""
    si = CHANNEL_UNITS[channel]
    factors = UNIT_FACTORS[si]
    u = _norm(unit)
    if u not in factors:
        raise InputError(f"{where}: unknown unit {unit!r} for {channel} ({si}); accepted: "
                         f"{', '.join(factors)}")
    return factors[u]


def time_factor(unit: str, *, where: str) -> float:
    """Factor from a time unit to s."""
    u = unit.strip()
    if u not in TIME_UNITS:
        raise InputError(f"{where}: unknown time unit {unit!r}; accepted: {', '.join(TIME_UNITS)}")
    return TIME_UNITS[u]


_NAME_UNIT = re.compile(r"(?:\(([^()]*)\)|\[([^\[\]]*)\]|[_ ]([^_ ()\[\]]+))\s*$")


def units_from_name(name: str, accepted) -> str | None:
    """A unit written at the end of a column name (``acc_g``, ``F (kN)``, ``x [mm]``), if accepted."""
    m = _NAME_UNIT.search(name)
    if not m:
        return None
    u = _norm(next(g for g in m.groups() if g is not None))
    return u if u in accepted else None


@dataclass(frozen=True)
class TimeSpec:
    """Where the time base comes from.

    Attributes
    ----------
    column : str or None
        Time column (name or ``#N``), looked up in every source.
    columns : tuple of str
        One time column per SOURCE file, in order; checked to agree.
    sample_rate_hz : float or None
        A uniform rate instead of a time column, Hz.
    units : str or None
        Unit of the time column (``s``, ``ms``, ``us``); from its name, else ``s``.
    """

    column: str | None = None
    columns: tuple[str, ...] = ()
    sample_rate_hz: float | None = None
    units: str | None = None


@dataclass(frozen=True)
class ChannelSpec:
    """One channel of the record.

    Attributes
    ----------
    channel : str
        Record channel (``a_s``, ``x_u``, ``F_t``...).
    column : str or None
        Source column: its exact name, or ``#N`` (1-based position).
    source : int or None
        SOURCE file holding it, 1-based (default: the only one that has it).
    units : str or None
        Its unit in the file (default: the unit the file states, else one
        written at the end of the column name).
    scale : float
        Factor applied after the unit conversion (``-1``: sensor upside down).
    ac_coupling_hz : float or None
        High-pass corner of the sensor's AC coupling, Hz (a channel attribute).
    remove_static : bool
        Subtract the mean (a static load, gravity) and record how much.
    lowpass_hz : float or None
        Zero-phase low-pass corner, Hz (4th-order Butterworth run forward and back).
    derive : str or None
        Channel this one is differentiated from (``w`` for ``w_dot``, ``x_s``
        for ``a_s``); the order follows from the units.
    """

    channel: str
    column: str | None = None
    source: int | None = None
    units: str | None = None
    scale: float = 1.0
    ac_coupling_hz: float | None = None
    remove_static: bool = False
    lowpass_hz: float | None = None
    derive: str | None = None


@dataclass(frozen=True)
class ChannelMap:
    """The whole map: time base and channels (in record order)."""

    time: TimeSpec = field(default_factory=TimeSpec)
    channels: dict[str, ChannelSpec] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (for the provenance)."""
        t = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.time).items()
             if v not in (None, ())}
        ch = {}
        for name, s in self.channels.items():
            d = asdict(s)
            d.pop("channel")
            ch[name] = {k: v for k, v in d.items()
                        if v is not None and not (k == "scale" and v == 1.0)
                        and not (k == "remove_static" and v is False)}
        return {"time": t, "channels": ch}


def _check_channel(name: str, where: str) -> str:
    if name not in CHANNEL_UNITS:
        raise InputError(f"{where}: unknown channel {name!r}; channels, closest first: "
                         f"{names_hint(name, CHANNELS)}")
    return name


_CH_KEYS = {"column": str, "source": int, "units": str, "scale": float, "ac_coupling_hz": float,
            "remove_static": bool, "lowpass_hz": float, "derive": str}
_TIME_KEYS = {"column": str, "columns": list, "sample_rate_hz": float, "units": str}


def _typed(value, kind, where: str):
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(f"{where}: must be a finite number, got {value!r}")
        return float(value)
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InputError(f"{where}: must be a whole number from 1, got {value!r}")
        return value
    if kind is list:
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise InputError(f"{where}: must be a list of column names, got {value!r}")
        return tuple(value)
    if not isinstance(value, kind):
        raise InputError(f"{where}: must be {'true/false' if kind is bool else 'a string'}, "
                         f"got {value!r}")
    return value


def _positive(spec: ChannelSpec, where: str) -> None:
    for key in ("ac_coupling_hz", "lowpass_hz"):
        v = getattr(spec, key)
        if v is not None and not v > 0:
            raise InputError(f"{where}: {key} must be positive, got {v!r}")
    if spec.scale == 0:
        raise InputError(f"{where}: scale must not be 0")
    if spec.column is not None and spec.derive is not None:
        raise InputError(f"{where}: give column or derive, not both")
    if spec.derive is not None:
        _check_channel(spec.derive, f"{where}: derive")
        if spec.units is not None:
            raise InputError(f"{where}: a derived channel is in SI units; drop units")


def load_map(path: str | Path) -> ChannelMap:
    """Read a TOML channel map (``[time]``, ``[channels.NAME]``).

    Raises
    ------
    InputError
        Not TOML, an unknown table, key or channel (closest names listed), a
        value of the wrong type.
    """
    try:
        import tomllib
    except ModuleNotFoundError:  # Python < 3.11
        import tomli as tomllib

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such channel-map file")
    from .._io import wrong_kind

    wrong = wrong_kind(path, "a TOML channel map", allowed=("map", "table", "binary"))
    if wrong is not None:  # a record or a fit given as --config
        raise InputError(wrong)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a valid TOML channel map: {exc}") from None
    for key in doc:
        if key not in ("time", "channels"):
            raise InputError(f"{path}: unknown table [{key}]; tables: [time], [channels.NAME]")
    t = doc.get("time", {})
    if not isinstance(t, dict):
        raise InputError(f"{path}: time must be a table [time]")
    targs = {}
    for k, v in t.items():
        if k not in _TIME_KEYS:
            raise InputError(f"{path}: [time] unknown key {k!r}; keys, closest first: "
                             f"{names_hint(k, _TIME_KEYS)}")
        targs[k] = _typed(v, _TIME_KEYS[k], f"{path}: [time] {k}")
    if targs.get("sample_rate_hz") is not None and not targs["sample_rate_hz"] > 0:
        raise InputError(f"{path}: [time] sample_rate_hz must be positive, got "
                         f"{targs['sample_rate_hz']!r}")
    chans: dict[str, ChannelSpec] = {}
    table = doc.get("channels", {})
    if not isinstance(table, dict):
        raise InputError(f"{path}: channels must be tables [channels.NAME]")
    for name, body in table.items():
        where = f"{path}: [channels.{name}]"
        _check_channel(name, f"{path}: [channels.{name}]")
        if not isinstance(body, dict):
            raise InputError(f"{where}: must be a table of keys, got {body!r}")
        args = {}
        for k, v in body.items():
            if k not in _CH_KEYS:
                raise InputError(f"{where}: unknown key {k!r}; keys, closest first: "
                                 f"{names_hint(k, _CH_KEYS)}")
            args[k] = _typed(v, _CH_KEYS[k], f"{where} {k}")
        spec = ChannelSpec(name, **args)
        _positive(spec, where)
        chans[name] = spec
    return ChannelMap(TimeSpec(**targs), chans)


def parse_assignments(values: list[str] | None, option: str) -> list[tuple[str, str]]:
    """``CH=VALUE`` pairs of a repeatable option, the channel checked (``--map a_s=acc``)."""
    out = []
    for v in values or []:
        ch, sep, rest = v.partition("=")
        if not sep or not ch.strip() or not rest.strip():
            raise UsageError(f"{option} {v!r}: expected CHANNEL=VALUE")
        out.append((_check_channel(ch.strip(), option), rest.strip()))
    return out


def apply_cli(cmap: ChannelMap, *, maps=None, units=None, scales=None, derives=None,
              lowpass=None, fs: float | None = None) -> ChannelMap:
    """The map with the command line's ``--map/--unit/--scale/--derive/--lowpass/--fs`` on top."""
    chans = dict(cmap.channels)

    def upd(ch: str, **kw) -> None:
        chans[ch] = replace(chans.get(ch, ChannelSpec(ch)), **kw)

    for ch, name in parse_assignments(maps, "--map"):
        upd(ch, column=name, derive=None)
    for ch, name in parse_assignments(derives, "--derive"):
        upd(ch, derive=name, column=None)
    for ch, u in parse_assignments(units, "--unit"):
        upd(ch, units=u)
    for opt, pairs, key in (("--scale", scales, "scale"), ("--lowpass", lowpass, "lowpass_hz")):
        for ch, v in parse_assignments(pairs, opt):
            try:
                x = float(v)
            except ValueError:
                raise UsageError(f"{opt} {ch}={v}: not a number") from None
            if not math.isfinite(x):
                raise UsageError(f"{opt} {ch}={v}: must be finite")
            upd(ch, **{key: x})
    for ch, spec in chans.items():
        _positive(spec, f"channel {ch}")
    time = cmap.time
    if fs is not None:
        if not (math.isfinite(fs) and fs > 0):
            raise UsageError(f"--fs {fs!r}: must be a positive sample rate, Hz")
        time = replace(time, sample_rate_hz=fs)
    order = {c: i for i, c in enumerate(CHANNELS)}
    return ChannelMap(time, dict(sorted(chans.items(), key=lambda kv: order[kv[0]])))
