"""Measured frequency responses against the model (thesis sec. 5.4, Fig. 5-11).

Two estimators, one result type (:class:`FrfResult`):

* :func:`sweep_frf` -- sine dwells.  For each dwell record the complex
  Fourier coefficient at the excitation frequency of ``w`` and of every
  response channel is found by a **least-squares sine fit** over a whole
  number of periods after a settling time.  The fit also carries an offset,
  a linear trend and harmonics 2..K of the excitation.  Why a fit and not an
  exact DFT bin: a DFT bin is exact only when the window holds a whole number
  of periods in a whole number of samples (not so for 7.3 Hz at 1 kHz), and
  it leaks an accelerometer bias drift or the slowly decaying transient of an
  AC-coupled load cell into the fundamental; the fit is exact for any window
  length and keeps offset, trend and harmonics out of the fundamental.  For
  an AC-coupled ``F_t`` the fit also carries the high-pass's own start-up
  transient ``exp(-2 pi f_c t)``.  The
  measured response of output ``y`` is ``Y / W`` (complex coefficients), so
  the amplitude of ``w`` and a small frequency error cancel.
* :func:`random_frf` -- random records.  Welch averaging
  (:func:`scipy.signal.csd`, :func:`scipy.signal.welch`): ``H1 = P_wy / P_ww``
  (unbiased by output noise), ``H2 = P_yy / P_yw`` (unbiased by input noise)
  and the coherence ``|P_wy|^2 / (P_ww P_yy)``.

The model side is the closed-form transfer function
:func:`qcar_id.model.frequency_response` from ``w`` (with ``w' = s w``).  When a
record's ``F_t`` is AC-coupled (dataset attribute ``ac_coupling_hz``,
:attr:`qcar_id.records.Record.ft_ac_coupling_hz`) the model ``F_t`` response is
multiplied by the same first-order high-pass ``s / (s + 2 pi f_c)``, so the
comparison is like for like (0.1 Hz coupling turns the phase by 1.9 degrees
at 3 Hz and 11 degrees at 0.5 Hz).

Conventions: magnitude in SI units of the output per metre of ``w``
((m/s^2)/m, N/m, (m/s)/m); phase of the output relative to ``w`` in degrees
within (-180, 180]; a phasor ``X`` means the signal ``Re(X exp(j 2 pi f t))``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import RecordError, UsageError
from .params import QuarterCarParams, load_params

__all__ = [
    "FRF_OUTPUTS",
    "ChannelFit",
    "DwellFit",
    "FrfPoint",
    "FrfResult",
    "fit_sine",
    "frf_report",
    "model_response",
    "plot_frf",
    "random_frf",
    "sweep_frf",
]

#: Responses to ``w`` that the FRF reports, in plotting order (when present).
FRF_OUTPUTS: tuple[str, ...] = ("a_s", "a_u", "F_t", "w_dot")
#: SI unit of each response per metre of ``w``.
_PER_M = {"a_s": "(m/s^2)/m", "a_u": "(m/s^2)/m", "F_t": "N/m", "w_dot": "(m/s)/m"}
SCHEMA = "qcar-id.frf/1"


def _wrap_deg(x):
    """Degrees wrapped into (-180, 180]."""
    return 180.0 - np.mod(180.0 - np.asarray(x, dtype=float), 360.0)


def _phase_deg(z) -> float:
    return float(_wrap_deg(np.degrees(np.angle(z))))


# --- model ---------------------------------------------------------------------------

def model_response(p: QuarterCarParams, f_hz, output: str, *,
                   ft_ac_coupling_hz: float | None = None) -> np.ndarray:
    """Model response of ``output`` to ``w`` at ``f_hz``, as the record measures it.

    Parameters
    ----------
    p : QuarterCarParams
        The car (SI units).
    f_hz : array_like
        Frequencies, Hz.
    output : str
        ``a_s``, ``a_u``, ``F_t`` (or any :data:`qcar_id.model.OUTPUTS`), or
        ``w_dot`` (``j 2 pi f``: checks the record's ``w_dot`` channel).
    ft_ac_coupling_hz : float, optional
        Corner (Hz) of the first-order high-pass ``s / (s + 2 pi f_c)`` of an
        AC-coupled ``F_t`` record channel; applied to ``F_t`` only.

    Returns
    -------
    ndarray of complex
        Output per metre of ``w`` (SI).
    """
    from .model import frequency_response

    f = np.asarray(f_hz, dtype=float)
    s = 2j * np.pi * f
    if output == "w_dot":
        return s.astype(complex)
    h = frequency_response(p, f, output, "w")
    if output == "F_t" and ft_ac_coupling_hz:
        h = h * s / (s + 2 * np.pi * ft_ac_coupling_hz)
    return h


# --- sine fit ------------------------------------------------------------------------

@dataclass(frozen=True)
class ChannelFit:
    """Least-squares sine fit of one channel over a dwell's analysis window."""

    phasor: complex
    """Complex Fourier coefficient at the excitation frequency: the fundamental
    is ``Re(phasor exp(j 2 pi f t))``, channel's SI unit, ``t`` from the window start."""
    offset: float
    """Fitted constant (bias) over the window, SI unit."""
    outside_share: float
    """Share of the channel's power (offset and linear trend removed) outside the
    fundamental: harmonics plus everything else (noise, non-periodic), 0..1."""
    harmonic_share: float
    """Share of that power in harmonics 2..K of the excitation, 0..1."""

    @property
    def amplitude(self) -> float:
        """Amplitude of the fundamental, SI unit."""
        return float(abs(self.phasor))


def _check_harmonics(harmonics) -> int:
    """``harmonics`` as an int >= 1 (1: the fundamental alone), else a UsageError."""
    try:
        h = int(harmonics)
    except (TypeError, ValueError, OverflowError):
        h = None
    if isinstance(harmonics, bool) or h is None or h != harmonics or h < 1:
        raise UsageError(f"--harmonics (highest harmonic fitted) must be an integer >= 1 "
                         f"(1: the fundamental alone), got {harmonics!r}")
    return h


def fit_sine(x, *, fs: float, frequency_hz: float, harmonics: int = 5) -> ChannelFit:
    """Least-squares fit of offset + linear trend + fundamental + harmonics.

    Parameters
    ----------
    x : array_like
        Samples over the analysis window (a whole number of periods), any unit.
    fs : float
        Sample rate, Hz.
    frequency_hz : float
        Excitation (fundamental) frequency, Hz.
    harmonics : int
        Highest harmonic fitted (>= 1); harmonics at or above ``fs/2`` are left out.

    Returns
    -------
    ChannelFit
        Phasor and offset in the unit of ``x``; shares 0..1.

    Raises
    ------
    UsageError
        ``harmonics`` is not an integer >= 1.
    """
    x = np.asarray(x, dtype=float)
    return _fit_columns(x[:, None], fs=fs, frequency_hz=frequency_hz,
                        harmonics=_check_harmonics(harmonics))[0]


def _fit_columns(X, *, fs: float, frequency_hz: float, harmonics: int,
                 decay_rate: float | None = None) -> list[ChannelFit]:
    """:func:`fit_sine` of each column of ``X`` (one least-squares solve).

    ``decay_rate`` (1/s) adds the column ``exp(-decay_rate t)``: the start-up
    transient of a first-order high-pass (AC coupling, ``2 pi f_c``), removed
    with the offset and trend rather than counted as distortion.
    """
    n = X.shape[0]
    t = np.arange(n) / fs
    om = 2 * np.pi * frequency_hz
    ks = [k for k in range(1, harmonics + 1) if k == 1 or k * frequency_hz < fs / 2]
    tau = (t - t.mean()) / max(t[-1] - t[0], 1.0 / fs)  # trend column of order 1
    cols = [np.ones(n), tau]
    if decay_rate and decay_rate * n / fs > 0.05:  # slower: offset and trend absorb it
        cols.append(np.exp(-decay_rate * t))
    nb = len(cols)  # background columns: offset, trend (, decay)
    for k in ks:
        cols += [np.cos(k * om * t), np.sin(k * om * t)]
    M = np.column_stack(cols)
    # normal equations: the sines are near-orthogonal over whole periods (condition of
    # M^T M ~ 12; up to ~1e7 with a slow decay column, whose ill-conditioning stays among
    # the background columns), as accurate as QR here and far cheaper
    C = np.linalg.solve(M.T @ M, M.T @ X)
    out = []
    for j in range(X.shape[1]):
        x, c = X[:, j], C[:, j]
        detr = x - M[:, :nb] @ c[:nb]
        fund = M[:, nb:nb + 2] @ c[nb:nb + 2]
        harm = M[:, nb + 2:] @ c[nb + 2:] if len(ks) > 1 else np.zeros(n)
        p_tot = float(np.mean(detr**2))
        if p_tot == 0.0:
            share = harm_share = 0.0
        else:
            share = float(np.mean((detr - fund) ** 2) / p_tot)
            harm_share = float(np.mean(harm**2) / p_tot)
        # x = a cos + b sin = Re((a - j b) e^{j om t}); the offset is the mean level
        out.append(ChannelFit(complex(c[nb], -c[nb + 1]), float(c[0]), share, harm_share))
    return out


def _dominant_frequency(w, fs: float, label: str) -> float:
    """Frequency of the strongest sine in ``w``: FFT peak refined by the LS fit, Hz."""
    from scipy.optimize import minimize_scalar

    w = np.asarray(w, dtype=float) - np.mean(w)
    n = w.size
    nfft = 1 << int(np.ceil(np.log2(8 * n)))
    spec = np.abs(np.fft.rfft(w * np.hanning(n), nfft))
    spec[0] = 0.0
    k = int(np.argmax(spec))
    if k == 0 or spec[k] == 0.0:
        raise RecordError(f"{label}: channel w has no oscillation; cannot find a dwell frequency")
    df = fs / nfft
    t = np.arange(n) / fs

    def neg_power(f):  # minus the power explained by [1, cos, sin] at f: least residual
        M = np.column_stack([np.ones(n), np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)])
        b = M.T @ w
        return -float(np.linalg.solve(M.T @ M, b) @ b)

    lo, hi = max((k - 4) * df, df / 4), min((k + 4) * df, fs / 2)
    res = minimize_scalar(neg_power, bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-9 * fs})
    return float(res.x)


