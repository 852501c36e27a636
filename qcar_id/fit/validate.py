"""Validation of a fitted model on records it did not see (MATLAB ``compare`` and ``resid``).

:func:`validate_records` simulates the model from each record's measured
inputs (``w``, ``w_dot``, and ``F_d``, ``F_c`` where recorded) with the
discretisation the fit used.  Only what a fit estimates besides the seven
parameters is estimated here, by linear least squares with the channels
weighted by their RMS as in the fit: the initial state, and a constant offset
per motion channel when the fit estimated offsets (``--detrend``, or a
frequency-domain fit).  Then, per record and channel:

* ``db`` (Eq. 5.1), ``percent`` (Eq. 5.2) and ``fit_percent`` (compare's NRMSE fit);
* ``white``: the residual's autocorrelation at lags 1..25 against the 99 % band
  (resid's first test, as the fit reports it);
* ``independent``: the residual-input cross-correlation at lags -25..25 against
  its 99 % band ``z sqrt(sum_k rho_e(k) rho_u(k)) / sqrt(N)`` (resid's second
  test): a model error driven by the input shows here, noise does not;
* ``bands``: the error per base-2 octave (centres ``2^k`` Hz) across the
  excited band (where the input has power, :func:`~qcar_id.fit.freqdomain.default_band`,
  and the simulated channel is within 30 dB of its peak):
  ``10 log10(int P_ee / int P_yy)`` of Welch spectra, so one sees *where*
  the model fails: a wrong ``k_u`` near the wheel-hop mode, a wrong ``k_s``
  near the body mode.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._result import Result
from ..errors import ParameterError, RecordError
from ..params import QuarterCarParams, load_params
from ..records import Record

__all__ = ["SCHEMA", "ValidateResult", "load_fit", "validate_records", "validate_report"]

SCHEMA = "qcar-id.validate/1"
_LAGS = 25
_Z99 = 2.5758293035489004
_UNITS = {"a_s": "m/s^2", "a_u": "m/s^2", "x_s": "m", "x_u": "m", "F_t": "N"}


def load_fit(spec) -> tuple[QuarterCarParams, dict[str, Any]]:
    """Parameters and the settings of the fit that made them.

    Parameters
    ----------
    spec : str, Path, dict or QuarterCarParams
        A fit result (``qcar-id fit --out``), a plain parameter file, a preset or parameters.

    Returns
    -------
    params : QuarterCarParams
        SI units.
    settings : dict
        ``channels``, ``hold``, ``offsets`` (bool) and ``source``; from the fit's
        ``solver``/``provenance`` when ``spec`` is a fit result, else ``None`` for each
        (the caller's defaults apply); ``model``, the
        :class:`~qcar_id.structure.ModelStructure` of a file or mapping (``None`` otherwise:
        the linear car), and ``substeps`` (RK4 steps per sample of an extended fit).

    Raises
    ------
    ParameterError
        Unreadable file, not a parameter set, a fit that did not converge.
    """
    params = load_params(spec)
    settings: dict[str, Any] = {"channels": None, "hold": None, "offsets": None,
                                "source": str(spec) if not isinstance(spec, (dict, QuarterCarParams))
                                else None, "at_bound": {}}
    doc = spec if isinstance(spec, dict) else None
    if doc is None and isinstance(spec, (str, Path)) and Path(str(spec)).is_file():
        try:
            doc = json.loads(Path(spec).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:  # load_params read it already: unlikely
            raise ParameterError(f"{spec}: cannot read: {exc}") from None
    from ..structure import model_from_doc

    # a model with extensions is simulated with them (qcar_id.fit.extsim), never its linear part
    settings["model"] = (model_from_doc(doc, params, source=settings["source"] or "mapping")
                         if isinstance(doc, dict) else None)
    if isinstance(doc, dict) and doc.get("schema") == "qcar-id.fit/1":
        solver = doc.get("solver") or {}
        opts = (doc.get("provenance") or {}).get("options") or {}
        settings["channels"] = tuple(solver.get("channels") or opts.get("channels") or ()) or None
        settings["hold"] = solver.get("hold") or "hermite"
        settings["substeps"] = solver.get("substeps")
        settings["delay_bracket_s"] = solver.get("delay_bracket_s")
        settings["offsets"] = bool(opts.get("detrend")) or doc.get("domain") == "frequency"
        settings["at_bound"] = dict(doc.get("at_bound") or {})
    return params, settings


@dataclass(frozen=True)
class ValidateResult(Result):
    """Outcome of :func:`validate_records`.

    ``records`` is a list with one dict per record: ``file``, ``group``, ``label``,
    ``sample_rate_hz``, ``samples``, ``band_hz`` (the excited band) and ``channels``, a map
    from channel name to ``db``, ``percent``, ``fit_percent``, ``white``, ``independent``,
    ``whiteness``, ``cross`` (per input), ``offset`` (or ``None``) and ``bands`` (list of
    ``lo_hz``, ``hi_hz``, ``db``).  Figures in dB, percent and Hz.
    """

    params: QuarterCarParams
    """The validated parameters, SI."""
    settings: dict[str, Any]
    """``channels``, ``hold``, ``offsets`` (whether offsets were estimated), ``source``."""
    records: list[dict[str, Any]]
    """Per record: the figures above."""
    checks: tuple[dict[str, Any], ...] = ()
    """Data-check findings on the records (:mod:`qcar_id.checks`)."""
    verdict: dict[str, Any] = field(default_factory=dict)
    """``verdict`` (good, doubtful, poor), ``reasons``, ``causes``."""
    warnings: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    signals: list[dict[str, Any]] = field(default_factory=list, repr=False)
    """Per record: ``measured`` and ``simulated`` arrays per channel (SI) and ``fs``, for plots."""

    def to_dict(self) -> dict[str, Any]:
        """The ``qcar-id.validate/1`` document."""
        return {"schema": SCHEMA, "parameters": self.params.to_dict(),
                "settings": {k: (list(v) if isinstance(v, tuple) else v)
                             for k, v in self.settings.items() if k != "at_bound"},
                "records": self.records, "quality": self.verdict, "checks": list(self.checks),
                "warnings": list(self.warnings), "notes": list(self.notes)}

    def to_json(self) -> str:
        """Strict JSON text of :meth:`to_dict` (non-finite numbers as ``null``)."""
        from .._io import dumps

        return dumps(self.to_dict())

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> ValidateResult:
        """The inverse of :meth:`to_dict` (a ``qcar-id.validate/1`` document).

        The signals for plots are not in the document (:attr:`signals` empty), nor the fit's
        ``at_bound`` (its effect is in the verdict); ``settings["channels"]`` is a tuple.

        Raises
        ------
        ParameterError
            Not a validation document.
        """
        if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
            raise ParameterError(f"not a validation document (schema {SCHEMA})")
        try:
            settings = dict(doc["settings"])
            if settings.get("channels") is not None:
                settings["channels"] = tuple(settings["channels"])
            return cls(params=QuarterCarParams.from_mapping(doc["parameters"], source="validation"),
                       settings=settings, records=list(doc["records"]),
                       checks=tuple(doc.get("checks") or ()), verdict=dict(doc.get("quality") or {}),
                       warnings=tuple(doc.get("warnings") or ()), notes=tuple(doc.get("notes") or ()))
        except (KeyError, TypeError, AttributeError) as exc:
            raise ParameterError(f"validation document: missing or malformed member {exc}") from None

    def to_pandas(self):
        """One row per record, channel and band.

        Returns
        -------
        pandas.DataFrame
            Columns ``file``, ``group``, ``channel``, ``band`` (``"all"`` for the whole
            signal, else ``"LO-HI Hz"``), ``lo_hz``, ``hi_hz``, ``db``; the ``"all"`` rows also
            ``percent``, ``fit_percent``, ``white``, ``independent``.
        """
        import pandas as pd

        rows = []
        for r in self.records:
            for ch, c in r["channels"].items():
                base = {"file": r["file"], "group": r["group"], "channel": ch}
                rows.append({**base, "band": "all", "lo_hz": np.nan, "hi_hz": np.nan, "db": c["db"],
                             "percent": c["percent"], "fit_percent": c["fit_percent"],
                             "white": c["white"], "independent": c["independent"]})
                for b in c["bands"]:
                    rows.append({**base, "band": f"{b['lo_hz']:.3g}-{b['hi_hz']:.3g} Hz",
                                 "lo_hz": b["lo_hz"], "hi_hz": b["hi_hz"], "db": b["db"]})
        return pd.DataFrame(rows)

    def report(self) -> str:
        """Plain-text report (:func:`validate_report`)."""
        return validate_report(self)

    def plot(self, ax=None, *, path=None, window_s: float = 2.0, force: bool = True):
        """Measured against simulated, the residual, and the spectra of residual and measurement.

        Parameters
        ----------
        ax : array of matplotlib Axes, optional
            ``(rows, 3)`` axes, one row per record and channel (created when ``None``).
        path : str or Path, optional
            Also save the figure there (PNG/PDF/SVG by suffix, atomically).
        window_s : float
            Length of the time window shown, s (in the middle of each record).
        force : bool
            Replace an existing ``path``.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from scipy import signal

        from .._plot import figure_grid, finish_figure

        rows = [(s, ch) for s in self.signals for ch in s["measured"]]
        # the caller's backend is kept (a notebook's); the CLI's first figure selects Agg
        fig, ax, own = figure_grid(ax, len(rows), 3, what=f"the validation plot draws {len(rows)} "
                                 "row(s) (record, channel) of 3 axes", figsize=(13, 2.6 * len(rows)))
        for i, (s, ch) in enumerate(rows):
            fs, y, ym = s["fs"], s["measured"][ch], s["simulated"][ch]
            n = y.size
            k = min(n, int(window_s * fs))
            a = (n - k) // 2
            t = np.arange(a, a + k) / fs
            unit = _UNITS.get(ch, "")
            ax[i, 0].plot(t, y[a:a + k], lw=0.8, label="measured")
            ax[i, 0].plot(t, ym[a:a + k], lw=0.8, ls="--", label="simulated")
            ax[i, 0].set_ylabel(f"{ch} ({unit})")
            ax[i, 0].set_title(s["label"], fontsize=8)
            ax[i, 0].legend(fontsize=7)
            ax[i, 1].plot(t, (y - ym)[a:a + k], lw=0.8, color="C3")
            ax[i, 1].set_ylabel(f"residual ({unit})")
            nper = min(n, 2 ** int(np.ceil(np.log2(4 * fs))))
            f, Pyy = signal.welch(y, fs=fs, nperseg=nper)
            _, Pee = signal.welch(y - ym, fs=fs, nperseg=nper)
            ax[i, 2].loglog(f[1:], Pyy[1:], lw=0.8, label="measured")
            ax[i, 2].loglog(f[1:], Pee[1:], lw=0.8, color="C3", label="residual")
            ax[i, 2].set_ylabel(f"PSD ({unit})$^2$/Hz")
            ax[i, 2].legend(fontsize=7)
        ax[-1, 0].set_xlabel("time (s)")
        ax[-1, 1].set_xlabel("time (s)")
        ax[-1, 2].set_xlabel("frequency (Hz)")
        return finish_figure(fig, path, own=own, force=force)


def _cross(e: np.ndarray, u: np.ndarray, lags: int = _LAGS) -> dict[str, Any]:
    """resid's second test: residual-input cross-correlation at lags -L..L against its 99 % band."""
    e = e - e.mean()
    u = u - u.mean()
    n = e.size
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    E, U = np.fft.rfft(e, nfft), np.fft.rfft(u, nfft)
    see, suu = float(e @ e), float(u @ u)
    # r(tau) = sum_t e(t) u(t - tau): the input leading the residual for tau > 0
    c = np.fft.irfft(E * np.conj(U), nfft)
    if not see * suu > 0:  # a zero residual (noiseless data) or a constant input: no correlation
        see, suu, c = max(see, 1.0), max(suu, 1.0), np.zeros_like(c)
    r = np.concatenate([c[-lags:], c[:lags + 1]]) / np.sqrt(see * suu)
    ae = np.fft.irfft(E * np.conj(E), nfft) / see
    au = np.fft.irfft(U * np.conj(U), nfft) / suu
    k = np.r_[nfft - lags:nfft, 0:lags + 1]
    band = _Z99 * np.sqrt(max(float(np.sum(ae[k] * au[k])), 1e-300)) / np.sqrt(n)
    out = int(np.sum(np.abs(r) > band))
    return {"lags": 2 * lags + 1, "band": float(band), "max_abs": float(np.max(np.abs(r))),
            "n_outside": out, "independent": out <= int(np.ceil(0.01 * (2 * lags + 1)))}


def octave_bands(lo: float, hi: float) -> list[tuple[float, float]]:
    """Base-2 octave bands (centres ``2^k`` Hz, edges ``2^(k +- 1/2)``) covering ``lo..hi`` Hz,
    the first and last cut at ``lo`` and ``hi``."""
    if not 0 < lo < hi:
        return []
    k0 = int(np.floor(np.log2(lo) + 0.5))
    out = []
    k = k0
    while 2 ** (k - 0.5) < hi:
        a, b = max(lo, 2 ** (k - 0.5)), min(hi, 2 ** (k + 0.5))
        if b > a * 2 ** 0.25 or (b > a and not out):  # no sliver of an octave at the top
            out.append((float(a), float(b)))
        elif b > a and out:
            out[-1] = (out[-1][0], float(b))
        k += 1
    return out


def _band_errors(e, y, ym, fs, u_band) -> tuple[list[dict[str, float]], tuple[float, float]]:
    """Error per octave where the input and the channel have power, and that band (Hz)."""
    from scipy import signal

    n = e.size
    nper = int(min(n, 2 ** np.ceil(np.log2(8 * fs / max(u_band[0], 1e-3)))))
    f, Pee = signal.welch(e, fs=fs, nperseg=nper)
    _, Pyy = signal.welch(y, fs=fs, nperseg=nper)
    _, Pmm = signal.welch(ym, fs=fs, nperseg=nper)
    # excited for this channel: the input's band, where the model output is within 30 dB of its peak
    sel = (f >= u_band[0]) & (f <= u_band[1])
    if not sel.any():
        return [], u_band
    on = np.flatnonzero(sel & (Pmm >= 1e-3 * Pmm[sel].max()))
    lo, hi = float(f[on[0]]), float(f[on[-1]])
    out = []
    for a, b in octave_bands(lo, hi):
        m = (f >= a) & ((f < b) if b < hi else (f <= b))
        if not m.any() or not Pyy[m].sum() > 0:
            continue
        out.append({"lo_hz": float(a), "hi_hz": float(b),
                    # -inf for a residual of exactly zero (written as null)
                    "db": float(10 * np.log10(Pee[m].sum() / Pyy[m].sum()))
                    if Pee[m].sum() > 0 else -np.inf})
    return out, (lo, hi)


def _simulate(rec: Record, p: QuarterCarParams, channels, hold: str, offsets: bool):
    """Model outputs from the record's inputs, the initial state (and offsets) by least squares,
    through the record's measurement chain (:mod:`qcar_id.chain`).

    Returns ``u, y, ym, offsets, notes``."""
    from ..model.discrete import free_responses, simulate_discrete
    from ._nummats import discrete_matrices
    from ._simpass import fit_free
    from .inputs import prepare_inputs, record_chain
    from .options import FitOptions
    from .symbolic import MOTION

    u, y, scale, ac, notes = prepare_inputs(rec, FitOptions(channels=tuple(channels)))
    fs = rec.sample_rate_hz
    off_ch = [c for c in channels if c in MOTION] if offsets else []
    chain = record_chain(rec, tuple(channels))
    if not chain.is_identity:
        # channels filtered or derived on import: the model's outputs, free responses
        # included, through the same operations (as the fit compared them)
        from .tdchain import chained_free_fit

        src = chain.sources
        mats = discrete_matrices(1.0 / fs, hold, src, {k: v for k, v in ac.items() if k in src})
        _, _, Ad, B0, B1, C, D = (np.asarray(x) for x in mats(np.zeros(7), p.as_array()))
        ym, coef = chained_free_fit(Ad, B0, B1, C, D, u, y, 1.0 / scale, chain,
                                    [c in off_ch for c in channels])
        n = Ad.shape[0]
        return (u, y, ym, dict(zip(off_ch, (float(v) for v in coef[n:n + len(off_ch)]), strict=True)),
                notes + list(chain.notes))
    mats = discrete_matrices(1.0 / fs, hold, tuple(channels), ac)
    _, _, Ad, B0, B1, C, D = (np.asarray(x) for x in mats(np.zeros(7), p.as_array()))
    n = Ad.shape[0]
    N = u.shape[0]
    # the same least squares from one compiled pass (qcar_id/fit/_simpass.py)
    got = fit_free(Ad, B0, B1, C, D, u, y, 1.0 / scale, [c in off_ch for c in channels])
    if got is not None:
        ym, coef = got
        return u, y, ym, dict(zip(off_ch, (float(v) for v in coef[n:]), strict=True)), notes
    y0 = simulate_discrete(Ad, B0, B1, C, D, u, np.zeros(n))
    basis = free_responses(Ad, C, N)
    cols = [basis[:, :, i].ravel(order="F") for i in range(n)]
    for c in off_ch:
        o = np.zeros((N, len(channels)))
        o[:, list(channels).index(c)] = 1.0
        cols.append(o.ravel(order="F"))
    A = np.column_stack(cols)
    wv = np.repeat(1.0 / scale, N)
    coef, *_ = np.linalg.lstsq(A * wv[:, None], (y - y0).ravel(order="F") * wv, rcond=None)
    ym = y0 + (A @ coef).reshape(N, -1, order="F")
    off = dict(zip(off_ch, (float(v) for v in coef[n:]), strict=True))
    return u, y, ym, off, notes


def validate_records(fit, records, *, channels=None, offsets=None, hold=None) -> ValidateResult:
    """Simulate a fitted model on records and score it per channel and frequency band.

    Parameters
    ----------
    fit : str, Path, dict or QuarterCarParams
        A fit result (its channels, hold and offset setting are used), a parameter
        file, a preset or parameters.
    records : Record or list of Record
        Each needs ``w`` (m) and the channels; ``w_dot`` is derived when absent,
        ``F_d``/``F_c`` (N) are known inputs when recorded.
    channels : sequence of str, optional
        Channels to score (default: the fit's that the first record holds, else
        ``a_s, a_u``).
    offsets : bool, optional
        Estimate a constant offset per motion channel (default: as the fit did;
        ``True`` for a plain parameter set).
    hold : {"hermite", "tustin"}, optional
        Discretisation (default: the fit's; ``"hermite"``).

    Returns
    -------
    ValidateResult

    Raises
    ------
    RecordError
        A record without ``w`` or a channel, too short, a sample interval written as the rate.
    ParameterError
        An unusable parameter source.
    """
    from ..checks import check_records
    from ..metrics import fit_percent, rms_error_db, rms_error_percent
    from .freqdomain import default_band
    from .options import FIT_CHANNELS
    from .result import residual_whiteness
    from .verdict import judge, verdict_line

    p, st = load_fit(fit)
    recs = [records] if isinstance(records, Record) else list(records)
    if not recs:
        raise RecordError("validate needs at least one record")
    if channels is None:
        chans = st["channels"] or ("a_s", "a_u")
        have = tuple(c for c in chans if c in recs[0])
        chans = have or chans
    else:
        chans = tuple(channels)
    bad = [c for c in chans if c not in FIT_CHANNELS]
    if bad or not chans:
        from ..errors import UsageError

        raise UsageError(f"channels must be names from {', '.join(FIT_CHANNELS)}, got {','.join(chans)!r}")
    hold = hold or st["hold"] or "hermite"
    offs = st["offsets"] if offsets is None else bool(offsets)
    offs = True if offs is None else offs
    structure = st.get("model")
    extended = structure is not None and not structure.is_linear
    if extended:
        hold = "rk4"
    settings = {"channels": tuple(chans), "hold": hold, "offsets": offs, "source": st["source"]}
    if extended:
        settings["model"] = list(structure.extensions)
        settings["model_parameters"] = dict(structure.values)
    findings = check_records(recs, p, chans, detrend=offs)
    out, signals, notes = [], [], []
    chain_warnings: list[str] = []
    quality, whiteness, data = [], [], {}
    for rec in recs:
        if extended:
            from .extsim import simulate_record_extended

            u, y, ym, off, nts = simulate_record_extended(
                rec, p, structure, chans, offsets=offs, substeps=int(st.get("substeps") or 4),
                delay_bracket_s=st.get("delay_bracket_s"))
        else:
            from .inputs import record_chain

            u, y, ym, off, nts = _simulate(rec, p, chans, hold, offs)
            chain_warnings += record_chain(rec, tuple(chans)).warnings
        notes += nts
        band = default_band(u, rec.sample_rate_hz)
        inputs = {nm: u[:, i] for i, nm in ((0, "w"), (2, "F_d"), (3, "F_c")) if np.any(u[:, i])}
        chd = {}
        for j, c in enumerate(chans):
            e = y[:, j] - ym[:, j]
            wq = residual_whiteness(e)
            bands, cb = _band_errors(e, y[:, j], ym[:, j], rec.sample_rate_hz, band)
            cross = {nm: _cross(e, x) for nm, x in inputs.items()}
            q = {"db": rms_error_db(ym[:, j], y[:, j]), "percent": rms_error_percent(ym[:, j], y[:, j]),
                 "fit_percent": fit_percent(ym[:, j], y[:, j])}
            chd[c] = {**q, "white": bool(wq["white"]),
                      "independent": all(x["independent"] for x in cross.values()),
                      "whiteness": wq, "cross": cross, "offset": off.get(c),
                      "bands": bands, "band_hz": [cb[0], cb[1]]}
            quality.append({"record": rec.label, "channel": c, **q})
            whiteness.append({"record": rec.label, "channel": c, **wq})
            data[(rec.label, c)] = (y[:, j], ym[:, j])
        data[(rec.label, "inputs")] = {nm for nm in inputs if nm != "w"}
        out.append({"file": rec.source, "group": rec.name, "label": rec.label,
                    "sample_rate_hz": rec.sample_rate_hz, "samples": rec.n,
                    "band_hz": [float(band[0]), float(band[1])], "channels": chd})
        signals.append({"label": rec.label, "fs": rec.sample_rate_hz,
                        "measured": {c: y[:, j] for j, c in enumerate(chans)},
                        "simulated": {c: ym[:, j] for j, c in enumerate(chans)}})
    # a model error the input drives, above the 1 % level, makes a validation doubtful
    doubts = [((r["label"], c), f"{r['label']}: {c}: residual correlated with an input (resid's "
               f"second test) at {v['db']:.1f} dB: the model misses a response the input drives")
              for r in out for c, v in r["channels"].items() if not v["independent"] and v["db"] > -40]
    verdict = judge(quality, whiteness, at_bound=st["at_bound"], checks=[f.to_dict() for f in findings],
                    channel_data=data, given={"detrend": offs, "wide": False, "channels": chans},
                    doubts=doubts)
    warnings = list(dict.fromkeys(chain_warnings))
    line = verdict_line(verdict, "validation")
    if line:
        warnings.append(line)
    return ValidateResult(params=p, settings=settings, records=out,
                          checks=tuple(f.to_dict() for f in findings), verdict=verdict,
                          warnings=tuple(warnings), notes=tuple(dict.fromkeys(notes)), signals=signals)


def validate_report(r: ValidateResult) -> str:
    """A plain-text report of a validation (pure: no I/O).

    The data checks are not repeated here (``qcar-id validate`` prints them on stderr;
    :func:`qcar_id.checks.checks_report` of ``r.checks`` gives them as text).
    """
    s = r.settings
    model = f"model {','.join(s['model'])}, " if s.get("model") else ""
    lines = [f"qcar-id validate: {model}channels {','.join(s['channels'])}, hold {s['hold']}, offsets "
             f"{'estimated' if s['offsets'] else 'not estimated'}"
             + (f", parameters from {s['source']}" if s.get("source") else ""), ""]
    for rec in r.records:
        lines.append(f"{rec['label']} ({rec['samples']} samples at {rec['sample_rate_hz']:g} Hz; "
                     f"input band {rec['band_hz'][0]:.3g}-{rec['band_hz'][1]:.3g} Hz):")
        # the columns named once per record (Eq. 5.1 dB, Eq. 5.2 %, fit %, the residual tests)
        lines.append(f"  {'chan':<4} {'Eq 5.1':>11} {'Eq 5.2':>11} {'fit':>11}      "
                     "residual whiteness, input correlation")
        for c, v in rec["channels"].items():
            wq = v["whiteness"]
            cr = ", ".join(f"{k} {x['n_outside']} of {x['lags']}" for k, x in v["cross"].items())
            lines.append(f"  {c:<4} {v['db']:8.1f} dB {v['percent']:9.4f} % {v['fit_percent']:9.4f} % fit; "
                         f"residual {'white' if v['white'] else 'NOT white'} ({wq['n_outside']} of "
                         f"{wq['lags']} lags out), {'independent of' if v['independent'] else 'CORRELATED with'}"
                         f" the input ({cr} lags out)")
            if v["offset"] is not None:
                lines.append(f"       offset {v['offset']:+.4g} {_UNITS.get(c, '')}")
            lines.append("       per octave: " + ", ".join(
                f"{b['lo_hz']:.3g}-{b['hi_hz']:.3g} Hz {b['db']:.1f} dB" for b in v["bands"]))
    lines.append(f"verdict: {r.verdict.get('verdict', 'good')}")
    for w in r.warnings:
        lines.append(f"warning: {w}")
    for nt in r.notes:
        lines.append(f"note: {nt}")
    return "\n".join(lines)
