"""Random-record FRF (:func:`random_frf`): Welch H1, H2 and coherence from ``w``."""

from __future__ import annotations

import numpy as np

from ..errors import RecordError, UsageError
from .response import FRF_OUTPUTS, as_params, model_curve, model_response
from .result import FrfPoint, FrfResult

__all__ = ["random_frf"]


def random_frf(record, params=None, *, nperseg: int | None = None, noverlap: int | None = None,
               window: str = "hann", band_hz: tuple[float, float] = (0.5, 25.0),
               coherence_min: float = 0.95, chunk: int | None = None) -> FrfResult:
    """H1, H2 and coherence from ``w`` to each output of a random record (Welch).

    Parameters
    ----------
    record : Record or LazyRecord
        Needs ``w`` and at least one of ``a_s``, ``a_u``, ``F_t`` (``w_dot``
        is compared too).  A :class:`~qcar_id.stream.LazyRecord` is read in
        chunks, once (``qcar-id frf random``: bounded memory on long records; the
        Welch sums are those of the whole record to round-off).
    params : QuarterCarParams, preset name, file or dict, optional
        The model side (default: preset ``thesis``).
    nperseg : int, optional
        Welch segment length, samples (default: the power of two nearest 4 s,
        4096 at 1 kHz: 0.24 Hz resolution, 28 averages over 60 s).
    noverlap : int, optional
        Overlap, samples (default ``nperseg // 2``).
    window : str
        Window of :func:`scipy.signal.get_window` (default Hann).
    band_hz : (float, float)
        Frequencies reported, Hz (bins inside ``[lo, hi]``, ``hi`` capped at fs/2).
    coherence_min : float
        Coherence (in (0, 1]) a point needs to count in :meth:`FrfResult.summary`.
    chunk : int, optional
        Samples per chunk of a :class:`~qcar_id.stream.LazyRecord` (default
        :data:`qcar_id.stream.STREAM_CHUNK`).

    Returns
    -------
    FrfResult
        ``kind="random"``; ``measured`` is H1 (unbiased by output noise);
        each point also holds H2 and the coherence.
    """
    from scipy import signal

    from ..stream import LazyRecord

    if not 0 < coherence_min <= 1:  # NaN fails too
        raise UsageError(f"--coherence-min must lie in (0, 1], got {coherence_min!r}")
    record.require("w", purpose="the random-record FRF")
    outputs = [o for o in FRF_OUTPUTS if o in record]
    if not any(o in outputs for o in ("a_s", "a_u", "F_t")):
        record.require("a_s", "a_u", "F_t", purpose="the random-record FRF (at least one response)")
    lazy = None
    if isinstance(record, LazyRecord):  # one pass over the chunks: extremes and Welch sums
        lazy = _lazy_pass(record, outputs, nperseg, noverlap, window, chunk)
        extremes = lazy[1]
    else:
        extremes = {k: (float(np.min(record[k])), float(np.max(record[k])))
                    for k in ["w", *outputs, *(["F_d"] if "F_d" in record else [])]}
    if extremes["w"][0] == extremes["w"][1]:
        raise RecordError(f"{record.label}: channel w is constant ({extremes['w'][0]:g} m in all "
                          f"{record.n} samples): no road input, so no frequency response from it")
    flat = [o for o in outputs if extremes[o][0] == extremes[o][1]]
    if all(o in flat for o in outputs if o != "w_dot"):
        raise RecordError(f"{record.label}: every response channel "
                          f"({', '.join(o for o in outputs if o != 'w_dot')}) is constant: "
                          "nothing responds to w")
    outputs = [o for o in outputs if o not in flat]
    fs = record.sample_rate_hz
    nperseg = _segments(fs, nperseg, noverlap)[0]
    if nperseg < 16:
        raise UsageError(f"Welch segment must be >= 16 samples, got {nperseg}")
    if noverlap is None:
        noverlap = nperseg // 2
    if not 0 <= noverlap < nperseg:
        raise UsageError(f"overlap must lie in [0, nperseg = {nperseg}), got {noverlap}")
    if record.n < 2 * nperseg:
        raise RecordError(f"{record.label}: {record.n} samples ({record.duration_s:g} s) is too "
                          f"short for Welch segments of {nperseg} samples; need at least "
                          f"{2 * nperseg} (or a smaller --nperseg)")
    lo, hi = float(band_hz[0]), min(float(band_hz[1]), fs / 2)
    if not (0 <= lo < hi):
        raise UsageError(f"band must be LO < HI within [0, fs/2 = {fs / 2:g}] Hz, got {band_hz!r}")
    p = as_params(params)
    from .spectra import welch_spectra

    # every auto- and cross-spectrum in one pass over the segments (scipy.signal.csd's
    # conventions: detrend "constant", density, one-sided), a block of segments in memory
    if lazy is not None:
        sp = lazy[0]  # the columns: w, then every output (the flat ones too)
        col = {o: 1 + i for i, o in enumerate(o for o in FRF_OUTPUTS if o in record)}
        f = sp.freqs(fs)
    else:
        sp = welch_spectra([record["w"], *[record[o] for o in outputs]], nperseg,
                           noverlap=noverlap, window=window, fs=fs)
        col = {o: 1 + i for i, o in enumerate(outputs)}
        f = sp.f
    Pww = sp.csd(0, 0, fs=fs).real
    sel = (f >= lo) & (f <= hi) & (f > 0)
    if not sel.any():
        raise UsageError(f"no Welch frequency bin in the band {lo:g}..{hi:g} Hz "
                         f"(resolution {fs / nperseg:g} Hz)")
    if not np.all(Pww[sel] > 0):
        f0 = float(f[sel][np.argmin(Pww[sel] > 0)])
        raise RecordError(f"{record.label}: channel w has no power at {f0:g} Hz (inside the band "
                          f"{lo:g}..{hi:g} Hz): H1 = P_wy / P_ww is undefined there")
    ac = record.ft_ac_coupling_hz if "F_t" in outputs else None
    n_avg = 1 + (record.n - nperseg) // (nperseg - noverlap)
    n_eff = n_avg / _overlap_variance_factor(signal.get_window(window, nperseg), nperseg - noverlap)
    points: list[FrfPoint] = []
    est = {}
    for o in outputs:
        j = col[o]
        Pwy = sp.csd(0, j, fs=fs)  # scipy: conj(W) Y
        Pyy = sp.csd(j, j, fs=fs).real
        with np.errstate(divide="ignore", invalid="ignore"):
            h1 = Pwy / Pww
            h2 = Pyy / np.conj(Pwy)
            coh = np.abs(Pwy) ** 2 / (Pww * Pyy)
            eps = np.sqrt(np.clip(1 - coh, 0, None)) / (np.sqrt(coh) * np.sqrt(2 * n_eff))
        est[o] = (h1[sel], h2[sel], coh[sel], eps[sel],
                  model_response(p, f[sel], o, ft_ac_coupling_hz=ac))
    for o in outputs:
        h1, h2, coh, eps, hm = est[o]
        ref = "F_t" in est and o in ("a_s", "a_u")
        for i, fi in enumerate(f[sel]):
            points.append(FrfPoint(
                float(fi), o, complex(h1[i]), complex(hm[i]), coherence=float(coh[i]),
                h2=complex(h2[i]), random_error=float(eps[i]),
                measured_ref_F_t=complex(h1[i] / est["F_t"][0][i]) if ref else None,
                model_ref_F_t=complex(hm[i] / est["F_t"][4][i]) if ref else None))
    settings = {"method": "Welch H1 = P_wy/P_ww, H2 = P_yy/P_yw, coherence",
                "nperseg": nperseg, "noverlap": int(noverlap), "window": window,
                "averages": int(n_avg), "effective_averages": float(n_eff), "resolution_hz": fs / nperseg,
                "band_hz": [lo, hi], "coherence_min": float(coherence_min),
                "record": record.name}
    warns = [f"channel {o} is constant (a dead sensor?): left out" for o in flat]
    if float(band_hz[1]) > fs / 2:
        warns.append(f"band upper edge {float(band_hz[1]):g} Hz lies above fs/2 = {fs / 2:g} Hz: "
                     f"reported up to {fs / 2:g} Hz")
    k = int(np.argmax(Pww))
    if Pww[max(k - 3, 0):k + 4].sum() > 0.9 * Pww.sum():
        warns.append(f"w is narrow-band (over 90 % of its power within 3 bins of "
                     f"{f[k]:.4g} Hz): away from that frequency H1 only shows window leakage "
                     "of the sine; for a sine dwell use 'qcar-id frf sweep'")
    if "F_d" in record and extremes["F_d"] != (0.0, 0.0):
        warns.append("record has a non-zero F_d: it is not correlated with w, so it lowers "
                     "the coherence but does not bias H1")
    curve = model_curve(p, max(lo, fs / nperseg), hi, outputs, ac)
    return FrfResult("random", record.source or "<memory>", p, tuple(points), settings, (),
                     ac, curve, tuple(warns))


