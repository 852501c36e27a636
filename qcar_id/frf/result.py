"""FRF results: :class:`FrfResult` and its parts, their JSON and table forms, :func:`frf_report`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._result import Result
from ..params import QuarterCarParams
from .response import FRF_OUTPUTS, PER_M, phase_deg, wrap_deg
from .sine import ChannelFit

__all__ = ["SCHEMA", "DwellFit", "FrfPoint", "FrfResult", "frf_report"]

SCHEMA = "qcar-id.frf/1"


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
                k: {"amplitude": c.amplitude, "phase_deg": phase_deg(c.phasor),
                    "re": c.phasor.real, "im": c.phasor.imag,
                    "offset": c.offset, "outside_share": c.outside_share,
                    "harmonic_share": c.harmonic_share}
                for k, c in self.channels.items()
            },
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DwellFit:
        """The inverse of :meth:`to_dict` (the phasors from ``re``, ``im``)."""
        return cls(name=d["name"], frequency_hz=_num(d["frequency_hz"]),
                   frequency_source=d["frequency_source"], w_frequency_hz=_num(d["w_frequency_hz"]),
                   periods=int(d["periods"]), start_s=_num(d["start_s"]), samples=int(d["samples"]),
                   ft_ac_coupling_hz=d.get("ft_ac_coupling_hz"),
                   channels={k: ChannelFit(_cx(c), _num(c["offset"]), _num(c["outside_share"]),
                                           _num(c["harmonic_share"]))
                             for k, c in d["channels"].items()})


def _num(x) -> float:
    """A document's number (``null``: NaN)."""
    return float("nan") if x is None else float(x)


