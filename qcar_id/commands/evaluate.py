"""``qcar-id evaluate``: run the disturbance estimator on a record and score it."""

from __future__ import annotations

from pathlib import Path

import typer


def evaluate(
    data: Path = typer.Argument(..., help="Record file (HDF5) with a_s, a_u and what to score against."),
    params: str = typer.Option("thesis", "--params", help="Parameter preset or JSON file (a fit result works)."),
    group: str = typer.Option(None, "--group", help="Record group, when the file holds several."),
    estimator: str = typer.Option("open-loop", "--estimator", help="Estimator to run (open-loop)."),
    integrator: str = typer.Option("complex", "--integrator", help="ideal | single | complex (Table 4-1)."),
    break_hz: float = typer.Option(0.3, "--break-hz", help="Integrator break frequency, Hz."),
    zeta: float = typer.Option(0.7, "--zeta", help="Complex-pole integrator damping ratio."),
    highpass: str = typer.Option("none", "--highpass", help="Acceleration high-pass: none | single | complex (Table 5-2)."),
    hp_hz: float = typer.Option(0.1, "--hp-hz", help="High-pass break frequency, Hz."),
    hp_zeta: float = typer.Option(0.7, "--hp-zeta", help="Complex-pole high-pass damping ratio."),
    prewarp: bool = typer.Option(False, "--prewarp", help="Pre-warp each filter's Tustin map at its break."),
    far_pole: float = typer.Option(100.0, "--far-pole", help="Z_u' far poles at this multiple of k_u/b_u; 0: exact form, no far poles."),
    skip: float = typer.Option(None, "--skip", help="Start-up transient excluded from the scores, s (default 5, or half a record shorter than 10 s)."),
    steady: bool = typer.Option(None, "--steady-state/--from-rest", help="Dwell records: score the periodic steady state (default for whole-cycle dwells) or the run from rest."),
    tune: bool = typer.Option(False, "--tune", help="Search break frequency, zeta and high-pass; report the best."),
    as_json: bool = typer.Option(False, "--json", help="Print only a JSON document (metrics, settings)."),
    csv: Path = typer.Option(None, "--csv", help="Write time series of estimates next to measurements (CSV)."),
    plot: Path = typer.Option(None, "--plot", help="Write actual vs estimated w, w', F_t, F_d (PNG)."),
    force: bool = typer.Option(False, "--force", help="Replace --csv / --plot outputs that exist."),
) -> None:
    """Estimate w, w', F_t, F_d from a_s, a_u and score them (Eq. 5.1/5.2, Table 5-3)."""
    from .._io import atomic_path
    from ..errors import UsageError
    from ..estimator import (
        EstimatorSettings,
        evaluate_record,
        evaluate_report,
        plot_estimates,
        tune_record,
        tune_report,
    )
    from ..params import load_params
    from ..records import read_record

    if far_pole < 0 or 0 < far_pole <= 1:
        raise UsageError(f"--far-pole must be 0 (exact form) or > 1 (multiple of k_u/b_u), got {far_pole:g}")
    if estimator != "open-loop" and tune:
        raise UsageError("--tune searches the open-loop estimator's settings; drop --estimator")
    for out in (csv, plot):
        if out is not None and out.exists() and not force:
            raise UsageError(f"{out}: output exists; pass --force to replace it")
    p = load_params(params)
    rec = read_record(data, group)
    settings = EstimatorSettings(integrator=integrator, break_hz=break_hz, zeta=zeta,
                                 highpass=highpass, hp_hz=hp_hz, hp_zeta=hp_zeta, prewarp=prewarp,
                                 far_pole_factor=far_pole or None)
    if tune:
        tr = tune_record(rec, p, settings, skip_s=skip, steady_state=steady)
        result = tr.best
        text = tr.to_json() if as_json else tune_report(tr)
    else:
        result = evaluate_record(rec, p, settings if estimator == "open-loop" else None,
                                 skip_s=skip, estimator=estimator, steady_state=steady)
        text = result.to_json() if as_json else evaluate_report(result)
    if csv is not None:
        with atomic_path(csv, force=force) as tmp:
            result.to_pandas().to_csv(tmp, index=False, float_format="%.9g")
    if plot is not None:
        plot_estimates(result, plot, force=force)
    typer.echo(text)
    if not as_json:
        for what, out in (("time series", csv), ("plot", plot)):
            if out is not None:
                typer.echo(f"wrote {out} ({what})")
