"""Bode plots of an :class:`~qcar_id.frf.FrfResult` (matplotlib imported on use)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..errors import UsageError
from .response import PER_M, phase_deg, wrap_deg

if TYPE_CHECKING:  # the result's .plot() imports this module: no import back at run time
    from .result import FrfResult

__all__ = ["plot_frf"]

_COLOURS = {"a_s": "tab:blue", "a_u": "tab:orange", "F_t": "tab:green", "w_dot": "tab:purple"}


def _break_wraps(ph):
    """NaN where a wrapped phase jumps, so a line is not drawn across +-180."""
    ph = np.asarray(ph, dtype=float).copy()
    jump = np.abs(np.diff(ph)) > 180
    ph[1:][jump] = np.nan
    return ph


def plot_frf(result: FrfResult, path=None, *, ax=None, phase_reference: str = "w",
             title: str | None = None, force: bool = True):
    """Bode pair like thesis Fig. 5-11: log-log magnitude, phase below.

    Measured values are markers, the model lines, one colour per output; a
    random record's FRF gets a third panel, the coherence.  Consumes the
    result only (the model line is ``result.model_curve``).

    Parameters
    ----------
    result : FrfResult
        From :func:`sweep_frf` or :func:`random_frf` (frequencies in Hz).
    path : str or Path, optional
        Write the figure here, atomically, in the format of its suffix (PNG,
        PDF, SVG...; PNG without one).  Without a path nothing is written.
    ax : sequence of matplotlib Axes, optional
        Draw into these: magnitude, phase (and coherence for a random
        record); default: a new figure, closed in pyplot once written to
        ``path``.
    phase_reference : {"w", "F_t"}
        ``"w"``: every phase relative to ``w``.  ``"F_t"``: as Fig. 5-11,
        ``F_t`` relative to ``w`` and the accelerations relative to ``F_t``.
    title : str, optional
        Figure title (default on a new figure: the kind and the source file).
    force : bool
        Replace an existing ``path``.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn.

    Raises
    ------
    UsageError
        An unknown ``phase_reference``, or ``ax`` not one Axes per panel.
    OutputExistsError
        ``path`` exists and ``force`` is false.
    """
    from pathlib import Path

    from .._plot import figure_grid, finish_figure

    if phase_reference not in ("w", "F_t"):
        raise UsageError(f"phase reference must be 'w' or 'F_t', got {phase_reference!r}")
    outs = [o for o in result.outputs if o != "w_dot"] or result.outputs
    rel = phase_reference == "F_t" and "F_t" in result.outputs
    random = result.kind == "random"
    nrow = 3 if random else 2
    panels = "magnitude, phase, coherence" if random else "magnitude, phase"
    fig, axes, own = figure_grid(ax, nrow, 1, what=f"a {result.kind} FRF plot draws {nrow} panels "
                                 f"({panels})", figsize=(7.5, 8.5 if random else 7), sharex=True,
                                 gridspec_kw={"height_ratios": [2, 1.4, 0.8][:nrow]})
    axes = axes[:, 0]
    ax_m, ax_p = axes[0], axes[1]
    mc = result.model_curve
    cmin = result.settings.get("coherence_min", 0.95)
    low_drawn = False
    for o in outs:
        col = _COLOURS.get(o, None)
        pts = [p for p in result.points if p.output == o]
        f = np.array([p.frequency_hz for p in pts])
        meas = np.array([p.measured for p in pts])
        if rel and o in ("a_s", "a_u"):
            ft = {p.frequency_hz: p.measured for p in result.points if p.output == "F_t"}
            meas_ph = np.array([phase_deg(m / ft[fi]) if fi in ft else np.nan
                                for fi, m in zip(f, meas, strict=True)])
            label_ph = f"{o} rel. F_t"
        else:
            meas_ph = wrap_deg(np.degrees(np.angle(meas)))
            label_ph = o
        mk = dict(ls="none", marker="o" if not random else ".", ms=6 if not random else 4,
                  mfc="none" if not random else col, color=col)
        unit = PER_M.get(o, "")
        # a random record's points below the coherence limit: hollow grey (not trusted)
        low = (np.array([p.coherence < cmin for p in pts], dtype=bool) if random
               else np.zeros(f.size, dtype=bool))
        ax_m.loglog(f[~low], np.abs(meas[~low]), **mk, label=f"{o} measured [{unit}]")
        ax_p.semilogx(f[~low], meas_ph[~low], **mk, label=f"{label_ph} measured")
        if low.any():
            lk = dict(ls="none", marker="o", ms=3.5, mfc="none", mec="0.6", mew=0.6)
            ax_m.loglog(f[low], np.abs(meas[low]), **lk,
                        label=None if low_drawn else f"coherence < {cmin:g} (not trusted)")
            ax_p.semilogx(f[low], meas_ph[low], **lk)
            low_drawn = True
        if mc and o in mc:
            fm, hm = np.asarray(mc["frequency_hz"]), np.asarray(mc[o])
            hp = hm / np.asarray(mc["F_t"]) if rel and o in ("a_s", "a_u") else hm
            ax_m.loglog(fm, np.abs(hm), "-", color=col, lw=1.5, label=f"{o} model")
            ax_p.semilogx(fm, _break_wraps(wrap_deg(np.degrees(np.angle(hp)))), "-", color=col,
                          lw=1.5)
        if random:
            coh = np.array([p.coherence for p in pts])
            axes[2].semilogx(f, coh, "-", color=col, lw=1.2, label=o)
    ax_m.set_ylabel("magnitude per m of w (SI)")
    ax_m.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=8, ncol=2)
    ax_p.set_ylabel("phase, deg" + (" (acc. rel. F_t)" if rel else " (rel. w)"))
    ax_p.set_ylim(-180, 180)
    ax_p.set_yticks(range(-180, 181, 90))
    ax_p.grid(True, which="both", alpha=0.3)
    if random:
        axes[2].axhline(cmin, color="k", lw=0.8, ls="--")
        axes[2].set_ylim(0, 1.02)
        axes[2].set_ylabel("coherence")
        axes[2].grid(True, which="both", alpha=0.3)
        axes[2].legend(fontsize=8, ncol=len(outs))
    axes[-1].set_xlabel("frequency, Hz")
    from matplotlib.ticker import FuncFormatter

    def _tick(x, _pos):  # plain numbers; minor labels only at 2, 3 and 5 x 10^k
        m = x / 10 ** np.floor(np.log10(x) + 1e-9)
        return f"{x:g}" if round(m) in (1, 2, 3, 5) and abs(m - round(m)) < 1e-6 else ""

    for a in axes:
        a.xaxis.set_major_formatter(FuncFormatter(_tick))
        a.xaxis.set_minor_formatter(FuncFormatter(_tick))
        a.tick_params(axis="x", which="minor", labelsize=8)
    kind = "sine dwells" if not random else "random record (H1)"
    if own:
        title = title or (f"Measured ({kind}) and model frequency response from w\n"
                          f"{Path(str(result.source)).name}")
    finish_figure(fig, path, own=own, force=force, title=title, dpi=120)
    return fig
