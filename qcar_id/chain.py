"""The measurement chain: what a record's channels went through between the car and the file.

A channel written by ``qcar-id import`` says in its attributes what was done to it:
``lowpass_hz`` (with ``lowpass_method``, ``lowpass_order``: the import's zero-phase
Butterworth, :func:`qcar_id.importers.filters.lowpass`), ``derived_from`` with
``derivative_order`` (the import's five-point derivative of another channel,
:func:`qcar_id.importers.filters.derivative`, after the low-pass).  A fitted delay of an
output channel (``delay=a_s``) is the last operation.  :class:`MeasurementChain` reads that
once per record and applies it to model outputs and to their sensitivities, with the
import's own functions, so every consumer (the fits, ``validate``, ``--compare-models``)
compares the model with a channel through one definition of each operation.

An AC-coupled sensor (``ac_coupling_hz``, the corner of its analog first-order high-pass
``s / (s + 2 pi f_c)``; on a derived channel, that of the channel it was derived from)
comes first: in the time domain by the bilinear transform prewarped at the corner
(``scipy.signal.butter(1, f_c, "highpass")``, run by ``lfilter`` at rest at the first
sample), the discretisation the linear fit's matrices use for an AC-coupled ``F_t``; the
coupling's own state at the start, a decaying ``(-a_1)^k``, is a column the consumers fit
with the car's initial state (:meth:`MeasurementChain.ac_transients`).  The
linear fit keeps that ``F_t`` coupling in its matrices (its initial state fitted with the
car's): the chain then says so (``ac_in_model``) and does not apply it again.  The import's
``scale`` of a derived channel (``y = scale * d^k/dt^k lowpass(x)``) follows the derivative.

A channel the import resampled below its source's rate went through a zero-phase
Butterworth at ``0.4 x`` the new rate at the *source's* rate (``provenance.channels[c].
anti_alias_hz``).  The chain repeats it as the same Butterworth at the record's rate (the
model's outputs exist at that rate only): an approximation, exact below about a quarter of
the rate and off near the corner (measured in docs/model.md); when every input went through
the same low-pass, the model output from them carries it and the chain adds nothing.

Order per channel: model output ``source`` -> AC coupling -> anti-alias -> low-pass ->
derivative -> scale -> delay.  Offsets (``detrend``) are not part of the chain; the fits add them after
it.  Every operation is linear, so a sensitivity column goes through the very same function
as the output.

Delay: ``y(t_k - tau)`` from the samples ``y[k - o]`` by one Lagrange polynomial on the
fixed nodes ``o = -2, ..., S + 2`` (``S = delay_samples``), evaluated at ``q = tau / dt``,
samples before the start held at the first and after the end at the last (the Farrow form
of a Lagrange fractional-delay filter).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError, RecordError, UsageError

__all__ = ["BLOCK_ELEMENTS", "ChannelChain", "MeasurementChain", "LINEAR_SOURCES", "SOURCES",
           "column_blocks", "declared_lowpass", "delay_nodes", "lagrange_weights"]

#: Model channels a derived channel may come from (the extended car's outputs).
SOURCES = ("a_s", "a_u", "x_s", "x_u", "v_s", "v_u", "F_t")
#: The outputs of the linear car's time-domain fit.
LINEAR_SOURCES = ("a_s", "a_u", "x_s", "x_u", "F_t")
_INPUTS = ("w", "F_d", "F_c", "w_dot")


def delay_nodes(S: int) -> tuple[int, ...]:
    """Nodes (sample offsets into the past) of the delay bracket ``0 .. S`` samples."""
    return tuple(range(-2, S + 3))


def lagrange_weights(q, nodes):
    """Weights ``l_j(q)`` of ``y(k - q) = sum_j l_j(q) y[k - nodes[j]]`` (numbers or CasADi)."""
    out = []
    for j, oj in enumerate(nodes):
        wj = 1.0
        for m, om in enumerate(nodes):
            if m != j:
                wj = wj * (q - om) / float(oj - om)
        out.append(wj)
    return out


def _lagrange_slopes(q: float, nodes) -> list[float]:
    """``d l_j / d q`` of :func:`lagrange_weights` (per sample)."""
    out = []
    for j, oj in enumerate(nodes):
        s = 0.0
        for n, on in enumerate(nodes):
            if n == j:
                continue
            t = 1.0 / (oj - on)
            for m, om in enumerate(nodes):
                if m not in (j, n):
                    t *= (q - om) / float(oj - om)
            s += t
        out.append(s)
    return out


#: Samples x columns the chain puts through its operations at once (:meth:`MeasurementChain.apply`):
#: the low-pass and the derivative make a few copies of what they are given, so the
#: sensitivities of a long record go through in blocks of columns (32 MB each).
BLOCK_ELEMENTS = 1 << 22


def column_blocks(n: int, m: int, block: int | None = None) -> list[slice]:
    """Slices of ``m`` columns in blocks of ``block`` (default ``BLOCK_ELEMENTS // n``, at
    least 1) for ``n`` samples."""
    b = max(1, int(block) if block else BLOCK_ELEMENTS // max(n, 1))
    return [slice(a, min(a + b, m)) for a in range(0, m, b)]


def _shifted(X: np.ndarray, o: int) -> np.ndarray:
    """``X[k - o]`` along axis 0, held at the ends."""
    if o == 0:
        return X
    idx = np.clip(np.arange(X.shape[0]) - o, 0, X.shape[0] - 1)
    return X[idx]


def _aa_of(chan_prov: dict, c: str) -> float | None:
    """The anti-alias corner the import's resampling put on channel ``c``, Hz, or None."""
    pc = chan_prov.get(c, {})
    hz = pc.get("anti_alias_hz") if isinstance(pc, dict) else None
    return None if not hz else float(hz)


