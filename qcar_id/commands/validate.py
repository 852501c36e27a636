"""``qcar-id validate``: a fitted model on records it did not see (MATLAB compare and resid)."""

from __future__ import annotations

from pathlib import Path

import typer


def validate(
    fit: str = typer.Argument(..., help="Fit result (qcar-id fit --out), parameter file or preset."),
    data: list[Path] = typer.Argument(..., help="More fit results (.json: scored side by side) and the record file(s) (HDF5) to validate on."),
    group: str = typer.Option(None, "--group", help="Record group inside each file (default: every record of the file)."),
    channels: str = typer.Option(None, "--channels", help="Channels to score (default: the fit's), any of a_s,a_u,x_s,x_u,F_t."),
    offsets: bool = typer.Option(None, "--detrend/--no-detrend", help="Estimate constant offsets of a_s, a_u, x_s, x_u (default: as the fit did; on for a plain parameter set)."),
    out: Path = typer.Option(None, "-o", "--out", help="Write the qcar-id.validate/1 document (JSON) to this file."),
    json_: bool = typer.Option(False, "--json", help="Print only the qcar-id.validate/1 document (JSON)."),
    csv: Path = typer.Option(None, "--csv", help="Write the table (record, channel, band: dB, %, fit %, white) as CSV."),
    plot: Path = typer.Option(None, "--plot", help="Draw measured vs simulated, the residual and both spectra (PNG/PDF/SVG)."),
    force: bool = typer.Option(False, "--force", help="Replace existing output files."),
    suggest: bool = typer.Option(False, "--suggest", help="Name the two extensions most likely missing (score test at the fit on these records; docs/extensions.md)."),
) -> None:
    """Simulate a fitted model from each record's measured inputs and score it per channel and octave.

    Per record and channel: Eq. 5.1 dB, Eq. 5.2 %, fit %, residual whiteness, the residual-input
    cross-correlation test and the error per octave band.  A fit with extensions is simulated
    with them.  Several fits (FIT and every further .json argument; the others are records):
    one table of the fits side by side on the same records, best held-out error first, with
    AIC/BIC of each fit's training (docs/extensions.md).  Exit 0 even when the model fits
    badly: the verdict says so.
    """
    from ..api import validate_fits
    from ..checks import checks_report
    from ..records import read_record, read_records
    from ._common import check_outputs
    from ._emit import emit

    # refuse an output that cannot be written before the work
    check_outputs(("--out", out), ("--csv", csv), ("--plot", plot), force=force)
    chans = None
    if channels is not None:
        chans = tuple(c.strip() for c in channels.split(",") if c.strip())
    fits = [fit] + [str(p) for p in data if _is_fit_file(p)]
    recs = []
    for p in data:
        if str(p) in fits:
            continue
        recs += [read_record(p, group)] if group is not None else read_records(p)
    if not recs:
        from ..errors import UsageError

        raise UsageError("validate: give the record file(s) (HDF5) after the fit file(s)")
    result, suggestions = validate_fits(fits, recs, channels=chans, offsets=offsets,
                                        suggest=suggest)
    from .._io import with_units

    for v in ([result] if len(fits) == 1 else
              [v for v in result.validations.values() if v is not None][:1]):
        if v.checks:  # the same records for every fit: their checks once
            typer.echo(checks_report(v.checks), err=True)
    emit(result, out=out, json=json_, csv=csv, plot=plot,
         table=lambda: with_units(result.to_pandas(), {"lo_hz": "Hz", "hi_hz": "Hz", "db": "dB",
                                                        "percent": "%", "fit_percent": "%"}))
    if json_:
        for w in getattr(result, "warnings", ()):
            typer.echo(f"warning: {w}", err=True)
    if suggestions is not None:  # the score test of the search library at this fit
        from ..fit.score import suggestion_line

        typer.echo(suggestion_line(suggestions), err=json_)


def _is_fit_file(path: Path) -> bool:
    """A fit or parameter file (JSON) rather than a record: ``.json``, or a text file that starts
    with ``{``."""
    if Path(path).suffix.lower() == ".json":
        return True
    try:
        with open(path, "rb") as fh:
            return fh.read(64).lstrip().startswith(b"{")
    except OSError:
        return False
