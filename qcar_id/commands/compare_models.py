"""``qcar-id fit --compare-models``: its options and its tail (the ranking, the best fit)."""

from __future__ import annotations

import typer

from ._common import echo_report

COMPARE_MODELS = typer.Option(
    None, "--compare-models",
    help="Fit each structure and rank them on --validate records: ',' between structures, '+' "
         "between the extensions of one, e.g. linear,friction=unsprung,friction=unsprung+friction=suspension; "
         "repeatable. --out writes the best fit, --json prints the comparison, --plot draws it.")
VALIDATE = typer.Option(None, "--validate", help="With --compare-models or --model auto: held-out record file(s) (HDF5) to rank the structures on; repeatable.")


def emit_comparison(result, *, out, json_, plot) -> None:
    """The tail of ``qcar-id fit --compare-models``: the best structure's fit file (``--out``),
    the figure, the ranking (the work is :func:`qcar_id.fit.front.fit_modes`)."""
    from .._io import write_text_atomic

    best = result.fits.get(result.best["name"])
    if out is not None and best is not None:
        write_text_atomic(out, best.to_json() + "\n", force=True)
    if plot is not None:
        import matplotlib.pyplot as plt

        plt.close(result.plot(path=plot))
    if json_:
        typer.echo(result.to_json())
        return
    echo_report(result.report())  # warning:/note: lines to stderr
    from ._emit import wrote

    for path in (out, plot):  # the best structure's fit file, the figure
        if path is not None:
            wrote(path)