def _segments(fs: float, nperseg: int | None, noverlap: int | None) -> tuple[int, int]:
    """The Welch segment and overlap, samples, as :func:`random_frf` chooses them."""
    nperseg = int(2 ** round(np.log2(4 * fs))) if nperseg is None else int(nperseg)
    return nperseg, nperseg // 2 if noverlap is None else int(noverlap)


def _lazy_pass(record, outputs, nperseg, noverlap, window, chunk=None):
    """One pass over a :class:`~qcar_id.stream.LazyRecord`'s chunks: the Welch sums of ``w``
    and ``outputs`` (a :class:`~qcar_id.stream.WelchAccumulator`, or ``None`` when the
    segments are not valid: :func:`random_frf` then says why) and each channel's extremes."""
    from scipy.signal import get_window

    from ..stream import RunningStats, WelchAccumulator

    names = ["w", *outputs, *(["F_d"] if "F_d" in record and "F_d" not in outputs else [])]
    nper, nover = _segments(record.sample_rate_hz, nperseg, noverlap)
    acc = None
    if 16 <= nper and 0 <= nover < nper and record.n >= 2 * nper:
        acc = WelchAccumulator(1 + len(outputs), get_window(window, nper), nper - nover)
    st = {k: RunningStats() for k in names}
    for _, x in record.chunks(names, chunk):
        for k in names:
            st[k].update(x[k])
        if acc is not None:
            acc.update(np.vstack([x["w"], *[x[o] for o in outputs]]))
    return acc, {k: (s.min, s.max) for k, s in st.items()}


def _overlap_variance_factor(win, step: int) -> float:
    """Welch's variance inflation of overlapped segments: ``1 + 2 sum rho(k step)^2``
    with ``rho`` the window's normalised overlap correlation (Hann at 50 % overlap:
    ``rho = 1/6``, so the factor is 1.056)."""
    w2 = float(np.sum(win**2))
    tot, k = 1.0, 1
    while k * step < win.size:
        rho = float(np.sum(win[: win.size - k * step] * win[k * step:])) / w2
        tot += 2 * rho**2
        k += 1
    return tot

