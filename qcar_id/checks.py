"""Data checks before a fit, an estimate or a validation: the mistakes rig data really has.

Each check looks at one record and returns :class:`Finding` objects, warnings
that name the record, the channel, the figure and the likely cause:

=================  ==========================================================
``gravity``        an accelerometer's mean within 0.25 g of 1 g (gravity left in)
``static_load``    ``|mean(F_t)|`` within a factor 2 of the static wheel load
                   ``(m_s + m_u) g`` of the parameters (``F_t`` is dynamic)
``sample_rate``    a sample rate below 10 times the highest mode of the parameters
``sign``           the measured low-frequency transfer from ``w`` to ``a_s``,
                   ``a_u``, ``x_s`` or ``x_u`` (Welch, below half the first mode)
                   of the opposite sign of the model's
``clipping``       two or more flat runs (>= 3 samples) at a channel's extreme value
``stuck``          a run of one value longer than 0.2 s (and 20 samples), or a
                   constant nonzero channel (an all-zero one is left to the
                   command that needs it: "measured but zero")
``outlier``        a sample more than 100 standard deviations of the channel from
                   its mean (a corrupt sample or a spike; named by sample and time)
=================  ==========================================================

A sample beyond 1e12 in SI units (:data:`qcar_id.records.ABSURD_SI`) is refused
where the record is read (:class:`~qcar_id.errors.RecordError`, exit 3).

A sample rate below 1 Hz is no warning but an :class:`~qcar_id.errors.RecordError`
(exit 3): it is a sample *interval* written as the rate, and no model of a
quarter car (modes of 1-25 Hz) can be fitted at it.  So is a rate at or below
twice the highest mode (the model cannot be sampled: its mode lies beyond the
Nyquist frequency).

The thresholds sit far from what a good record shows: every check is silent
on the shipped datasets (``datasets/*.h5``, ``datasets/reference/*.h5``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .errors import RecordError
from .params import QuarterCarParams, load_params
from .records import G0, Record, RecordInfo

__all__ = ["CHECKS", "Finding", "check_lazy_record", "check_record", "check_records",
           "checks_report"]

#: Names of the checks, in the order they run.
CHECKS = ("sample_rate", "gravity", "static_load", "sign", "clipping", "stuck", "outlier")

#: Measured channels the checks look at (inputs ``F_d``, ``F_c`` are often zero on purpose).
_MEASURED = ("a_s", "a_u", "x_s", "x_u", "F_t", "w", "w_dot")
_UNITS = {"a_s": "m/s^2", "a_u": "m/s^2", "x_s": "m", "x_u": "m", "F_t": "N", "w": "m",
          "w_dot": "m/s"}
_GRAVITY_TOL = 0.25  # |mean| within this many g of 1 g
_STUCK_S = 0.2
_STUCK_MIN = 20
_CLIP_RUN = 3
_CLIP_RUNS = 2
_SIGN_CORR = -0.5
# a Gaussian channel's extreme is 4-6 standard deviations from its mean; one spike can reach
# sqrt(n) of them (245 in a 60 s record at 1 kHz), a clean channel of any shape far fewer
_OUTLIER_STD = 100.0


@dataclass(frozen=True)
class Finding:
    """One warning of a data check."""

    check: str
    """Name of the check (:data:`CHECKS`)."""
    record: str
    """``file:group`` of the record."""
    channel: str | None
    """Channel the figure belongs to (``None`` for the sample rate)."""
    value: float
    """The figure, in ``unit``."""
    unit: str
    """Unit of ``value`` (SI, or ``"1"`` for a ratio)."""
    message: str
    """The warning in words: record, channel, figure, likely cause and what to do."""

    def to_dict(self) -> dict:
        """The finding as a JSON-ready dict (every field)."""
        return asdict(self)


def _runs(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Starts and lengths of the runs of equal consecutive values of ``x``."""
    change = np.flatnonzero(np.diff(x) != 0) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [x.size]]))
    return starts, lengths