# --- result --------------------------------------------------------------------------

@dataclass(frozen=True)
class DwellFit:
    """One sine dwell: frequency, analysis window and the fit of each channel."""

    name: str
    """Record (group) name."""
    frequency_hz: float
    """Excitation frequency used, Hz."""
    frequency_source: str
    """``"attribute"`` (record attribute ``frequency_hz``) or ``"estimated"``
    (dominant frequency of ``w``)."""
    w_frequency_hz: float
    """Dominant frequency of ``w`` found in the window, Hz (a check on the attribute)."""
    periods: int
    """Whole periods in the analysis window."""
    start_s: float
    """Start of the analysis window from the record start, s."""
    samples: int
    """Samples in the analysis window."""
    ft_ac_coupling_hz: float | None
    """AC-coupling corner of the record's ``F_t``, Hz (``None``: DC-coupled)."""
    channels: dict[str, ChannelFit]
    """Sine fit of ``w`` and of each response channel present."""

    @property
    def quality(self) -> float:
        """Worst (largest) share of power outside the fundamental over ``w`` and the
        responses: 0 for a clean sine, rises with distortion and noise."""
        vals = [c.outside_share for k, c in self.channels.items() if k != "F_d"]
        return float(max(vals)) if vals else float("nan")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: frequencies in Hz, ``start_s`` in s, per channel amplitude
        and offset in the channel's SI unit, phase in degrees, shares 0..1."""
        return {
            "name": self.name, "frequency_hz": self.frequency_hz,
            "frequency_source": self.frequency_source, "w_frequency_hz": self.w_frequency_hz,
            "periods": self.periods, "start_s": self.start_s, "samples": self.samples,
            "ft_ac_coupling_hz": self.ft_ac_coupling_hz, "quality": self.quality,
            "channels": {
                k: {"amplitude": c.amplitude, "phase_deg": _phase_deg(c.phasor),
                    "offset": c.offset, "outside_share": c.outside_share,
                    "harmonic_share": c.harmonic_share}
                for k, c in self.channels.items()
            },
        }


