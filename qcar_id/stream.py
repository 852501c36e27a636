"""A record file read lazily: its metadata now, its channels chunk by chunk.

:func:`open_record` checks every schema rule :func:`qcar_id.records.read_record`
checks (the same errors) but reads no sample; :meth:`LazyRecord.chunks` then
yields the channels in SI units :data:`STREAM_CHUNK` samples at a time, each
checked finite.  The commands that only stream (``evaluate``,
``frf random``, the data checks) use it on long records, so an hour at 5 kHz
(18 M samples, about 1 GB of channels) never sits in memory whole.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import RecordError
from .records import CHANNEL_UNITS, RecordInfo, check_absurd

__all__ = ["STREAM_CHUNK", "LazyRecord", "RunningStats", "WelchAccumulator", "open_record"]

#: Samples per chunk of :meth:`LazyRecord.chunks` (512 KB of float64 a channel): the
#: estimates and temporaries of a chunk stay a few tens of MB.
STREAM_CHUNK = 1 << 16


@dataclass(frozen=True)
class LazyRecord(RecordInfo):
    """A record's metadata; its channels are read by :meth:`chunks` (SI units).

    The attributes that do not need the samples are those of
    :class:`~qcar_id.records.Record` (``label``, ``n``, ``sample_rate_hz``,
    ``duration_s``, ``frequency_hz``, ``ft_ac_coupling_hz``, ``in``).
    """

    path: Path
    name: str
    sample_rate_hz: float
    n: int
    factors: dict[str, float]
    """Per channel, the factor from the stored unit to SI."""
    attrs: dict[str, Any] = field(default_factory=dict)
    channel_attrs: dict[str, dict[str, Any]] = field(default_factory=dict)
    ignored: tuple[str, ...] = ()

    @property
    def source(self) -> str:
        return str(self.path)

    @property
    def label(self) -> str:
        """``file:group`` for messages."""
        return self.source if self.name in ("/", "") else f"{self.source}:{self.name}"

    @property
    def channels(self) -> tuple[str, ...]:
        """The channel names (schema order)."""
        return tuple(self.factors)

    def __contains__(self, name: str) -> bool:
        return name in self.factors

    def require(self, *names: str, purpose: str = "this command") -> None:
        """A :class:`RecordError` naming the channels missing (as :meth:`Record.require`)."""
        self._check_has(names, purpose)

    def chunks(self, names: Sequence[str], chunk: int | None = None
               ) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        """``(start, {channel: values})`` over the record, ``chunk`` samples at a time.

        Parameters
        ----------
        names : sequence of str
            Channels to read (each must be in the record).
        chunk : int, optional
            Samples per chunk (default :data:`STREAM_CHUNK`, rounded to the first
            channel's HDF5 chunks).

        Yields
        ------
        start : int
            Index of the chunk's first sample.
        values : dict of str to ndarray
            float64, SI units, checked finite.
        """
        from .records import open_record_file

        self.require(*names)
        chunk = STREAM_CHUNK if chunk is None else int(chunk)
        with open_record_file(self.path) as f:
            g = f if self.name in ("/", "") else f[self.name]
            ds = {k: g[k] for k in names}
            if names and chunk >= 64:
                c = ds[names[0]].chunks
                if c:
                    c = int(np.prod(c))
                    chunk = max(c, chunk // c * c)
            for a in range(0, self.n, chunk):
                b = min(self.n, a + chunk)
                out = {}
                for k, obj in ds.items():
                    where = f"{self.label}: channel {k}"
                    try:
                        raw = slice_rows(obj, a, b)
                    except OSError as exc:
                        raise RecordError(f"{where}: cannot read data (truncated file?): "
                                          f"{exc}") from None
                    x = np.asarray(raw, dtype=float).reshape(-1)
                    bad = ~np.isfinite(x)
                    if bad.any():
                        i = int(np.argmax(bad))
                        nbad = int(bad.sum()) + sum(
                            int(np.sum(~np.isfinite(np.asarray(slice_rows(obj, c, min(self.n, c + chunk)),
                                                               dtype=float))))
                            for c in range(b, self.n, chunk))
                        raise RecordError(f"{where}: non-finite value {float(x[i])!r} at index "
                                          f"{a + i} (first of {nbad})")
                    fac = self.factors[k]
                    out[k] = x * fac if fac != 1.0 else x
                    check_absurd(out[k], where, CHANNEL_UNITS.get(k, ""), self.sample_rate_hz, a)
                yield a, out

    def read(self):
        """The whole record (:func:`qcar_id.records.read_record`)."""
        from .records import read_record

        return read_record(self.path, self.name)


def slice_rows(obj, a: int, b: int):
    if obj.ndim == 1:
        return obj[a:b]
    return obj[a:b, 0] if obj.shape[1] == 1 else obj[0, a:b]


def _take_lazy(obj, where: str, factor: float, fs: float = 1.0, unit: str = ""):
    return factor, obj.size


def open_record(path: str | Path, group: str | None = None) -> LazyRecord:
    """A record of a file, its schema checked, no sample read.

    Parameters
    ----------
    path : str or Path
        HDF5 record file.
    group : str, optional
        The record's group; needed when the file holds several.

    Returns
    -------
    LazyRecord

    Raises
    ------
    RecordError, UsageError
        As :func:`qcar_id.records.read_record` (non-finite samples are found
        while reading the chunks).
    """
    from .records import only_group, scan_record

    path = Path(path)
    group = only_group(path, group)
    (r,) = scan_record(path, group, _take_lazy)
    return LazyRecord(path, r["name"], r["sample_rate_hz"], int(r["samples"]),
                      dict(r["channels"]), r["attrs"], r["channel_attrs"], r["ignored"])


class RunningStats:
    """Count, mean, sum of squared deviations (Chan et al.'s pairwise update), minimum,
    maximum and sum of squares of a series fed in chunks."""

    def __init__(self) -> None:
        self.count = 0
        self.mean = 0.0
        self.m2 = 0.0
        self.sum_sq = 0.0
        self.min = np.inf
        self.max = -np.inf

    def update(self, x: np.ndarray) -> None:
        n = x.size
        if not n:
            return
        m = float(np.mean(x))
        d = x - m
        # einsum, not np.dot: a BLAS call per chunk cost 20x more on a loaded 2-core machine
        m2 = float(np.einsum("i,i->", d, d))
        tot = self.count + n
        delta = m - self.mean
        self.m2 += m2 + delta * delta * self.count * n / tot
        self.mean += delta * n / tot
        self.count = tot
        self.sum_sq += float(np.einsum("i,i->", x, x))
        self.min = min(self.min, float(np.min(x)))
        self.max = max(self.max, float(np.max(x)))

    @property
    def mean_square(self) -> float:
        return self.sum_sq / self.count if self.count else float("nan")


class WelchAccumulator:
    """Welch averages of several signals fed in chunks (the conventions of
    :func:`scipy.signal.csd`: constant detrend per segment, one-sided density).

    The segments are those of the whole record (start ``s * step``): the samples a
    segment needs from the next chunk wait in a buffer, so the sums equal the
    whole-record ones to round-off whatever the chunk boundaries.

    Parameters
    ----------
    m : int
        Number of signals.
    window : ndarray, shape (nperseg,)
        The segment window (``scipy.signal.get_window(name, nperseg)``).
    step : int
        Segment hop, samples (``nperseg - noverlap``).
    nbins : int, optional
        Keep the first ``nbins`` DFT bins (default all).
    block : int
        Segments transformed at once.
    """

    def __init__(self, m: int, window: np.ndarray, step: int, nbins: int | None = None,
                 block: int = 16) -> None:
        self.win = np.asarray(window, dtype=float)
        self.nperseg = self.win.size
        self.step = int(step)
        full = self.nperseg // 2 + 1
        self.nb = full if nbins is None else int(nbins)
        self.S = np.zeros((self.nb, m, m), dtype=complex)
        self.nseg = 0
        self.count = 0
        self.sum_sq = np.zeros(m)
        self.block = block
        self._buf = np.empty((m, 0))

    def update(self, x: np.ndarray) -> None:
        """Feed the next samples, shape ``(m, k)`` (any ``k``)."""
        x = np.asarray(x, dtype=float)
        self.count += x.shape[1]
        self.sum_sq += np.einsum("ij,ij->i", x, x)
        buf = np.concatenate([self._buf, x], axis=1) if self._buf.shape[1] else x
        L, P, st = buf.shape[1], self.nperseg, self.step
        if L < P:
            self._buf = buf.copy()
            return
        ns = (L - P) // st + 1
        view = np.lib.stride_tricks.sliding_window_view(buf, P, axis=1)[:, ::st][:, :ns]
        for s0 in range(0, ns, self.block):
            seg = view[:, s0:s0 + self.block].transpose(1, 0, 2).copy()
            seg -= seg.mean(axis=2, keepdims=True)
            seg *= self.win
            Z = np.fft.rfft(seg, axis=2)[:, :, :self.nb]
            self.S += np.einsum("sik,sjk->kij", Z.conj(), Z)
        self.nseg += ns
        self._buf = buf[:, ns * st:].copy()

    def csd(self, i: int, j: int, *, fs: float) -> np.ndarray:
        """The Welch cross spectrum ``conj(X_i) X_j`` (``scipy.signal.csd(x_i, x_j)``), per Hz."""
        P = self.S[:, i, j] / (self.nseg * fs * float(np.sum(self.win**2)))
        P[1:] *= 2.0
        if self.nperseg % 2 == 0 and self.nb == self.nperseg // 2 + 1:
            P[-1] /= 2.0
        return P

    def freqs(self, fs: float) -> np.ndarray:
        """Bin frequencies, Hz."""
        return (np.arange(self.nb) * fs / self.nperseg)
