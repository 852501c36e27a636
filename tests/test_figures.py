"""Figures a person reads (issue 13): envelopes for long records, labelled axes, low-coherence points."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from qcar_id._io import pyplot
from qcar_id._plot import ENVELOPE_BINS, envelope
from qcar_id.evaluation import evaluate_record
from qcar_id.frf import random_frf
from qcar_id.params import PARAM_NAMES, load_params
from qcar_id.records import read_record

ROOT = Path(__file__).resolve().parents[1]
plt = pyplot()


def _max_points(ax) -> int:
    """The most vertices any line or filled band of ``ax`` draws."""
    n = [len(line.get_xdata()) for line in ax.lines]
    n += [len(p.vertices) for c in ax.collections for p in c.get_paths()]
    return max(n, default=0)


def test_envelope_keeps_the_extremes_in_few_points():
    t = np.arange(60000) / 1000.0
    y = np.sin(2 * np.pi * 7.3 * t) * (1 + t / 60)
    y[12345] = 5.0  # a spike must survive the decimation
    fig, ax = plt.subplots()
    try:
        envelope(ax, t, y, color="k")
        band = ax.collections[0].get_paths()[0].vertices
        assert len(band) < 6 * ENVELOPE_BINS
        assert band[:, 1].max() == pytest.approx(5.0) and band[:, 1].min() == pytest.approx(y.min())
        envelope(ax, t[:500], y[:500], color="r")  # short: the line itself
        assert len(ax.lines[0].get_xdata()) == 500
    finally:
        plt.close(fig)


def test_estimates_plot_whole_span_is_an_envelope_and_every_panel_has_units():
    rec = read_record(ROOT / "datasets/rig_random.h5")
    res = evaluate_record(rec, load_params("thesis"))
    fig = res.plot()
    try:
        axes = np.array(fig.axes).reshape(-1, 2)
        for whole, zoom in axes:
            assert _max_points(whole) < 6 * ENVELOPE_BINS  # was 55 000 points per line
            assert "envelope" in whole.get_title(loc="left")
            for a in (whole, zoom):
                assert a.get_ylabel().endswith(("(mm)", "(m/s)", "(N)")), a.get_ylabel()
    finally:
        plt.close(fig)


def test_fit_plot_residual_panels_have_units_and_are_envelopes():
    from qcar_id.fit import FitOptions, fit_records

    rec = read_record(ROOT / "datasets/clean_random.h5")
    r = fit_records(rec, FitOptions(domain="frequency", max_iter=2))
    fig = r.plot()
    try:
        axes = np.array(fig.axes).reshape(-1, 2)
        for (win, resid), c in zip(axes, r.solver["channels"], strict=True):
            assert resid.get_ylabel() == "residual (m/s$^2$)"
            assert _max_points(resid) < 6 * ENVELOPE_BINS
            assert win.get_ylabel().startswith(c) and "RMS error" in win.get_title()
    finally:
        plt.close(fig)


def _overlap(labels) -> bool:
    boxes = [lb.get_window_extent() for lb in labels if lb.get_text()]
    return any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])


def test_montecarlo_axes_are_labelled_and_ticks_do_not_overlap():
    from qcar_id.montecarlo import montecarlo_summary

    rng = np.random.default_rng(5)
    truth = load_params("thesis").to_dict()
    items = []
    for i in range(200):
        row = {"seed": i}
        for n in PARAM_NAMES:
            t, s = truth[n], 1e-4 * truth[n]  # spreads of 0.01 %: long tick labels
            x = t + s * rng.standard_normal()
            row.update({n: x, f"{n}_se": s, f"{n}_true": t, f"{n}_covered": bool(abs(x - t) <= 1.96 * s)})
        items.append({"status": "ok", "row": row})
    res = montecarlo_summary(items)
    fig = res.plot()
    try:
        fig.canvas.draw()
        shown = [a for a in fig.axes if a.axison]
        assert len(shown) == 7
        for a in shown:
            assert a.get_xlabel() and a.get_ylabel() == "runs"
            assert not _overlap(a.get_xticklabels()), [t.get_text() for t in a.get_xticklabels()]
    finally:
        plt.close(fig)


def test_low_coherence_frf_points_look_different():
    rec = read_record(ROOT / "datasets/rig_random.h5")
    res = random_frf(rec, load_params("thesis"))
    cmin = res.settings.get("coherence_min", 0.95)
    n_low = sum(p.coherence < cmin for p in res.points if p.output != "w_dot")
    assert n_low > 0  # the record's low band (below ~3 Hz) is below the limit
    fig = res.plot()
    try:
        mag = fig.axes[0]
        grey = [ln for ln in mag.lines if ln.get_markerfacecolor() == "none"
                and ln.get_markeredgecolor() == "0.6"]
        assert sum(len(ln.get_xdata()) for ln in grey) == n_low
        labels = [t.get_text() for t in mag.get_legend().get_texts()]
        assert sum(lb.startswith(f"coherence < {cmin:g}") for lb in labels) == 1
    finally:
        plt.close(fig)


@pytest.mark.slow
def test_evaluation_plots_keep_the_callers_backend(tmp_path):
    # plot_tune / plot_compare used to force Agg: a notebook's backend switched under it
    code = (
        "import types, matplotlib.pyplot as plt, matplotlib\n"
        "from qcar_id.evaluation.plot import plot_compare, plot_tune\n"
        "m = {'w': {'db': -10.0}}\n"
        "cmp = types.SimpleNamespace(names=['a', 'b'], record='r', results={"
        "'a': types.SimpleNamespace(metrics=m), 'b': types.SimpleNamespace(metrics=m)})\n"
        "plot_compare(cmp, path='c.png')\n"
        "best = types.SimpleNamespace(record='r', description='d')\n"
        "tune = types.SimpleNamespace(candidates=[({}, {}, -3.0), ({}, {}, -5.0)], targets=['w'],"
        " best=best)\n"
        "plot_tune(tune, path='t.svg')\n"
        "print(matplotlib.get_backend())\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "svg"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       cwd=tmp_path, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "svg"
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "t.svg").read_bytes().lstrip().startswith(b"<?xml")