def _settling(ch: ChannelChain, fs: float) -> int:
    """Samples the import's anti-alias low-pass of ``ch`` takes to settle: the one operation
    the import runs before it crops (``--start``/``--stop``), on the source's grid; the
    import's low-pass and derivative run on the cropped record, as the chain's do."""
    from .importers.filters import settling_samples

    return 0 if ch.anti_alias_hz is None else settling_samples(ch.anti_alias_hz, fs=fs)


def _edges(chans, time_prov, fs: float) -> tuple[int, int]:
    """:attr:`MeasurementChain.edge_samples` from the import's ``provenance.time.crop_samples``."""
    crop = time_prov.get("crop_samples") if isinstance(time_prov, dict) else None
    if not crop or not any(crop):
        return (0, 0)
    n = max((_settling(ch, fs) for ch in chans), default=0)
    return (n if crop[0] else 0, n if crop[1] else 0)


def declared_lowpass(label: str, channel: str, attrs: dict, who: str) -> float | None:
    """The corner (Hz) of the import's low-pass that channel attributes ``attrs`` declare, or
    None; a low-pass the record does not describe (``lowpass_method``/``lowpass_order`` not
    those of :func:`qcar_id.importers.filters.lowpass`) is a :class:`RecordError` naming the
    record ``label``, the channel and the values, ``who`` (``"the evaluation cannot put the
    estimate"``) saying what cannot follow it."""
    from .importers.filters import LOWPASS_METHOD, LOWPASS_ORDER

    hz = attrs.get("lowpass_hz")
    if hz is None:
        return None
    method, order = attrs.get("lowpass_method"), attrs.get("lowpass_order")
    if method != LOWPASS_METHOD or order != LOWPASS_ORDER:
        raise RecordError(
            f"{label}: channel {channel} was low-pass filtered at {hz:g} Hz by a filter the record "
            f"does not describe (lowpass_method {method!r}, lowpass_order {order!r}; "
            f"qcar-id import writes {LOWPASS_METHOD!r}, order {LOWPASS_ORDER}): {who} "
            "through the same filter; re-import it without lowpass_hz")
    return float(hz)


def _provenance(rec) -> dict:
    raw = rec.attrs.get("provenance")
    if isinstance(raw, str):
        try:
            raw = json.loads(raw)
        except ValueError:
            return {}
    return raw if isinstance(raw, dict) else {}


