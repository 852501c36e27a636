"""``qcar-id frf sweep|random``: measured frequency responses against the model."""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(help="Frequency responses from w: sine dwells (Fourier coefficients) or a "
                       "random record (H1/H2, coherence), against the model.",
                  no_args_is_help=True)

_PARAMS = typer.Option("thesis", "--params", help="Model parameters: preset or JSON file (a fit result works).")
_OUT = typer.Option(None, "-o", "--out", help="Write the JSON document (points, dwells, summary) to this file.")
_JSON = typer.Option(False, "--json", help="Print only the JSON document (points, dwells, summary).")
_CSV = typer.Option(None, "--csv", help="Write one row per point to this CSV file.")
_PLOT = typer.Option(None, "--plot", help="Write a Bode plot to this file (PNG, PDF or SVG by extension).")
_PHREF = typer.Option("w", "--phase-ref", help="Plot phases relative to w, or 'F_t' for the "
                                               "accelerations as in thesis Fig. 5-11.")
_FORCE = typer.Option(False, "--force", help="Replace --out / --csv / --plot outputs that exist.")


def _check_options(csv: Path | None, plot: Path | None, phase_ref: str, force: bool,
                   out: Path | None = None) -> None:
    """Refuse a bad --phase-ref or an output that cannot be written before computing,
    not after (:func:`qcar_id._io.check_output`, the rules of its atomic writes)."""
    from ..errors import UsageError
    from ._common import check_outputs

    if phase_ref not in ("w", "F_t"):
        raise UsageError(f"--phase-ref must be 'w' or 'F_t', got {phase_ref!r}")
    check_outputs(("--out", out), ("--csv", csv), ("--plot", plot), force=force)


def _random_record(file: Path, group: str | None):
    """The record of ``frf random``, read in chunks (:func:`qcar_id.stream.open_record`); a
    file of sine dwells is told to use ``frf sweep``."""
    from ..errors import UsageError
    from ..records import read_records
    from ..stream import open_record

    try:
        return open_record(file, group)
    except UsageError:  # "holds N records; choose one with --group"
        if group is not None:
            raise
        recs = read_records(file)  # a file of several records: are they sine dwells?
        if len(recs) > 1 and all("frequency_hz" in r.attrs for r in recs):
            raise UsageError(f"{file}: a sweep file ({len(recs)} sine dwells, "
                              f"{', '.join(r.name.strip('/') for r in recs[:3])}"
                              f"{', ...' if len(recs) > 3 else ''}); use 'qcar-id frf sweep "
                              f"{file}' (or --group for one dwell)") from None
        raise


def _emit(result, json_out: bool, csv: Path | None, plot: Path | None, phase_ref: str,
          force: bool, params=None, out: Path | None = None) -> None:
    import dataclasses

    if isinstance(params, (str, Path)):  # the report names the preset or parameter file
        result = dataclasses.replace(result, params_label=str(params))

    from ._emit import emit

    emit(result, out=out, json=json_out, csv=csv, plot=plot, force=force,
         table=result.to_csv_frame,
         draw=lambda path: result.plot(path=path, phase_reference=phase_ref, force=force))


@app.command("sweep")
def sweep_cmd(
    file: Path = typer.Argument(..., help="HDF5 file of sine-dwell records (one group per dwell)."),
    params: str = _PARAMS,
    settle: float = typer.Option(0.0, "--settle", help="Time skipped at each dwell's start, s "
                                 "(qcar-id sweeps are already settled)."),
    min_periods: int = typer.Option(3, "--min-periods", help="Fewest whole periods a dwell may hold."),
    harmonics: int = typer.Option(5, "--harmonics", help="Highest harmonic fitted, >= 1 "
                               "(1: the fundamental alone; distortion share)."),
    out: Path = _OUT, json_out: bool = _JSON, csv: Path = _CSV, plot: Path = _PLOT,
    phase_ref: str = _PHREF,
    force: bool = _FORCE,
) -> None:
    """Sine-dwell FRF (thesis Fig. 5-11): Fourier coefficients against w, model beside.

    One record per dwell; least-squares fit over whole periods after --settle;
    per-dwell quality = share of power outside the fundamental.
    """
    from .._progress import Steps
    from ..frf import sweep_frf
    from ..records import read_records

    _check_options(csv, plot, phase_ref, force, out)
    recs = read_records(file)
    with Steps("frf sweep", len(recs)) as steps:  # a bar, or a line per dwell off a terminal
        result = sweep_frf(recs, params, settle_s=settle, min_periods=min_periods,
                           harmonics=harmonics, progress=steps)
    _emit(result, json_out, csv, plot, phase_ref, force, params, out)


@app.command("random")
def random_cmd(
    file: Path = typer.Argument(..., help="HDF5 file of a random-input record."),
    group: str = typer.Option(None, "--group", help="Record group when the file holds several."),
    params: str = _PARAMS,
    nperseg: int = typer.Option(None, "--nperseg", help="Welch segment, samples (default: power "
                                "of two nearest 4 s)."),
    noverlap: int = typer.Option(None, "--noverlap", help="Segment overlap, samples (default half)."),
    band: str = typer.Option("0.5:25", "--band", help="Frequencies reported, LO:HI Hz."),
    coherence_min: float = typer.Option(0.95, "--coherence-min", help="Coherence a point needs to "
                                        "count in the summary, in (0, 1]."),
    out: Path = _OUT, json_out: bool = _JSON, csv: Path = _CSV, plot: Path = _PLOT,
    phase_ref: str = _PHREF,
    force: bool = _FORCE,
) -> None:
    """Random-record FRF: H1, H2 and coherence from w (Welch), model beside.

    H1 = P_wy/P_ww is the measured value; H2 and coherence per point.
    """
    from ..frf import random_frf
    from ._common import parse_range

    _check_options(csv, plot, phase_ref, force, out)
    lo, hi = parse_range(band, "--band")
    result = random_frf(_random_record(file, group), params, nperseg=nperseg, noverlap=noverlap,
                        band_hz=(lo, hi), coherence_min=coherence_min)
    _emit(result, json_out, csv, plot, phase_ref, force, params, out)
