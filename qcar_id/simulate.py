"""Synthetic records: the thesis's excitations, exact simulation, sensor effects.

The library functions here return :class:`~qcar_id.records.Record` objects;
:func:`write_random`, :func:`write_road` and :func:`write_sweep` (the one call of each
``qcar-id simulate`` command) write them to the path the caller gives.
Every record carries its generator settings as the attribute ``generator``
(JSON) and the true parameters as ``params`` (JSON), so a synthetic record
documents its own truth.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import thesis
from ._settings import Settings
from .errors import UsageError
from .excitation import (
    fd_lowpass,
    iso8608_road,
    simulate_shaped,
    simulate_sine,
    w_bandpass,
    whole_cycle_count,
)
from .params import QuarterCarParams
from .records import Record

__all__ = [
    "ImportChain",
    "SensorSettings",
    "SimulatedFile",
    "apply_import_chain",
    "apply_sensors",
    "frequency_grid",
    "random_record",
    "road_record",
    "sweep_notes",
    "sweep_records",
    "write_random",
    "write_random_record",
    "write_road",
    "write_sweep",
]

#: Most dwells a frequency grid may hold (a guard against a mistyped step).
MAX_DWELLS = 10_000

G0 = 9.80665
_RECORD_CHANNELS = ("a_s", "a_u", "w", "w_dot", "F_t", "F_d", "F_c")
#: Position channels a record can carry besides (``positions=True``), m.
_POSITION_CHANNELS = ("x_s", "x_u")


@dataclass(frozen=True)
class SensorSettings(Settings):
    """Sensor effects applied to a simulated record (all off by default)."""

    noise: float = 0.0
    """White noise standard deviation as a fraction of each noisy channel's RMS."""
    noise_channels: tuple[str, ...] = ("a_s", "a_u")
    """Channels that get the white noise (the accelerometers by default)."""
    bias_a_s: float = 0.0
    """Constant accelerometer bias added to ``a_s``, m/s^2."""
    bias_a_u: float = 0.0
    """Constant accelerometer bias added to ``a_u``, m/s^2."""
    ft_ac_hz: float | None = None
    """AC coupling of the load cells: first-order high-pass corner on ``F_t``, Hz."""
    adc_bits: int | None = None
    """ADC resolution for the accelerometers, bits (``None``: no quantisation)."""
    adc_full_scale: float = 5 * G0
    """ADC full scale (+-), m/s^2 (default 5 g)."""
    encoder_m: float | None = None
    """Resolution of the position sensors (encoders) on ``w``, ``x_s``, ``x_u``, m
    (``None``: not quantised); the car is driven by the true ``w``."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.noise) and self.noise >= 0):
            raise UsageError(f"noise must be a fraction >= 0 of channel RMS, got {self.noise!r}")
        for name in ("bias_a_s", "bias_a_u"):
            if not np.isfinite(getattr(self, name)):
                raise UsageError(f"{name} must be finite (m/s^2), got {getattr(self, name)!r}")
        for c in self.noise_channels:
            if c not in _RECORD_CHANNELS + _POSITION_CHANNELS:
                raise UsageError(f"unknown noise channel {c!r}; known: "
                                 f"{', '.join(_RECORD_CHANNELS + _POSITION_CHANNELS)}")
        if self.ft_ac_hz is not None and not self.ft_ac_hz > 0:
            raise UsageError(f"F_t AC-coupling corner must be > 0 Hz, got {self.ft_ac_hz!r}")
        if self.adc_bits is not None and not (2 <= self.adc_bits <= 32):
            raise UsageError(f"ADC bits must lie in 2..32, got {self.adc_bits!r}")
        if not self.adc_full_scale > 0:
            raise UsageError(f"ADC full scale must be > 0 m/s^2, got {self.adc_full_scale!r}")
        if self.encoder_m is not None and not (np.isfinite(self.encoder_m) and self.encoder_m > 0):
            raise UsageError(f"encoder resolution must be > 0 m, got {self.encoder_m!r}")

    @property
    def active(self) -> bool:
        return bool(self.noise or self.bias_a_s or self.bias_a_u or self.ft_ac_hz or self.adc_bits
                    or self.encoder_m)


def apply_sensors(
    channels: dict[str, np.ndarray], sensors: SensorSettings, *, fs: float,
    rng: np.random.Generator,
) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
    """Apply sensor effects in the order AC coupling, bias, noise, quantisation (the
    accelerometers' ADC, the encoders' resolution).

    Parameters
    ----------
    channels : dict of str to ndarray
        Noise-free channels in SI units (``a_s``, ``a_u`` in m/s^2, ``F_t`` in
        N, ...); not modified.
    sensors : SensorSettings
        The effects (units in its field docs).
    fs : float
        Sample rate, Hz (for the AC-coupling filter).
    rng : numpy.random.Generator
        Source of the sensor noise.

    Returns
    -------
    channels : dict of str to ndarray
        New arrays, same SI units.
    channel_attrs : dict of str to dict
        Per-channel attributes to store (``{"F_t": {"ac_coupling_hz": Hz}}``
        when AC-coupled).

    Raises
    ------
    UsageError
        An AC-coupling corner at or above ``fs/2``.
    """
    from scipy import signal
    out = {k: np.array(v, dtype=float) for k, v in channels.items()}
    chattrs: dict[str, dict] = {}
    if sensors.ft_ac_hz:
        if not sensors.ft_ac_hz < fs / 2:
            raise UsageError(f"F_t AC-coupling corner {sensors.ft_ac_hz!r} Hz must lie below "
                             f"fs/2 = {fs / 2:g} Hz")
        sos = signal.butter(1, sensors.ft_ac_hz, btype="highpass", fs=fs, output="sos")
        out["F_t"] = signal.sosfilt(sos, out["F_t"])
        chattrs["F_t"] = {"ac_coupling_hz": float(sensors.ft_ac_hz)}
    out["a_s"] = out["a_s"] + sensors.bias_a_s
    out["a_u"] = out["a_u"] + sensors.bias_a_u
    if sensors.noise:
        for c in sensors.noise_channels:
            if c not in channels:
                raise UsageError(f"noise channel {c!r} is not simulated (positions need positions=True)")
            rms = float(np.sqrt(np.mean(channels[c] ** 2)))
            out[c] = out[c] + sensors.noise * rms * rng.standard_normal(out[c].size)
    if sensors.adc_bits:
        q = 2 * sensors.adc_full_scale / 2**sensors.adc_bits
        for c in ("a_s", "a_u"):
            out[c] = np.clip(np.round(out[c] / q) * q, -sensors.adc_full_scale,
                             sensors.adc_full_scale - q)
    if sensors.encoder_m:
        for c in ("w",) + _POSITION_CHANNELS:
            if c in out:
                out[c] = _encoder(out[c], sensors.encoder_m)
    return out, chattrs


def _encoder(x: np.ndarray, q: float) -> np.ndarray:
    """An encoder's reading of ``x`` (m): whole counts of ``q`` (m)."""
    return np.round(x / q) * q


