"""``qcar-id fit``: bounded identification of the seven parameters from records."""

from __future__ import annotations

from pathlib import Path

import typer


def fit_options(domain="time", hold="hermite", channels="a_s,a_u", initial="thesis-initial",
                bound=None, fix=None, wide=False, starts=1, seed=0, detrend=False, band=None,
                max_iter=200, *, verbose=False, progress=False, extra=None):
    """:class:`qcar_id.fit.FitOptions` from the ``qcar-id fit`` option strings.

    The one parser of these options: ``qcar-id fit``, ``qcar-id batch fit`` and
    ``qcar-id study montecarlo`` all call it.  ``bound`` items are ``NAME=SPEC``,
    ``band`` is ``LO:HI`` in Hz, ``channels`` a comma list.
    """
    from ..errors import UsageError
    from ..fit import FitOptions
    from ._common import parse_list, parse_range

    bounds = []
    for b in bound or []:
        if isinstance(b, tuple):  # (NAME, SPEC), split already (qcar_id.api.split_parameters)
            bounds.append(b)
            continue
        if "=" not in b:
            raise UsageError(f"--bound {b!r}: use NAME=LO:HI, NAME=PCT% or NAME=0.1x:10x")
        k, v = b.split("=", 1)
        bounds.append((k.strip(), v.strip()))
    band_t = parse_range(band, "--band")
    chans = parse_list(channels, "--channels", empty_ok=True)
    return FitOptions(domain=domain, hold=hold, channels=chans, initial=initial,
                      bounds=tuple(bounds), fixed=tuple(fix or ()), wide=wide, starts=starts,
                      seed=seed, detrend=detrend, band=band_t, max_iter=max_iter,
                      verbose=verbose, progress=progress, extra=dict(extra or {}))


# the options `qcar-id batch fit` shares with `qcar-id fit` (same names and defaults)
DOMAIN = typer.Option("time", "--domain", help="time (discretised model over the record) or frequency (exact model at DFT bins).")
HOLD = typer.Option("hermite", "--hold", help="Time-domain input hold: hermite (uses w_dot; most accurate) or tustin.")
CHANNELS = typer.Option("a_s,a_u", "--channels", help="Channels in the cost, any of a_s,a_u,x_s,x_u,F_t the record holds.")
INITIAL = typer.Option("thesis-initial", "--initial", help="Start: parameter preset or JSON file.")
BOUND = typer.Option(None, "--bound", help="NAME=LO:HI (SI), NAME=PCT% or NAME=0.1x:10x; repeatable.")
FIX = typer.Option(None, "--fix", help="Hold NAME at its initial value; repeatable.")
WIDE = typer.Option(False, "--wide", help="Bounds initial/1000..initial*1000 (log-scaled) for all but m_s (+-2 %).")
STARTS = typer.Option(1, "--starts", help="Multi-start: number of starts (seeded Latin hypercube).")
SEED = typer.Option(0, "--starts-seed", help="Seed of the multi-start points.")
DETREND = typer.Option(False, "--detrend", help="Estimate and remove offsets of a_s, a_u, x_s, x_u (accelerometer bias, encoder zero; reported).")
BAND = typer.Option(None, "--band", help="Frequency domain: LO:HI Hz (default where the input has power).")
MAX_ITER = typer.Option(200, "--max-iter", help="IPOPT iteration limit per start.")
from .compare_models import COMPARE_MODELS, VALIDATE  # noqa: E402  (fit --compare-models)


def _one_domain(ctx, domain: str) -> None:
    """Refuse an option of the other domain given on the command line (it would be ignored):
    ``--hold`` belongs to the time domain."""
    from ..errors import UsageError

    src = ctx.get_parameter_source("hold") if ctx is not None else None
    if domain == "frequency" and src is not None and src.name == "COMMANDLINE":
        raise UsageError("--hold is the time domain's input hold; drop it with --domain "
                         "frequency (the frequency domain uses the exact model at DFT bins)")


