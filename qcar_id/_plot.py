"""What every figure shares: its axes grid, its finish, and long signals drawn as envelopes.

The plot functions (fit, FRF, evaluation, Monte Carlo) draw into a new figure or
into the caller's axes; :func:`figure_grid` makes or checks that grid,
:func:`finish_figure` titles a figure it made and writes it (atomically, in the
format of the path's suffix).  Matplotlib is imported on first use
(:func:`qcar_id._io.pyplot`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._io import pyplot, save_figure
from .errors import UsageError

__all__ = ["ENVELOPE_BINS", "envelope", "figure_grid", "finish_figure"]

#: Columns of a decimated envelope: a full-record panel is ~700 px wide, so 60 000 samples
#: drawn as a line fill every pixel column edge to edge (a solid band); 240 min/max pairs
#: (0.25 s each on 60 s) show the same extremes and how the amplitude changes over time.
ENVELOPE_BINS = 240


def figure_grid(ax, nrows: int, ncols: int, *, what: str, figsize, **subplots_kw):
    """The axes a plot draws into.

    Parameters
    ----------
    ax : matplotlib Axes, array of Axes or None
        The caller's axes (``nrows * ncols`` of them, any shape), or ``None`` for a new figure.
    nrows, ncols : int
        The grid the plot draws.
    what : str
        The grid in words, for the error (``"the fit plot draws 2 channel(s) in rows of 2 axes"``).
    figsize : (float, float)
        Size of a new figure, inches.
    **subplots_kw
        Passed to ``pyplot.subplots`` for a new figure (``gridspec_kw``, ``sharex``...).

    Returns
    -------
    fig : matplotlib.figure.Figure
    axes : ndarray of Axes, shape (nrows, ncols)
    own : bool
        True for a new figure (closed once written; titled by :func:`finish_figure`).

    Raises
    ------
    UsageError
        ``ax`` does not hold ``nrows * ncols`` axes.
    """
    if ax is None:
        fig, axes = pyplot().subplots(nrows, ncols, figsize=figsize, squeeze=False, **subplots_kw)
        return fig, axes, True
    axes = np.array(ax, dtype=object)
    if axes.size != nrows * ncols:
        raise UsageError(f"ax: {what}; got {axes.size} axes")
    axes = axes.reshape(nrows, ncols)
    return axes.flat[0].figure, axes, False


def finish_figure(fig, path: str | Path | None, *, own: bool, force: bool, title: str | None = None,
                  dpi: int = 110):
    """Title and lay out a figure the plot made, then write it when given a path.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : str or Path or None
        Output file (PNG, PDF, SVG by its suffix; PNG without one), written atomically.
    own : bool
        The plot made the figure (:func:`figure_grid`): title, ``tight_layout`` and close
        it once written; a caller's figure is left as the caller laid it out.
    force : bool
        Replace an existing ``path``.
    title : str, optional
        Figure title (a caller's figure gets it only when given).
    dpi : int
        Resolution of a raster file.

    Returns
    -------
    matplotlib.figure.Figure
    """
    if title:
        fig.suptitle(title, fontsize=10)
    if own:
        fig.tight_layout()
    if path is not None:
        save_figure(fig, path, force=force, format=None, dpi=dpi, close=own)
    return fig


def envelope(ax, t, y, *, bins: int = ENVELOPE_BINS, fill: bool = True, **kw):
    """Draw ``y(t)`` as a line, or, when longer than ``4 bins`` samples, as its min/max envelope.

    Parameters
    ----------
    ax : matplotlib Axes
    t, y : array_like
        Time (s) and signal (any unit), one length.
    bins : int
        Columns of the envelope.
    fill : bool
        Envelope as a filled band (``fill_between``); else its two edges as lines.
    **kw
        Style (``color``, ``alpha``, ``lw``, ``ls``, ``label``).

    Returns
    -------
    matplotlib artist
        The first artist drawn (for a legend).
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.size <= 4 * bins:
        kw.pop("alpha", None)  # a band's transparency would make the line faint
        return ax.plot(t, y, **kw)[0]
    edges = np.linspace(0, t.size, bins + 1).astype(int)
    lo = np.minimum.reduceat(y, edges[:-1])
    hi = np.maximum.reduceat(y, edges[:-1])
    tc = 0.5 * (t[edges[:-1]] + t[np.maximum(edges[1:] - 1, edges[:-1])])
    if fill:
        kw.setdefault("lw", 0)
        return ax.fill_between(tc, lo, hi, step="mid", **kw)
    label = kw.pop("label", None)
    first = ax.plot(tc, hi, label=label, **kw)[0]
    ax.plot(tc, lo, **kw)
    return first