def _check_rate(rec: Record, p: QuarterCarParams) -> list[Finding]:
    from .model import modes

    fs = rec.sample_rate_hz
    if fs < 1.0:
        raise RecordError(
            f"{rec.label}: sample_rate_hz {fs:g}: did you write the sample interval? A quarter "
            f"car's modes lie at 1-25 Hz and need a rate of hundreds of Hz; if {fs:g} s is the "
            f"interval, the rate is {1 / fs:g} Hz")
    f_top = max(m.frequency_hz for m in modes(p))
    if fs <= 2 * f_top:
        raise RecordError(
            f"{rec.label}: sample_rate_hz {fs:g} is at or below twice the highest mode of the "
            f"parameters ({f_top:.3g} Hz): the model cannot be sampled at this rate (its mode lies "
            f"beyond the Nyquist frequency {fs / 2:g} Hz); record at {10 * f_top:.0f} Hz or more, "
            "or check that sample_rate_hz is the rate in Hz")
    if fs < 10 * f_top:
        return [Finding("sample_rate", rec.label, None, float(fs), "Hz",
                        f"{rec.label}: sample rate {fs:g} Hz is below 10 times the highest mode "
                        f"of the parameters ({f_top:.3g} Hz): the discretised model and the "
                        f"spectra are inaccurate there; record at {10 * f_top:.0f} Hz or more")]
    return []


def _check_gravity(rec: Record, ch: str, x: np.ndarray, detrend: bool) -> list[Finding]:
    m = float(np.mean(x))
    if abs(abs(m) - G0) > _GRAVITY_TOL * G0:
        return []
    fix = ("--detrend removes it as an offset here" if detrend else
           "use --detrend, or remove_static in the import map")
    return [Finding("gravity", rec.label, ch, m, "m/s^2",
                    f"{rec.label}: {ch}: mean {m:+.4g} m/s^2 ({m / G0:+.3f} g) is near 1 g: "
                    f"gravity left in the accelerometer signal? ({fix})")]


def _check_static(rec: Record, x: np.ndarray, p: QuarterCarParams) -> list[Finding]:
    m = float(np.mean(x))
    static = (p.m_s + p.m_u) * G0
    if not 0.5 * static <= abs(m) <= 2 * static:
        return []
    return [Finding("static_load", rec.label, "F_t", m, "N",
                    f"{rec.label}: F_t: mean {m:+.4g} N is {abs(m) / static:.2f} times the static "
                    f"wheel load (m_s + m_u) g = {static:.4g} N: the static load left in F_t? The "
                    "model's F_t is the dynamic tire force; subtract the static part "
                    "(remove_static in the import map)")]


def _hann(n: int) -> np.ndarray:
    """The periodic Hann window of ``n`` samples (scipy.signal's ``"hann"``, without importing it)."""
    return 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)


def _welch_pair(x: np.ndarray, y: np.ndarray, *, fs: float, nperseg: int, memo=None):
    """``scipy.signal.welch(x)`` and ``scipy.signal.csd(x, y)`` with their defaults.

    Hann window (periodic), half overlap, constant detrend per segment,
    one-sided density scaling, mean over segments; the segments are taken a
    batch at a time (bounded memory on an hour of data).  Written out so a fit
    does not import :mod:`scipy.signal` (about 0.3 s of a 0.5 s process; the
    test compares with scipy).

    Parameters
    ----------
    x, y : ndarray, shape (N,)
        Signals (any units; ``N >= nperseg``).
    fs : float
        Sample rate, Hz.
    nperseg : int
        Segment length, samples.
    memo : dict, optional
        Keeps the segment DFTs and the auto spectrum of ``x`` for the next call with the
        same ``x`` and ``nperseg`` (the sign check of each channel against ``w``: ``w``'s
        transforms once per record; they hold ``x.size`` complex values).

    Returns
    -------
    f : ndarray
        Frequencies, Hz.
    Pxx, Pxy : ndarray
        Auto spectrum of ``x`` (unit^2/Hz) and cross spectrum ``E[conj(X) Y]``.
    """
    step = nperseg - nperseg // 2
    nseg = (x.size - nperseg) // step + 1
    win = _hann(nperseg)
    scale = 1.0 / (fs * np.sum(win**2))
    nf = nperseg // 2 + 1
    key = (id(x), x.size, nperseg)
    kept = memo.get(key) if memo is not None else None
    blocks = [] if kept is None else kept[0]
    Pxx = np.zeros(nf)
    Pxy = np.zeros(nf, dtype=complex)
    sx = np.lib.stride_tricks.sliding_window_view(x, nperseg)[::step]
    sy = np.lib.stride_tricks.sliding_window_view(y, nperseg)[::step]
    for i, b in enumerate(range(0, nseg, 64)):
        if kept is None:
            a = sx[b:b + 64]
            X = np.fft.rfft((a - a.mean(axis=1, keepdims=True)) * win, axis=1)
            Pxx += np.sum((X * X.conj()).real, axis=0)
            if memo is not None:
                blocks.append(X)
        else:
            X = blocks[i]
        c = sy[b:b + 64]
        Y = np.fft.rfft((c - c.mean(axis=1, keepdims=True)) * win, axis=1)
        Pxy += np.sum(X.conj() * Y, axis=0)
    double = slice(1, None) if nperseg % 2 else slice(1, -1)  # all but DC (and Nyquist)
    Pxy[double] *= 2
    if kept is None:
        Pxx[double] *= 2
        Pxx *= scale / nseg
        if memo is not None:
            memo[key] = (blocks, Pxx, x)  # x kept: its id is not reused while memo lives
    else:
        Pxx = kept[1].copy()
    return np.fft.rfftfreq(nperseg, 1 / fs), Pxx, Pxy * (scale / nseg)