def fit(
    ctx: typer.Context,
    data: list[Path] = typer.Argument(..., help="Record file(s) (HDF5); several are fitted jointly."),
    group: str = typer.Option(None, "--group", help="Record group inside each file (when a file holds several)."),
    domain: str = DOMAIN,
    hold: str = HOLD,
    channels: str = CHANNELS,
    initial: str = INITIAL,
    bound: list[str] = BOUND,
    fix: list[str] = FIX,
    wide: bool = WIDE,
    starts: int = STARTS,
    seed: int = SEED,
    detrend: bool = DETREND,
    band: str = BAND,
    out: Path = typer.Option(None, "-o", "--out", help="Write the result (a valid parameter file) here."),
    json_: bool = typer.Option(False, "--json", help="Print only the result document (JSON) on stdout."),
    plot: Path = typer.Option(None, "--plot", help="Draw measured vs fitted and the residual (PNG/PDF/SVG)."),
    max_iter: int = MAX_ITER,
    verbose: bool = typer.Option(False, "--verbose", help="Show IPOPT's output."),
    force: bool = typer.Option(False, "--force", help="Replace existing output files."),
    free: list[str] = typer.Option(None, "--free", help="With --model: fit a parameter held by default (v_eps, the friction's velocity scale; g_act, the actuator=lag gain); repeatable."),
    model: str = typer.Option(None, "--model", help="Extensions of the linear car, EXT[,EXT...]: friction=sprung|unsprung|suspension, stribeck=..., delay=CHANNEL, damper=asymmetric, spring=cubic, contact=unilateral, inerter, freeplay=tire|suspension, actuator=lag, hysteresis=sprung|unsprung|suspension (docs/extensions.md); auto or auto:EXT1,EXT2,... searches the structure, ranked on --validate."),
    compare_models: list[str] = COMPARE_MODELS,
    validate: list[Path] = VALIDATE,
    workers: int = typer.Option(1, "--workers", help="With --model auto: candidate fits of a step in this many processes."),
    scheduler: str = typer.Option(None, "--scheduler", help="With --model auto: run a step's candidate fits on the Dask cluster at tcp://HOST:PORT (as qcar-id batch does; the records are sent to its workers)."),
) -> None:
    """Fit the seven quarter-car parameters (bounded CasADi/IPOPT, Gauss-Newton).

    Each record (HDF5, schema qcar-id.record/1: docs/formats.md; other files: qcar-id import) needs the road input w (m; w_dot is derived when absent) and the --channels it fits (default a_s and a_u, m/s^2); a recorded F_d or F_c (N) is used as a known input. The data are checked first and the fit ends with a verdict (docs/checks.md).

    Exit 4 (the result still printed, and written with --out, marked failed) when IPOPT does not succeed.
    """
    from ..errors import UsageError
    from ..fit.front import fit_modes
    from ._common import check_outputs, command_line

    auto = model is not None and model.strip().split(":", 1)[0] == "auto"
    structure = model is not None and model.strip() not in ("", "linear") and not auto
    fig = None
    if auto and not compare_models:
        if plot is not None:
            raise UsageError("--plot: not with --model auto (the search's figure is written "
                             "next to --out)")
        from .fit_auto import figure_path

        fig = figure_path(out) if out is not None else None
    # refuse an output that cannot be written before fitting
    check_outputs(("--out", out), ("--plot", plot), *([("--out (figure)", fig)] if fig else []),
                  force=force)
    _one_domain(ctx, domain)
    if free and not (structure or compare_models or auto):
        raise UsageError(f"--free {free[0]}: only with --model (the linear fit holds nothing by default)")
    if scheduler is not None and not auto:
        raise UsageError("--scheduler runs the structure search's candidate fits on a cluster: "
                         "only with --model auto")
    pairs = []
    for b in bound or []:
        if "=" not in b:
            raise UsageError(f"--bound {b!r}: use NAME=LO:HI, NAME=PCT% or NAME=0.1x:10x")
        k, v = b.split("=", 1)
        pairs.append((k.strip(), v.strip()))
    # the linear fit and the search take every bound in the options; a structure's and a
    # comparison's are split between the car and the extensions by the library
    split = structure or bool(compare_models)
    opts = fit_options(domain, hold, channels, initial, None if split else bound,
                       None if split else fix, wide, starts, seed, detrend, band, max_iter,
                       verbose=verbose, progress=not auto, extra={"command": command_line(ctx)})
    result = fit_modes(data, opts, group=group, model=model, bounds=pairs if split else (),
                       fixed=(fix or ()) if split else (), free=free or (),
                       compare=compare_models or (), heldout=validate or (), workers=workers,
                       scheduler=scheduler, progress=lambda line: typer.echo(line, err=True))
    if compare_models:
        from .compare_models import emit_comparison

        emit_comparison(result, out=out, json_=json_, plot=plot)
    elif auto:
        from .fit_auto import emit_search

        emit_search(result, out=out, json_=json_, figure=fig)
    else:
        _emit(result, data, group, out, plot, json_)


def _emit(result, data, group, out, plot, json_) -> None:
    """The tail of ``qcar-id fit``, linear or extended: checks and verdict, files, report, exit."""
    from ..checks import checks_report
    from ..records import read_record

    if result.checks:  # data checks: stderr, so --json output stays one document
        typer.echo(checks_report(result.checks), err=True)
    if json_ and result.verdict["verdict"] != "good":
        typer.echo("\n".join(f"warning: {w}" for w in result.warnings if w.startswith("the fit is ")),
                   err=True)
    from ._emit import emit

    # the figure draws the fitted records (kept on the result by the fit; read again if not)
    emit(result, out=out, json=json_, plot=plot,
         draw=lambda path: result.plot(
             records=None if result.records is not None else [read_record(p, group) for p in data],
             path=path, force=True))
    if not result.success:
        where = f"result written to {out}, marked failed" if out is not None else "result not written (no --out)"
        typer.echo(f"qcar-id: error: IPOPT did not succeed ({result.status}); {where}", err=True)
        raise typer.Exit(4)