def _cx(m: dict[str, Any], suffix: str = "") -> complex:
    """The complex number of a ``{re, im}`` member (``re_rel_F_t``, ... with ``suffix``)."""
    return complex(_num(m["re" + suffix]), _num(m["im" + suffix]))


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
        return phase_deg(self.measured / self.model)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: magnitudes in SI units per metre of ``w``, phases in
        degrees in (-180, 180], ratio in dB, frequency in Hz."""

        def mp(z):  # polar to read, re/im to read back to the bit
            return {"magnitude": float(abs(z)), "phase_deg": phase_deg(z),
                    "re": float(z.real), "im": float(z.imag)}

        meas, mod = mp(self.measured), mp(self.model)
        if self.measured_ref_F_t is not None:
            meas["phase_rel_F_t_deg"] = phase_deg(self.measured_ref_F_t)
            mod["phase_rel_F_t_deg"] = phase_deg(self.model_ref_F_t)
            meas["re_rel_F_t"], meas["im_rel_F_t"] = self.measured_ref_F_t.real, self.measured_ref_F_t.imag
            mod["re_rel_F_t"], mod["im_rel_F_t"] = self.model_ref_F_t.real, self.model_ref_F_t.imag
        d: dict[str, Any] = {"frequency_hz": self.frequency_hz, "output": self.output,
                             "unit": PER_M.get(self.output, "SI/m"),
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

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FrfPoint:
        """The inverse of :meth:`to_dict` (the complex values from ``re``, ``im``)."""
        meas, mod = d["measured"], d["model"]
        ref = "re_rel_F_t" in meas
        sweep, rand = "dwell" in d, "coherence" in d
        return cls(frequency_hz=_num(d["frequency_hz"]), output=d["output"], measured=_cx(meas),
                   model=_cx(mod), dwell=d.get("dwell"),
                   quality=_num(d["quality"]) if sweep else None,
                   coherence=_num(d["coherence"]) if rand else None,
                   h2=_cx(d["h2"]) if rand else None,
                   random_error=_num(d["random_error"]) if rand else None,
                   measured_ref_F_t=_cx(meas, "_rel_F_t") if ref else None,
                   model_ref_F_t=_cx(mod, "_rel_F_t") if ref else None)


@dataclass(frozen=True)
class FrfResult(Result):
    """Measured frequency responses from ``w`` beside the model's.

    Build with :func:`sweep_frf` or :func:`random_frf`; print with
    :meth:`report` (:func:`frf_report`), plot with :meth:`plot`
    (:func:`plot_frf`).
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
    params_label: str | None = None
    """Where the model came from (a preset name or parameter file), for the report;
    not part of the JSON document, which holds the values."""

    @property
    def outputs(self) -> list[str]:
        """Outputs present, in :data:`FRF_OUTPUTS` order."""
        have = {p.output for p in self.points}
        return [o for o in FRF_OUTPUTS if o in have]

    def report(self) -> str:
        """Plain-text table: :func:`frf_report` of this result."""
        return frf_report(self)

    def plot(self, ax=None, *, path=None, phase_reference: str = "w", title: str | None = None,
             force: bool = True):
        """Bode plot, :func:`qcar_id.frf.plot_frf` of this result.

        Parameters
        ----------
        ax : sequence of matplotlib Axes, optional
            Magnitude, phase (and coherence for a random record); default a new figure.
        path : str or Path, optional
            Also write the figure here (format from the suffix); nothing written without.
        phase_reference, title, force
            As :func:`~qcar_id.frf.plot_frf`.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from .plot import plot_frf

        return plot_frf(self, path, ax=ax, phase_reference=phase_reference, title=title,
                        force=force)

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
                                "phase_deg": wrap_deg(np.degrees(np.angle(h))).tolist()}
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

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> FrfResult:
        """The inverse of :meth:`to_dict` (a ``qcar-id.frf/1`` document with ``re``/``im``).

        The complex values come from ``re`` and ``im`` (to the bit), the model curve from
        the parameters at the document's frequencies (the computation that made it);
        ``params_label`` is not in the document (``None``).

        Raises
        ------
        InputError
            Not an FRF document, or one written before ``re``/``im``.
        """
        from ..errors import InputError
        from .response import model_response

        if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
            raise InputError(f"not a frequency-response document (schema {SCHEMA})")
        try:
            p = QuarterCarParams.from_mapping(doc["params"], source="frf document")
            ac = doc.get("ft_ac_coupling_hz")
            mc = doc.get("model_curve") or {}
            curve: dict[str, Any] = {}
            if mc:
                f = np.array(mc["frequency_hz"], dtype=float)
                curve = {"frequency_hz": f, **{o: model_response(p, f, o, ft_ac_coupling_hz=ac)
                                               for o in mc if o != "frequency_hz"}}
            return cls(kind=doc["kind"], source=doc["source"], params=p,
                       points=tuple(FrfPoint.from_dict(d) for d in doc["points"]),
                       settings=dict(doc["settings"]),
                       dwells=tuple(DwellFit.from_dict(d) for d in doc.get("dwells") or ()),
                       ft_ac_coupling_hz=ac, model_curve=curve,
                       warnings=tuple(doc.get("warnings") or ()))
        except (KeyError, TypeError, AttributeError) as exc:
            raise InputError(f"frequency-response document: missing or malformed member {exc} "
                             "(documents before re/im hold the polar form only)") from None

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
        from .._io import dumps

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
                 "measured_magnitude": abs(p.measured), "measured_phase_deg": phase_deg(p.measured),
                 "model_magnitude": abs(p.model), "model_phase_deg": phase_deg(p.model),
                 "magnitude_ratio_db": p.magnitude_ratio_db, "phase_diff_deg": p.phase_diff_deg}
            if self.kind == "sweep":
                r["dwell"] = p.dwell
                r["quality"] = p.quality
                r["measured_phase_rel_F_t_deg"] = (phase_deg(p.measured_ref_F_t)
                                                   if p.measured_ref_F_t is not None else np.nan)
                r["model_phase_rel_F_t_deg"] = (phase_deg(p.model_ref_F_t)
                                                if p.model_ref_F_t is not None else np.nan)
            else:
                r["coherence"] = p.coherence
                r["h2_magnitude"] = abs(p.h2)
                r["h2_phase_deg"] = phase_deg(p.h2)
                r["random_error"] = p.random_error
            rows.append(r)
        return pd.DataFrame(rows)

    def to_csv_frame(self):
        """:meth:`to_pandas` as the CSV holds it: each column ``"name [unit]"``
        (:func:`qcar_id._io.with_units`), and ``magnitude_unit``, the unit of the row's
        magnitudes (SI per metre of ``w``: ``(m/s^2)/m``, ``N/m``), after ``output``.

        Returns
        -------
        pandas.DataFrame
        """
        from .._io import with_units

        df = self.to_pandas()
        df.insert(df.columns.get_loc("output") + 1, "magnitude_unit",
                  [PER_M.get(o, "") for o in df["output"]])
        units = {c: "deg" for c in df.columns if c.endswith("_deg")}
        units.update({"frequency_hz": "Hz", "magnitude_ratio_db": "dB", "coherence": "1",
                      "quality": "1", "random_error": "1"})
        return with_units(df, units)



# --- report -------------------------------------------------------------------------

def _model_line(r) -> str:
    """The model as its preset or parameter file (with the values), else the values."""
    values = ", ".join(f"{k}={v:.6g}" for k, v in r.params.to_dict().items())
    if r.params_label is None:
        return values
    from ..params import PRESETS

    kind = "preset" if r.params_label in PRESETS else "parameter file"
    return f"{r.params_label} ({kind}: {values})"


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
             f"model: {_model_line(r)}",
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
        unit = PER_M.get(o, "SI/m")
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
                   f"{p.magnitude_ratio_db:7.3f} {phase_deg(p.measured):8.2f} "
                   f"{phase_deg(p.model):8.2f} {p.phase_diff_deg:7.3f}")
            if p.measured_ref_F_t is not None:
                row += f" {phase_deg(p.measured_ref_F_t):7.2f} {phase_deg(p.model_ref_F_t):7.2f}"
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
