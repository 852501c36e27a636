"""``.report()`` and ``.plot(ax=None, path=None)`` of the result objects.

``plot`` returns the matplotlib Figure, draws what the result holds, writes
nothing without a path, and with one writes the format its suffix names
(checked by the file's magic bytes); ``report`` is the pure ``*_report``
function's text.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure

from qcar_id.batch import BatchResult, batch_report
from qcar_id.errors import OutputExistsError, UsageError
from qcar_id.frf import frf_report, random_frf, sweep_frf
from qcar_id.montecarlo import montecarlo_report, montecarlo_summary
from qcar_id.params import PARAM_NAMES, QuarterCarParams
from qcar_id.records import read_record, read_records

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets"
THESIS = QuarterCarParams.preset("thesis")
MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF-"}


def _is_format(path: Path, ext: str) -> bool:
    head = path.read_bytes()[:400]
    if ext == "svg":
        return head.startswith(b"<?xml") and b"<svg" in head
    return head.startswith(MAGIC[ext])


@pytest.fixture(scope="module")
def sweep():
    return sweep_frf(read_records(DATA / "reference" / "thesis_sweep_clean.h5"), THESIS)


@pytest.fixture(scope="module")
def rand():
    return random_frf(read_record(DATA / "clean_random.h5"), THESIS)


@pytest.fixture(scope="module")
def mc():
    # synthetic seeds: estimates N(truth, 1 %), reported SE equal to the spread
    rng = np.random.default_rng(5)
    truth = THESIS.to_dict()
    items = []
    for i in range(40):
        row = {"seed": i}
        for n in PARAM_NAMES:
            t, s = truth[n], 0.01 * truth[n]
            x = t + s * rng.standard_normal()
            row.update({n: x, f"{n}_se": s, f"{n}_true": t,
                        f"{n}_covered": bool(abs(x - t) <= 1.959964 * s)})
        items.append({"status": "ok", "row": row})
    items.append({"status": "failed", "row": {}})
    return montecarlo_summary(items), items


@pytest.fixture
def empty_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _written(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*"))


# --- FRF ------------------------------------------------------------------------------

@pytest.mark.parametrize("name, panels", [("sweep", 2), ("rand", 3)])
def test_frf_plot_returns_the_figure_of_the_result_and_writes_nothing(request, empty_cwd, name,
                                                                      panels):
    res = request.getfixturevalue(name)
    fig = res.plot()
    try:
        assert isinstance(fig, Figure) and len(fig.axes) == panels
        assert plt.fignum_exists(fig.number)  # no path: left open for the caller
        ax_m, ax_p = fig.axes[:2]
        assert ax_m.get_xscale() == "log" and ax_m.get_yscale() == "log"
        assert ax_p.get_ylim() == (-180.0, 180.0)
        assert fig.axes[-1].get_xlabel() == "frequency, Hz"
        # the markers are the result's measured magnitudes (a random record's points below
        # the coherence limit drawn apart, hollow grey: tests/test_figures.py)
        cmin = res.settings.get("coherence_min", 0.95)
        for o in ("a_s", "a_u", "F_t"):
            line = next(ln for ln in ax_m.get_lines() if ln.get_label().startswith(f"{o} measured"))
            want = [abs(p.measured) for p in res.points if p.output == o
                    and not (res.kind == "random" and p.coherence < cmin)]
            np.testing.assert_allclose(line.get_ydata(), want, rtol=1e-12)
        if panels == 3:
            assert fig.axes[2].get_ylabel() == "coherence"
            assert fig.axes[2].get_ylim() == (0.0, 1.02)
        assert _written(empty_cwd) == []
    finally:
        plt.close(fig)


@pytest.mark.parametrize("ext", ["png", "pdf", "svg"])
def test_frf_plot_writes_the_format_of_the_suffix(sweep, tmp_path, ext):
    path = tmp_path / f"bode.{ext}"
    fig = sweep.plot(path=path)
    assert isinstance(fig, Figure)
    assert _is_format(path, ext)
    assert _written(tmp_path) == [path.name]  # atomic: no temporary file left
    assert not plt.fignum_exists(fig.number)  # its own figure, closed once written


def test_plot_frf_without_suffix_writes_png_and_refuses_an_existing_file(sweep, tmp_path):
    from qcar_id.frf import plot_frf

    path = tmp_path / "bode"
    assert isinstance(plot_frf(sweep, path, phase_reference="F_t"), Figure)
    assert _is_format(path, "png")
    before = path.read_bytes()
    with pytest.raises(OutputExistsError, match="bode"):
        sweep.plot(path=path, force=False)
    assert path.read_bytes() == before


def test_frf_plot_into_given_axes(rand, tmp_path):
    fig, axes = plt.subplots(3, 1)
    try:
        assert rand.plot(ax=axes, path=tmp_path / "r.svg") is fig
        assert _is_format(tmp_path / "r.svg", "svg")
        assert plt.fignum_exists(fig.number)  # the caller's figure stays open
        assert len(fig.axes) == 3 and axes[2].get_ylabel() == "coherence"
        with pytest.raises(UsageError, match="3 panels"):
            rand.plot(ax=axes[:2])
    finally:
        plt.close(fig)


def test_frf_report_method_is_frf_report(sweep, rand):
    assert sweep.report() == frf_report(sweep)
    assert rand.report() == frf_report(rand)
    assert sweep.report().startswith("frequency response from w (sweep)")


def test_importing_frf_does_not_load_matplotlib():
    code = "import sys, qcar_id.frf, qcar_id.fit, qcar_id.montecarlo; print('matplotlib' in sys.modules)"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         check=True)
    assert out.stdout.strip() == "False"


# --- fit ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fitted():
    from qcar_id.fit import FitOptions, fit_records
    from qcar_id.simulate import RandomSettings, random_record

    rec = random_record(THESIS, RandomSettings(duration_s=4, seed=8))
    return fit_records([rec], FitOptions(domain="frequency", initial=THESIS)), rec


@pytest.mark.slow
def test_fit_plot_and_report(fitted, empty_cwd):
    from qcar_id.fit import fit_report

    res, rec = fitted
    assert res.report() == fit_report(res)
    fig = res.plot()
    try:
        assert isinstance(fig, Figure) and len(fig.axes) == 4  # a_s, a_u: window and residual
        assert [a.get_ylabel() for a in fig.axes[::2]] == ["a_s (m/s$^2$)", "a_u (m/s$^2$)"]
        # the whole-record residual panel is the record minus the model output, drawn as its
        # min/max envelope (60 000 samples as a line are a solid band): the same extremes
        e = rec["a_s"] - res.outputs[0]["a_s"]
        band = fig.axes[1].collections[0].get_paths()[0].vertices[:, 1]
        np.testing.assert_allclose([band.min(), band.max()], [e.min(), e.max()])
        assert _written(empty_cwd) == []
    finally:
        plt.close(fig)
    for ext in ("png", "pdf", "svg"):
        path = empty_cwd / f"fit.{ext}"
        assert isinstance(res.plot(path=path), Figure)
        assert _is_format(path, ext)
    fig, axes = plt.subplots(2, 2)
    try:
        assert res.plot(axes) is fig
        with pytest.raises(UsageError, match="rows of 2 axes"):
            res.plot(axes[0])
    finally:
        plt.close(fig)


# --- Monte Carlo and batch ------------------------------------------------------------

@pytest.mark.slow
def test_montecarlo_plot_and_report(mc, empty_cwd):
    res, items = mc
    assert res.report() == montecarlo_report(res)
    fig = res.plot()
    try:
        assert isinstance(fig, Figure) and len(fig.axes) == 16
        shown = [a for a in fig.axes if a.axison]
        assert [a.get_title().split(":")[0] for a in shown] == list(PARAM_NAMES)
        # each histogram holds every converged seed once
        assert all(sum(b.get_height() for b in a.containers[0]) == 40 for a in shown)
        assert _written(empty_cwd) == []
    finally:
        plt.close(fig)
    for ext in ("png", "pdf", "svg"):
        path = empty_cwd / f"mc.{ext}"
        assert isinstance(res.plot(path=path), Figure)
        assert _is_format(path, ext)


def test_batch_report_method_is_batch_report(tmp_path):
    items = [{"file": "a.h5", "group": None, "status": "ok", "message": ""},
             {"file": "b.h5", "group": "r1", "status": "failed", "message": "no channel w"}]
    res = BatchResult(items=items, out_dir=tmp_path, table_paths=(tmp_path / "t.csv",), ran=2,
                      wall_s=1.5, workers=2, counts={"ok": 1, "failed": 1})
    assert res.report() == batch_report(res)
    assert "failed: b.h5:r1: no channel w" in res.report()
