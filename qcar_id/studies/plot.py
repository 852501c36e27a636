"""The integrator study drawn: per-test figures (Figures 4-4..4-19) and one grid.

Plotting only consumes an :class:`~.integrators.IntegratorStudyResult`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import UsageError
from ..estimator.openloop import INTEGRATORS

if TYPE_CHECKING:  # annotations only: integrator_study draws through this module
    from .integrators import IntegratorStudyResult

__all__ = ["integrator_plot_paths", "plot_integrator_grid", "plot_integrator_study"]


def integrator_plot_paths(plot_dir: str | Path, *, force: bool = False) -> list[Path]:
    """The figures :func:`plot_integrator_study` writes, checked before the study runs.

    Parameters
    ----------
    plot_dir : str or Path
        The figures' folder (created by :func:`plot_integrator_study` when missing, as
        every output folder of qcar-id is).
    force : bool
        Whether figures that exist may be replaced.

    Returns
    -------
    list of Path
        ``test<T>_<integrator>.png`` for tests 1-3 and each integrator.

    Raises
    ------
    UsageError
        ``plot_dir`` (or a folder above it) is a file (exit 2).
    OutputExistsError
        A figure exists and ``force`` is false (exit 2).
    """
    from ..errors import OutputExistsError

    plot_dir = Path(plot_dir)
    for d in (plot_dir, *plot_dir.parents):
        if d.exists() and not d.is_dir():
            raise UsageError(f"--plot-dir {plot_dir}: {d} is a file, not a folder")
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
        Folder for ``test<T>_<integrator>.png`` (created when missing).
    force : bool
        Replace figures that exist.

    Returns
    -------
    list of Path
        The figures written (PNG, atomically), in the order of ``result.rows``.
    """
    from .._io import all_or_none, output_folder
    from ..evaluation.plot import save_estimates_plot as plot_estimates

    paths = integrator_plot_paths(plot_dir, force=force)
    # the folder is made once the study is done; a failure or Ctrl-C while drawing leaves no
    # half set of figures and no empty folder
    with output_folder(plot_dir) as folder, all_or_none(*paths):
        for row in result.rows:
            er = result.estimate_result(row["test"], row["integrator"])
            plot_estimates(er, folder / f"test{row['test']}_{row['integrator']}.png", force=force)
    return [Path(plot_dir) / f"test{r['test']}_{r['integrator']}.png" for r in result.rows]


#: The grid's quantities: estimate, axis label, scale to the axis unit.
_GRID_ROWS = (("w", "w error RMS (mm)", 1e3), ("F_t", "F_t error RMS (N)", 1.0))


def _block_rms(x, n: int):
    """RMS over consecutive blocks of ``n`` samples (a partial last block dropped)."""
    import numpy as np

    m = len(x) // n
    return np.sqrt(np.mean(np.reshape(np.asarray(x[:m * n], dtype=float) ** 2, (m, n)), axis=1))


