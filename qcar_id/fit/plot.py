"""Figures of a fit (thesis Figs. 5-1/5-2): measured against fitted, and the residual."""

from __future__ import annotations

from pathlib import Path

__all__ = ["plot_fit"]

_UNITS = {"a_s": "m/s$^2$", "a_u": "m/s$^2$", "x_s": "m", "x_u": "m", "F_t": "N"}


def plot_fit(result, records, path=None, *, ax=None, window_s: tuple[float, float] | None = None,
             force: bool = True):
    """Draw measured and fitted channels and their residual, one row per channel.

    Parameters
    ----------
    result : FitResult
        The fit; its model outputs (m/s^2, N) are drawn against the records.
    records : Record or list of Record
        The records that were fitted (same order); the first is drawn.
    path : str or Path, optional
        Write the figure here, atomically, in the format of its suffix (PNG,
        PDF, SVG; PNG without one).  Without a path nothing is written.
    ax : array of matplotlib Axes, optional
        Draw into these, one row per fitted channel of two Axes each (the
        window, the whole record's residual); default: a new figure, closed in
        pyplot once written to ``path``.
    window_s : (float, float), optional
        Time window shown, s (default: 2 s in the middle of the first record).
    force : bool
        Replace an existing ``path``.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn.

    Raises
    ------
    UsageError
        ``ax`` is not two Axes per channel; a result read from a file (no model outputs).
    """
    from .._plot import ENVELOPE_BINS, envelope, figure_grid, finish_figure
    from ..errors import UsageError
    from ..records import Record

    if not result.outputs:
        raise UsageError("plot: this fit result holds no model outputs (a result read from a "
                         "file keeps the numbers, not the signals): plot a fit of this process, "
                         "or qcar_id.validate(result, records).plot() to simulate it again")
    rec = records if isinstance(records, Record) else records[0]
    out = result.outputs[0]
    chans = list(out)
    t = rec.t
    if window_s is None:
        mid = rec.duration_s / 2
        window_s = (max(0.0, mid - 1.0), min(rec.duration_s, mid + 1.0))
    m = (t >= window_s[0]) & (t <= window_s[1])
    fig, axes, own = figure_grid(ax, len(chans), 2, what=f"the fit plot draws {len(chans)} "
                                 f"channel(s) ({', '.join(chans)}) in rows of 2 axes",
                                 figsize=(11, 2.6 * len(chans)), gridspec_kw={"width_ratios": [3, 2]})
    for i, c in enumerate(chans):
        meas = rec[c]
        fit = out[c]
        a0 = axes[i, 0]
        a0.plot(t[m], meas[m], color="0.3", lw=1.4, label="measured")
        a0.plot(t[m], fit[m], color="C1", lw=1.0, ls="--", label="fitted model")
        a0.plot(t[m], (meas - fit)[m], color="C3", lw=0.8, label="residual")
        a0.set_ylabel(f"{c} ({_UNITS.get(c, '')})")
        a0.set_xlim(*window_s)
        a0.grid(alpha=0.3)
        q = next((q for q in result.quality if q["channel"] == c and q["record"] == rec.label), None)
        if q:
            a0.set_title(f"{c}: RMS error {q['percent']:.3g} % ({q['db']:.1f} dB), "
                         f"fit {q['fit_percent']:.2f} %", fontsize=9)
        if i == 0:
            a0.legend(loc="upper right", fontsize=8, ncol=3)
        ax2 = axes[i, 1]
        e = meas - fit
        envelope(ax2, t, e, color="C3", alpha=0.6)  # 60 000 samples as a line: a solid band
        ax2.set_title(f"{c} residual, whole record"
                      + (" (min/max envelope)" if t.size > 4 * ENVELOPE_BINS else ""), fontsize=9)
        ax2.set_ylabel(f"residual ({_UNITS.get(c, '')})")
        ax2.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    status = "converged" if result.success else f"NOT converged ({result.status})"
    model = ("" if result.structure.is_linear else
             f", model {','.join(result.structure.extensions)}")  # the structure fitted
    title = (f"qcar-id fit, {result.domain} domain{model}: "
             f"{Path(str(rec.source or rec.label)).name}, {status}") if own else None
    finish_figure(fig, path, own=own, force=force, title=title)
    return fig
