"""Section 5, the closed-loop (Kalman) estimator beside the open-loop one (sec. 6.2).

The section's numbers and text come from the Kalman comparison's own
``report_section`` (it computes and renders together).
"""

from __future__ import annotations

from pathlib import Path

from ...document import Document
from ...params import QuarterCarParams
from ...records import Record

__all__ = ["render_kalman"]

HEADING = "5. Closed-loop (Kalman) estimator against the open-loop one"


def render_kalman(doc: Document, rec: Record, p_model: QuarterCarParams, label: str,
                  figdir: Path) -> tuple[dict, list[Path]]:
    """Section 5 into ``doc``; returns its numbers and the figures written into ``figdir``."""
    from ...evaluation.analysis import report_section

    figs: list[Path] = []
    numbers = report_section(doc, rec, p_model, figdir, figs, params_label=label, heading=HEADING)
    return numbers, figs
