"""The integrator study drawn: per-test figures (Figures 4-4..4-19).

Plotting only consumes an :class:`~.integrators.IntegratorStudyResult`.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import UsageError
from ..estimator.openloop import INTEGRATORS
from .integrators import IntegratorStudyResult

__all__ = ["integrator_plot_paths", "plot_integrator_study"]


def integrator_plot_paths(plot_dir: str | Path, *, force: bool = False) -> list[Path]:
    """The figures :func:`plot_integrator_study` writes, checked before the study runs.

    Parameters
    ----------
    plot_dir : str or Path
        An existing folder.
    force : bool
        Whether figures that exist may be replaced.

    Returns
    -------
    list of Path
        ``test<T>_<integrator>.png`` for tests 1-3 and each integrator.

    Raises
    ------
    UsageError
        ``plot_dir`` is not an existing folder (exit 2).
    OutputExistsError
        A figure exists and ``force`` is false (exit 2).
    """
    from ..errors import OutputExistsError

    plot_dir = Path(plot_dir)
    if not plot_dir.is_dir():
        raise UsageError(f"{plot_dir}: --plot-dir must be an existing folder")
    paths = [plot_dir / f"test{t}_{i}.png" for t in (1, 2, 3) for i in INTEGRATORS]
    for path in paths:
        if path.exists() and not force:
            raise OutputExistsError(f"{path}: output exists; pass --force to replace it")
    return paths


def plot_integrator_study(result: IntegratorStudyResult, plot_dir: str | Path, *,
                          force: bool = False) -> list[Path]:
    """Actual vs estimated ``w``, ``w'``, ``F_t``, ``F_d`` per test and integrator
    (Figures 4-4..4-19), drawn from the study's own series.

    Parameters
    ----------
    result : IntegratorStudyResult
        From :func:`integrator_study` (its ``estimates`` kept).
    plot_dir : str or Path
        Existing folder for ``test<T>_<integrator>.png``.
    force : bool
        Replace figures that exist.

    Returns
    -------
    list of Path
        The figures written (PNG, atomically), in the order of ``result.rows``.
    """
    from ..estimator import plot_estimates

    integrator_plot_paths(plot_dir, force=force)
    written = []
    for row in result.rows:
        er = result.estimate_result(row["test"], row["integrator"])
        written.append(plot_estimates(er, Path(plot_dir) / f"test{row['test']}_{row['integrator']}.png",
                                      force=force))
    return written