@dataclass(frozen=True)
class FrfPoint:
    """One output at one frequency: measured against model."""

    frequency_hz: float
    """Frequency, Hz."""
    output: str
    """Response channel (``a_s``, ``a_u``, ``F_t``, ``w_dot``)."""
    measured: complex
    """Measured response per metre of ``w`` (sweep: ``Y/W``; random: H1), SI."""
    model: complex
    """Model response per metre of ``w`` (``F_t`` with the record's AC coupling), SI."""
    dwell: str | None = None
    """Sweep: the dwell record it came from."""
    quality: float | None = None
    """Sweep: share of the output's power outside the fundamental in that dwell."""
    coherence: float | None = None
    """Random: coherence between ``w`` and the output, 0..1."""
    h2: complex | None = None
    """Random: the H2 estimate ``P_yy / P_yw``, SI."""
    random_error: float | None = None
    """Random: normalised random error of ``|H1|`` (one standard deviation, also
    the phase's in rad), ``sqrt(1 - g^2) / (|g| sqrt(2 n_d))`` (Bendat & Piersol)
    with ``n_d`` the overlap-corrected number of averages."""
    measured_ref_F_t: complex | None = None
    """Accelerations: measured response relative to ``F_t`` (``Y / F_t``), (m/s^2)/N."""
    model_ref_F_t: complex | None = None
    """Accelerations: model response relative to ``F_t``, (m/s^2)/N."""

    @property
    def magnitude_ratio_db(self) -> float:
        """``20 log10(|measured| / |model|)``, dB."""
        return float(20 * np.log10(abs(self.measured) / abs(self.model)))

    @property
    def phase_diff_deg(self) -> float:
        """Phase of measured minus model, degrees in (-180, 180]."""
        return _phase_deg(self.measured / self.model)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: magnitudes in SI units per metre of ``w``, phases in
        degrees in (-180, 180], ratio in dB, frequency in Hz."""

        def mp(z):
            return {"magnitude": float(abs(z)), "phase_deg": _phase_deg(z)}

        meas, mod = mp(self.measured), mp(self.model)
        if self.measured_ref_F_t is not None:
            meas["phase_rel_F_t_deg"] = _phase_deg(self.measured_ref_F_t)
            mod["phase_rel_F_t_deg"] = _phase_deg(self.model_ref_F_t)
        d: dict[str, Any] = {"frequency_hz": self.frequency_hz, "output": self.output,
                             "unit": _PER_M.get(self.output, "SI/m"),
                             "measured": meas, "model": mod,
                             "magnitude_ratio_db": self.magnitude_ratio_db,
                             "phase_diff_deg": self.phase_diff_deg}
        if self.dwell is not None:
            d["dwell"] = self.dwell
            d["quality"] = self.quality
        if self.coherence is not None:
            d["coherence"] = self.coherence
            d["h2"] = mp(self.h2)
            d["random_error"] = self.random_error
        return d


@dataclass(frozen=True)
class FrfResult:
    """Measured frequency responses from ``w`` beside the model's.

    Build with :func:`sweep_frf` or :func:`random_frf`; print with
    :func:`frf_report`, plot with :func:`plot_frf`.
    """

    kind: str
    """``"sweep"`` or ``"random"``."""
    source: str
    """File (or record label) the records came from."""
    params: QuarterCarParams
    """Parameters of the model side."""
    points: tuple[FrfPoint, ...]
    """One per output and frequency, ordered by output then frequency."""
    settings: dict[str, Any]
    """Estimator settings used (method, settling, Welch segment...)."""
    dwells: tuple[DwellFit, ...] = ()
    """Sweep: per-dwell fit and quality."""
    ft_ac_coupling_hz: float | None = None
    """AC coupling applied to the model ``F_t`` (of the records), Hz."""
    model_curve: dict[str, Any] = field(default_factory=dict)
    """Model on a dense log grid for plotting: ``frequency_hz`` (array) and one
    complex array per output."""
    warnings: tuple[str, ...] = ()
    """Things a user should look at (low-quality dwells, frequency mismatch)."""

    @property
    def outputs(self) -> list[str]:
        """Outputs present, in :data:`FRF_OUTPUTS` order."""
        have = {p.output for p in self.points}
        return [o for o in FRF_OUTPUTS if o in have]

    def summary(self) -> dict[str, dict[str, float]]:
        """Worst deviation from the model per output.

        Returns
        -------
        dict
            Per output: ``points`` (count), ``max_abs_magnitude_db`` (dB) and
            ``max_abs_phase_deg`` (degrees), over all points (random: over the
            points with coherence >= ``settings["coherence_min"]``; NaN when none).
        """
        cmin = self.settings.get("coherence_min")
        out: dict[str, dict[str, float]] = {}
        for o in self.outputs:
            pts = [p for p in self.points if p.output == o
                   and (cmin is None or p.coherence is None or p.coherence >= cmin)]
            if not pts:
                out[o] = {"points": 0, "max_abs_magnitude_db": float("nan"),
                          "max_abs_phase_deg": float("nan")}
                continue
            out[o] = {"points": len(pts),
                      "max_abs_magnitude_db": max(abs(p.magnitude_ratio_db) for p in pts),
                      "max_abs_phase_deg": max(abs(p.phase_diff_deg) for p in pts)}
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready document (schema ``qcar-id.frf/1``).

        Returns
        -------
        dict
            ``points`` (magnitudes in SI units per metre of ``w``, phases in
            degrees), ``dwells``, ``settings``, ``summary``, ``warnings``,
            ``model_curve`` (frequencies in Hz).
        """
        mc = self.model_curve
        curve = {}
        if mc:
            curve = {"frequency_hz": np.asarray(mc["frequency_hz"]).tolist()}
            for o in self.outputs:
                if o in mc:
                    h = np.asarray(mc[o])
                    curve[o] = {"magnitude": np.abs(h).tolist(),
                                "phase_deg": _wrap_deg(np.degrees(np.angle(h))).tolist()}
        return {
            "schema": SCHEMA,
            "kind": self.kind,
            "source": self.source,
            "params": self.params.to_dict(),
            "settings": self.settings,
            "ft_ac_coupling_hz": self.ft_ac_coupling_hz,
            "conventions": {
                "magnitude": "SI unit of the output per metre of w",
                "phase_deg": "phase of the output relative to w, degrees in (-180, 180]",
                "phase_rel_F_t_deg": "accelerations: phase relative to F_t (as thesis Fig. 5-11)",
                "quality": "share of the output's power outside the fundamental (sweep)",
            },
            "points": [p.to_dict() for p in self.points],
            "dwells": [d.to_dict() for d in self.dwells],
            "summary": self.summary(),
            "warnings": list(self.warnings),
            "model_curve": curve,
        }

    def to_json(self, indent: int | None = 2) -> str:
        """Strict JSON text of :meth:`to_dict` (NaN as null).

        Parameters
        ----------
        indent : int or None
            Indentation (``None``: one line).

        Returns
        -------
        str
        """
        from ._io import dumps

        return dumps(self.to_dict(), indent=indent)

    def to_pandas(self):
        """One row per point.

        Returns
        -------
        pandas.DataFrame
            ``frequency_hz`` (Hz), ``output``, measured and model magnitude (SI
            per metre of ``w``) and phase (degrees), their ratio (dB) and
            difference (degrees); sweep: ``dwell``, ``quality`` (0..1) and the
            accelerations' phases relative to ``F_t``; random: ``coherence``,
            H2 magnitude and phase, ``random_error``.
        """
        import pandas as pd

        rows = []
        for p in self.points:
            r = {"frequency_hz": p.frequency_hz, "output": p.output,
                 "measured_magnitude": abs(p.measured), "measured_phase_deg": _phase_deg(p.measured),
                 "model_magnitude": abs(p.model), "model_phase_deg": _phase_deg(p.model),
                 "magnitude_ratio_db": p.magnitude_ratio_db, "phase_diff_deg": p.phase_diff_deg}
            if self.kind == "sweep":
                r["dwell"] = p.dwell
                r["quality"] = p.quality
                r["measured_phase_rel_F_t_deg"] = (_phase_deg(p.measured_ref_F_t)
                                                   if p.measured_ref_F_t is not None else np.nan)
                r["model_phase_rel_F_t_deg"] = (_phase_deg(p.model_ref_F_t)
                                                if p.model_ref_F_t is not None else np.nan)
            else:
                r["coherence"] = p.coherence
                r["h2_magnitude"] = abs(p.h2)
                r["h2_phase_deg"] = _phase_deg(p.h2)
                r["random_error"] = p.random_error
            rows.append(r)
        return pd.DataFrame(rows)


