"""Section 3, the frequency response: sine dwells against the model (Fig. 5-11)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ...document import Document
from ...params import QuarterCarParams

__all__ = ["FrfSection", "compute_frf", "render_frf"]


@dataclass(frozen=True)
class FrfSection:
    """The numbers of section 3."""

    sweep: Path
    """The sweep file."""
    label: str
    """How the text names the model's parameters (``"fitted"``, ``"given"``)."""
    result: Any
    """:class:`~qcar_id.frf.FrfResult` of the dwells against the model."""

    @property
    def worst_quality(self) -> float:
        """Largest share of a dwell's power outside its fundamental (0-1)."""
        return max(d.quality for d in self.result.dwells)

    def to_dict(self) -> dict:
        return {"summary": self.result.summary(), "worst_quality": self.worst_quality,
                "warnings": list(self.result.warnings)}


def compute_frf(sweep: Path, p_model: QuarterCarParams, label: str) -> FrfSection:
    """Fit each dwell of ``sweep`` and compare with the model ``p_model`` (SI units)."""
    from ...frf import sweep_frf
    from ...records import read_records

    return FrfSection(Path(sweep), label, sweep_frf(read_records(sweep), p_model))


def render_frf(doc: Document, sec: FrfSection, figdir: Path) -> list[Path]:
    """Section 3 into ``doc``; the Bode figure into ``figdir``."""
    from ...frf import plot_frf

    res = sec.result
    doc.heading("3. Frequency response (Fig. 5-11)")
    path = figdir / "frf_sweep.png"
    plot_frf(res, path, phase_reference="F_t")
    rows = [[f"`{o}`/`w`", str(int(v["points"])), f"{v['max_abs_magnitude_db']:.3f}",
             f"{v['max_abs_phase_deg']:.2f}"] for o, v in res.summary().items()]
    doc.para(f"Sine dwells of `{sec.sweep}` ({len(res.dwells)} dwells, "
             f"{min(d.frequency_hz for d in res.dwells):g} to {max(d.frequency_hz for d in res.dwells):g} Hz): "
             "the Fourier coefficient of each channel at the dwell frequency (least-squares sine fit "
             f"over whole periods) against the model with the {sec.label} parameters.")
    doc.table(["response", "dwells", "worst magnitude ratio (dB)", "worst phase difference (deg)"],
              rows, "Measured against model frequency response")
    doc.para(f"Worst dwell quality (share of power outside the fundamental): {100 * sec.worst_quality:.3g} %."
             + (" Warnings: " + "; ".join(res.warnings) if res.warnings else ""))
    doc.figure(path, "Measured (markers) and model (lines) frequency response; phases of the "
                     "accelerations relative to F_t, as in the thesis's Fig. 5-11")
    return [path]