def _sign_band(rec, p: QuarterCarParams):
    """The upper edge (half the first mode, Hz) and the Welch segment of the sign check."""
    from .model import modes

    fs = rec.sample_rate_hz
    f_hi = 0.5 * min(m.frequency_hz for m in modes(p))
    # resolve a quarter of the band below half the first mode, as the record allows
    nper = int(min(rec.n, 2 ** np.ceil(np.log2(4 * fs / f_hi)))) if f_hi > 0 else 0
    return f_hi, nper


def _check_sign(rec: Record, ch: str, p: QuarterCarParams, memo=None) -> list[Finding]:
    w, y = rec["w"], rec[ch]
    fs = rec.sample_rate_hz
    f_hi, nper = _sign_band(rec, p)
    if not np.any(w != w[0]) or f_hi <= 0:
        return []
    f, Pww, Pwy = _welch_pair(w, y, fs=fs, nperseg=nper, memo=memo)
    return _sign_finding(rec, ch, p, f, Pww, Pwy, f_hi)


def _sign_finding(rec, ch: str, p: QuarterCarParams, f, Pww, Pwy, f_hi) -> list[Finding]:
    from .model import frequency_response

    sel = (f > 0) & (f <= f_hi) & (Pww >= 1e-3 * Pww.max())
    if sel.sum() < 1:
        return []
    H = Pwy[sel] / Pww[sel]  # scipy's csd(w, y) is E[conj(W) Y]: H = Y / W
    Hm = frequency_response(p, f[sel], ch, "w")
    wt = Pww[sel]
    num = float(np.sum(wt * (H * np.conj(Hm)).real))
    den = float(np.sqrt(np.sum(wt * np.abs(H) ** 2) * np.sum(wt * np.abs(Hm) ** 2)))
    if not den > 0:
        return []
    rho = num / den
    if rho >= _SIGN_CORR:
        return []
    lo, hi = float(f[sel][0]), float(f[sel][-1])
    return [Finding("sign", rec.label, ch, rho, "1",
                    f"{rec.label}: {ch}: the measured transfer from w at {lo:.2g}-{hi:.2g} Hz "
                    f"(below the first mode) has the opposite sign of the model's "
                    f"(correlation {rho:+.2f}): sensor mounted upside down or logged with the "
                    f"opposite sign? (positive is up; flip it with --scale {ch}=-1 in qcar-id "
                    "import)")]


def _check_clip_stuck(rec: Record, ch: str, x: np.ndarray) -> list[Finding]:
    lo, hi = float(np.min(x)), float(np.max(x))
    if lo == hi:
        return _clip_stuck_findings(rec, ch, lo, hi, None)
    starts, lengths = _runs(x)
    vals = x[starts]
    sides = {v: (int(np.sum((vals == v) & (lengths >= _CLIP_RUN))), int(np.sum(lengths[vals == v])))
             for v in (hi, lo)}
    k = int(np.argmax(lengths))
    return _clip_stuck_findings(rec, ch, lo, hi, (sides, (int(lengths[k]), float(vals[k]),
                                                          int(starts[k]))))