@dataclass(frozen=True)
class ChannelChain:
    """The operations one record channel went through, applied to a model output."""

    channel: str
    """The record's channel, e.g. ``"a_s"``."""
    source: str
    """The model output it is computed from (``"x_s"`` for an ``a_s`` derived from ``x_s``)."""
    lowpass_hz: float | None = None
    """Corner of the import's zero-phase Butterworth, Hz, or None."""
    derivative_order: int = 0
    """0, 1 or 2: the import's five-point derivative, applied after the low-pass (per s^k)."""
    delay: str | None = None
    """The structure's delay parameter of this channel (``"tau_a_s"``, s), or None."""
    ac_coupling_hz: float | None = None
    """Corner of the sensor's AC coupling (an analog first-order high-pass ``s / (s + 2 pi
    f_c)``), Hz, or None; the first operation, before the import's."""
    ac_in_model: bool = False
    """The model's own matrices carry the AC coupling (the linear fit's ``F_t``): the chain
    says so and does not apply it again."""
    anti_alias_hz: float | None = None
    """Corner of the import's anti-alias low-pass when it resampled this channel (or the
    channel it was derived from), Hz, or None: applied as the import's Butterworth at the
    record's rate, an approximation of the one the import ran at the source's rate."""
    scale: float = 1.0
    """The import's ``scale`` of a derived channel (dimensionless), the last import operation
    (``y = scale * d^k/dt^k lowpass(x)``); a measured channel's ``scale`` is a calibration
    of the sensor, not an operation on the car's output, so it stays 1 there."""

    @property
    def applies_ac(self) -> bool:
        """The chain itself applies the AC coupling (not the model's matrices)."""
        return self.ac_coupling_hz is not None and not self.ac_in_model

    @property
    def is_identity_but_ac(self) -> bool:
        """Nothing but (possibly) an AC coupling the chain applies."""
        return (self.source == self.channel and self.lowpass_hz is None
                and not self.derivative_order and self.delay is None
                and self.scale == 1.0 and self.anti_alias_hz is None)

    @property
    def is_identity(self) -> bool:
        return (self.source == self.channel and self.lowpass_hz is None
                and not self.derivative_order and self.delay is None
                and not self.applies_ac and self.scale == 1.0 and self.anti_alias_hz is None)

    def describe(self) -> str:
        """``"d^2/dt^2 x_s, low-pass 12 Hz"``: the operations, in words."""
        parts = []
        if self.ac_coupling_hz is not None:
            parts.append(f"AC coupling {self.ac_coupling_hz:g} Hz"
                         + (" (in the model)" if self.ac_in_model else ""))
        if self.anti_alias_hz is not None:
            parts.append(f"anti-alias {self.anti_alias_hz:g} Hz")
        if self.derivative_order:
            k = self.derivative_order
            parts.append(f"d{'^2' if k == 2 else ''}/dt{'^2' if k == 2 else ''} {self.source}")
        elif self.source != self.channel:
            parts.append(self.source)
        if self.lowpass_hz is not None:
            parts.append(f"low-pass {self.lowpass_hz:g} Hz")
        if self.scale != 1.0:
            parts.append(f"scale {self.scale:g}")
        if self.delay is not None:
            parts.append(f"delay {self.delay}")
        return ", ".join(parts) or "as output"


