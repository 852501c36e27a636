"""Figures of the evaluation results: each function returns its Matplotlib figure.

A figure is written only when given a ``path`` (PNG, atomically,
:func:`qcar_id._io.save_figure`); Matplotlib is imported inside the functions.
The results' ``plot()`` methods call these.
"""

from __future__ import annotations

from pathlib import Path

from ..estimator.base import LABELS, SCORED
from ..metrics import skip_samples

__all__ = ["plot_compare", "plot_estimates", "plot_tune", "save_estimates_plot"]


def plot_estimates(result, ax=None, path: str | Path | None = None, *, force: bool = True,
                   zoom_s: float = 2.0, liftoff=None):
    """Actual vs estimated ``w``, ``w'``, ``F_t``, ``F_d`` (like Figures 4-4..4-19, 5-12..5-15).

    One row per estimate; left the whole scored span, right a ``zoom_s`` s
    window in its middle; the error ``measured - estimate`` in grey.  An
    estimate without a measurement is drawn alone.  Only consumes ``result``
    (and ``liftoff``, a :class:`qcar_id.liftoff.LiftoffResult`: its flagged
    spans are shaded on every row, where the linear estimates are invalid).

    Parameters
    ----------
    result : qcar_id.evaluation.EstimateResult
        What to draw (``w`` in mm, ``w'`` in m/s, forces in N, time in s).
    ax : array of matplotlib Axes, optional
        Shape ``(rows, 2)``, one row per estimate drawn; a new figure when ``None``.
    path : str or Path, optional
        Also write the figure here (PNG, atomically; the figure is then closed).
    force : bool
        Replace an existing file.
    zoom_s : float
        Width of the zoomed window, s.
    liftoff : LiftoffResult, optional
        Lift-off flags to shade (none when ``None``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .._plot import ENVELOPE_BINS, envelope, figure_grid, finish_figure

    names = [k for k in SCORED if k in result.measured or k in result.estimates]
    t = result.t
    k0 = skip_samples(result.skip_s, fs=result.fs, n=result.n)
    mid = 0.5 * (t[k0] + t[-1])
    half = min(zoom_s, t[-1] - t[k0]) / 2
    lo, hi = mid - half, mid + half
    zsel = (t >= lo) & (t <= hi)
    scale = {"w": 1e3, "w_dot": 1.0, "F_t": 1.0, "F_d": 1.0}
    ylab = {"w": "w (mm)", "w_dot": "w' (m/s)", "F_t": "F_t (N)", "F_d": "F_d (N)"}
    fig, axes, own = figure_grid(ax, len(names), 2, what=f"the estimates plot draws {len(names)} "
                                 "row(s) of 2 axes", figsize=(12, 2.4 * len(names) + 0.8),
                                 gridspec_kw={"width_ratios": [2, 1]})
    for row, k in zip(axes, names, strict=True):
        g = scale[k]
        est = result.compared.get(k, result.estimates[k]) * g
        meas = result.measured.get(k)
        # the whole span as min/max envelopes (60 000 samples as lines are a solid band),
        # the zoom as lines
        whole = slice(k0, None)
        a = row[0]
        if meas is not None:
            envelope(a, t[whole], meas[whole] * g, color="k", alpha=0.25, label=LABELS[k])
            envelope(a, t[whole], meas[whole] * g - est[whole], color="0.35", alpha=0.55,
                     label="error")
        envelope(a, t[whole], est[whole], fill=False, color="tab:red", lw=0.7,
                 label=LABELS[k] + " hat")
        a.grid(True, lw=0.3)
        z = row[1]
        if meas is not None:
            z.plot(t[zsel], meas[zsel] * g, color="k", lw=0.8, label=LABELS[k])
            z.plot(t[zsel], (meas[zsel] * g - est[zsel]), color="0.6", lw=0.6, label="error")
        z.plot(t[zsel], est[zsel], color="tab:red", lw=0.8, ls="--", label=LABELS[k] + " hat")
        z.grid(True, lw=0.3)
        for ax, sel in ((row[0], slice(k0, None)), (row[1], zsel)):
            if liftoff is not None and liftoff.count:
                start, stop = (t[k0], t[-1]) if sel is not zsel else (lo, hi)
                spans = [(max(a0, start), min(a1, stop)) for a0, a1 in liftoff.intervals_s
                         if a1 > start and a0 < stop]
                for a0, a1 in spans[:500]:
                    ax.axvspan(a0, a1, color="tab:orange", alpha=0.3, lw=0)
        row[0].set_ylabel(ylab[k])
        row[1].set_ylabel(ylab[k])
        m = result.metrics.get(k)
        title = f"{LABELS[k]}: {m['db']:.1f} dB, {m['percent']:.1f} %" if m else f"{LABELS[k]}: not scored"
        row[0].set_title(title + (" (whole span: min/max envelopes)" if t.size - k0 > 4 * ENVELOPE_BINS else ""),
                         fontsize=9, loc="left")
        row[1].set_title(f"zoom {lo:.1f}-{hi:.1f} s", fontsize=9, loc="left")
        row[0].legend(fontsize=7, loc="upper right", ncol=3)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    sup = f"{result.record}: {result.estimator}, {result.description}"
    if liftoff is not None:
        sup += (f"\ntire lift-off (shaded): {liftoff.count} samples, static load "
                f"{liftoff.static_load_n:.0f} N" if liftoff.count else
                f"\nno tire lift-off (static load {liftoff.static_load_n:.0f} N)")
    return finish_figure(fig, path, own=own, force=force, title=sup)


def save_estimates_plot(result, path: str | Path, *, force: bool = True, zoom_s: float = 2.0,
                        liftoff=None) -> Path:
    """:func:`plot_estimates` written to ``path``; returns the path (for lists of outputs).

    Parameters
    ----------
    result : qcar_id.evaluation.EstimateResult
    path : str or Path
        Output file (PNG, written atomically).
    force : bool
        Replace an existing file.
    zoom_s : float
        Width of the zoomed window, s.
    liftoff : LiftoffResult, optional
        Lift-off flags to shade.

    Returns
    -------
    Path
    """
    plot_estimates(result, path=path, force=force, zoom_s=zoom_s, liftoff=liftoff)
    return Path(path)


def plot_tune(result, ax=None, path: str | Path | None = None, *, force: bool = True):
    """The tuner's objective (mean dB) of every candidate in search order, the best marked.

    Parameters
    ----------
    result : qcar_id.evaluation.TuneResult
    ax : matplotlib Axes, optional
        Where to draw (a new figure when ``None``).
    path : str or Path, optional
        Also write the figure here (PNG).
    force : bool
        Replace an existing ``path``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .._plot import figure_grid, finish_figure

    fig, axes, own = figure_grid(ax, 1, 1, what="this plot draws one axes", figsize=(8, 3.5))
    ax = axes[0, 0]
    obj = [o for _, _, o in result.candidates]
    ax.plot(range(1, len(obj) + 1), obj, ".", color="0.4", label="candidate")
    best = min(range(len(obj)), key=obj.__getitem__)
    ax.plot(best + 1, obj[best], "o", color="tab:red", label=f"best {obj[best]:.1f} dB")
    ax.set_xlabel("candidate (search order)")
    ax.set_ylabel("mean dB of " + ", ".join(LABELS[k] for k in result.targets))
    ax.set_title(f"{result.best.record}: {result.best.description}", fontsize=9, loc="left")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    return finish_figure(fig, path, own=own, force=force)


