"""Section 6: are the fit's 95 % intervals honest?  A Monte Carlo on the Dask engine."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...document import Document
from ...params import QuarterCarParams
from ._fmt import fmt

__all__ = ["MonteCarloSection", "compute_montecarlo", "render_montecarlo"]

#: Channels with noise and in the cost (``F_t`` fixes the common scale).
_CHANNELS = ("a_s", "a_u", "F_t")


@dataclass(frozen=True)
class MonteCarloSection:
    """The numbers of section 6."""

    label: str
    """How the text names the car (``"fitted"``, ``"given"``)."""
    seeds: int
    """Seeds run."""
    duration_s: float
    """Length of each random record, s."""
    result: Any
    """:class:`~qcar_id.montecarlo.MonteCarloResult`: bias, spread, coverage per quantity."""
    items: list = field(repr=False, compare=False)
    """The per-seed items (for the figure)."""

    def to_dict(self) -> dict:
        mc = self.result
        return {"seeds": self.seeds, "converged": mc.converged,
                "coverage": {q.name: q.coverage for q in mc.parameters}}


def compute_montecarlo(p_true: QuarterCarParams, label: str, *, seeds: int, duration_s: float,
                       excitation_seed: int, scratch: Path) -> MonteCarloSection:
    """Re-simulate ``p_true`` ``seeds`` times with 1 % noise and fit each in the frequency domain.

    Parameters
    ----------
    p_true : QuarterCarParams
        The car simulated and the start of every fit, SI units.
    label : str
        How the text names the car.
    seeds : int
        Number of noise seeds.
    duration_s : float
        Length of each random record, s.
    excitation_seed : int
        Seed of the (shared) random excitation.
    scratch : Path
        Folder for the engine's temporary files (removed after).
    """
    from ...batch.jobs import fit_options_to_dict
    from ...fit import FitOptions
    from ...montecarlo import MonteCarloSettings, run_montecarlo

    settings = MonteCarloSettings(truth=p_true.to_dict(), seeds=seeds, duration_s=duration_s, noise=0.01,
                                  noise_channels=_CHANNELS, excitation_seed=excitation_seed)
    fo = FitOptions(domain="frequency", channels=_CHANNELS, initial=p_true)
    with tempfile.TemporaryDirectory(prefix=".mc.", dir=scratch) as tmp:
        res, mc = run_montecarlo(settings, fit_options_to_dict(fo), Path(tmp) / "mc", plot=False)
    return MonteCarloSection(label, seeds, duration_s, mc, list(res.items))


def render_montecarlo(doc: Document, sec: MonteCarloSection, figdir: Path) -> list[Path]:
    """Section 6 into ``doc``; the histogram figure into ``figdir``."""
    from ...montecarlo import plot_montecarlo

    mc, seeds = sec.result, sec.seeds
    path = figdir / "montecarlo.png"
    plot_montecarlo(mc, sec.items, path)
    doc.heading("6. Are the intervals honest? (Monte Carlo)")
    doc.para(f"The {sec.label} car re-simulated {seeds} times ({sec.duration_s:g} s random records, the "
             "same excitation, independent 1 % white noise on `a_s`, `a_u` and `F_t` per seed) and "
             "fitted each time in the frequency domain with `F_t` in the cost (which fixes the "
             "common scale), on the Dask engine (`qcar-id study montecarlo`). Honest 95 % "
             "intervals hold the truth in about 95 % of the seeds, and the mean reported standard "
             "error matches the observed spread (ratio about 1). The Monte Carlo has its own "
             f"sampling error: {seeds} seeds resolve the ratio to the interval given beside it "
             "(chi-square law of the spread) and a coverage to its Wilson interval, so a few of "
             "the thirteen quantities fall some points from 95 % by chance.")
    rows = []
    for q in mc.parameters:
        ratio = (f"{q.mean_se / q.std:.2f} ({q.se_ratio_lo:.2f}-{q.se_ratio_hi:.2f})" if q.std else "-")
        rows.append([f"`{q.name}`", fmt(q.truth, 6), f"{100 * q.bias / q.truth:+.4f}",
                     f"{100 * q.std / abs(q.truth):.4f}", ratio,
                     f"{100 * q.coverage:.1f} % ({100 * q.coverage_lo:.1f}-{100 * q.coverage_hi:.1f})",
                     str(q.n)])
    doc.table(["quantity", "truth", "bias (%)", "spread (%)", "mean SE / spread (95 %)",
               "coverage of the 95 % interval (Wilson 95 %)", "seeds"], rows,
              f"Monte Carlo over {seeds} seeds: {mc.converged} converged")
    doc.para("Without a force channel (accelerations only) the data leave the common scale of the "
             "seven parameters free: only the ratios `p/m_s` are identified, and the absolute "
             "intervals `qcar-id fit` reports are conditional on `m_s` (its warning says so).")
    doc.figure(path, "Spread of the fitted parameters over the seeds, with the truth")
    return [path]
