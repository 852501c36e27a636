"""``qcar-id study integrators|sensitivity``: the thesis's simulation studies (sec. 4.4, 4.5)."""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import echo_report  # typer only: --help stays fast

app = typer.Typer(help="The thesis's simulation studies of the estimator (seeded, reproducible).",
                  no_args_is_help=True)

_PARAMS = typer.Option("thesis", "--params", help="Parameter preset or JSON file of car and estimator.")
_SEED = typer.Option(0, "--seed", help="Seed of the excitation noise.")
_DUR = typer.Option(60.0, "--duration", help="Length of each test record, s.")
_FS = typer.Option(1000.0, "--fs", help="Sample rate, Hz.")
_WRMS = typer.Option(1e-3, "--w-rms", help="RMS of w in tests 1 and 3, m.")
_FDRMS = typer.Option(50.0, "--fd-rms", help="RMS of F_d in tests 2 and 3, N.")
# --skip means what it means in evaluate; the default differs because a study's car and
# estimator start together at rest, so there is no start-up transient to leave out
_SKIP = typer.Option(0.0, "--skip", help="Start-up time excluded from the scores, s (0: the simulated car and the estimator start together at rest; evaluate's 5 s default is for measured records).")
_JSON = typer.Option(False, "--json", help="Print only a JSON document.")


@app.command("integrators")
def integrators(
    params: str = _PARAMS, seed: int = _SEED, duration: float = _DUR, fs: float = _FS,
    w_rms: float = _WRMS, fd_rms: float = _FDRMS, skip: float = _SKIP,
    plant: str = typer.Option("exact", "--plant", help="exact (continuous car) | tustin (discretised like the estimator)."),
    plot_dir: Path = typer.Option(None, "--plot-dir", help="Write actual vs estimated w, w', F_t, F_d per test and integrator (Figures 4-4..4-19) into this folder (created)."),
    force: bool = typer.Option(False, "--force", help="Replace plots that exist."),
    as_json: bool = _JSON,
) -> None:
    """Sec. 4.4: tests 1-3 with each integrator at the thesis's settings, dB per estimate."""
    from .._progress import Steps
    from ..params import load_params
    from ..studies import StudySettings, integrator_study, integrators_report
    from ._emit import wrote

    st = StudySettings(duration_s=duration, fs=fs, w_rms=w_rms, fd_rms=fd_rms, seed=seed,
                       plant=plant, skip_s=skip)
    with Steps("study integrators", 4) as steps:  # records, tests 1-3
        res = integrator_study(load_params(params), st, progress=steps, plot_dir=plot_dir,
                               force=force)
    if as_json:
        typer.echo(res.to_json())
        return
    echo_report(integrators_report(res))
    for out in res.figures:
        wrote(out)


@app.command("sensitivity")
def sensitivity(
    params: str = _PARAMS, seed: int = _SEED, duration: float = _DUR, fs: float = _FS,
    w_rms: float = _WRMS, fd_rms: float = _FDRMS, skip: float = _SKIP,
    plant: str = typer.Option("tustin", "--plant", help="tustin (thesis's discrete-time study) | exact."),
    step: float = typer.Option(-0.2, "--step", help="Relative change of each parameter (-0.2 = -20 %)."),
    thresholds: str = typer.Option("-40:-20", "--thresholds", help="dB limits negligible/small, small/significant."),
    as_json: bool = _JSON,
) -> None:
    """Table 4-4: each estimator parameter -20 % in turn (ideal integrator), classed, beside the thesis."""
    from .._progress import Steps
    from ..params import load_params
    from ..studies import StudySettings, sensitivity_report, sensitivity_study
    from ._common import parse_range

    lo, hi = parse_range(thresholds, "--thresholds", unit="dB", legacy_comma=True)
    st = StudySettings(duration_s=duration, fs=fs, w_rms=w_rms, fd_rms=fd_rms, seed=seed,
                       plant=plant, skip_s=skip)
    with Steps("study sensitivity", 4) as steps:  # records, tests 1-3
        res = sensitivity_study(load_params(params), st, step=step, thresholds_db=(lo, hi),
                                progress=steps)
    if as_json:
        typer.echo(res.to_json())
    else:
        echo_report(sensitivity_report(res))
