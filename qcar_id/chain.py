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

Order per channel: model output ``source`` -> low-pass -> derivative -> delay.  Offsets
(``detrend``) are not part of the chain; the fits add them after it.  Every operation is
linear, so a sensitivity column goes through the very same function as the output.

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
           "column_blocks", "delay_nodes", "lagrange_weights"]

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

    @property
    def is_identity(self) -> bool:
        return (self.source == self.channel and self.lowpass_hz is None
                and not self.derivative_order and self.delay is None)

    def describe(self) -> str:
        """``"d^2/dt^2 x_s, low-pass 12 Hz"``: the operations, in words."""
        parts = []
        if self.derivative_order:
            k = self.derivative_order
            parts.append(f"d{'^2' if k == 2 else ''}/dt{'^2' if k == 2 else ''} {self.source}")
        elif self.source != self.channel:
            parts.append(self.source)
        if self.lowpass_hz is not None:
            parts.append(f"low-pass {self.lowpass_hz:g} Hz")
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
            ``derived_from``, ``derivative_order``) and ``provenance`` (``anti_alias_hz``).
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
            model lacks or of an order other than 1 and 2, a filtered input (not ``linear``).
        """
        from .importers.filters import LOWPASS_METHOD, LOWPASS_ORDER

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
            hz = a.get("lowpass_hz")
            if hz is None:
                return None
            method, order = a.get("lowpass_method"), a.get("lowpass_order")
            if method != LOWPASS_METHOD or order != LOWPASS_ORDER:
                raise RecordError(
                    f"{lab}: channel {c} was low-pass filtered at {hz:g} Hz by a filter the record "
                    f"does not describe (lowpass_method {method!r}, lowpass_order {order!r}; "
                    f"qcar-id import writes {LOWPASS_METHOD!r}, order {LOWPASS_ORDER}): {who} "
                    "cannot put the model output through the same filter; re-import it without "
                    "lowpass_hz")
            return float(hz)

        # inputs
        in_hz: dict[str, float | None] = {}
        for c in _INPUTS:
            a = rec.channel_attrs.get(c, {}) if c in rec else {}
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
                        f"{lab}: channel {c} was derived on import from {src!r} (derivative_order "
                        f"{order!r}); {who} can repeat a first or second derivative of "
                        f"one of {', '.join(srcs)} only")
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
            aa = chan_prov.get(c, {})
            if isinstance(aa, dict) and aa.get("anti_alias_hz") and not linear:
                warnings.append(f"{lab}: {c} was low-pass filtered at {aa['anti_alias_hz']:g} Hz when "
                                "resampled on import; the model output is compared unfiltered")
            out.append(ChannelChain(c, src, hz, int(order or 0), f"tau_{c}" if c in dset else None))
        return cls(fs, tuple(out), int(delay_samples) if dset & set(channels) else 0,
                   tuple(notes), tuple(warnings), lab, tuple(rederived))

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
            if ch.lowpass_hz is not None:
                X = lowpass(X, ch.lowpass_hz, fs=self.fs, where=where, axis=0)
            if ch.derivative_order:
                X = derivative(X, ch.derivative_order, fs=self.fs, axis=0)
        except RecordError:
            raise
        except InputError as e:
            raise RecordError(str(e) if str(e).startswith(where) else where + str(e)) from None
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

        The zero-phase Butterworth's ``|H(e^{jw})|^2`` (forward and backward), the five-point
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
            if ch.lowpass_hz is not None:
                from scipy.signal import sosfreqz

                _, hf = sosfreqz(self.sos(ch.lowpass_hz), worN=w)
                h *= np.abs(hf) ** 2
            if ch.derivative_order == 1:
                h *= 1j * (16 * np.sin(w) - 2 * np.sin(2 * w)) / (12 * dt)
            elif ch.derivative_order == 2:
                h *= (32 * np.cos(w) - 2 * np.cos(2 * w) - 30) / (12 * dt**2)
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
                              "derivative_order": c.derivative_order, "delay": c.delay}
                             for c in self.channels],
                "notes": list(self.notes), "warnings": list(self.warnings),
                "rederived_inputs": list(self.rederived_inputs)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MeasurementChain:
        """Inverse of :meth:`to_dict`."""
        chans = tuple(ChannelChain(c["channel"], c["source"],
                                   None if c.get("lowpass_hz") is None else float(c["lowpass_hz"]),
                                   int(c.get("derivative_order") or 0), c.get("delay"))
                      for c in d["channels"])
        return cls(float(d["fs"]), chans, int(d.get("delay_samples", 0)),
                   tuple(d.get("notes", ())), tuple(d.get("warnings", ())), str(d.get("label", "")),
                   tuple(d.get("rederived_inputs", ())))
