"""``qcar-id fit --model auto``: the structure search (:mod:`qcar_id.fit.search`)."""

from __future__ import annotations

from pathlib import Path


def figure_path(out: Path) -> Path:
    """The search's figure, next to ``--out``: ``NAME.search.png``."""
    return out.with_name(out.stem + ".search.png")


def emit_search(res, *, out, json_, figure) -> None:
    """The tail of ``qcar-id fit --model auto``: the winner's fit file (with the search under
    ``"search"``) and the figure next to ``--out`` (the work is
    :func:`qcar_id.fit.front.fit_modes`)."""
    from .._io import dumps
    from ._emit import emit

    # the document is the winner's fit file; its figure goes next to --out
    emit(res, out=out, json=json_, plot=figure, document=dumps(res.fit_document()),
         draw=lambda path: res.plot(path=path, force=True))