def _clip_stuck_findings(rec, ch: str, lo: float, hi: float, runs) -> list[Finding]:
    """The clipping and stuck findings from a channel's extremes and ``runs``: ``({value:
    (flat runs >= _CLIP_RUN, samples)} for hi and lo, (longest run, its value, its start))``."""
    out = []
    if lo == hi == 0.0:
        return []  # "measured but zero": the commands that need the channel say so
    if lo == hi:
        return [Finding("stuck", rec.label, ch, float(rec.n / rec.sample_rate_hz), "s",
                        f"{rec.label}: {ch}: one value ({lo:g} {_UNITS[ch]}) over the whole "
                        "record: sensor stuck or not connected?")]
    sides, (length, value, start) = runs
    for side, v in (("upper", hi), ("lower", lo)):
        n_runs, samples = sides[v]
        if n_runs >= _CLIP_RUNS:
            share = float(samples / rec.n)
            out.append(Finding("clipping", rec.label, ch, v, _UNITS[ch],
                               f"{rec.label}: {ch}: {n_runs} flat runs at its {side} extreme "
                               f"{v:g} {_UNITS[ch]} ({100 * share:.2g} % of the samples): "
                               "clipped at the sensor's or the ADC's range? Lower the "
                               "excitation or widen the range"))
    need = max(_STUCK_MIN, int(np.ceil(_STUCK_S * rec.sample_rate_hz)))
    if length >= need and value not in (lo, hi):
        dur = float(length / rec.sample_rate_hz)
        out.append(Finding("stuck", rec.label, ch, dur, "s",
                           f"{rec.label}: {ch}: one value ({value:g} {_UNITS[ch]}) for "
                           f"{dur:.3g} s ({length} samples from t = "
                           f"{start / rec.sample_rate_hz:.4g} s): sensor stuck, a dropout "
                           "or a held last value?"))
    return out


class _Extremes:
    """The first smallest and first largest sample of a channel fed in chunks, with their
    indices."""

    def __init__(self) -> None:
        self.lo, self.hi, self.i_lo, self.i_hi = np.inf, -np.inf, 0, 0

    def update(self, a: int, x: np.ndarray) -> None:
        if not x.size:
            return
        i, j = int(np.argmin(x)), int(np.argmax(x))
        if x[i] < self.lo:
            self.lo, self.i_lo = float(x[i]), a + i
        if x[j] > self.hi:
            self.hi, self.i_hi = float(x[j]), a + j


def _check_outlier(rec, ch: str, mean: float, std: float, ext: _Extremes) -> list[Finding]:
    if not std > 0:
        return []
    v, i = (ext.hi, ext.i_hi) if ext.hi - mean >= mean - ext.lo else (ext.lo, ext.i_lo)
    k = abs(v - mean) / std
    if not k > _OUTLIER_STD:
        return []
    return [Finding("outlier", rec.label, ch, v, _UNITS[ch],
                    f"{rec.label}: {ch}: sample {i} (t = {i / rec.sample_rate_hz:.6g} s) is "
                    f"{v:.6g} {_UNITS[ch]}, {k:.0f} standard deviations from the channel's mean: "
                    "a corrupt sample or a spike? It dominates every fit and score; remove it, "
                    "or keep it out with --start/--stop in qcar-id import")]