def plot_integrator_grid(result: IntegratorStudyResult, path: str | Path | None = None, *,
                         block_s: float = 0.5, force: bool = True, dpi: int = 100):
    """The integrator study on one page: tests 1-3 by rows, integrators by columns.

    Each panel shows, for ``w`` (mm) and ``F_t`` (N), the RMS of the error
    ``true - estimate`` over consecutive ``block_s`` blocks (coloured) against
    the RMS of the true signal over the same blocks (grey) and the reference
    level of the panel's dB (dashed: the RMS over the scored span, test 3's
    where the test has none of the signal), on a log axis, so drift shows as an
    error rising toward the signal.  Panel titles give the integrator and the
    Eq. 5.1 dB of ``w`` and ``F_t`` (``*``: against test 3's power).

    Parameters
    ----------
    result : IntegratorStudyResult
        From :func:`~.integrators.integrator_study` (its series kept).
    path : str or Path, optional
        Write the figure there (PNG, atomically); None: only return it.
    block_s : float
        Length of the RMS blocks, s.
    force : bool
        Replace an existing file.
    dpi : int
        Resolution of the PNG, dots per inch.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (closed once written to ``path``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .._io import save_figure
    from ..estimator import EstimatorSettings
    from .common import TESTS

    st = result.settings
    k0 = int(round(st.skip_s * st.fs))
    n = max(1, int(round(block_s * st.fs)))
    tests = sorted({r["test"] for r in result.rows})
    fig = plt.figure(figsize=(16, 4.1 * len(tests) + 0.6), layout="constrained")
    fig.suptitle(f"Integrator study (thesis sec. 4.4): {st.plant} plant, {st.duration_s:g} s at "
                 f"{st.fs:g} Hz; RMS over {block_s:g} s blocks (* in a title: dB against the power "
                 "the signal has in test 3)", fontsize=13)
    sub = fig.subfigures(len(tests), len(INTEGRATORS), wspace=0.02, hspace=0.03)
    sub = np.atleast_2d(sub)
    axes_by_q: dict[str, list] = {q: [] for q, _, _ in _GRID_ROWS}
    lowest: dict = {}  # axis -> largest block RMS of its error, to name errors below the axis
    for i, test in enumerate(tests):
        rec = result.records[test]
        for j, integ in enumerate(INTEGRATORS):
            row = next(r for r in result.rows if r["test"] == test and r["integrator"] == integ)
            est = result.estimates[(test, integ)]
            desc = EstimatorSettings.from_dict(row["settings"]).describe().replace(", no high-pass", "")
            dbtxt = ", ".join(f"{q} {row['db'][q]:.1f} dB{'*' if q in row['ref_from_test3'] else ''}"
                              for q, _, _ in _GRID_ROWS)
            sf = sub[i, j]
            sf.suptitle(f"Test {test} ({TESTS[test]}): {desc}\n{dbtxt}", fontsize=11)
            axs = sf.subplots(len(_GRID_ROWS), 1, sharex=True)
            for ax, (q, ylab, g) in zip(axs, _GRID_ROWS, strict=True):
                truth = rec[q][k0:] * g
                err = (rec[q][k0:] - est[q][k0:]) * g
                t = (k0 + (np.arange(len(err) // n) + 0.5) * n) / st.fs
                ref = 10 ** (row["db"][q] / 20) if np.isfinite(row["db"][q]) else np.nan
                e_rms = _block_rms(err, n)
                ref_level = float(np.sqrt(np.mean(err**2))) / ref if ref and ref > 0 else np.nan
                if np.any(truth):
                    ax.semilogy(t, _block_rms(truth, n), color="0.55", lw=1.2, label=f"true {q}")
                ax.semilogy(t, np.maximum(e_rms, 1e-30), color="C3" if q == "w" else "C0", lw=1.3,
                            label=f"error of {q} (true - estimate)")
                if np.isfinite(ref_level):
                    ax.axhline(ref_level, color="0.3", ls="--", lw=0.9,
                               label="level the dB is relative to")
                lowest[ax] = (float(np.max(e_rms)) if len(e_rms) else 0.0, row["db"][q], q)
                ax.set_ylabel(ylab, fontsize=10)
                ax.grid(True, which="major", lw=0.3)
                ax.tick_params(labelsize=9)
                axes_by_q[q].append(ax)
            axs[-1].set_xlabel("time (s)", fontsize=10)
    for axs in axes_by_q.values():  # one scale per quantity, so panels compare
        lo = min(ax.get_ylim()[0] for ax in axs)
        hi = max(ax.get_ylim()[1] for ax in axs)
        floor = hi * 1e-6
        for ax in axs:
            ax.set_ylim(max(lo, floor), hi)
            top, db, q = lowest[ax]
            if top < ax.get_ylim()[0]:
                ax.text(0.5, 0.5, f"error of {q} below the axis ({db:.0f} dB)", transform=ax.transAxes,
                        ha="center", va="center", fontsize=10, color="C3" if q == "w" else "C0")
    handles = [h for q in axes_by_q for h in axes_by_q[q][0].get_legend_handles_labels()[0]]
    labels = [lb for q in axes_by_q for lb in axes_by_q[q][0].get_legend_handles_labels()[1]]
    keep = dict(zip(labels, handles, strict=True))  # one entry per label
    keep = {("true signal" if lb.startswith("true") else lb): h for lb, h in keep.items()}
    fig.legend(keep.values(), keep.keys(), loc="outside lower center", ncol=len(keep), fontsize=11,
               frameon=False)
    if path is not None:
        save_figure(fig, path, force=force, dpi=dpi)
    return fig
