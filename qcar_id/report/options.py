"""Settings and outcome of ``qcar-id report``: :class:`ReportOptions`, :class:`ReportResult`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .._settings import Settings

__all__ = ["ReportOptions", "ReportResult"]


@dataclass(frozen=True)
class ReportOptions(Settings):
    """Settings of :func:`~qcar_id.report.build_report`.

    :meth:`to_dict` gives paths as text; :meth:`from_dict` reads them back as paths.
    """

    _what = "report option"

    out: Path = Path("reports")
    """Output folder (created; files in it are replaced atomically)."""
    data: Path = Path("datasets/rig_random.h5")
    """Random-input record to identify and evaluate on (HDF5)."""
    group: str | None = None
    """Group of the record in ``data`` when it holds several."""
    sweep: Path | None = Path("datasets/sweep.h5")
    """Sine-dwell sweep file for the frequency-response section (None: skip)."""
    params: str | None = None
    """Parameter preset or file to use instead of fitting (None: fit)."""
    initial: str = "thesis-initial"
    """Start of the fit (preset or file)."""
    seed: int = 0
    """Seed of the simulation studies."""
    study_duration_s: float = 60.0
    """Length of the simulated records of the estimator studies, s."""
    quick: bool = False
    """Shorter studies for tests and previews."""
    force: bool = False
    """Replace a report already in ``out`` (otherwise that is an error)."""
    mc_seeds: int = 200
    """Seeds of the Monte Carlo check of the fit's intervals (0: skip; ``quick``: at most 6)."""
    studies: bool | None = None
    """Run the thesis's simulation studies (integrators, Table 4-4 sensitivity) on the car of
    Table 4-2; None: with the shipped record (the default ``data``), not with the user's own."""


@dataclass
class ReportResult:
    """What :func:`~qcar_id.report.build_report` wrote and computed."""

    out: Path
    """Output folder."""
    markdown: Path
    """The Markdown report."""
    html: Path
    """The single-file HTML report."""
    figures: list[Path] = field(default_factory=list)
    """PNG figures written."""
    numbers: dict = field(default_factory=dict)
    """The main computed numbers, by section (JSON-ready)."""
    elapsed_s: float = 0.0
    """Wall time of the whole build, s."""
    notes: list[str] = field(default_factory=list)
    """What the build left out and why (a default dataset not found), for the user."""

    def to_json(self) -> str:
        from .._io import dumps

        return dumps({"out": str(self.out), "markdown": str(self.markdown), "html": str(self.html),
                      "figures": [str(f) for f in self.figures], "numbers": self.numbers,
                      "elapsed_s": self.elapsed_s, "notes": self.notes})
