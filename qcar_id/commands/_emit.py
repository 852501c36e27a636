"""The one tail of a command: write its outputs atomically, print the result, one line per file.

Every command that writes results ends in :func:`emit` (docs/cli/outputs.md): ``-o/--out``
is the result document (JSON, the result's ``to_json()``), ``--csv`` its table,
``--plot`` its figure, ``--json`` the document on stdout instead of the report.  Each file
written gets one ``wrote PATH`` line on stdout after the report (none with ``--json``:
stdout then holds the one document).  Only the standard library and typer are imported at
module level (``qcar-id --help`` stays fast).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import typer

__all__ = ["emit", "wrote"]


def wrote(path: str | Path) -> None:
    """The one spelling of a file written: ``wrote PATH`` on stdout."""
    typer.echo(f"wrote {Path(path)}")


def emit(result, *, out: str | Path | None = None, json: bool = False,
         csv: str | Path | None = None, plot: str | Path | None = None,
         report: str | None = None, document: str | None = None,
         table: Callable[[], object] | None = None, draw: Callable[[Path], object] | None = None,
         written: Iterable[str | Path] = (), force: bool = True) -> None:
    """Write a result's outputs atomically and print it: the tail of every command.

    Parameters
    ----------
    result : object
        A result with ``to_json()`` and ``report()`` (:mod:`qcar_id._result`), and
        ``to_pandas()`` when ``csv`` is given without ``table``, ``plot(path=...)`` when
        ``plot`` is given without ``draw``.
    out : str or Path, optional
        ``-o/--out``: the result document, ``document`` or ``result.to_json()`` (JSON).
    json : bool
        ``--json``: print the document on stdout instead of the report (and no
        ``wrote`` lines, so stdout parses as one JSON document).
    csv : str or Path, optional
        ``--csv``: the table, ``table()`` or ``result.to_pandas()``, as CSV.
    plot : str or Path, optional
        ``--plot``: the figure, ``draw(path)`` or ``result.plot(path=path)`` (the format
        from the extension).
    report : str, optional
        The text printed without ``--json`` (default ``result.report()``); its
        ``warning:``/``note:`` lines go to stderr.
    document : str, optional
        The JSON document (default ``result.to_json()``).
    table, draw : callable, optional
        How this command makes its table and its figure.
    written : iterable of path
        Files the library already wrote during the work (a streamed CSV): only their
        ``wrote`` lines are printed.
    force : bool
        Replace existing files (the command checked them before the work with
        :func:`qcar_id.commands._common.check_outputs`).

    Raises
    ------
    OutputError
        A file could not be written (one line naming it; nothing half-written is left:
        every output of the call is written, or none).
    """
    from .._io import all_or_none, atomic_path, write_text_atomic
    from ._common import echo_report

    doc = document if document is not None else (result.to_json() if (out or json) else None)
    files: list[Path] = [Path(p) for p in written]
    with all_or_none(out, csv, plot):  # a Ctrl-C while plotting leaves none of them
        if out is not None:
            write_text_atomic(out, doc + "\n", force=force)
            files.append(Path(out))
        if csv is not None:
            frame = table() if table is not None else result.to_pandas()
            with atomic_path(csv, force=force) as tmp:
                frame.to_csv(tmp, index=False)
            files.append(Path(csv))
        if plot is not None:
            fig = draw(Path(plot)) if draw is not None else result.plot(path=plot)
            if fig is not None and hasattr(fig, "savefig"):  # a figure returned: free it
                import matplotlib.pyplot as plt

                plt.close(fig)
            files.append(Path(plot))
    if json:
        typer.echo(doc)
        return
    echo_report(report if report is not None else result.report())  # warning:/note: to stderr
    for path in files:
        wrote(path)
