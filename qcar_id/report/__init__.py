"""``qcar-id report``: the thesis's study reproduced end to end.

:func:`build_report` runs the pipeline on a random record (and a sweep), and
writes ``report.md``, ``report.html`` (figures embedded) and the PNG figures
into one folder.  Every number in the text is computed; the thesis's own
numbers (:mod:`qcar_id.thesis`) are quoted beside them, labelled as the
thesis's.

Layout: :mod:`.options` (:class:`ReportOptions`, :class:`ReportResult`),
:mod:`.build` (:func:`build_report`), :mod:`.sections` (one module per section:
``compute_*`` -> frozen dataclass of numbers, ``render_*`` -> text and figures).
"""

from __future__ import annotations

from .build import build_report
from .options import ReportOptions, ReportResult

__all__ = ["ReportOptions", "ReportResult", "build_report"]
