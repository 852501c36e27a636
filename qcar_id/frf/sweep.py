"""Sine-dwell FRF (:func:`sweep_frf`): a least-squares sine fit per dwell record."""

from __future__ import annotations

import numpy as np

from .._progress import advance
from ..errors import RecordError, UsageError
from .response import FRF_OUTPUTS, as_params, model_curve, model_response
from .result import DwellFit, FrfPoint, FrfResult
from .sine import check_harmonics, dominant_frequency, fit_columns

__all__ = ["sweep_frf"]


def sweep_frf(records, params=None, *, settle_s: float = 0.0, min_periods: int = 3,
              harmonics: int = 5, quality_warn: float = 0.05, progress=None) -> FrfResult:
    """Frequency responses from sine dwells by least-squares Fourier coefficients.

    Parameters
    ----------
    records : Record or sequence of Record
        One record per dwell.  Each needs ``w`` and at least one of ``a_s``,
        ``a_u``, ``F_t`` (``w_dot`` is compared too; ``F_d`` is fitted and
        reported).  The excitation frequency is the attribute ``frequency_hz``,
        or the dominant frequency of ``w`` when absent (``frequency_source``).
    params : QuarterCarParams, preset name, file or dict, optional
        The model side (default: preset ``thesis``).
    settle_s : float
        Time skipped at each record's start before the analysis window, s
        (default 0: qcar-id and reference sweep records have their settling
        already cut off).  The window is the largest whole number of periods
        that fits after it, ending at the record's end.
    min_periods : int
        Fewest whole periods an analysis window may hold (else
        :class:`~qcar_id.errors.RecordError`, exit 3).
    harmonics : int
        Highest harmonic fitted, >= 1 (1: the fundamental alone; the harmonics
        2..K give the harmonic share).
    quality_warn : float
        A dwell whose quality (share of power outside the fundamental) exceeds
        this gets a warning.
    progress : qcar_id._progress.Steps, optional
        Told of each finished dwell; None: silent.

    Returns
    -------
    FrfResult
        ``kind="sweep"``; points for ``a_s``, ``a_u``, ``F_t``, ``w_dot``
        (those present) at each dwell, sorted by output then frequency.

    Raises
    ------
    RecordError
        A dwell without ``w`` or any response that varies, with fewer than
        ``min_periods`` whole periods after ``settle_s``, or whose ``w`` is
        not a sine at its stated frequency.  (A response channel that is
        constant over a dwell's window, a dead sensor, is left out of that
        dwell with a warning.)
    UsageError
        Bad settings (``harmonics < 1``, negative ``settle_s``...).
    """
    from ..records import Record

    if isinstance(records, Record):
        records = [records]
    records = list(records)
    if not records:
        raise UsageError("sweep FRF needs at least one dwell record")
    if not (np.isfinite(settle_s) and settle_s >= 0):
        raise UsageError(f"settle time must be >= 0 s, got {settle_s!r}")
    if int(min_periods) < 1:
        raise UsageError(f"min_periods must be >= 1, got {min_periods!r}")
    harmonics = check_harmonics(harmonics)
    p = as_params(params)
    dwells: list[DwellFit] = []
    warns: list[str] = []
    dead: dict[str, list[str]] = {}
    for rec in records:
        dwells.append(_fit_dwell(rec, settle_s, int(min_periods), harmonics, warns, dead))
        advance(progress, rec.name.strip('/') or rec.label)
    for ch, names in dead.items():
        warns.insert(0, f"channel {ch} is constant over the analysis window of "
                        f"{_names(names)} (a dead sensor?): left out there")
    dwells.sort(key=lambda d: d.frequency_hz)
    acs = {d.ft_ac_coupling_hz for d in dwells if "F_t" in d.channels}
    if len(acs) > 1:
        warns.append(f"dwells differ in F_t AC coupling ({sorted(acs, key=str)} Hz); "
                     "each dwell's own corner is used for its model F_t")
    ac_common = next(iter(acs)) if len(acs) == 1 else None
    points: list[FrfPoint] = []
    outputs = [o for o in FRF_OUTPUTS if any(o in d.channels for d in dwells)]
    for o in outputs:
        for d in dwells:
            if o not in d.channels:
                continue
            f = d.frequency_hz
            W = d.channels["w"].phasor
            Y = d.channels[o].phasor
            h_mod = complex(model_response(p, [f], o, ft_ac_coupling_hz=d.ft_ac_coupling_hz)[0])
            mref = cref = None
            if o in ("a_s", "a_u") and "F_t" in d.channels:
                ft_mod = complex(model_response(p, [f], "F_t",
                                                ft_ac_coupling_hz=d.ft_ac_coupling_hz)[0])
                mref = Y / d.channels["F_t"].phasor
                cref = h_mod / ft_mod
            points.append(FrfPoint(f, o, Y / W, h_mod, dwell=d.name,
                                   quality=d.channels[o].outside_share,
                                   measured_ref_F_t=mref, model_ref_F_t=cref))
    for d in dwells:
        if d.quality > quality_warn:
            worst = max((k for k in d.channels if k != "F_d"),
                        key=lambda k: d.channels[k].outside_share)
            warns.append(f"{d.name} ({d.frequency_hz:g} Hz): {100 * d.quality:.1f} % of the "
                         f"power of {worst} lies outside the fundamental (limit "
                         f"{100 * quality_warn:g} %): distortion or noise")
    fmin, fmax = dwells[0].frequency_hz, dwells[-1].frequency_hz
    curve = model_curve(p, fmin / 1.25, fmax * 1.25, outputs, ac_common)
    src = records[0].source or "<memory>"
    harm = f"harmonics 2..{harmonics}" if harmonics > 1 else "no harmonics"
    settings = {"method": "least-squares sine fit (offset, linear trend, fundamental, "
                          f"{harm}) over whole periods",
                "settle_s": float(settle_s), "min_periods": int(min_periods),
                "harmonics": int(harmonics), "quality_warn": float(quality_warn)}
    return FrfResult("sweep", src, p, tuple(points), settings, tuple(dwells), ac_common,
                     curve, tuple(warns))