def _params(params) -> QuarterCarParams:
    return load_params("thesis" if params is None else params)


def _curve(p, f_lo, f_hi, outputs, ac_hz, n=240) -> dict[str, Any]:
    f = np.logspace(np.log10(f_lo), np.log10(f_hi), n)
    d: dict[str, Any] = {"frequency_hz": f}
    for o in outputs:
        d[o] = model_response(p, f, o, ft_ac_coupling_hz=ac_hz)
    return d


# --- sine sweep ----------------------------------------------------------------------

def sweep_frf(records, params=None, *, settle_s: float = 0.0, min_periods: int = 3,
              harmonics: int = 5, quality_warn: float = 0.05) -> FrfResult:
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
    from .records import Record

    if isinstance(records, Record):
        records = [records]
    records = list(records)
    if not records:
        raise UsageError("sweep FRF needs at least one dwell record")
    if not (np.isfinite(settle_s) and settle_s >= 0):
        raise UsageError(f"settle time must be >= 0 s, got {settle_s!r}")
    if int(min_periods) < 1:
        raise UsageError(f"min_periods must be >= 1, got {min_periods!r}")
    harmonics = _check_harmonics(harmonics)
    p = _params(params)
    dwells: list[DwellFit] = []
    warns: list[str] = []
    dead: dict[str, list[str]] = {}
    for rec in records:
        dwells.append(_fit_dwell(rec, settle_s, int(min_periods), harmonics, warns, dead))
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
    curve = _curve(p, fmin / 1.25, fmax * 1.25, outputs, ac_common)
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
    w_f = _dominant_frequency(w[n0:], fs, rec.label)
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
    fits = dict(zip(names, _fit_columns(X, fs=fs, frequency_hz=f, harmonics=harmonics),
                    strict=True))
    if ac:  # the AC coupling's own start-up transient decays as exp(-2 pi f_c t)
        fits["F_t"] = _fit_columns(rec["F_t"][start:, None], fs=fs, frequency_hz=f,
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


# --- random records ------------------------------------------------------------------

def random_frf(record, params=None, *, nperseg: int | None = None, noverlap: int | None = None,
               window: str = "hann", band_hz: tuple[float, float] = (0.5, 25.0),
               coherence_min: float = 0.95) -> FrfResult:
    """H1, H2 and coherence from ``w`` to each output of a random record (Welch).

    Parameters
    ----------
    record : Record
        Needs ``w`` and at least one of ``a_s``, ``a_u``, ``F_t`` (``w_dot``
        is compared too).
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

    Returns
    -------
    FrfResult
        ``kind="random"``; ``measured`` is H1 (unbiased by output noise);
        each point also holds H2 and the coherence.
    """
    from scipy import signal

    if not 0 < coherence_min <= 1:  # NaN fails too
        raise UsageError(f"--coherence-min must lie in (0, 1], got {coherence_min!r}")
    (w,) = record.require("w", purpose="the random-record FRF")
    outputs = [o for o in FRF_OUTPUTS if o in record]
    if not any(o in outputs for o in ("a_s", "a_u", "F_t")):
        record.require("a_s", "a_u", "F_t", purpose="the random-record FRF (at least one response)")
    if np.ptp(w) == 0:
        raise RecordError(f"{record.label}: channel w is constant ({w[0]:g} m in all {record.n} "
                          "samples): no road input, so no frequency response from it")
    flat = [o for o in outputs if np.ptp(record[o]) == 0]
    if all(o in flat for o in outputs if o != "w_dot"):
        raise RecordError(f"{record.label}: every response channel "
                          f"({', '.join(o for o in outputs if o != 'w_dot')}) is constant: "
                          "nothing responds to w")
    outputs = [o for o in outputs if o not in flat]
    fs = record.sample_rate_hz
    if nperseg is None:
        nperseg = int(2 ** round(np.log2(4 * fs)))
    nperseg = int(nperseg)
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
    p = _params(params)
    kw = dict(fs=fs, window=window, nperseg=nperseg, noverlap=noverlap, detrend="constant")
    f, Pww = signal.welch(w, **kw)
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
        y = record[o]
        _, Pwy = signal.csd(w, y, **kw)  # scipy: conj(W) Y
        _, Pyy = signal.welch(y, **kw)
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
    if "F_d" in record and np.any(record["F_d"] != 0):
        warns.append("record has a non-zero F_d: it is not correlated with w, so it lowers "
                     "the coherence but does not bias H1")
    curve = _curve(p, max(lo, fs / nperseg), hi, outputs, ac)
    return FrfResult("random", record.source or "<memory>", p, tuple(points), settings, (),
                     ac, curve, tuple(warns))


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


# --- report and plot -----------------------------------------------------------------

def frf_report(result: FrfResult) -> str:
    """Plain-text table of an :class:`FrfResult` (pure: no I/O).

    Parameters
    ----------
    result : FrfResult
        From :func:`sweep_frf` or :func:`random_frf`.

    Returns
    -------
    str
        Per output: frequency (Hz), measured and model magnitude (SI per metre
        of ``w``), their ratio (dB), phases and difference (degrees), quality
        (%) or coherence; then the worst deviations and the warnings.
    """
    r = result
    lines = [f"frequency response from w ({r.kind}): {r.source}",
             f"model: {json.dumps(r.params.to_dict())}",
             f"method: {r.settings.get('method')}"]
    if r.ft_ac_coupling_hz:
        lines.append(f"F_t AC-coupled at {r.ft_ac_coupling_hz:g} Hz: the model F_t includes the "
                     "same first-order high-pass")
    if r.kind == "random":
        s = r.settings
        lines.append(f"Welch: {s['nperseg']} samples/segment, {s['averages']} averages, "
                     f"{s['resolution_hz']:.4g} Hz resolution, band {s['band_hz'][0]:g}.."
                     f"{s['band_hz'][1]:g} Hz")
    for o in r.outputs:
        unit = _PER_M.get(o, "SI/m")
        lines.append("")
        lines.append(f"{o} / w  [{unit}]")
        last = "quality %" if r.kind == "sweep" else "coherence"
        hdr = f"{'f Hz':>8} {'|meas|':>11} {'|model|':>11} {'dB':>7} {'ph meas':>8} " \
              f"{'ph model':>8} {'d ph':>7}"
        if o in ("a_s", "a_u") and any(
                p.measured_ref_F_t is not None for p in r.points if p.output == o):
            hdr += f" {'ph/F_t':>7} {'model':>7}"
        lines.append(hdr + f" {last:>10}")
        for p in r.points:
            if p.output != o:
                continue
            row = (f"{p.frequency_hz:8.3f} {abs(p.measured):11.5g} {abs(p.model):11.5g} "
                   f"{p.magnitude_ratio_db:7.3f} {_phase_deg(p.measured):8.2f} "
                   f"{_phase_deg(p.model):8.2f} {p.phase_diff_deg:7.3f}")
            if p.measured_ref_F_t is not None:
                row += f" {_phase_deg(p.measured_ref_F_t):7.2f} {_phase_deg(p.model_ref_F_t):7.2f}"
            if r.kind == "sweep":
                row += f" {100 * p.quality:10.4f}"
            else:
                row += f" {p.coherence:10.4f}" + ("" if p.coherence >= r.settings[
                    "coherence_min"] else " (low)")
            lines.append(row)
    lines.append("")
    cmin = r.settings.get("coherence_min")
    lines.append("worst deviation from the model"
                 + (f" (coherence >= {cmin:g})" if r.kind == "random" else "") + ":")
    for o, s in r.summary().items():
        lines.append(f"  {o:6s} {s['max_abs_magnitude_db']:8.3f} dB  {s['max_abs_phase_deg']:8.3f} "
                     f"deg  over {s['points']} point(s)")
    if r.dwells:
        worst = max(r.dwells, key=lambda d: d.quality)
        lines.append(f"dwells: {len(r.dwells)}, {min(d.periods for d in r.dwells)}.."
                     f"{max(d.periods for d in r.dwells)} whole periods each; worst quality "
                     f"{100 * worst.quality:.4f} % ({worst.name})")
        est = [d.name for d in r.dwells if d.frequency_source == "estimated"]
        if est:
            lines.append(f"frequency estimated from w (no frequency_hz attribute): {', '.join(est)}")
    for wmsg in r.warnings:
        lines.append(f"warning: {wmsg}")
    return "\n".join(lines)


_COLOURS = {"a_s": "tab:blue", "a_u": "tab:orange", "F_t": "tab:green", "w_dot": "tab:purple"}


def _break_wraps(ph):
    """NaN where a wrapped phase jumps, so a line is not drawn across +-180."""
    ph = np.asarray(ph, dtype=float).copy()
    jump = np.abs(np.diff(ph)) > 180
    ph[1:][jump] = np.nan
    return ph


def plot_frf(result: FrfResult, path, *, phase_reference: str = "w",
             title: str | None = None, force: bool = True):
    """Bode pair like thesis Fig. 5-11: log-log magnitude, phase below.

    Measured values are markers, the model lines, one colour per output.
    Consumes the result only (the model line is ``result.model_curve``).

    Parameters
    ----------
    result : FrfResult
        From :func:`sweep_frf` or :func:`random_frf` (frequencies in Hz).
    path : str or Path
        PNG (or any matplotlib format) written atomically.
    phase_reference : {"w", "F_t"}
        ``"w"``: every phase relative to ``w``.  ``"F_t"``: as Fig. 5-11,
        ``F_t`` relative to ``w`` and the accelerations relative to ``F_t``.
    title : str, optional
        Figure title (default: the kind and the source file).
    force : bool
        Replace an existing file.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    UsageError
        An unknown ``phase_reference``.
    OutputExistsError
        ``path`` exists and ``force`` is false.
    """
    import matplotlib

    matplotlib.use("Agg")
    from pathlib import Path

    import matplotlib.pyplot as plt

    from ._io import save_figure

    if phase_reference not in ("w", "F_t"):
        raise UsageError(f"phase reference must be 'w' or 'F_t', got {phase_reference!r}")
    outs = [o for o in result.outputs if o != "w_dot"] or result.outputs
    rel = phase_reference == "F_t" and "F_t" in result.outputs
    random = result.kind == "random"
    nrow = 3 if random else 2
    fig, axes = plt.subplots(nrow, 1, sharex=True, figsize=(7.5, 8.5 if random else 7),
                             gridspec_kw={"height_ratios": [2, 1.4, 0.8][:nrow]})
    ax_m, ax_p = axes[0], axes[1]
    mc = result.model_curve
    for o in outs:
        col = _COLOURS.get(o, None)
        pts = [p for p in result.points if p.output == o]
        f = np.array([p.frequency_hz for p in pts])
        meas = np.array([p.measured for p in pts])
        if rel and o in ("a_s", "a_u"):
            ft = {p.frequency_hz: p.measured for p in result.points if p.output == "F_t"}
            meas_ph = np.array([_phase_deg(m / ft[fi]) if fi in ft else np.nan
                                for fi, m in zip(f, meas, strict=True)])
            label_ph = f"{o} rel. F_t"
        else:
            meas_ph = _wrap_deg(np.degrees(np.angle(meas)))
            label_ph = o
        mk = dict(ls="none", marker="o" if not random else ".", ms=6 if not random else 4,
                  mfc="none" if not random else col, color=col)
        unit = _PER_M.get(o, "")
        ax_m.loglog(f, np.abs(meas), **mk, label=f"{o} measured [{unit}]")
        ax_p.semilogx(f, meas_ph, **mk, label=f"{label_ph} measured")
        if mc and o in mc:
            fm, hm = np.asarray(mc["frequency_hz"]), np.asarray(mc[o])
            hp = hm / np.asarray(mc["F_t"]) if rel and o in ("a_s", "a_u") else hm
            ax_m.loglog(fm, np.abs(hm), "-", color=col, lw=1.5, label=f"{o} model")
            ax_p.semilogx(fm, _break_wraps(_wrap_deg(np.degrees(np.angle(hp)))), "-", color=col,
                          lw=1.5)
        if random:
            coh = np.array([p.coherence for p in pts])
            axes[2].semilogx(f, coh, "-", color=col, lw=1.2, label=o)
    ax_m.set_ylabel("magnitude per m of w (SI)")
    ax_m.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=8, ncol=2)
    ax_p.set_ylabel("phase, deg" + (" (acc. rel. F_t)" if rel else " (rel. w)"))
    ax_p.set_ylim(-180, 180)
    ax_p.set_yticks(range(-180, 181, 90))
    ax_p.grid(True, which="both", alpha=0.3)
    if random:
        cmin = result.settings.get("coherence_min", 0.95)
        axes[2].axhline(cmin, color="k", lw=0.8, ls="--")
        axes[2].set_ylim(0, 1.02)
        axes[2].set_ylabel("coherence")
        axes[2].grid(True, which="both", alpha=0.3)
        axes[2].legend(fontsize=8, ncol=len(outs))
    axes[-1].set_xlabel("frequency, Hz")
    from matplotlib.ticker import FuncFormatter

    def _tick(x, _pos):  # plain numbers; minor labels only at 2, 3 and 5 x 10^k
        m = x / 10 ** np.floor(np.log10(x) + 1e-9)
        return f"{x:g}" if round(m) in (1, 2, 3, 5) and abs(m - round(m)) < 1e-6 else ""

    for ax in axes:
        ax.xaxis.set_major_formatter(FuncFormatter(_tick))
        ax.xaxis.set_minor_formatter(FuncFormatter(_tick))
        ax.tick_params(axis="x", which="minor", labelsize=8)
    kind = "sine dwells" if not random else "random record (H1)"
    fig.suptitle(title or f"Measured ({kind}) and model frequency response from w\n"
                          f"{Path(str(result.source)).name}", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, force=force, format=Path(path).suffix.lstrip(".") or "png",
                       dpi=120)
