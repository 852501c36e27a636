"""``qcar-id fit --model auto``: the structure search (:mod:`qcar_id.fit.search`)."""

from __future__ import annotations

from pathlib import Path

import typer


def figure_path(out: Path) -> Path:
    """The search's figure, next to ``--out``: ``NAME.search.png``."""
    return out.with_name(out.stem + ".search.png")


def run_fit_auto(model, data, group, validate, out, json_, plot, workers, force, options, *,
                 scheduler=None) -> None:
    """Parse, search, print the path, write the winner's fit file and the figure."""
    from .._io import dumps
    from ..errors import UsageError
    from ..fit.search import parse_auto, search_structure
    from ..records import read_record
    from ._common import check_outputs

    cands = parse_auto(model)  # an unknown extension fails before the records are read
    if not validate:
        raise UsageError("--model auto needs held-out records: give --validate HELDOUT.h5 "
                         "(the search ranks the structures on runs the fits did not see)")
    if plot is not None:
        raise UsageError("--plot: not with --model auto (the search's figure is written next "
                         "to --out)")
    fig = figure_path(out) if out is not None else None
    check_outputs(("--out", out), ("--out (figure)", fig), force=force)
    train = [read_record(p, group) for p in data]
    held = [read_record(p, group) for p in validate]
    res = search_structure(train, held, options, candidates=cands, workers=workers,
                           scheduler=scheduler, progress=lambda line: typer.echo(line, err=True))
    from ._emit import emit

    # the document is the winner's fit file; its figure goes next to --out
    emit(res, out=out, json=json_, plot=fig, document=dumps(res.fit_document()),
         draw=lambda path: res.plot(path, force=True))