def check_record(rec: Record, params=None, channels=None, *, detrend: bool = False) -> list[Finding]:
    """Run every data check on one record.

    Parameters
    ----------
    rec : Record
        Channels in SI units.
    params : QuarterCarParams, str or None
        The model the data are checked against (a fit's start, an estimator's
        parameters): its modes set the sample-rate and sign checks, its masses
        the static load.  Default ``thesis-initial``.
    channels : sequence of str, optional
        Channels to check (default: every measured channel the record holds);
        ``w`` and ``w_dot`` are always checked when present.
    detrend : bool
        Offsets are removed already (the gravity warning then says so instead
        of suggesting ``--detrend``).

    Returns
    -------
    list of Finding
        Empty for a record that passes.

    Raises
    ------
    RecordError
        A sample rate below 1 Hz (a sample interval written as the rate).
    """
    if rec.n > CHUNKED_ABOVE:  # long records: no whole-record temporaries (runs, diffs)
        return check_lazy_record(_InMemory(rec), params, channels, detrend=detrend)
    p = load_params("thesis-initial" if params is None else params)
    out = _check_rate(rec, p)
    names = [c for c in (_MEASURED if channels is None else [*channels, "w", "w_dot"])
             if c in rec and c in _MEASURED]
    names = list(dict.fromkeys(names))
    memo: dict = {}  # w's segment DFTs, once for every channel's sign check
    for ch in names:
        x = np.asarray(rec[ch], dtype=float)
        if x.size == 0 or not np.all(np.isfinite(x)):
            continue
        if ch in ("a_s", "a_u"):
            out += _check_gravity(rec, ch, x, detrend)
        if ch == "F_t":
            out += _check_static(rec, x, p)
        if ch in ("a_s", "a_u", "x_s", "x_u") and "w" in rec and rec.n >= 16:
            out += _check_sign(rec, ch, p, memo)
        out += _check_clip_stuck(rec, ch, x)
        ext = _Extremes()
        ext.update(0, x)
        out += _check_outlier(rec, ch, float(np.mean(x)), float(np.std(x)), ext)
    return out


def check_records(records, params=None, channels=None, *, detrend: bool = False) -> list[Finding]:
    """:func:`check_record` on each record (:func:`check_lazy_record` on a
    :class:`~qcar_id.stream.LazyRecord`); the findings of all, in order."""
    # one record (Record or LazyRecord: both a RecordInfo) or several; not importing
    # qcar_id.stream for the test keeps it off a fit of records read whole (4 ms)
    recs = [records] if isinstance(records, RecordInfo) else list(records)
    out: list[Finding] = []
    for r in recs:
        check = check_record if isinstance(r, Record) else check_lazy_record
        out += check(r, params, channels, detrend=detrend)
    return out


#: Records longer than this (samples) are checked chunk by chunk (:func:`check_lazy_record`).
CHUNKED_ABOVE = 1 << 20


class _InMemory:
    """A :class:`~qcar_id.records.Record` seen as chunks (views), for :func:`check_lazy_record`."""

    def __init__(self, rec: Record) -> None:
        self.rec = rec
        self.n, self.sample_rate_hz, self.label = rec.n, rec.sample_rate_hz, rec.label

    def __contains__(self, name: str) -> bool:
        return name in self.rec

    def chunks(self, names, chunk=None):
        from .stream import STREAM_CHUNK

        chunk = STREAM_CHUNK if chunk is None else int(chunk)
        for a in range(0, self.n, chunk):
            yield a, {k: np.asarray(self.rec[k], dtype=float)[a:a + chunk] for k in names}


