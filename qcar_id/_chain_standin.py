"""TEMPORARY stand-in of qcar_id.chain (helper c23a's), the i23 interface; deleted at the merge."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ChannelChain:
    channel: str
    source: str
    lowpass_hz: float | None
    derivative_order: int
    delay: str | None


def _deriv(x, order, fs):
    dt = 1.0 / fs
    y = np.empty_like(x)
    if order == 1:
        y[2:-2] = (-x[4:] + 8 * x[3:-1] - 8 * x[1:-3] + x[:-4]) / (12 * dt)
        g = np.gradient(x, dt, edge_order=2, axis=0)
    else:
        y[2:-2] = (-x[4:] + 16 * x[3:-1] - 30 * x[2:-2] + 16 * x[1:-3] - x[:-4]) / (12 * dt**2)
        g = np.gradient(np.gradient(x, dt, edge_order=2, axis=0), dt, edge_order=2, axis=0)
    y[:2], y[-2:] = g[:2], g[-2:]
    return y


def _lagrange(q, nodes):
    w, dw = [], []
    for j, oj in enumerate(nodes):
        v, d = 1.0, 0.0
        for m, om in enumerate(nodes):
            if m != j:
                c = 1.0 / (oj - om)
                d = d * (q - om) * c + v * c
                v = v * (q - om) * c
        w.append(v)
        dw.append(d)
    return w, dw


def _shift(y, o):
    N = y.shape[0]
    return y[np.clip(np.arange(N) - o, 0, N - 1)]


@dataclass(frozen=True)
class MeasurementChain:
    fs: float
    channels: tuple[ChannelChain, ...]
    delay_samples: int
    notes: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()

    @classmethod
    def from_record(cls, rec, channels, *, delays=(), delay_samples=0, label=None):
        from .fit._extops import channel_ops

        ops, _ = channel_ops(rec, channels, np.zeros((rec.n, 4)), [], [])
        chans = []
        for c, (src, sos, order) in zip(channels, ops, strict=True):
            hz = rec.channel_attrs.get(c, {}).get("lowpass_hz") if sos is not None else None
            chans.append(ChannelChain(c, src, None if hz is None else float(hz), int(order),
                                      f"tau_{c}" if c in delays else None))
        return cls(rec.sample_rate_hz, tuple(chans), int(delay_samples))

    @property
    def sources(self):
        return tuple(dict.fromkeys(c.source for c in self.channels))

    @property
    def is_identity(self):
        return all(c.source == c.channel and c.lowpass_hz is None and not c.derivative_order
                   and c.delay is None for c in self.channels)

    def apply(self, Y, S=None, *, tau=None):
        from scipy.signal import butter, sosfiltfilt

        from .importers.filters import LOWPASS_ORDER

        tau = tau or {}
        N = Y.shape[0]
        ny = len(self.channels)
        Yc = np.empty((N, ny))
        Sc = None if S is None else np.empty((N, ny, S.shape[2]))
        names = {c.delay for c in self.channels if c.delay}
        dtau = {n: np.zeros((N, ny)) for n in names}
        for j, c in enumerate(self.channels):
            i = self.sources.index(c.source)
            a = Y[:, i] if S is None else np.column_stack([Y[:, i], S[:, i, :]])
            if c.lowpass_hz is not None:
                sos = butter(LOWPASS_ORDER, c.lowpass_hz, btype="low", output="sos", fs=self.fs)
                a = sosfiltfilt(sos, a, axis=0)
            if c.derivative_order:
                a = _deriv(a, c.derivative_order, self.fs)
            if c.delay:
                q = tau.get(c.delay, 0.0) * self.fs
                nodes = range(-2, self.delay_samples + 3)
                w, dw = _lagrange(q, nodes)
                out = np.zeros_like(a)
                d = np.zeros(N)
                a0 = a if a.ndim == 2 else a[:, None]
                for wj, dj, o in zip(w, dw, nodes, strict=True):
                    sh = _shift(a0, o)
                    out = out + wj * (sh if a.ndim == 2 else sh[:, 0])
                    d = d + dj * sh[:, 0]
                a = out
                dtau[c.delay][:, j] = d * self.fs
            if S is None:
                Yc[:, j] = a
            else:
                Yc[:, j] = a[:, 0]
                Sc[:, j, :] = a[:, 1:]
        return Yc, Sc, dtau