def _check_timing(fs: float, duration_s: float | None = None, oversample: int = 1) -> None:
    """Sample rate, length and oversampling a generator can use (UsageError otherwise)."""
    if not (isinstance(fs, (int, float)) and np.isfinite(fs) and fs > 0):
        raise UsageError(f"sample rate must be positive and finite, got {fs!r} Hz")
    if duration_s is not None and not (np.isfinite(duration_s) and duration_s * fs >= 2):
        raise UsageError(f"duration must give at least 2 samples at {fs:g} Hz, got {duration_s!r} s")
    if not (isinstance(oversample, (int, np.integer)) and oversample >= 1):
        raise UsageError(f"oversample must be an integer >= 1, got {oversample!r}")


def _rngs(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    # separate streams so switching sensor noise on leaves the excitation unchanged
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise UsageError(f"seed must be an integer >= 0, got {seed!r}")
    ss = np.random.SeedSequence(seed)
    a, b = ss.spawn(2)
    return np.random.default_rng(a), np.random.default_rng(b)


def _make_record(sim, p, fs, sensors, rng_s, gen: dict, name="/", extra_attrs=None,
                 positions: bool = False, structure=None) -> Record:
    if structure is not None and not structure.is_linear:
        # the inputs as generated, the car's response from the extended simulator
        from .extended import simulate_extended

        ext = simulate_extended(p, structure, fs=fs, w=sim["w"], w_dot=sim["w_dot"],
                                F_d=sim["F_d"], F_c=sim["F_c"])
        sim = {**sim, **{k: v for k, v in ext.items() if k != "w"}}
        extra_attrs = {**(extra_attrs or {}), "model": json.dumps(structure.to_dict())}
    names = _RECORD_CHANNELS + (_POSITION_CHANNELS if positions else ())
    chans = {c: np.asarray(sim[c], dtype=float) for c in names}
    chans, chattrs = apply_sensors(chans, sensors, fs=fs, rng=rng_s)
    attrs = {"generator": json.dumps(gen), "params": json.dumps(p.to_dict()),
             "sensors": json.dumps(asdict(sensors))}
    attrs.update(extra_attrs or {})
    return Record(chans, float(fs), name=name, attrs=attrs, channel_attrs=chattrs)


@dataclass(frozen=True)
class ImportChain(Settings):
    """What ``qcar-id import`` would have done to a simulated record's channels.

    The operations of :func:`qcar_id.importers.build.import_record` on the whole record:
    a derived channel is its source low-passed at the derived channel's corner, then
    differentiated (the import's five-point stencil, order from the units); any other
    channel in :attr:`lowpass_hz` is low-passed (the import's zero-phase Butterworth).  The
    channels get the attributes the import writes (``lowpass_hz``, ``lowpass_order``,
    ``lowpass_method``, ``derived_from``, ``derivative_order``), so ``fit``, ``validate`` and
    ``evaluate`` read the chain back (:meth:`qcar_id.chain.MeasurementChain.from_record`).
    """

    lowpass_hz: tuple[tuple[str, float], ...] = ()
    """``(channel, corner)`` pairs, Hz: the import's low-pass of each channel."""
    derive: tuple[tuple[str, str], ...] = ()
    """``(channel, source)`` pairs: ``w_dot`` from ``w``, ``a_s`` from ``x_s``, ``a_u`` from
    ``x_u`` (a second derivative needs a low-pass)."""

    def __post_init__(self) -> None:
        lp = dict(self.lowpass_hz)
        for c, hz in lp.items():
            if c not in _CHAIN_CHANNELS:
                raise UsageError(f"lowpass {c}: not a simulated channel (known: "
                                 f"{', '.join(_CHAIN_CHANNELS)})")
            if not (isinstance(hz, (int, float)) and np.isfinite(hz) and hz > 0):
                raise UsageError(f"lowpass {c}: the corner must be > 0 Hz, got {hz!r}")
        for c, src in self.derive:
            if (c, src) not in _DERIVATIONS:
                raise UsageError(f"derive {c}={src}: the simulation can derive "
                                 + ", ".join(f"{a} from {b}" for a, b in _DERIVATIONS) + " only")
            if _DERIVATIONS[(c, src)] == 2 and c not in lp:
                raise UsageError(f"derive {c}={src}: a second derivative needs a low-pass of "
                                 f"{c} (it amplifies noise by f^2), as qcar-id import does")
        object.__setattr__(self, "lowpass_hz", tuple((c, float(h)) for c, h in self.lowpass_hz))
        object.__setattr__(self, "derive", tuple((c, s) for c, s in self.derive))

    @property
    def active(self) -> bool:
        return bool(self.lowpass_hz or self.derive)

    @property
    def positions(self) -> bool:
        """Whether the chain needs the positions ``x_s``, ``x_u`` recorded (a derivation from
        them or their low-pass)."""
        return any(c in _POSITION_CHANNELS for c in [s for _, s in self.derive]
                   + [c for c, _ in self.lowpass_hz])

    def merged(self, other: ImportChain) -> ImportChain:
        """This chain with ``other``'s entries in place of its own, channel by channel."""
        return ImportChain(tuple({**dict(self.lowpass_hz), **dict(other.lowpass_hz)}.items()),
                           tuple({**dict(self.derive), **dict(other.derive)}.items()))

    @classmethod
    def like(cls, record: Record) -> tuple[ImportChain, float | None, list[str]]:
        """The chain of a measured record, as its channel attributes declare it.

        Parameters
        ----------
        record : Record
            A record written by ``qcar-id import`` (attributes ``lowpass_hz``,
            ``lowpass_method``, ``lowpass_order``, ``derived_from``, ``derivative_order``,
            ``ac_coupling_hz``).

        Returns
        -------
        chain : ImportChain
        ft_ac_hz : float or None
            The AC coupling of its ``F_t`` (Hz): the simulation's load-cell sensor.
        notes : list of str
            What was not copied (the AC coupling of another channel).

        Raises
        ------
        RecordError
            A low-pass the record does not describe (not the import's), a derivation the
            simulation cannot repeat.
        """
        from .errors import RecordError
        from .importers.filters import LOWPASS_METHOD, LOWPASS_ORDER

        lp, der, notes, ac = [], [], [], None
        for c in record.channels:
            a = record.channel_attrs.get(c, {})
            if a.get("lowpass_hz") is not None:
                if (a.get("lowpass_method"), a.get("lowpass_order")) != (LOWPASS_METHOD,
                                                                         LOWPASS_ORDER):
                    raise RecordError(
                        f"{record.label}: channel {c} was low-pass filtered at "
                        f"{a['lowpass_hz']:g} Hz by a filter the record does not describe "
                        f"(lowpass_method {a.get('lowpass_method')!r}, lowpass_order "
                        f"{a.get('lowpass_order')!r}): the simulation cannot repeat it")
                lp.append((c, float(a["lowpass_hz"])))
            if "derived_from" in a:
                src, k = a["derived_from"], a.get("derivative_order")
                if _DERIVATIONS.get((c, src)) != k:
                    raise RecordError(
                        f"{record.label}: channel {c} was derived from {src!r} (derivative_order "
                        f"{k!r}); the simulation can derive "
                        + ", ".join(f"{x} from {y}" for x, y in _DERIVATIONS) + " only")
                der.append((c, src))
            if a.get("ac_coupling_hz") is not None:
                if c == "F_t":
                    ac = float(a["ac_coupling_hz"])
                else:
                    notes.append(f"{record.label}: {c} is AC-coupled at {a['ac_coupling_hz']:g} "
                                 "Hz; the simulation AC-couples F_t only: not copied")
        return cls(tuple(lp), tuple(der)), ac, notes

    def describe(self) -> str:
        """``"a_s = d^2/dt^2 x_s, low-pass 12 Hz; w_dot = d/dt w"``."""
        lp, der = dict(self.lowpass_hz), dict(self.derive)
        parts = []
        for c in dict.fromkeys([*der, *lp]):
            ops = []
            if c in der:
                k = _DERIVATIONS[(c, der[c])]
                ops.append(f"d{'^2' if k == 2 else ''}/dt{'^2' if k == 2 else ''} {der[c]}")
            if c in lp:
                ops.append(f"low-pass {lp[c]:g} Hz")
            parts.append(f"{c} = {', '.join(ops)}")
        return "; ".join(parts) or "none"


#: Channels :class:`ImportChain` may low-pass.
_CHAIN_CHANNELS = _RECORD_CHANNELS + _POSITION_CHANNELS
#: ``(channel, source)`` -> derivative order, the pairs the import derives (by units).
_DERIVATIONS = {("w_dot", "w"): 1, ("a_s", "x_s"): 2, ("a_u", "x_u"): 2}


def apply_import_chain(record: Record, chain: ImportChain) -> Record:
    """``record`` with its channels put through ``chain``, as ``qcar-id import`` would.

    Parameters
    ----------
    record : Record
        A simulated record (SI units), with ``x_s``, ``x_u`` when a derivation needs them;
        not modified.
    chain : ImportChain
        The operations.

    Returns
    -------
    Record
        New channels and the import's channel attributes (the others kept), and the record
        attribute ``import_chain`` (the chain as JSON).

    Raises
    ------
    RecordError
        A source channel the record lacks, a record too short to filter.
    """
    from .errors import InputError, RecordError
    from .importers.filters import LOWPASS_METHOD, LOWPASS_ORDER, derivative, lowpass

    if not chain.active:
        return record
    fs = record.sample_rate_hz
    lp, der = dict(chain.lowpass_hz), dict(chain.derive)
    chans = dict(record.channels)
    attrs = {c: dict(a) for c, a in record.channel_attrs.items()}
    for c in dict.fromkeys([*der, *lp]):
        src = der.get(c, c)
        if src not in record:
            raise RecordError(f"{record.label}: {c} is derived from {src}, which the record "
                              "does not hold (record the positions)")
        where = f"{record.label}: channel {c}: "
        try:
            x = record[src] if c not in lp else lowpass(record[src], lp[c], fs=fs, where=where)
            if c in der:
                x = derivative(x, _DERIVATIONS[(c, src)], fs=fs)
        except InputError as e:
            raise RecordError(str(e)) from None
        a = attrs.setdefault(c, {})
        if c in der:
            a.update(derived_from=src, derivative_order=_DERIVATIONS[(c, src)])
        if c in lp:
            a.update(lowpass_hz=lp[c], lowpass_order=LOWPASS_ORDER, lowpass_method=LOWPASS_METHOD)
        chans[c] = x
    rattrs = {**record.attrs, "import_chain": json.dumps(chain.to_dict())}
    from dataclasses import replace

    return replace(record, channels=chans, attrs=rattrs, channel_attrs=attrs)


@dataclass(frozen=True)
class RandomSettings(Settings):
    """Settings of the thesis's random excitation (sec. 4.4)."""

    duration_s: float = 60.0
    """Record length, s."""
    fs: float = 1000.0
    """Sample rate, Hz."""
    w_rms: float = 1e-3
    """RMS of the road input ``w``, m (0 for test 2: ``F_d`` only)."""
    band_hz: tuple[float, float] = thesis.ROAD_BAND_HZ
    """Pass band of the 6-pole band-pass Butterworth on ``w``, Hz."""
    fd_rms: float = 0.0
    """RMS of the disturbance force ``F_d``, N (0: none, as on the rig)."""
    fd_fc_hz: float = thesis.FD_CUTOFF_HZ
    """Cut-off of the 4-pole low-pass Butterworth on ``F_d``, Hz."""
    oversample: int = 10
    """White noise is held over ``1/(fs*oversample)`` s."""
    seed: int = 0
    """Seed of the excitation and sensor noise."""
    extra: dict = field(default_factory=dict)


def random_record(p: QuarterCarParams, settings: RandomSettings = RandomSettings(),
                  sensors: SensorSettings = SensorSettings(), *, positions: bool = False,
                  structure=None) -> Record:
    """A random-input record (thesis tests 1-3), simulated exactly from rest.

    Parameters
    ----------
    p : QuarterCarParams
        The car.
    settings : RandomSettings
        Excitation, length (s), sample rate (Hz) and seed (units in its field docs).
    sensors : SensorSettings
        Sensor effects (default: none).
    positions : bool
        Also record the positions ``x_s``, ``x_u`` (m, from the static
        equilibrium, up +), as encoders or LVDTs on a rig would.
    structure : ModelStructure, optional
        Extensions of the car (:mod:`qcar_id.structure`): the inputs are generated as for
        the linear car and the response comes from
        :func:`qcar_id.extended.simulate_extended` (RK4); stored as attribute ``model``.

    Returns
    -------
    Record
        Channels ``a_s a_u`` (m/s^2), ``w`` (m), ``w_dot`` (m/s), ``F_t``,
        ``F_d``, ``F_c`` (N) and with ``positions`` ``x_s x_u`` (m); ``F_t``
        is the dynamic tire force (no static part), ``w_dot`` the exact
        derivative of ``w``.

    Raises
    ------
    UsageError
        Settings that cannot be simulated (band above fs/2, no excitation...).

    Examples
    --------
    >>> from qcar_id.params import QuarterCarParams
    >>> rec = random_record(QuarterCarParams.preset("thesis"), RandomSettings(duration_s=2, seed=1))
    >>> rec.n, rec.sample_rate_hz
    (2000, 1000.0)
    """
    wf, ff, rng_x, rng_s, gen = _random_setup(settings)
    s = settings
    sim = simulate_shaped(p, fs=s.fs, duration_s=s.duration_s, w_filter=wf, fd_filter=ff,
                          oversample=s.oversample, rng=rng_x)
    return _make_record(sim, p, s.fs, sensors, rng_s, gen, positions=positions, structure=structure)


def _random_setup(s: RandomSettings):
    """The checked settings' shaping filters, the two random streams and the generator attribute."""
    _check_timing(s.fs, s.duration_s, s.oversample)
    if not s.band_hz[1] < s.fs / 2:
        raise UsageError(f"band upper edge {s.band_hz[1]!r} Hz must lie below fs/2 = {s.fs / 2:g} Hz")
    if not s.fd_fc_hz < s.fs / 2:
        raise UsageError(f"F_d cut-off {s.fd_fc_hz!r} Hz must lie below fs/2 = {s.fs / 2:g} Hz")
    if not (s.w_rms >= 0 and s.fd_rms >= 0) or (s.w_rms == 0 and s.fd_rms == 0):
        raise UsageError(f"need w RMS > 0 or F_d RMS > 0 (got {s.w_rms!r} m, {s.fd_rms!r} N)")
    dto = 1 / (s.fs * s.oversample)
    wf = w_bandpass(s.band_hz).gain_for_rms(s.w_rms, dto) if s.w_rms > 0 else None
    ff = fd_lowpass(s.fd_fc_hz).gain_for_rms(s.fd_rms, dto) if s.fd_rms > 0 else None
    rng_x, rng_s = _rngs(s.seed)
    gen = {"kind": "random", **{k: v for k, v in asdict(s).items() if k != "extra"}, **s.extra}
    return wf, ff, rng_x, rng_s, gen


def road_record(p: QuarterCarParams, *, road_class: str = "C", speed_m_s: float = 20.0,
                duration_s: float = 60.0, fs: float = 1000.0, oversample: int = 10,
                seed: int = 0, sensors: SensorSettings = SensorSettings(), structure=None,
                positions: bool = False) -> Record:
    """A record driven by an ISO 8608 road of class A-H at a speed, simulated exactly from rest.

    Parameters
    ----------
    p : QuarterCarParams
        The car.
    road_class : str
        ISO 8608 class ``A`` (smoothest) to ``H``.
    speed_m_s : float
        Vehicle speed, m/s (turns the spatial PSD into a temporal one).
    duration_s : float
        Record length, s.
    fs : float
        Sample rate, Hz.
    oversample : int
        White noise is held over ``1/(fs*oversample)`` s.
    seed : int
        Seed of the road and the sensor noise.
    sensors : SensorSettings
        Sensor effects (default: none).
    structure : ModelStructure, optional
        Extensions of the car, as in :func:`random_record`.
    positions : bool
        Also record ``x_s``, ``x_u`` (m), as in :func:`random_record`.

    Returns
    -------
    Record
        Channels as :func:`random_record` (SI units; ``F_d = F_c = 0``).

    Raises
    ------
    UsageError
        An unknown class, a speed <= 0, bad timing settings.
    """
    _check_timing(fs, duration_s, oversample)
    filt, g = iso8608_road(road_class, speed_m_s, fs=fs)
    dto = 1 / (fs * oversample)
    rng_x, rng_s = _rngs(seed)
    # unit-variance samples held over dto are white noise of one-sided PSD 2 dto, so
    # scaling by 1/sqrt(2 dto) gives unit one-sided PSD and the filter times g the road's
    sim = simulate_shaped(p, fs=fs, duration_s=duration_s, w_filter=filt, fd_filter=None,
                          oversample=oversample, rng=rng_x, noise_scale=(g / np.sqrt(2 * dto), 1.0))
    gen = {"kind": "road", "road_class": road_class.upper(), "speed_m_s": speed_m_s,
           "duration_s": duration_s, "fs": fs, "oversample": oversample, "seed": seed}
    return _make_record(sim, p, fs, sensors, rng_s, gen, structure=structure, positions=positions)


def sweep_records(p: QuarterCarParams, *, freqs_hz=thesis.SWEEP_FREQS_HZ, amplitude_m: float = thesis.SWEEP_AMPLITUDE_M,
                  fs: float = 1000.0, settle_s: float = 2.0, dwell_s: float = 3.0, seed: int = 0,
                  sensors: SensorSettings = SensorSettings(), structure=None,
                  positions: bool = False) -> list[Record]:
    """Sine dwells (default +-2 mm, 3 to 19 Hz in 1 Hz steps), one record each.

    Each dwell is simulated exactly from rest; the settling time (rounded up
    to whole cycles) is discarded and whole cycles spanning whole samples are
    kept (:func:`qcar_id.excitation.simulate_sine`).  A frequency for which
    no count up to twice the dwell spans whole samples keeps the nearest
    whole-sample length, and its attribute ``cycles`` is the true,
    non-integer count (:func:`sweep_notes` says so in words).

    Parameters
    ----------
    p : QuarterCarParams
        The car.
    freqs_hz : sequence of float
        Dwell frequencies, Hz, each in ``(0, fs/2)``.
    amplitude_m : float
        Amplitude of ``w``, m.
    fs : float
        Sample rate, Hz.
    settle_s : float
        Settling time simulated and discarded before each dwell, s.
    dwell_s : float
        Shortest kept dwell, s.
    seed : int
        Seed of the sensor noise.
    sensors : SensorSettings
        Sensor effects (default: none); they run through the settling time.
    structure : ModelStructure, optional
        Extensions of the car (:mod:`qcar_id.structure`): each dwell's inputs are
        generated as for the linear car, its response (settling included, from rest)
        by :func:`qcar_id.extended.simulate_extended` (RK4); stored as attribute
        ``model``.  ``None`` or no extensions: the exact linear simulation.
    positions : bool
        Also record ``x_s``, ``x_u`` (m), as in :func:`random_record`.

    Returns
    -------
    list of Record
        One per frequency, in the given order, named ``dwell_03Hz`` style
        (``dwell_2.5Hz`` for fractional frequencies), with attributes
        ``frequency_hz`` (Hz), ``cycles`` (kept cycles: an integer when they
        span whole samples, else the true count) and ``settle_s`` (the
        settling time used, s); channels as :func:`random_record`.

    Raises
    ------
    UsageError
        Bad settings, or two frequencies that give the same record name.
    """
    _check_timing(fs)
    if not (np.isfinite(settle_s) and settle_s >= 0):
        raise UsageError(f"settling time must be >= 0 s, got {settle_s!r}")
    if not (np.isfinite(dwell_s) and dwell_s > 0):
        raise UsageError(f"dwell length must be > 0 s, got {dwell_s!r}")
    freqs = [float(f) for f in freqs_hz]
    if not freqs:
        raise UsageError("need at least one dwell frequency")
    if not amplitude_m > 0:
        raise UsageError(f"dwell amplitude must be > 0 m, got {amplitude_m!r}")
    names = [f"dwell_{int(f):02d}Hz" if f == int(f) else f"dwell_{f:g}Hz"
             if np.isfinite(f) else f"dwell_{f}Hz" for f in freqs]
    seen: dict[str, float] = {}
    for f, name in zip(freqs, names, strict=True):
        if name in seen:
            raise UsageError(f"dwell frequencies {seen[name]!r} and {f!r} Hz both give the record "
                             f"name {name}; give frequencies that differ in the first 6 digits")
        seen[name] = f
    _, rng_s = _rngs(seed)
    out = []
    for f, name in zip(freqs, names, strict=True):
        # sensors (an AC-coupled load cell above all) run through the settling
        # time as on a rig; the settling is cut after they are applied
        sim = simulate_sine(p, fs=fs, frequency_hz=f, amplitude_m=amplitude_m,
                            settle_s=settle_s, dwell_s=dwell_s, keep_settling=True)
        gen = {"kind": "sweep", "frequency_hz": f, "amplitude_m": amplitude_m, "fs": fs,
               "settle_s": settle_s, "dwell_s": dwell_s, "seed": seed}
        rec = _make_record(sim, p, fs, sensors, rng_s, gen, name=name,
                           extra_attrs={"frequency_hz": f, "cycles": sim["cycles"],
                                        "settle_s": float(sim["settle_s_used"])},
                           structure=structure, positions=positions)
        out.append(rec.slice(int(sim["n_settle"])))
    return out


def sweep_notes(records) -> list[str]:
    """Plain-language notes on dwells that hold no whole number of cycles.

    Parameters
    ----------
    records : sequence of Record
        Dwell records from :func:`sweep_records` (attributes ``frequency_hz``,
        ``cycles``).

    Returns
    -------
    list of str
        One line per dwell whose ``cycles`` is not a whole number: the
        frequency (Hz), the samples and cycles it holds, and the shortest
        dwell (s) whose cycles would span whole samples.
    """
    notes = []
    for r in records:
        c, f = r.attrs.get("cycles"), r.frequency_hz
        if c is None or f is None or abs(float(c) - round(float(c))) < 1e-9:
            continue
        fs = r.sample_rate_hz
        k = whole_cycle_count(f, fs=fs)
        hint = ("" if k is None else
                f"; whole cycles of {f:g} Hz span whole samples only in multiples of {k} "
                f"cycles ({k / f:g} s): pass --dwell {k / f:g} (or a multiple) for them")
        notes.append(f"{r.name}: no whole number of cycles of {f:g} Hz up to twice the dwell "
                     f"spans whole samples at {fs:g} Hz; kept {r.n} samples = {float(c):.6g} "
                     f"cycles (attribute cycles){hint}")
    return notes


def frequency_grid(start, stop, step, *, max_count: int = MAX_DWELLS) -> list[float]:
    """Dwell frequencies ``start, start + step, ... <= stop``, exact in decimal.

    The arithmetic is decimal (:class:`decimal.Decimal` of each value's text),
    so ``3:4:0.1`` gives ``3.3`` and not ``np.arange``'s ``3.3000000000000003``.

    Parameters
    ----------
    start, stop, step : str or float
        Hz; ``step > 0``, ``stop >= start``; ``stop`` is included when on the grid.
    max_count : int
        Most frequencies allowed.

    Returns
    -------
    list of float
        Frequencies, Hz (each the float nearest its decimal value).

    Raises
    ------
    UsageError
        A value that is not a finite number, ``step <= 0``, ``stop < start``,
        or more than ``max_count`` frequencies.
    """
    from decimal import Decimal, InvalidOperation

    spec = ":".join(str(x).strip() for x in (start, stop, step))
    what = f"frequency grid START:STOP:STEP = {spec} Hz"
    try:
        a, b, c = (Decimal(str(x).strip()) for x in (start, stop, step))
    except InvalidOperation:
        raise UsageError(f"{what}: each part must be a number") from None
    if not (a.is_finite() and b.is_finite() and c.is_finite()):
        raise UsageError(f"{what}: START, STOP and STEP must be finite numbers")
    if not c > 0:
        raise UsageError(f"{what}: STEP must be > 0 Hz")
    if b < a:
        raise UsageError(f"{what}: STOP lies below START")
    count = int((b - a) // c) + 1
    if count > max_count:
        raise UsageError(f"{what}: {count} dwells, more than the limit of {max_count}")
    return [float(a + k * c) for k in range(count)]


# --- long records: simulated and written chunk by chunk -----------------------------------
#
# ``simulate random`` for long records: simulated and written chunk by chunk.
#
# The record file's datasets are created with their final shape (chunked,
# gzip, as :func:`qcar_id.records.write_records` writes them) and filled chunk
# by chunk while the exact simulation carries its state
# (:func:`qcar_id.excitation.shaped_chunks`); the sensor effects follow in the
# order of :func:`qcar_id.simulate.apply_sensors`: AC coupling (``sosfilt``
# with its state carried) and bias in the first pass, then the noise of each
# noisy channel (its level needs the whole channel's RMS, so it is a second
# pass over the file, drawing from the sensor stream in the one-shot order),
# then the ADC quantisation.  The file is written atomically (temporary file,
# then rename), and equals the one-shot :func:`~qcar_id.simulate.random_record`
# to rounding (the RMS summed chunk by chunk).  Memory: a few chunks, not the record.

#: Bytes a simulated record takes per sample and channel: float64 with gzip level 4 and
#: shuffle, as written (measured 0.60-0.63 of the 8 raw bytes on 60 s and 1100 s records).
BYTES_PER_SAMPLE = 8 * 0.65


def record_bytes(n_samples: float, *, positions: bool = False) -> float:
    """The size of a simulated record of ``n_samples`` samples on disk, bytes (an estimate:
    :data:`BYTES_PER_SAMPLE` per channel and sample)."""
    n_ch = len(_RECORD_CHANNELS) + (len(_POSITION_CHANNELS) if positions else 0)
    return float(n_samples) * n_ch * BYTES_PER_SAMPLE


#: ``qcar-id simulate random`` writes records longer than this (samples) chunk by chunk.
LONG_SAMPLES = 1 << 20
#: Samples simulated and written at once.
CHUNK = 1 << 18


def write_random_record(path: str | Path, p: QuarterCarParams,
                        settings: RandomSettings = RandomSettings(),
                        sensors: SensorSettings = SensorSettings(), *, positions: bool = False,
                        force: bool = False, root_attrs: dict[str, Any] | None = None,
                        chunk: int = CHUNK) -> int:
    """Simulate :func:`~qcar_id.simulate.random_record` and write it to ``path`` in chunks.

    Parameters
    ----------
    path : str or Path
        Output HDF5 file (a root record); never replaced unless ``force``.
    p : QuarterCarParams
        The (linear) car, SI.
    settings, sensors
        As :func:`~qcar_id.simulate.random_record`.
    positions : bool
        Also record ``x_s``, ``x_u`` (m).
    force : bool
        Replace an existing file.
    root_attrs : dict, optional
        Extra root attributes (``command``...).
    chunk : int
        Samples per chunk.

    Returns
    -------
    int
        Samples written.
    """
    import h5py
    from scipy import signal

    from . import __version__
    from ._io import atomic_path, check_interrupt
    from .excitation import shaped_chunks
    from .records import CHANNEL_UNITS, SCHEMA

    wf, ff, rng_x, rng_s, gen = _random_setup(settings)
    fs = float(settings.fs)
    names = _RECORD_CHANNELS + (_POSITION_CHANNELS if positions else ())
    noisy = tuple(sensors.noise_channels) if sensors.noise else ()
    for c in noisy:
        if c not in names:
            raise UsageError(f"noise channel {c!r} is not simulated (positions need positions=True)")
    sos = None
    if sensors.ft_ac_hz:
        if not sensors.ft_ac_hz < fs / 2:
            raise UsageError(f"F_t AC-coupling corner {sensors.ft_ac_hz!r} Hz must lie below "
                             f"fs/2 = {fs / 2:g} Hz")
        sos = signal.butter(1, sensors.ft_ac_hz, btype="highpass", fs=fs, output="sos")
    n = int(round(settings.duration_s * fs))
    attrs = {"generator": json.dumps(gen), "params": json.dumps(p.to_dict()),
             "sensors": json.dumps(asdict(sensors))}
    with atomic_path(path, force=force) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["schema"] = SCHEMA
        f.attrs["qcar_id_version"] = __version__
        for k, v in (root_attrs or {}).items():
            f.attrs[k] = v if isinstance(v, (str, int, float)) else json.dumps(v)
        f.attrs["sample_rate_hz"] = fs
        for k, v in attrs.items():
            f.attrs[k] = v
        ds = {}
        for c in names:
            ds[c] = f.create_dataset(c, shape=(n,), dtype="f8", chunks=(min(n, 1 << 15),),
                                     compression="gzip", compression_opts=4, shuffle=True)
            ds[c].attrs["units"] = CHANNEL_UNITS[c]
        if sos is not None:
            ds["F_t"].attrs["ac_coupling_hz"] = float(sensors.ft_ac_hz)
        sumsq = dict.fromkeys(noisy, 0.0)
        zi = np.zeros((sos.shape[0], 2)) if sos is not None else None
        bias = {"a_s": sensors.bias_a_s, "a_u": sensors.bias_a_u}
        for a, out in shaped_chunks(p, fs=fs, duration_s=settings.duration_s, w_filter=wf,
                                    fd_filter=ff, oversample=settings.oversample, rng=rng_x,
                                    chunk=chunk):
            check_interrupt()  # a chunk at a time: a swallowed Ctrl-C stops the record here
            for c in names:
                x = np.array(out[c], dtype=float)
                if c in sumsq:
                    sumsq[c] += float(np.sum(x**2))  # the clean channel's, as apply_sensors
                if c == "F_t" and sos is not None:
                    x, zi = signal.sosfilt(sos, x, zi=zi)
                if c in bias:
                    x = x + bias[c]
                _finite(x, c, a)
                ds[c][a:a + x.size] = x
        step = ds[names[0]].chunks[0] * max(1, chunk // ds[names[0]].chunks[0])
        for c in noisy:  # one channel after the other: the one-shot order of the draws
            scale = sensors.noise * float(np.sqrt(sumsq[c] / n))
            for a in range(0, n, step):
                x = ds[c][a:a + step]
                ds[c][a:a + x.size] = x + scale * rng_s.standard_normal(x.size)
        if sensors.adc_bits:
            q = 2 * sensors.adc_full_scale / 2**sensors.adc_bits
            for c in ("a_s", "a_u"):
                for a in range(0, n, step):
                    x = ds[c][a:a + step]
                    ds[c][a:a + x.size] = np.clip(np.round(x / q) * q, -sensors.adc_full_scale,
                                                  sensors.adc_full_scale - q)
        if sensors.encoder_m:
            for c in ("w",) + _POSITION_CHANNELS:
                if c in ds:
                    for a in range(0, n, step):
                        x = ds[c][a:a + step]
                        ds[c][a:a + x.size] = _encoder(x, sensors.encoder_m)
    return n


def _finite(x: np.ndarray, c: str, a: int) -> None:
    """Never write a file that read_record would reject."""
    if not np.all(np.isfinite(x)):
        i = int(np.argmax(~np.isfinite(x)))
        raise UsageError(f"channel {c}: non-finite value {float(x[i])!r} at index {a + i}")


# --- the records of ``qcar-id simulate``, written to the caller's path --------------------

#: Above this size (bytes) a simulation says how large its output will be (``on_note``).
BIG_OUTPUT = 2e9


@dataclass(frozen=True)
class SimulatedFile:
    """What :func:`write_random`, :func:`write_road` and :func:`write_sweep` wrote.

    Attributes
    ----------
    path : str
        The HDF5 file written.
    records : int
        Records in it (one per dwell of a sweep).
    samples : int
        Samples of all records together (per channel).
    notes : tuple of str
        Plain-language notes on what was written (the import chain applied, dwells of no
        whole number of cycles), for the caller to show.
    """

    path: str
    records: int
    samples: int
    notes: tuple[str, ...] = ()

    def report(self) -> str:
        """``wrote PATH: N record(s), M samples`` (one line)."""
        return f"wrote {self.path}: {self.records} record(s), {self.samples} samples"


def _room_for(path: str | Path, n_samples: float, on_note) -> None:
    """Refuse a record that would not fit on the disk, before simulating; a note of its
    size above :data:`BIG_OUTPUT`."""
    from ._io import check_free_space, size_text

    size = record_bytes(n_samples)
    free = check_free_space(path, size)
    if size > BIG_OUTPUT and on_note is not None:
        on_note(f"{path} will take about {size_text(size)} ({n_samples:.3g} samples; "
                f"{size_text(free)} free)")


def _write_simulated(path: str | Path, recs: Record | list[Record], chain: ImportChain,
                     force: bool, root_attrs: dict[str, Any] | None, notes=()) -> SimulatedFile:
    """``recs`` put through ``chain`` and written to ``path`` (a list: one group each, a
    record: the root)."""
    from .records import write_records

    many = isinstance(recs, list)
    recs = [apply_import_chain(r, chain) for r in (recs if many else [recs])]
    write_records(path, recs if many else recs[0], force=force, root_attrs=root_attrs)
    if chain.active:
        notes = (f"channels as qcar-id import would write them: {chain.describe()}", *notes)
    return SimulatedFile(str(path), len(recs), sum(r.n for r in recs), tuple(notes))


def write_random(path: str | Path, p: QuarterCarParams,
                 settings: RandomSettings = RandomSettings(),
                 sensors: SensorSettings = SensorSettings(), *, structure=None,
                 chain: ImportChain = ImportChain(), positions: bool = False,
                 force: bool = False, root_attrs: dict[str, Any] | None = None,
                 on_note=None) -> SimulatedFile:
    """Simulate :func:`random_record` and write it to ``path`` (``qcar-id simulate random``).

    A record larger than the free space on ``path``'s disk is refused before simulating.
    A linear car's record longer than :data:`LONG_SAMPLES` samples without an import chain
    is simulated and written chunk by chunk (:func:`write_random_record`: memory bounded,
    the same record); otherwise it is simulated at once, put through ``chain`` and written
    with :func:`~qcar_id.records.write_records`.

    Parameters
    ----------
    path : str or Path
        Output HDF5 file (a root record); never replaced unless ``force``.
    p : QuarterCarParams
        The car, SI.
    settings, sensors
        As :func:`random_record`.
    structure : ModelStructure, optional
        The model structure of ``p`` (default: the linear quarter car).
    chain : ImportChain
        What ``qcar-id import`` would have done to the channels (default: nothing).
    positions : bool
        Also record ``x_s``, ``x_u`` (m).
    force : bool
        Replace an existing file.
    root_attrs : dict, optional
        Extra root attributes (``command``...).
    on_note : callable, optional
        Called, before simulating, with a note of the output's size when it is above
        :data:`BIG_OUTPUT` bytes.

    Returns
    -------
    SimulatedFile

    Raises
    ------
    OutputError
        The record would not fit on the disk (exit 2).
    """
    n = settings.duration_s * settings.fs
    _room_for(path, n, on_note)
    linear = structure is None or structure.is_linear
    if linear and n > LONG_SAMPLES and not chain.active:
        # the import's zero-phase filters need the whole record: chunks only without them
        n = write_random_record(path, p, settings, sensors, force=force, positions=positions,
                                root_attrs=root_attrs)
        return SimulatedFile(str(path), 1, n)
    rec = random_record(p, settings, sensors, structure=structure, positions=positions)
    return _write_simulated(path, rec, chain, force, root_attrs)


def write_road(path: str | Path, p: QuarterCarParams, *, road_class: str = "C",
               speed_m_s: float = 20.0, duration_s: float = 60.0, fs: float = 1000.0,
               oversample: int = 10, seed: int = 0, sensors: SensorSettings = SensorSettings(),
               structure=None, chain: ImportChain = ImportChain(), positions: bool = False,
               force: bool = False, root_attrs: dict[str, Any] | None = None,
               on_note=None) -> SimulatedFile:
    """Simulate :func:`road_record` and write it to ``path`` (``qcar-id simulate road``).

    A record larger than the free space on ``path``'s disk is refused before simulating.

    Parameters
    ----------
    path : str or Path
        Output HDF5 file (a root record); never replaced unless ``force``.
    p : QuarterCarParams
        The car, SI.
    road_class, speed_m_s, duration_s, fs, oversample, seed, sensors, structure
        As :func:`road_record` (m/s, s, Hz).
    chain : ImportChain
        What ``qcar-id import`` would have done to the channels (default: nothing).
    positions : bool
        Also record ``x_s``, ``x_u`` (m).
    force : bool
        Replace an existing file.
    root_attrs : dict, optional
        Extra root attributes (``command``...).
    on_note : callable, optional
        Called, before simulating, with a note of the output's size when it is above
        :data:`BIG_OUTPUT` bytes.

    Returns
    -------
    SimulatedFile

    Raises
    ------
    OutputError
        The record would not fit on the disk (exit 2).
    """
    _room_for(path, duration_s * fs, on_note)
    rec = road_record(p, road_class=road_class, speed_m_s=speed_m_s, duration_s=duration_s,
                      fs=fs, oversample=oversample, seed=seed, sensors=sensors,
                      structure=structure, positions=positions)
    return _write_simulated(path, rec, chain, force, root_attrs)


def write_sweep(path: str | Path, p: QuarterCarParams, *, freqs_hz=thesis.SWEEP_FREQS_HZ,
                amplitude_m: float = thesis.SWEEP_AMPLITUDE_M, fs: float = 1000.0,
                settle_s: float = 2.0, dwell_s: float = 3.0, seed: int = 0,
                sensors: SensorSettings = SensorSettings(), structure=None,
                chain: ImportChain = ImportChain(), positions: bool = False,
                force: bool = False, root_attrs: dict[str, Any] | None = None) -> SimulatedFile:
    """Simulate :func:`sweep_records` and write them to ``path``, one group per dwell
    (``qcar-id simulate sweep``).

    Parameters
    ----------
    path : str or Path
        Output HDF5 file; never replaced unless ``force``.
    p : QuarterCarParams
        The car, SI.
    freqs_hz, amplitude_m, fs, settle_s, dwell_s, seed, sensors, structure
        As :func:`sweep_records` (Hz, m, Hz, s, s).
    chain : ImportChain
        What ``qcar-id import`` would have done to the channels (default: nothing).
    positions : bool
        Also record ``x_s``, ``x_u`` (m).
    force : bool
        Replace an existing file.
    root_attrs : dict, optional
        Extra root attributes (``command``...).

    Returns
    -------
    SimulatedFile
        Its notes hold :func:`sweep_notes` of the dwells.
    """
    recs = sweep_records(p, freqs_hz=freqs_hz, amplitude_m=amplitude_m, fs=fs,
                         settle_s=settle_s, dwell_s=dwell_s, seed=seed, sensors=sensors,
                         structure=structure, positions=positions)
    return _write_simulated(path, recs, chain, force, root_attrs, sweep_notes(recs))