class _Runs:
    """The runs of equal values of a channel fed in chunks, in one pass: the flat runs and
    samples at its extremes so far (reset when an extreme moves: a run at the final extreme
    is closed while that value is the extreme), the extremes, and the first longest run
    (as :func:`_runs` on the whole channel)."""

    def __init__(self) -> None:
        self.lo, self.hi = np.inf, -np.inf
        self.at = {"hi": [0, 0], "lo": [0, 0]}
        self.best = (0, 0.0, 0)
        self.open: tuple[float, int, int] | None = None  # value, start, length

    def _close(self, vals: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> None:
        if not lengths.size:
            return
        for side, v in (("hi", self.hi), ("lo", self.lo)):
            on = vals == v
            self.at[side][0] += int(np.count_nonzero(on & (lengths >= _CLIP_RUN)))
            self.at[side][1] += int(np.sum(lengths[on]))
        k = int(np.argmax(lengths))
        if lengths[k] > self.best[0]:
            self.best = (int(lengths[k]), float(vals[k]), int(starts[k]))

    def update(self, a: int, x: np.ndarray) -> None:
        lo, hi = float(np.min(x)), float(np.max(x))
        if hi > self.hi:
            self.hi, self.at["hi"] = hi, [0, 0]
        if lo < self.lo:
            self.lo, self.at["lo"] = lo, [0, 0]
        starts, lengths = _runs(x)
        vals = x[starts]
        starts = starts + a
        if self.open is not None:
            v, s, n = self.open
            if vals[0] == v:
                starts[0], lengths[0] = s, lengths[0] + n
            else:
                self._close(np.array([v]), np.array([s]), np.array([n]))
        self._close(vals[:-1], starts[:-1], lengths[:-1])
        self.open = (float(vals[-1]), int(starts[-1]), int(lengths[-1]))

    def result(self):
        """The ``runs`` of :func:`_clip_stuck_findings`."""
        if self.open is not None:
            v, s, n = self.open
            self._close(np.array([v]), np.array([s]), np.array([n]))
            self.open = None
        return ({self.hi: tuple(self.at["hi"]), self.lo: tuple(self.at["lo"])}, self.best)


def check_lazy_record(rec, params=None, channels=None, *, detrend: bool = False,
                      chunk: int | None = None) -> list[Finding]:
    """:func:`check_record` on a record read in chunks (:class:`~qcar_id.stream.LazyRecord`).

    One pass over the channels: means, extremes, the Welch spectra of the sign
    check (averaged over the same segments as the whole-record check) and the
    runs of the clipping and stuck checks (carried across chunk boundaries).
    The findings equal :func:`check_record`'s (the figures to round-off).

    Parameters
    ----------
    rec : LazyRecord
    params, channels, detrend
        As :func:`check_record`.
    chunk : int, optional
        Samples per chunk (default :data:`qcar_id.stream.STREAM_CHUNK`).

    Returns
    -------
    list of Finding
    """
    from .stream import RunningStats, WelchAccumulator

    p = load_params("thesis-initial" if params is None else params)
    out = _check_rate(rec, p)
    names = [c for c in (_MEASURED if channels is None else [*channels, "w", "w_dot"])
             if c in rec and c in _MEASURED]
    names = list(dict.fromkeys(names))
    if not names:
        return out
    stats = {ch: RunningStats() for ch in names}
    f_hi, nper = _sign_band(rec, p)
    signed = [ch for ch in names if ch in ("a_s", "a_u", "x_s", "x_u")] \
        if "w" in rec and rec.n >= 16 and f_hi > 0 else []
    acc = None
    if signed:
        win = _hann(nper)
        acc = WelchAccumulator(1 + len(signed), win, nper - nper // 2)
    runs = {ch: _Runs() for ch in names}
    ext = {ch: _Extremes() for ch in names}
    read = list(dict.fromkeys(names + (["w"] if signed else [])))
    for a, x in rec.chunks(read, chunk):
        for ch in names:
            stats[ch].update(x[ch])
            runs[ch].update(a, x[ch])
            ext[ch].update(a, x[ch])
        if acc is not None:
            acc.update(np.vstack([x["w"], *[x[ch] for ch in signed]]))
    for ch in names:
        st = stats[ch]
        if ch in ("a_s", "a_u"):
            out += _check_gravity(rec, ch, np.array([st.mean]), detrend)
        if ch == "F_t":
            out += _check_static(rec, np.array([st.mean]), p)
        if ch in signed and stats["w"].min != stats["w"].max:
            j = 1 + signed.index(ch)
            f = acc.freqs(rec.sample_rate_hz)
            out += _sign_finding(rec, ch, p, f, acc.csd(0, 0, fs=rec.sample_rate_hz).real,
                                 acc.csd(0, j, fs=rec.sample_rate_hz), f_hi)
        out += _clip_stuck_findings(rec, ch, st.min, st.max,
                                    runs[ch].result() if st.min != st.max else None)
        std = float(np.sqrt(st.m2 / st.count)) if st.count else 0.0
        out += _check_outlier(rec, ch, st.mean, std, ext[ch])
    return out


def checks_report(findings) -> str:
    """The findings as ``warning:`` lines (pure; empty string for none).

    Parameters
    ----------
    findings : iterable of Finding or dict
        From :func:`check_records` (or their :meth:`Finding.to_dict`).
    """
    return "\n".join(f"warning: {f['message'] if isinstance(f, dict) else f.message}"
                     for f in findings)
