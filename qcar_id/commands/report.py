"""``qcar-id report``: the thesis's study end to end, as Markdown + HTML + PNG."""

from __future__ import annotations

from pathlib import Path

import typer


def report(
    out: Path = typer.Option(Path("reports"), "-o", "--out", help="Output folder (created)."),
    data: Path = typer.Option(Path("datasets/rig_random.h5"), "--data", help="Random-input record (HDF5); the default is the shipped dataset of a qcar-id checkout."),
    group: str = typer.Option(None, "--group", help="Record group in --data when it holds several (default: its only record)."),
    sweep: Path = typer.Option(Path("datasets/sweep.h5"), "--sweep", help="Sine-dwell sweep file (the default, when the current folder has it)."),
    no_sweep: bool = typer.Option(False, "--no-sweep", help="Skip the frequency-response section."),
    params: str = typer.Option(None, "--params", help="Use this parameter set instead of fitting (default: fit)."),
    initial: str = typer.Option("thesis-initial", "--initial", help="Start of the fit (preset or file)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the simulation studies."),
    quick: bool = typer.Option(False, "--quick", help="Shorter studies (preview, tests)."),
    studies: bool = typer.Option(None, "--studies/--no-studies", help="Include the thesis's simulation studies (integrators, Table 4-4 sensitivity; car of Table 4-2) [default: with the shipped record, not with your --data]."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary only."),
    force: bool = typer.Option(False, "--force", help="Replace a report already in --out."),
    mc_seeds: int = typer.Option(200, "--mc-seeds", min=0,
                                 help="Seeds of the Monte Carlo interval check (0: skip)."),
) -> None:
    """Run identification, frequency response and estimator studies; write report.md/.html.

    Progress on stderr (a bar on a terminal, a line per finished section otherwise); Ctrl-C
    leaves no empty or half-written --out folder.
    """
    from ..report import ReportOptions, build_report
    from ._common import note

    opts = ReportOptions(out=out, data=data, group=group, sweep=None if no_sweep else sweep,
                         params=params, initial=initial, seed=seed, quick=quick, force=force,
                         mc_seeds=mc_seeds, studies=studies)
    res = build_report(opts, progress=True, on_note=note)
    if json_out:
        typer.echo(res.to_json())
    else:
        typer.echo(f"wrote {res.markdown}, {res.html} and {len(res.figures)} figures "
                   f"in {res.elapsed_s:.1f} s")