@dataclass(frozen=True)
class MeasurementChain:
    """Per fitted channel of one record, the operations between the model output and it."""

    fs: float
    """Sample rate, Hz."""
    channels: tuple[ChannelChain, ...]
    """One per fitted channel, in the fit's channel order."""
    delay_samples: int = 0
    """Lagrange bracket ``S`` of delayed outputs (nodes ``-2 .. S + 2``), 0 if none."""
    notes: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    label: str = ""
    """The record's label (in messages)."""
    rederived_inputs: tuple[str, ...] = ()
    """Inputs the extended fit derives again from the measured ``w`` (a filtered ``w_dot``)."""
    edge_samples: tuple[int, int] = (0, 0)
    """Samples at the start and at the end where the record differs from the chain applied
    to the cropped record: the import's resampling low-pass ran before ``--start``/
    ``--stop`` cropped, the chain's on the cropped record (its settling length at a cropped
    end, :func:`qcar_id.importers.filters.settling_samples`; 0 at an end not cropped; the
    import's own low-pass and derivative run after the crop, as the chain's)."""
    _sos: dict = field(default_factory=dict, repr=False, compare=False)

    # -- building ---------------------------------------------------------------------
    @classmethod
    def identity(cls, channels, fs: float, label: str = "") -> MeasurementChain:
        """Every channel the model output itself."""
        return cls(float(fs), tuple(ChannelChain(c, c) for c in channels), label=label)

    @classmethod
    def from_record(cls, rec, channels, *, delays=(), delay_samples: int = 0, label=None,
                    linear: bool = False) -> MeasurementChain:
        """The chain of ``channels`` of ``rec`` from its attributes.

        Parameters
        ----------
        rec : Record
            Reads ``channel_attrs`` (``lowpass_hz``, ``lowpass_method``, ``lowpass_order``,
            ``derived_from``, ``derivative_order``, ``ac_coupling_hz``) and ``provenance``
            (``anti_alias_hz``, a derived channel's ``scale``).
        channels : sequence of str
            The fitted channels.
        delays : sequence of str
            Delayed channels (``"a_s"`` or ``"tau_a_s"``); inputs among them are not the
            chain's (the simulator reads delayed inputs).
        delay_samples : int
            Lagrange bracket of the delays, samples.
        label : str, optional
            The record's name in messages (default ``rec.label``).
        linear : bool
            The rules of a linear model: its inputs may be filtered (an output filtered at
            the corner of every input is then compared as simulated: the filter is already
            in the model's output); otherwise (the extended car) a filtered input is
            refused and a filtered ``w_dot`` derived from ``w`` is derived again.

        Raises
        ------
        RecordError
            An unknown ``lowpass_method``/``lowpass_order``, a derivative of a channel the
            model lacks or of an order other than 1 and 2, a filtered or AC-coupled input (not
            ``linear``), an ``ac_coupling_hz`` outside 0 .. Nyquist.
        """

        fs = float(rec.sample_rate_hz)
        lab = rec.label if label is None else label
        chan_prov = _provenance(rec).get("channels", {})
        if not isinstance(chan_prov, dict):
            chan_prov = {}
        notes: list[str] = []
        warnings: list[str] = []
        rederived: list[str] = []
        who = "the linear fit" if linear else "the nonlinear fit"
        dset = {d[4:] if d.startswith("tau_") else d for d in delays}

        def lowpass_of(c, a):
            return declared_lowpass(lab, c, a, f"{who} cannot put the model output")

        def ac_of(c, a):
            hz = a.get("ac_coupling_hz")
            try:
                hz = float(hz)
            except (TypeError, ValueError):
                hz = float("nan")
            if not 0 < hz < fs / 2:
                raise RecordError(
                    f"{lab}: channel {c} has ac_coupling_hz {a.get('ac_coupling_hz')!r}; {who} "
                    f"can put the model output through an AC coupling with a corner between 0 "
                    f"and the Nyquist frequency {fs / 2:g} Hz only")
            return hz

        # inputs
        in_hz: dict[str, float | None] = {}
        for c in _INPUTS:
            a = rec.channel_attrs.get(c, {}) if c in rec else {}
            if a.get("ac_coupling_hz") is not None:
                ac_hz = ac_of(c, a)
                if not linear:
                    raise RecordError(
                        f"{lab}: input {c} is AC-coupled (ac_coupling_hz {ac_hz:g} Hz); a "
                        "nonlinear model must be simulated from the measured inputs: re-import "
                        f"{c} from a DC-coupled sensor or leave ac_coupling_hz out")
                warnings.append(f"{lab}: input {c} is AC-coupled (ac_coupling_hz {ac_hz:g} Hz); "
                                "the linear model is driven by the high-passed input")
            if linear:
                if c in rec:
                    in_hz[c] = lowpass_of(c, a)
                continue
            if c == "w_dot" and a.get("derived_from") == "w" and (a.get("lowpass_hz") is not None):
                rederived.append("w_dot")
                notes.append(f"{lab}: w_dot was derived from a low-pass filtered w on import; the "
                             "nonlinear fit derives it again from the measured w (cubic-spline slope)")
                continue
            if a.get("lowpass_hz") is not None or a.get("derived_from") not in (None, "w"):
                why = (f"low-pass filtered at {a['lowpass_hz']:g} Hz" if a.get("lowpass_hz") is not None
                       else f"derived from {a['derived_from']}")
                raise RecordError(
                    f"{lab}: input {c} was {why} on import; a nonlinear model must be simulated "
                    "from the measured inputs (friction fitted from filtered inputs comes out too "
                    f"low): re-import {c} without lowpass_hz")
            aa = chan_prov.get(c, {})
            if isinstance(aa, dict) and aa.get("anti_alias_hz") and c in rec:
                warnings.append(f"{lab}: input {c} was low-pass filtered at {aa['anti_alias_hz']:g} "
                                "Hz when resampled on import; a nonlinear model's inputs should not "
                                "be filtered (import at the source's rate)")
        # the corners of the resampling's anti-alias low-pass of the inputs (None: none)
        in_aa = {c: _aa_of(chan_prov, c) for c in _INPUTS if c in rec}
        aa_common = next(iter(set(in_aa.values()))) if len(set(in_aa.values())) == 1 else None
        # a linear model driven by inputs all filtered at one corner puts out the filtered
        # response: an output filtered at that corner is compared as simulated
        in_common = None
        if linear and in_hz:
            vals = set(in_hz.values())
            if len(vals) == 1 and None not in vals:
                in_common = vals.pop()
            elif any(v is not None for v in in_hz.values()):
                warnings.append(f"{lab}: the inputs were low-pass filtered on import at different "
                                "corners (" + ", ".join(f"{k} {'-' if v is None else f'{v:g} Hz'}"
                                                        for k, v in in_hz.items())
                                + "); the linear model's input-output relation does not hold "
                                "exactly; re-import with one corner on every input")
        srcs = SOURCES if not linear else LINEAR_SOURCES
        out = []
        for c in channels:
            a = rec.channel_attrs.get(c, {}) if c in rec else {}
            src, order = c, 0
            if "derived_from" in a:
                src, order = a["derived_from"], a.get("derivative_order")
                if order not in (1, 2) or src not in srcs:
                    raise RecordError(
                        f"{lab}: channel {c} was derived on import from {src!r} (derived_from "
                        f"{src!r}, derivative_order {order!r}); {who} can repeat a first or second "
                        "derivative of "
                        f"one of {', '.join(srcs)} only")
            # the sensor's AC coupling: the channel's own, or that of the channel it was
            # derived from (the import derived it from the coupled signal)
            a_ac = a if a.get("ac_coupling_hz") is not None else (
                rec.channel_attrs.get(src, {}) if "derived_from" in a and src in rec else {})
            ac_hz = ac_of(c if a_ac is a else src, a_ac) if a_ac.get("ac_coupling_hz") is not None \
                else None
            # the linear fit's F_t carries its coupling in the model's matrices
            # (fit.inputs.prepare_inputs): said here, not applied twice
            ac_model = bool(linear and ac_hz is not None and c == "F_t" and src == "F_t")
            if ac_hz is not None and not (c == "F_t" and src == "F_t"):  # F_t: prepare_inputs says it
                notes.append(f"{lab}: {c} is AC-coupled at {ac_hz:g} Hz"
                             + (f" (through {src})" if a_ac is not a else "") + "; the model "
                             + ("'s matrices carry the same high-pass" if ac_model
                                else "output goes through the same first-order high-pass"))
            pc = chan_prov.get(c, {})
            scl = 1.0
            if isinstance(pc, dict) and "derive" in pc and pc.get("scale") is not None:
                scl = float(pc["scale"])
                if not (np.isfinite(scl) and scl != 0):
                    raise RecordError(f"{lab}: channel {c} has scale {pc['scale']!r} in its "
                                      f"provenance; {who} can repeat a finite, non-zero scale only")
            hz = lowpass_of(c, a)
            if in_common is not None and hz is not None and hz == in_common:
                notes.append(f"{lab}: {c} and the inputs were low-pass filtered at {hz:g} Hz on "
                             "import; the linear model's output from the filtered inputs carries "
                             "the same filter")
                hz = None
            elif in_common is not None:
                warnings.append(f"{lab}: the inputs were low-pass filtered at {in_common:g} Hz on "
                                f"import, {c} " + (f"at {hz:g} Hz" if hz is not None else "not")
                                + "; the comparison carries the inputs' filter")
            if hz is not None or order:
                notes.append(f"{lab}: {c} was " + (f"derived from {src} (derivative {order})" if order
                                                  else "") + (" and " if order and hz is not None else "")
                             + (f"low-pass filtered at {hz:g} Hz" if hz is not None else "")
                             + " on import; the model output goes through the same operation")
            # the resampling's anti-alias low-pass (of the channel it was derived from, for a
            # derived one): carried by the model output when every input went through the same
            aa_hz = _aa_of(chan_prov, c) or (_aa_of(chan_prov, src) if "derived_from" in a else None)
            if aa_hz is not None and aa_hz == aa_common:
                notes.append(f"{lab}: {c} and the inputs were low-pass filtered at {aa_hz:g} Hz "
                             "when resampled on import; the model output from the filtered inputs "
                             "carries the same filter")
                aa_hz = None
            elif aa_hz is not None:
                if not 0 < aa_hz < fs / 2:
                    raise RecordError(f"{lab}: channel {c} has anti_alias_hz {aa_hz:g} in its "
                                      f"provenance; {who} can repeat a low-pass below the Nyquist "
                                      f"frequency {fs / 2:g} Hz only")
                warnings.append(f"{lab}: {c} was low-pass filtered at {aa_hz:g} Hz when resampled "
                                "on import (at the source's rate); the model output goes through "
                                "the same Butterworth at the record's rate, an approximation "
                                "(docs/model.md, the measurement chain)")
            out.append(ChannelChain(c, src, hz, int(order or 0), f"tau_{c}" if c in dset else None,
                                    ac_hz, ac_model, aa_hz, scl))
        edges = _edges(out, _provenance(rec).get("time", {}), fs)
        if any(edges):
            ends = " and ".join(f"the {k} {n} samples ({n / fs:.3g} s)"
                                for k, n in zip(("first", "last"), edges, strict=True) if n)
            warnings.append(f"{lab}: the import's resampling low-pass filtered "
                            f"{', '.join(ch.channel for ch in out if _settling(ch, fs))} before "
                            f"--start/--stop cropped the record, the chain repeats it on the "
                            f"cropped record: {ends} (the filter's settling) differ from the "
                            "import's and enter the fit and its scores")
        return cls(fs, tuple(out), int(delay_samples) if dset & set(channels) else 0,
                   tuple(notes), tuple(warnings), lab, tuple(rederived), edges)

    # -- what it is -------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """The record channels, in order."""
        return tuple(ch.channel for ch in self.channels)

    @property
    def sources(self) -> tuple[str, ...]:
        """Distinct model outputs needed, in first-use order."""
        return tuple(dict.fromkeys(ch.source for ch in self.channels))

    @property
    def is_identity(self) -> bool:
        """No low-pass, no derivative, no delay anywhere."""
        return all(ch.is_identity for ch in self.channels)

    @property
    def delays(self) -> tuple[str, ...]:
        """Delay parameters of the channels, in order."""
        return tuple(dict.fromkeys(ch.delay for ch in self.channels if ch.delay))

    def describe(self) -> str:
        """``"a_s = d^2/dt^2 x_s, low-pass 12 Hz; x_s as output"``."""
        return "; ".join(f"{ch.channel} = {ch.describe()}" for ch in self.channels)

    def sos(self, hz: float) -> np.ndarray:
        """The import's second-order sections at ``hz`` for this rate."""
        if hz not in self._sos:
            from .importers.filters import lowpass_sos

            self._sos[hz] = lowpass_sos(hz, fs=self.fs)
        return self._sos[hz]

    def ac_coefficients(self, hz: float) -> tuple[np.ndarray, np.ndarray]:
        """``b, a`` of the AC coupling at ``hz``: ``scipy.signal.butter(1, hz, "highpass",
        fs=fs)``, the bilinear transform (prewarped at the corner) of ``s / (s + 2 pi hz)``,
        the discretisation the linear fit's matrices use (:func:`qcar_id.fit.inputs.highpass1`)."""
        key = ("ac", hz)
        if key not in self._sos:
            from scipy.signal import butter

            self._sos[key] = butter(1, hz, btype="highpass", fs=self.fs)
        return self._sos[key]

    def _ac(self, X: np.ndarray, hz: float) -> np.ndarray:
        """The AC coupling along axis 0, the filter at rest at the first sample's value (the
        coupling's own state at the start is :meth:`ac_transients`' column, fitted by the
        consumers): linear in ``X``, so the sensitivities go through the same operation."""
        from scipy.signal import lfilter, lfilter_zi

        b, a = self.ac_coefficients(hz)
        zi = lfilter_zi(b, a)[:, None] * X[:1]
        return lfilter(b, a, X, axis=0, zi=zi)[0]

    def ac_transients(self, N: int) -> tuple[tuple[int, np.ndarray], ...]:
        """The AC couplings' own initial states, as columns a fit estimates with the car's.

        :meth:`apply` runs a coupling at rest at the first sample; a record that begins
        mid-run holds the sensor's state then too, a decaying ``(-a_1)^k`` that the consumers
        add with a fitted amplitude (as an offset).  Per channel the chain couples, its index
        and that sequence (the response to a unit state, in the channel's unit) through the
        operations after the coupling (anti-alias, low-pass, derivative, scale; not the delay,
        which moves a transient of time constant ``1 / (2 pi f_c)`` by a few ms).

        Returns
        -------
        tuple of (int, ndarray of shape (N,))
        """
        from .importers.filters import derivative, lowpass

        out = []
        for j, ch in enumerate(self.channels):
            if not ch.applies_ac:
                continue
            a1 = float(self.ac_coefficients(ch.ac_coupling_hz)[1][1])
            x = (-a1) ** np.arange(N, dtype=float)
            where = f"{self.label}: channel {ch.channel}: "
            try:
                for hz in (ch.anti_alias_hz, ch.lowpass_hz):
                    if hz is not None:
                        x = lowpass(x, hz, fs=self.fs, where=where)
                if ch.derivative_order:
                    x = derivative(x, ch.derivative_order, fs=self.fs)
            except RecordError:
                raise
            except InputError as e:
                raise RecordError(str(e) if str(e).startswith(where) else where + str(e)) from None
            out.append((j, x * ch.scale))
        return tuple(out)

    # -- applying ---------------------------------------------------------------------
    def apply(self, Y, S=None, *, tau=None, block: int | None = None):
        """The record channels from raw model outputs (and their sensitivities).

        Parameters
        ----------
        Y : ndarray, shape (N, len(sources))
            Model outputs :attr:`sources` (SI).
        S : ndarray, shape (N, len(sources), nv), optional
            Their derivatives with respect to ``nv`` variables.
        tau : dict of str to float, optional
            Delay parameter -> delay, s (needed for every delayed channel).
        block : int, optional
            Columns of ``S`` put through the operations at once (default: as many as
            :data:`BLOCK_ELEMENTS` allows, :func:`column_blocks`); the same numbers for any.

        Returns
        -------
        Yc : ndarray, shape (N, ny)
        Sc : ndarray, shape (N, ny, nv), or None without ``S``
        dtau : dict of str to ndarray, shape (N, ny)
            Derivative of ``Yc`` with respect to each delay, per s (zero in the channels it
            does not delay).

        Raises
        ------
        RecordError
            Too few samples for the low-pass or the derivative.
        UsageError
            A delayed channel without its ``tau``.
        """
        Y = np.asarray(Y, dtype=float)
        N = Y.shape[0]
        srcs = self.sources
        if Y.ndim != 2 or Y.shape[1] != len(srcs):
            raise UsageError(f"chain.apply: Y must be (N, {len(srcs)}) for {', '.join(srcs)}, "
                             f"got {Y.shape}")
        nv = 0 if S is None else S.shape[2]
        ny = len(self.channels)
        Yc = np.empty((N, ny))
        Sc = None if S is None else np.empty((N, ny, nv))
        dtau = {d: np.zeros((N, ny)) for d in self.delays}
        for j, ch in enumerate(self.channels):
            i = srcs.index(ch.source)
            y, d = self.apply_channel(j, Y[:, i:i + 1], tau, slope=True)
            Yc[:, j] = y[:, 0]
            if ch.delay is not None:
                dtau[ch.delay][:, j] = d
            if Sc is not None:
                for cols in column_blocks(N, nv, block):
                    Sc[:, j, cols] = self.apply_channel(j, S[:, i, cols], tau)[0]
        return Yc, Sc, dtau

    def apply_channel(self, j: int, X, tau=None, *, slope: bool = False):
        """Channel ``j``'s operations on the columns of ``X`` (the same on each column alone).

        Parameters
        ----------
        j : int
            The channel's index in :attr:`channels`.
        X : ndarray, shape (N, m)
            Columns of its source's model output or sensitivities (SI), time along axis 0.
        tau : dict of str to float, optional
            Delay parameter -> delay, s (needed when the channel is delayed).
        slope : bool
            Also the derivative of the first column's result in the channel's delay.

        Returns
        -------
        Xc : ndarray, shape (N, m)
            ``X`` itself when the channel is the model output as it is.
        dtau : ndarray, shape (N,), or None
            With ``slope`` and a delay: ``d Xc[:, 0] / d tau`` (per s), else None.
        """
        from .importers.filters import derivative, lowpass

        ch = self.channels[j]
        where = f"{self.label}: channel {ch.channel}: "
        try:
            if ch.applies_ac:
                X = self._ac(X, ch.ac_coupling_hz)
            if ch.anti_alias_hz is not None:
                X = lowpass(X, ch.anti_alias_hz, fs=self.fs, where=where, axis=0)
            if ch.lowpass_hz is not None:
                X = lowpass(X, ch.lowpass_hz, fs=self.fs, where=where, axis=0)
            if ch.derivative_order:
                X = derivative(X, ch.derivative_order, fs=self.fs, axis=0)
        except RecordError:
            raise
        except InputError as e:
            raise RecordError(str(e) if str(e).startswith(where) else where + str(e)) from None
        if ch.scale != 1.0:
            X = X * ch.scale
        if ch.delay is None:
            return X, None
        tau = tau or {}
        if ch.delay not in tau:
            raise UsageError(f"chain.apply: no value of the delay {ch.delay} of {ch.channel}")
        dt = 1.0 / self.fs
        q = float(tau[ch.delay]) / dt
        nodes = delay_nodes(self.delay_samples)
        wts, slopes = lagrange_weights(q, nodes), _lagrange_slopes(q, nodes)
        # one shifted copy at a time (the bracket has up to 29 nodes), summed in node order
        out, d = np.zeros(X.shape), np.zeros(X.shape[0])
        for w, s, o in zip(wts, slopes, nodes, strict=True):
            sh = _shifted(X, o)
            out += w * sh
            if slope:
                d += s * sh[:, 0]
        return out, (d / dt if slope else None)

    def frequency_response(self, f_hz, *, tau=None) -> np.ndarray:
        """Exact response of each channel's operations at ``f_hz`` (Hz), away from the ends.

        The AC coupling's ``(b_0 + b_1 z^-1) / (1 + a_1 z^-1)`` at ``z = e^{jw}`` (the
        digital filter the time domain runs; the analog ``s / (s + 2 pi f_c)`` with ``f``
        warped by the bilinear transform), the zero-phase Butterworth's ``|H(e^{jw})|^2``
        (forward and backward), the import's ``scale``, the five-point
        stencil's ``(16 sin w - 2 sin 2w) j / (12 dt)`` (first) or ``(32 cos w - 2 cos 2w -
        30) / (12 dt^2)`` (second derivative), ``w = 2 pi f dt``, and the Lagrange delay's
        ``sum_j l_j(tau/dt) e^{-j w o_j}``.  Multiply by the model's response of
        ``source`` to get the channel's.

        Returns
        -------
        ndarray, shape (ny, len(f_hz)), complex
        """
        f = np.atleast_1d(np.asarray(f_hz, dtype=float))
        dt = 1.0 / self.fs
        w = 2 * np.pi * f * dt
        tau = tau or {}
        out = np.ones((len(self.channels), f.size), dtype=complex)
        for j, ch in enumerate(self.channels):
            h = out[j]
            if ch.applies_ac:
                b, a = self.ac_coefficients(ch.ac_coupling_hz)
                zk = np.exp(-1j * w)
                h *= (b[0] + b[1] * zk) / (a[0] + a[1] * zk)
            for hz in (ch.anti_alias_hz, ch.lowpass_hz):
                if hz is not None:
                    from scipy.signal import sosfreqz

                    _, hf = sosfreqz(self.sos(hz), worN=w)
                    h *= np.abs(hf) ** 2
            if ch.derivative_order == 1:
                h *= 1j * (16 * np.sin(w) - 2 * np.sin(2 * w)) / (12 * dt)
            elif ch.derivative_order == 2:
                h *= (32 * np.cos(w) - 2 * np.cos(2 * w) - 30) / (12 * dt**2)
            h *= ch.scale
            if ch.delay is not None:
                if ch.delay not in tau:
                    raise UsageError(f"chain.frequency_response: no value of the delay {ch.delay}")
                nodes = delay_nodes(self.delay_samples)
                wts = lagrange_weights(float(tau[ch.delay]) / dt, nodes)
                h *= sum(wt * np.exp(-1j * w * o) for wt, o in zip(wts, nodes, strict=True))
        return out

    # -- files --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (recorded in fit files)."""
        return {"fs": self.fs, "label": self.label, "delay_samples": self.delay_samples,
                "channels": [{"channel": c.channel, "source": c.source, "lowpass_hz": c.lowpass_hz,
                              "derivative_order": c.derivative_order, "delay": c.delay,
                              "ac_coupling_hz": c.ac_coupling_hz, "ac_in_model": c.ac_in_model,
                              "anti_alias_hz": c.anti_alias_hz, "scale": c.scale}
                             for c in self.channels],
                "notes": list(self.notes), "warnings": list(self.warnings),
                "rederived_inputs": list(self.rederived_inputs),
                "edge_samples": list(self.edge_samples)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MeasurementChain:
        """Inverse of :meth:`to_dict`."""
        chans = tuple(ChannelChain(c["channel"], c["source"],
                                   None if c.get("lowpass_hz") is None else float(c["lowpass_hz"]),
                                   int(c.get("derivative_order") or 0), c.get("delay"),
                                   None if c.get("ac_coupling_hz") is None else float(c["ac_coupling_hz"]),
                                   bool(c.get("ac_in_model", False)),
                                   None if c.get("anti_alias_hz") is None else float(c["anti_alias_hz"]),
                                   float(c.get("scale", 1.0)))
                      for c in d["channels"])
        return cls(float(d["fs"]), chans, int(d.get("delay_samples", 0)),
                   tuple(d.get("notes", ())), tuple(d.get("warnings", ())), str(d.get("label", "")),
                   tuple(d.get("rederived_inputs", ())),
                   tuple(int(n) for n in d.get("edge_samples", (0, 0))))
