"""``qcar-id fit --compare-models``: fit several structures, rank them on held-out records."""

from __future__ import annotations

import typer

from ._common import echo_report

COMPARE_MODELS = typer.Option(
    None, "--compare-models",
    help="Fit each structure and rank them on --validate records: ',' between structures, '+' "
         "between the extensions of one, e.g. linear,friction=unsprung,friction=unsprung+friction=suspension; "
         "repeatable. --out writes the best fit, --json prints the comparison, --plot draws it.")
VALIDATE = typer.Option(None, "--validate", help="With --compare-models or --model auto: held-out record file(s) (HDF5) to rank the structures on; repeatable.")


def run_compare_models(models, validate, *, data, group, bound, fix, out, json_, plot, fit_args,
                       make_options, model=None) -> None:
    """Parse, call :func:`qcar_id.fit.compare.compare_structures`, print.

    ``fit_args`` are the other ``qcar-id fit`` option values, keywords of ``make_options``
    (:func:`qcar_id.commands.fit.fit_options`, passed in: this module is imported by
    ``commands/fit.py``); ``--bound``/``--fix`` on the seven linear
    parameters apply to every fit, on an extension parameter to the structures that have it.
    """
    from .._io import write_text_atomic
    from ..errors import UsageError
    from ..fit.compare import compare_structures, parse_model_list
    from ..params import PARAM_NAMES

    if model is not None:
        raise UsageError("--model and --compare-models: give one (the structures to compare go in "
                         "--compare-models)")
    lin = [b for b in bound or [] if "=" not in b or b.split("=", 1)[0].strip() in PARAM_NAMES]
    bound = [b for b in bound or [] if b not in lin]
    options = make_options(bound=lin, fix=[n for n in fix or [] if n in PARAM_NAMES], starts=1,
                          **fit_args)
    fix = [n for n in fix or [] if n not in PARAM_NAMES]
    from ..records import read_record, read_records

    structures = parse_model_list(models)  # a bad list fails before the records are read
    recs = [read_record(p, group) for p in data]
    held = []
    for p in validate or []:
        held += [read_record(p, group)] if group is not None else read_records(p)
    ext_bounds = [tuple(s.strip() for s in b.split("=", 1)) for b in bound]
    result = compare_structures(recs, structures, options, held, ext_bounds=ext_bounds, ext_fixed=fix)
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