def _names(names) -> str:
    return ", ".join(names[:4]) + (f" and {len(names) - 4} more" if len(names) > 4 else "")


def _fit_dwell(rec, settle_s, min_periods, harmonics, warns, dead) -> DwellFit:
    (w,) = rec.require("w", purpose="the sine-dwell FRF")
    responses = [o for o in ("a_s", "a_u", "F_t") if o in rec]
    if not responses:
        rec.require("a_s", "a_u", "F_t", purpose="the sine-dwell FRF (at least one response)")
    fs = rec.sample_rate_hz
    n0 = int(np.ceil(settle_s * fs - 1e-9))
    avail = rec.n - n0
    if avail < 4:
        raise RecordError(f"{rec.label}: only {max(avail, 0)} samples after the settling time "
                          f"{settle_s:g} s (record {rec.duration_s:g} s)")
    w_f = dominant_frequency(w[n0:], fs, rec.label)
    if rec.frequency_hz is not None:
        f, src = rec.frequency_hz, "attribute"
    else:
        f, src = w_f, "estimated"
    if not (0 < f < fs / 2):
        raise RecordError(f"{rec.label}: dwell frequency {f:g} Hz outside (0, fs/2 = {fs / 2:g}) Hz")
    periods = int(np.floor(avail * f / fs + 1e-9))
    if periods < min_periods:
        raise RecordError(
            f"{rec.label}: only {periods} whole period(s) of {f:g} Hz after the settling time "
            f"{settle_s:g} s ({avail / fs:g} s of {rec.duration_s:g} s left); need at least "
            f"{min_periods}")
    n_win = min(int(round(periods * fs / f)), avail)
    start = rec.n - n_win
    # a response that does not move at all (a dead sensor) has no phasor to divide by W
    flat = [ch for ch in (*responses, "w_dot") if ch in rec and np.ptp(rec[ch][start:]) == 0]
    for ch in flat:
        dead.setdefault(ch, []).append(rec.name)
    if all(ch in flat for ch in responses):
        raise RecordError(f"{rec.label}: every response channel ({', '.join(responses)}) is "
                          f"constant over the analysis window ({n_win} samples): nothing "
                          "responds to w")
    responses = [o for o in responses if o not in flat]
    ac = rec.ft_ac_coupling_hz if "F_t" in responses else None
    names = [ch for ch in ("w", *responses, "w_dot", "F_d")
             if ch in rec and ch not in flat and not (ac and ch == "F_t")]
    X = np.column_stack([rec[ch][start:] for ch in names])
    fits = dict(zip(names, fit_columns(X, fs=fs, frequency_hz=f, harmonics=harmonics),
                    strict=True))
    if ac:  # the AC coupling's own start-up transient decays as exp(-2 pi f_c t)
        fits["F_t"] = fit_columns(rec["F_t"][start:, None], fs=fs, frequency_hz=f,
                                   harmonics=harmonics, decay_rate=2 * np.pi * ac)[0]
    fits = {ch: fits[ch] for ch in ("w", *responses, "w_dot", "F_d") if ch in fits}
    if fits["w"].amplitude == 0.0 or fits["w"].outside_share > 0.5:
        out_pct = 100 * (1.0 if fits["w"].amplitude == 0.0 else fits["w"].outside_share)
        if src == "estimated":  # f is w's own dominant frequency: name it once
            raise RecordError(
                f"{rec.label}: channel w is not a sine: the record has no attribute "
                f"frequency_hz and the strongest sine in w, at {f:.4g} Hz, carries only "
                f"{100 - out_pct:.0f} % of its power (limit 50 %); for a random record use "
                "'qcar-id frf random'")
        raise RecordError(
            f"{rec.label}: channel w is not a sine at {f:g} Hz (attribute frequency_hz): "
            f"{out_pct:.0f} % of its power lies outside that frequency (limit 50 %); w's "
            f"dominant frequency is {w_f:.4g} Hz; for a random record use 'qcar-id frf random'")
    if src == "attribute" and abs(w_f - f) > max(0.25 * fs / n_win, 1e-3 * f):
        warns.append(f"{rec.name}: attribute frequency_hz = {f:g} Hz but w's dominant "
                     f"frequency is {w_f:.5g} Hz")
    return DwellFit(rec.name, float(f), src, float(w_f), periods, start / fs, n_win, ac, fits)

