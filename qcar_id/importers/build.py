"""``import_record``: source files and a channel map to one ``qcar-id.record/1`` record."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .._io import sha256_file
from .._names import names_hint
from ..errors import InputError, UsageError
from ..records import CHANNEL_UNITS, CHANNELS, UNIT_FACTORS, Record
from .chmap import TIME_UNITS, ChannelMap, ChannelSpec, time_factor, unit_factor, units_from_name
from .filters import (
    DERIVATIVE_METHOD,
    LOWPASS_METHOD,
    LOWPASS_ORDER,
    derivative,
    lowpass,
    settling_samples,
)
from .sources import read_source
from .table import Column, SourceTable
from .timebase import TimeBase, check_uniform, describe_time, same_time

__all__ = ["ImportResult", "import_record"]

#: Derivative order from the units of the source channel and of the derived one.
_ORDER = {("m", "m/s"): 1, ("m", "m/s^2"): 2, ("m/s", "m/s^2"): 1}
_TIME_NAME = re.compile(r"^\s*(time|t|zeit|x_value|timestamps?)(?=$|[\s_\-\[(,])", re.I)


@dataclass(frozen=True)
class ImportResult:
    """What :func:`import_record` made.

    Attributes
    ----------
    record : Record
        The record, SI units, provenance in ``attrs["provenance"]`` (JSON).
    provenance : dict
        Sources (file, SHA-256, format), the resolved map, the time base,
        every derivation and filter, the notes, the command line.
    notes : tuple of str
        What a user should read (units taken from names, static parts removed...).
    warnings : tuple of str
        What looks wrong but is not an error (a rate implausible for a rig).
    """

    record: Record
    provenance: dict[str, Any]
    notes: tuple[str, ...]
    warnings: tuple[str, ...] = ()

    def report(self) -> str:
        """Plain-text summary: the time base, one line per channel, the notes."""
        r, p = self.record, self.provenance
        lines = [f"imported {len(p['sources'])} source file(s): {r.n} samples at "
                 f"{r.sample_rate_hz:g} Hz ({r.duration_s:g} s)",
                 # what the time base was taken from, so that an assumption can be seen
                 f"  {'time':<6}<- {p['time']['from']}: interval {1 / r.sample_rate_hz:.6g} s, "
                 f"{r.sample_rate_hz:g} Hz, {r.duration_s:g} s"]
        for ch, m in p["channels"].items():
            what = (f"d{'^2' if m['derivative_order'] == 2 else ''}/dt"
                    f"{'^2' if m['derivative_order'] == 2 else ''} of {m['derive']}"
                    if "derive" in m else f"{m['column']!r} of {m['file']} in {m['units']}")
            extra = "".join([f", scale {m['scale']:g}" if m.get("scale", 1.0) != 1.0 else "",
                             f", low-pass {m['lowpass_hz']:g} Hz" if "lowpass_hz" in m else "",
                             f", static {m['static_removed']:.6g} {CHANNEL_UNITS[ch]} removed"
                             if "static_removed" in m else ""])
            lines.append(f"  {ch:<6}<- {what}{extra}")
        lines += [f"note: {n}" for n in self.notes]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


#: Sample rates a record may have, Hz: a rig samples at tens of Hz to tens of kHz; outside
#: this range a rate is a mistake (a time column in the wrong unit, a typo in --fs) that
#: would fail later, in a solver or a filter, with a message about something else.
RATE_RANGE_HZ = (1.0, 1e6)


class _Builder:
    def __init__(self, tables: list[SourceTable], cmap: ChannelMap, *,
                 force_fs: bool = False) -> None:
        self.tables = tables
        self.cmap = cmap
        self.force_fs = force_fs
        self.notes: list[str] = []

    # --- columns -------------------------------------------------------------
    def locate(self, spec: ChannelSpec) -> tuple[int, Column]:
        ch, name = spec.channel, spec.column
        assert name is not None
        if spec.source is not None:
            if not 1 <= spec.source <= len(self.tables):
                raise InputError(f"channel {ch}: source {spec.source}, but {len(self.tables)} "
                                 "SOURCE file(s) given")
            i = spec.source - 1
            return i, self.tables[i].column(name, what=f"column for {ch}")
        hits = [(i, c) for i, t in enumerate(self.tables) if (c := t.find(name)) is not None]
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            where = " and ".join(f"{i + 1} ({self.tables[i].path})" for i, _ in hits)
            raise InputError(f"channel {ch}: column {name!r} is in sources {where}; say which "
                             f"with source = N in the map or --map {ch}=N:{name}")
        m = re.fullmatch(r"(\d+):(.+)", name)
        if m:
            return self.locate(replace(spec, source=int(m[1]), column=m[2]))
        if len(self.tables) == 1:
            self.tables[0].column(name, what=f"column for {ch}")
        names = [n for t in self.tables for n in t.names]
        raise InputError(f"channel {ch}: no column {name!r} in "
                         f"{', '.join(str(t.path) for t in self.tables)}; columns, closest first: "
                         f"{names_hint(name, names)}")

    def units(self, spec: ChannelSpec, col: Column, path: Path) -> tuple[str, float, str]:
        ch = spec.channel
        where = f"channel {ch} (column {col.name!r} of {path})"
        accepted = UNIT_FACTORS[CHANNEL_UNITS[ch]]
        if spec.units is not None:
            u, how = spec.units, "given"
            if col.units and col.units != u:
                self.notes.append(f"{ch}: units {u!r} given, the file says {col.units!r} "
                                  f"(the given ones are used)")
        elif col.units is not None:
            u, how = col.units, "from the file"
        else:
            u = units_from_name(col.name, accepted)
            how = "from the column name"
            if u is None:
                raise InputError(f"{where}: no unit in the file or at the end of the name; give "
                                 f"--unit {ch}=UNIT or units = \"...\" in the map (accepted: "
                                 f"{', '.join(accepted)})")
        return u, unit_factor(ch, u, where=where), how

    # --- time ----------------------------------------------------------------
    def time_column(self, ti: int, col: Column) -> tuple[np.ndarray, str]:
        t = self.tables[ti]
        unit = self.cmap.time.units or units_from_name(col.name, TIME_UNITS)
        said = unit is not None
        unit = unit or "s"
        f = time_factor(unit, where=f"{t.path}: time column {col.name!r}")
        return col.data * f, (f"time column {col.name!r} of {t.path} "
                              f"({unit}{'' if said else ', assumed: no unit in its name or the map'})")

    def time_of(self, ti: int, col: Column) -> tuple[np.ndarray, str]:
        """The time vector of one mapped column and where it came from."""
        spec = self.cmap.time
        if spec.sample_rate_hz is not None:
            given = np.arange(col.data.size) / spec.sample_rate_hz, f"{spec.sample_rate_hz:g} Hz given"
            if self.force_fs:
                return given
            try:  # the file's own time, when it has one: it must agree with the rate given
                t, how = self.time_from_file(ti, col)
            except InputError:
                return given
            if t.size > 1 and t[-1] > t[0]:
                rate = (t.size - 1) / (t[-1] - t[0])
                if abs(rate / spec.sample_rate_hz - 1) > 0.01:
                    raise UsageError(
                        f"the rate given (--fs or [time] sample_rate_hz), {spec.sample_rate_hz:g} "
                        f"Hz, contradicts the {how}, "
                        f"{rate:.6g} Hz; leave --fs out to use the time column, or pass "
                        "--force-fs to use the rate given")
            return given
        return self.time_from_file(ti, col)

    def time_from_file(self, ti: int, col: Column) -> tuple[np.ndarray, str]:
        """The time vector of one mapped column from the files (not from a rate given)."""
        tab, spec = self.tables[ti], self.cmap.time
        if spec.columns:
            if len(spec.columns) != len(self.tables):
                raise InputError(f"[time] columns has {len(spec.columns)} name(s) for "
                                 f"{len(self.tables)} SOURCE file(s)")
            return self.time_column(ti, tab.column(spec.columns[ti], what="time column"))
        if spec.column is not None:
            tc = tab.find(spec.column)
            if tc is not None:
                return self.time_column(ti, tc)
            if col.time is None and tab.sample_rate_hz is None:
                tab.column(spec.column, what="time column")  # raises, closest names listed
        if col.time is not None:
            return col.time, f"time stamps of {col.name!r} in {tab.path}"
        found = [c for c in tab.columns if _TIME_NAME.match(c.name)]
        if found:
            t0, how = self.time_column(ti, found[0])
            for other in found[1:]:
                t1, how1 = self.time_column(ti, other)
                if not same_time(t0, t1):
                    raise InputError(f"{tab.path}: time columns disagree: {how} has "
                                     f"{describe_time(t0)}, {how1} has {describe_time(t1)}; "
                                     "name the one to use with [time] column")
            if len(found) > 1:
                self.notes.append(f"{tab.path}: {len(found)} time columns agree "
                                  f"({', '.join(repr(c.name) for c in found)}); the first is used")
            return t0, how
        if tab.sample_rate_hz is not None:
            return (np.arange(col.data.size) / tab.sample_rate_hz,
                    f"{tab.sample_rate_hz:g} Hz stated in {tab.path}")
        raise InputError(f"{tab.path}: no time column found (columns: "
                         f"{names_hint('time', tab.names)}); give --fs HZ, or [time] column or "
                         "sample_rate_hz in the map")


def _finite(x: np.ndarray, what: str, t: np.ndarray | None = None) -> None:
    bad = ~np.isfinite(x)
    if bad.any():
        i = int(np.argmax(bad))
        at = f" (t = {t[i]:.9g} s)" if t is not None and t.size == x.size else ""
        raise InputError(f"{what}: non-finite value {float(x[i])!r} at sample {i}{at} "
                         f"(first of {int(bad.sum())})")


def import_record(
    sources: list[str | Path],
    cmap: ChannelMap | str | Path | None = None,
    *,
    overrides: dict[str, Any] | None = None,
    resample_hz: float | None = None,
    start_s: float | None = None,
    stop_s: float | None = None,
    command: str | None = None,
    force_fs: bool = False,
) -> ImportResult:
    """Read rig files and make one record in SI units.

    Parameters
    ----------
    sources : list of str or Path
        Source files (text, MATLAB, TDMS, MDF, HDF5); several merge when
        their time bases agree.
    cmap : ChannelMap, str or Path, optional
        Channel map, or the TOML file of one (:func:`~qcar_id.importers.load_map`).
        Columns named exactly like a channel (``a_s``) map themselves.
    overrides : dict, optional
        Entries put on top of the map, the keywords of
        :func:`~qcar_id.importers.apply_cli` (``maps``, ``units``, ``scales``,
        ``derives``, ``lowpass``: lists of ``CHANNEL=VALUE``; ``fs``, Hz), as
        ``qcar-id import --map/--unit/--scale/--derive/--lowpass/--fs`` give them.
    resample_hz : float, optional
        Interpolate every channel linearly onto a uniform grid at this rate,
        Hz, over the span all channels share (an anti-alias low-pass at
        0.4 x this rate first when it is below a source's rate).
    start_s, stop_s : float, optional
        Keep samples with ``start_s <= t <= stop_s``, s on the sources' clock; before the
        low-pass and the derivatives (after a resampling), so a measurement chain repeats
        them on the record's own samples.
    command : str, optional
        Command line, stored in the record.
    force_fs : bool
        Use the map's ``sample_rate_hz`` (``--fs``) even where a source's time column
        gives another rate (by default a disagreement over 1 % is an error).

    Returns
    -------
    ImportResult

    Raises
    ------
    InputError
        A file that cannot be read, an unknown column, channel or unit (closest
        names listed), unequal lengths, a bad cell (line and column), time
        bases that disagree (both given), a gap without ``resample_hz``.
    """
    if cmap is None or isinstance(cmap, (str, Path)):
        from .chmap import load_map

        cmap = load_map(cmap) if cmap is not None else ChannelMap()
    if overrides:
        from .chmap import apply_cli

        cmap = apply_cli(cmap, **overrides)
    if not sources:
        raise UsageError("give at least one SOURCE file")
    for name, v in (("--resample", resample_hz), ("--start", start_s), ("--stop", stop_s)):
        if v is not None and not math.isfinite(v):
            raise UsageError(f"{name} {v!r}: must be finite")
    if resample_hz is not None and not resample_hz > 0:
        raise UsageError(f"--resample {resample_hz!r}: must be a positive rate, Hz")
    if start_s is not None and stop_s is not None and not stop_s > start_s:
        raise UsageError(f"--start {start_s:g} and --stop {stop_s:g}: stop must be after start")
    paths = [Path(p) for p in sources]
    tables = [read_source(p) for p in paths]
    cmap = cmap or ChannelMap()
    b = _Builder(tables, cmap, force_fs=force_fs)
    for t in tables:
        b.notes += [f"{t.path}: {n}" for n in t.notes]
    specs = dict(cmap.channels)
    for ch, s in specs.items():
        if s.column is None and s.derive is None:
            # --unit/--scale/... on a channel whose column is named like it
            if any(c.name == ch for t in tables for c in t.columns):
                specs[ch] = replace(s, column=ch)
                continue
            raise InputError(f"channel {ch}: give column (--map {ch}=NAME) or derive")
    located: dict[str, tuple[int, Column]] = {
        ch: b.locate(s) for ch, s in specs.items() if s.column is not None}
    twice: dict[tuple[int, str], list[str]] = {}
    for ch, (i, c) in located.items():
        twice.setdefault((i, c.name), []).append(ch)
    for (i, name), chans in twice.items():
        if len(chans) > 1:  # one sensor cannot be two channels: a typo in the map
            raise UsageError(f"column {name!r} of {tables[i].path} is mapped to "
                             f"{' and '.join(chans)}; map each column to one channel (--map, "
                             "[channels] in the map)")
    used = {(i, c.name) for i, c in located.values()}
    by_name: list[str] = []
    for ch in CHANNELS:  # columns named like a channel map themselves
        if ch in specs:
            continue
        hits = [(i, c) for i, t in enumerate(tables) for c in t.columns
                if c.name == ch and (i, c.name) not in used]
        if len(hits) == 1:
            specs[ch] = ChannelSpec(ch, column=ch, source=hits[0][0] + 1)
            located[ch] = hits[0]
            by_name.append(ch)
    if by_name:
        b.notes.append(f"mapped by their names: {', '.join(by_name)}")
    if not specs:
        raise InputError("no channel mapped: give --map CHANNEL=NAME or a [channels] map; "
                         + "; ".join(f"{t.path} holds {t.describe()}" for t in tables))
    specs = {ch: specs[ch] for ch in CHANNELS if ch in specs}

    # units, finiteness, time of each measured channel
    raw: dict[str, np.ndarray] = {}
    times: dict[str, tuple[np.ndarray, str]] = {}
    chan_prov: dict[str, dict[str, Any]] = {}
    for ch, (ti, col) in located.items():
        s = specs[ch]
        u, factor, how = b.units(s, col, paths[ti])
        t, t_how = b.time_of(ti, col)
        _finite(col.data, f"channel {ch} (column {col.name!r} of {paths[ti]})", t)
        raw[ch] = col.data * factor * s.scale
        times[ch] = (t, t_how)
        chan_prov[ch] = {"source": ti + 1, "file": str(paths[ti]), "column": col.name,
                         "units": u, "units_from": how, "factor_to_si": factor,
                         **({"scale": s.scale} if s.scale != 1.0 else {})}
        if how == "from the column name":
            b.notes.append(f"{ch}: units {u!r} read from the column name {col.name!r}")

    # one time base
    order = [ch for ch in specs if ch in raw]
    first = order[0]
    t_ref, how_ref = times[first]
    resampled = None
    if resample_hz is None:
        for ch in order[1:]:
            t, how = times[ch]
            if not same_time(t_ref, t):
                a = f"{first} ({chan_prov[first]['file']}, {how_ref})"
                c = f"{ch} ({chan_prov[ch]['file']}, {how})"
                if cmap.time.sample_rate_hz is not None or "given" in how:
                    raise InputError(f"unequal lengths: {a} has {t_ref.size} samples, {c} has "
                                     f"{t.size}")
                raise InputError(f"time bases disagree: {a} has {describe_time(t_ref)}, {c} has "
                                 f"{describe_time(t)}; give --resample HZ to interpolate onto one "
                                 "grid over the span they share")
        tb = check_uniform(t_ref, what=how_ref)
    else:
        lo = max(times[ch][0][0] for ch in order)
        hi = min(times[ch][0][-1] for ch in order)
        for ch in order:
            check_uniform(times[ch][0], what=times[ch][1], allow_nonuniform=True)
        if not hi > lo:
            parts = ", ".join(f"{ch} has {describe_time(times[ch][0])}" for ch in order)
            raise InputError(f"--resample: the channels share no time span ({parts})")
        n = int(math.floor((hi - lo) * resample_hz * (1 + 1e-12))) + 1
        grid = lo + np.arange(n) / resample_hz
        for ch in order:
            t = times[ch][0]
            src_fs = 1.0 / float(np.median(np.diff(t)))
            x = raw[ch]
            if resample_hz < 0.9 * src_fs:
                # onto a uniform grid at the source's rate first (a gap becomes a straight
                # line), there the anti-alias low-pass, then onto the output grid
                fine = t[0] + np.arange(int(math.floor((t[-1] - t[0]) * src_fs)) + 1) / src_fs
                x = lowpass(np.interp(fine, t, x), 0.4 * resample_hz, fs=src_fs,
                            where=f"channel {ch}: anti-alias ")
                t = fine
                chan_prov[ch]["anti_alias_hz"] = 0.4 * resample_hz
            raw[ch] = np.interp(grid, t, x)
        tb = TimeBase(grid, float(resample_hz), 0.0)
        resampled = {"sample_rate_hz": float(resample_hz), "from_s": float(lo), "to_s": float(hi),
                     "method": "linear interpolation (numpy.interp)"}
        b.notes.append(f"resampled onto {resample_hz:g} Hz by linear interpolation over "
                       f"{lo:.9g} s to {hi:.9g} s" + (
                           f"; anti-alias low-pass at {0.4 * resample_hz:g} Hz on "
                           + ", ".join(c for c in order if "anti_alias_hz" in chan_prov[c])
                           if any("anti_alias_hz" in chan_prov[c] for c in order) else ""))
    fs = tb.sample_rate_hz
    lo_hz, hi_hz = RATE_RANGE_HZ
    if not lo_hz <= fs <= hi_hz:
        hint = ("; a time column in ms read as s gives 1000 times too low a rate: give "
                "[time] units = \"ms\" in the map" if fs < lo_hz and "time column" in how_ref
                else "")
        raise InputError(f"{how_ref}: sample rate {fs:.6g} Hz is outside {lo_hz:g} Hz to "
                         f"{hi_hz:g} Hz{hint}")

    # the crop first, then the filters and derivatives on the cropped grid: the measurement
    # chain (qcar_id.chain) repeats them on the model output over the very samples the record
    # holds, ends included.  Only a resampling's anti-alias low-pass ran before the crop (on
    # the source's grid): the crop and its settling length are recorded for the chain's warning
    t = tb.t
    keep = np.ones(t.size, dtype=bool)
    if start_s is not None:
        keep &= t >= start_s - 1e-9 / fs
    if stop_s is not None:
        keep &= t <= stop_s + 1e-9 / fs
    if keep.sum() < 2:
        raise InputError(f"--start/--stop keep {int(keep.sum())} sample(s) of {describe_time(t)}")
    idx = np.flatnonzero(keep)
    sl = slice(int(idx[0]), int(idx[-1]) + 1)
    crop = [int(idx[0]), int(t.size - 1 - idx[-1])]
    raw = {ch: x[sl] for ch, x in raw.items()}
    if any(crop):
        for ch, s in specs.items():
            aa = chan_prov.get(s.derive or ch, {}).get("anti_alias_hz")
            if aa:
                chan_prov[ch]["settling_samples"] = settling_samples(aa, fs=fs)

    # filters and derivatives
    out: dict[str, np.ndarray] = {}
    chattrs: dict[str, dict[str, Any]] = {}
    derivations = []
    for ch, s in specs.items():
        where = f"channel {ch}: "
        a: dict[str, Any] = {}
        if s.derive is not None:
            src = s.derive
            if src not in raw:
                raise InputError(f"channel {ch}: derive = {src!r}, but {src} is not read from a "
                                 f"column (measured channels: {', '.join(raw) or 'none'})")
            k = _ORDER.get((CHANNEL_UNITS[src], CHANNEL_UNITS[ch]))
            if k is None:
                raise InputError(f"channel {ch}: cannot derive {CHANNEL_UNITS[ch]} from {src} "
                                 f"({CHANNEL_UNITS[src]}); derivable: w_dot from w, a_s/a_u from "
                                 "x_s/x_u (or w), accelerations from velocities")
            if k == 2 and s.lowpass_hz is None:
                raise InputError(f"channel {ch}: a second derivative of {src} needs lowpass_hz "
                                 "(it amplifies noise by f^2); give a corner above the band of "
                                 "interest")
            x = raw[src]
            if s.lowpass_hz is not None:
                x = lowpass(x, s.lowpass_hz, fs=fs, where=where)
            y = derivative(x, k, fs=fs) * s.scale
            a.update(derived_from=src, derivative_order=k)
            derivations.append({"channel": ch, "from": src, "order": k,
                                "method": DERIVATIVE_METHOD,
                                "lowpass_hz": s.lowpass_hz,
                                "lowpass_order": LOWPASS_ORDER if s.lowpass_hz else None,
                                "lowpass_method": LOWPASS_METHOD if s.lowpass_hz else None})
            chan_prov[ch] = {"derive": src, "derivative_order": k,
                             **({"scale": s.scale} if s.scale != 1.0 else {})}
        else:
            y = raw[ch]
            if s.lowpass_hz is not None:
                y = lowpass(y, s.lowpass_hz, fs=fs, where=where)
        if s.lowpass_hz is not None:
            a.update(lowpass_hz=s.lowpass_hz, lowpass_order=LOWPASS_ORDER,
                     lowpass_method=LOWPASS_METHOD)
            chan_prov[ch]["lowpass_hz"] = s.lowpass_hz
        ac = s.ac_coupling_hz
        if ac is None and ch in located and located[ch][1].ac_coupling_hz is not None:
            ac = located[ch][1].ac_coupling_hz  # a record's own attribute, carried over
            b.notes.append(f"{ch}: AC coupling {ac:g} Hz carried over from the source")
        if ac is not None:
            a["ac_coupling_hz"] = ac
        out[ch] = y
        chattrs[ch] = a

    for ch, s in specs.items():
        y = out[ch]
        if s.remove_static:
            m = float(np.mean(y))
            y = y - m
            chattrs[ch]["static_removed"] = m
            chan_prov[ch]["static_removed"] = m
            b.notes.append(f"{ch}: static part {m:.6g} {CHANNEL_UNITS[ch]} (the mean) removed")
        out[ch] = y
    filtered = {ch: s.lowpass_hz for ch, s in specs.items() if s.lowpass_hz is not None}
    if filtered and (len(set(filtered.values())) > 1 or len(filtered) < len(specs)):
        plain = [ch for ch in specs if ch not in filtered]
        b.notes.append("low-pass corners differ between channels ("
                       + ", ".join(f"{c} {f:g} Hz" for c, f in filtered.items())
                       + (f"; unfiltered: {', '.join(plain)}" if plain else "")
                       + "): a linear model's input-output relation holds only with one corner "
                         "on every channel")

    prov = {
        "tool": "qcar-id import",
        "sources": [{"index": i + 1, "file": str(p), "sha256": sha256_file(p),
                     "bytes": p.stat().st_size, "format": t.format}
                    for i, (p, t) in enumerate(zip(paths, tables, strict=True))],
        "map": cmap.to_dict(),
        "channels": chan_prov,
        "time": {"from": how_ref, "sample_rate_hz": fs, "jitter_percent": tb.jitter_percent,
                 "first_s": float(t[sl][0]), "samples": int(t[sl].size),
                 "start_s": start_s, "stop_s": stop_s, "crop_samples": crop,
                 "resampled": resampled},
        "derivations": derivations,
        "filters": {"lowpass_method": LOWPASS_METHOD, "lowpass_hz": filtered,
                    "unfiltered": [ch for ch in specs if ch not in filtered]},
        "notes": list(b.notes),
        "command": command,
    }
    import json

    attrs: dict[str, Any] = {"provenance": json.dumps(prov), "time_offset_s": float(t[sl][0])}
    if command:
        attrs["command"] = command
    rec = Record(out, fs, attrs=attrs, channel_attrs={k: v for k, v in chattrs.items() if v})
    return ImportResult(rec, prov, tuple(b.notes), tuple(_rate_warnings(fs, how_ref)))


#: A rig samples at hundreds of Hz: below this rate a record is more likely a mistake.
RIG_RATE_MIN_HZ = 20.0


def _rate_warnings(fs: float, how: str) -> list[str]:
    """A rate implausible for a rig (under :data:`RIG_RATE_MIN_HZ`), and a time column whose
    interval looks like milliseconds read as seconds (a whole number of "seconds")."""
    if fs >= RIG_RATE_MIN_HZ:
        return []
    dt = 1.0 / fs
    out = [f"sample rate {fs:g} Hz is implausible for a rig (under {RIG_RATE_MIN_HZ:g} Hz; a "
           "quarter car's modes need hundreds of Hz), from the " + how]
    if "time column" in how and abs(dt - round(dt)) < 1e-6 * max(dt, 1.0):
        out.append(f"the time column's interval {dt:g} s looks like {dt:g} ms read as seconds: "
                   "give [time] units = \"ms\" in the map")
    return out