def plot_compare(result, ax=None, path: str | Path | None = None, *, force: bool = True):
    """Eq. 5.1 dB of each scored estimate, one bar per estimator (lower is better).

    Parameters
    ----------
    result : qcar_id.evaluation.CompareResult
    ax : matplotlib Axes, optional
        Where to draw (a new figure when ``None``).
    path : str or Path, optional
        Also write the figure here (PNG).
    force : bool
        Replace an existing ``path``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .._plot import figure_grid, finish_figure

    fig, axes, own = figure_grid(ax, 1, 1, what="this plot draws one axes", figsize=(8, 3.5))
    ax = axes[0, 0]
    names = result.names
    first = result.results[names[0]] if names else None
    keys = [k for k in SCORED if first is not None and k in first.metrics]
    width = 0.8 / max(len(names), 1)
    for j, n in enumerate(names):
        m = result.results[n].metrics
        xs = [i + (j - (len(names) - 1) / 2) * width for i, k in enumerate(keys) if k in m]
        ax.bar(xs, [m[k]["db"] for k in keys if k in m], width, label=n)
    ax.set_xticks(range(len(keys)), [LABELS[k] for k in keys])
    ax.set_ylabel("RMS error, Eq. 5.1 (dB)")
    ax.set_title(result.record, fontsize=9, loc="left")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.grid(True, axis="y", lw=0.3)
    ax.legend(fontsize=8)
    return finish_figure(fig, path, own=own, force=force)
