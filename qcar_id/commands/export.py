"""``qcar-id export``: the fitted model for MATLAB, python-control, JSON, or a rig's C."""

from __future__ import annotations

from pathlib import Path

import typer

from ._common import note  # typer only: --help stays fast
from .evaluate import FD_RMS, NOISE_A_S, NOISE_A_U, ROAD_RMS, as_flags

#: How the export and live commands spell the library parameters they set.
FLAGS = {"fs": "--fs", "to": "--to", "estimator": "--estimator", "levels_from": "--levels-from",
         "noise_a_s": "--noise-std-a-s", "noise_a_u": "--noise-std-a-u",
         "road_scale": "--road-rms", "fd_scale": "--fd-rms"}

ESTIMATOR = typer.Option("open-loop", "--estimator", help="Estimator whose step: open-loop (thesis sec. 3.2) | kalman (sec. 6.2).")
FS = typer.Option(None, "--fs", help="Sample rate of the discrete model and the step, Hz (default: the rate of the fit's records).")
LEVELS_FROM = typer.Option(None, "--levels-from", help="Kalman: a record of the rig (HDF5) whose acceleration spectra give the levels not set, as evaluate derives them (default: none; then give every level).")


def estimator_options(estimator, levels_from, noise_a_s, noise_a_u, road_rms, fd_rms):
    """``(settings, record path)`` for :func:`qcar_id.export.streaming_estimator` from the
    options that ``qcar-id export`` and ``qcar-id live`` share (the Kalman levels, as option
    values the library turns into settings)."""
    if estimator != "kalman":
        return None, None
    return dict(noise_a_s=noise_a_s, noise_a_u=noise_a_u, road_rms=road_rms,
                fd_rms=fd_rms), levels_from


def export(
    fit: str = typer.Argument(..., help="Fit result (qcar-id fit --out), parameter file or preset."),
    to: str = typer.Option(..., "--to", help="mat (MATLAB ss/loadmat) | control (python-control file) | json | c (C99 step of the estimator)."),
    out: Path = typer.Option(None, "-o", "--out", help="Output file (c: OUT.h and OUT.c). Default: FIT's name with _model.mat/.py/.json or _<estimator>.h/.c here."),
    fs: float = FS,
    estimator: str = ESTIMATOR,
    levels_from: Path = LEVELS_FROM,
    noise_a_s: float = NOISE_A_S,
    noise_a_u: float = NOISE_A_U,
    road_rms: float = ROAD_RMS,
    fd_rms: float = FD_RMS,
    force: bool = typer.Option(False, "--force", help="Replace outputs that exist."),
) -> None:
    """Write the fitted quarter car (continuous and discrete A, B, C, D with named signals)
    or its estimator's discrete step as C.

    A fit with nonlinear extensions is exported as its linear part, with a note.
    """
    from ..export import export_fit

    with as_flags(FLAGS):
        settings, rec = estimator_options(estimator, levels_from, noise_a_s, noise_a_u,
                                          road_rms, fd_rms)
        result = export_fit(fit, to, out, fs=fs, estimator=estimator, settings=settings,
                            levels_from=rec, force=force)
    typer.echo(result.report())
    for n in result.notes:
        note(n)
