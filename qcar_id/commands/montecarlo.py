"""``qcar-id study montecarlo`` (also ``qcar-id batch montecarlo``): honest uncertainty.

Re-simulates one record of a known car N times with independent sensor
noise, fits each on the batch engine (Dask), and reports per parameter the
spread, the bias and the coverage of the fit's 95 % intervals, as a table
(``OUT/summary.csv``/``.json``, per seed ``OUT/montecarlo.parquet``) and a
plot (``OUT/montecarlo.png``).  The command is a plain function so the
``study`` group can attach it: ``study_app.command("montecarlo")(montecarlo)``.
"""

from __future__ import annotations

from pathlib import Path

import typer

from . import batch as bo  # the options shared with `qcar-id batch`
from . import fit as fo  # the options shared with `qcar-id fit`
from ._common import echo_report  # typer only: --help stays fast


def montecarlo(
    ctx: typer.Context,
    params: str = typer.Option("thesis", "--params", help="The true car: preset or parameter file."),
    seeds: int = typer.Option(200, "--runs", min=1, help="Number of noisy re-simulations "
                              "(each with its own noise seed)."),
    first_seed: int = typer.Option(0, "--first-run", help="Runs are numbered FIRST .. FIRST+N-1."),
    noise_seed: int = typer.Option(12345, "--noise-seed", help="Root of the independent noise streams."),
    record: Path = typer.Option(None, "--record", help="Re-simulate the truth through this record's "
                                                       "inputs (w, w_dot, F_d, F_c; should start at "
                                                       "rest) instead of a random record."),
    group: str = typer.Option(None, "--group", help="Group of --record when it holds several."),
    duration: float = typer.Option(60.0, "--duration", help="Random record length, s."),
    fs: float = typer.Option(1000.0, "--fs", help="Random record sample rate, Hz."),
    w_rms: float = typer.Option(1e-3, "--w-rms", help="RMS of the random road input w, m."),
    w_band: str = typer.Option("0.5:15", "--w-band", help="Band-pass of w, LO:HI Hz."),
    fd_rms: float = typer.Option(0.0, "--fd-rms", help="RMS of a random F_d, N (known input of the fit)."),
    excitation_seed: int = typer.Option(0, "--excitation-seed", help="Seed of the excitation (the same for all seeds)."),
    noise: float = typer.Option(0.01, "--noise", help="Sensor white noise, fraction of channel RMS."),
    noise_channels: str = typer.Option("a_s,a_u", "--noise-channels", help="Channels that get the noise."),
    bias_a_s: float = typer.Option(0.0, "--bias-a-s", help="Accelerometer bias on a_s, m/s^2."),
    bias_a_u: float = typer.Option(0.0, "--bias-a-u", help="Accelerometer bias on a_u, m/s^2."),
    adc_bits: int = typer.Option(None, "--adc-bits", help="ADC quantisation of the accelerometers, bits."),
    ft_ac_hz: float = typer.Option(None, "--ft-ac-hz", help="AC coupling of F_t, Hz."),
    domain: str = fo.DOMAIN, hold: str = fo.HOLD, channels: str = fo.CHANNELS,
    initial: str = typer.Option(None, "--initial", help="Start of each fit: preset or file "
                                                        "(default: the true car)."),
    bound: list[str] = fo.BOUND, fix: list[str] = fo.FIX, wide: bool = fo.WIDE, starts: int = fo.STARTS,
    starts_seed: int = typer.Option(0, "--starts-seed", help="Seed of the multi-start points."),
    detrend: bool = fo.DETREND, band: str = fo.BAND, max_iter: int = fo.MAX_ITER,
    out: Path = bo.OUT, workers: int = bo.WORKERS, scheduler: str = bo.SCHEDULER,
    resume: bool = bo.RESUME, force: bool = bo.FORCE, quiet: bool = bo.QUIET, json_out: bool = bo.JSON,
    no_plot: bool = typer.Option(False, "--no-plot", help="Do not draw OUT/montecarlo.png."),
) -> None:
    """Monte Carlo: spread, bias and coverage of the fit's 95 % intervals over N noisy seeds.

    Exit 0 when every seed's fit succeeded, 5 when some did not (the summary uses the
    converged ones).
    """
    import sys

    from ..montecarlo import MonteCarloSettings, run_montecarlo
    from ..params import load_params
    from ._common import command_line, note, parse_list, parse_range
    from .fit import fit_options

    truth = load_params(params)
    lo, hi = parse_range(w_band, "--w-band")
    settings = MonteCarloSettings(
        truth=truth.to_dict(), seeds=seeds, first_seed=first_seed, noise_seed=noise_seed,
        record=None if record is None else str(record), group=group, duration_s=duration, fs=fs,
        w_rms=w_rms, band_hz=(lo, hi), fd_rms=fd_rms, excitation_seed=excitation_seed,
        noise=noise, noise_channels=parse_list(noise_channels, "--noise-channels", empty_ok=True),
        bias_a_s=bias_a_s, bias_a_u=bias_a_u, adc_bits=adc_bits, ft_ac_hz=ft_ac_hz)
    fo = fit_options(domain, hold, channels, initial if initial is not None else truth, bound, fix,
                     wide, starts, starts_seed, detrend, band, max_iter)
    res, mc = run_montecarlo(settings, fo, out, workers=workers,
                             scheduler=scheduler, resume=resume, force=force,
                             progress=None if quiet else sys.stderr, plot=not no_plot,
                             manifest={"command": command_line(ctx)},
                             # `study montecarlo` or `batch montecarlo`, as it was run
                             progress_label=" ".join(ctx.command_path.split()[1:]) or None)
    if not mc.scale_identifiable:
        note("the fit used accelerations only (no F_t in --channels, no F_d input): the car's "
             "absolute scale is not identifiable there, so the seven absolute parameters rest "
             "on the bound of m_s and their coverage means nothing; read the ratios' rows")
    if json_out:
        typer.echo(mc.to_json())
    else:
        echo_report(mc.report())
        typer.echo("")
        echo_report(res.report())
        typer.echo(f"summary: {Path(out) / 'summary.csv'} and summary.json")
        if not no_plot and mc.converged:
            typer.echo(f"plot: {Path(out) / 'montecarlo.png'}")
    if not res.ok:
        raise typer.Exit(5)
