"""qcar-id report: a short report renders with every section, table and figure, its fit
holds the synthetic record's truth, and a second build gives the same numbers."""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.params import QuarterCarParams
from qcar_id.records import write_records
from qcar_id.simulate import RandomSettings, SensorSettings, random_record, sweep_records

SECTIONS = ("## 1. The record", "## 2. Identification", "## 3. Frequency response",
            "## 4. Disturbance estimator", "### 4.1 Integrators", "### 4.2 Parameter sensitivity",
            "### 4.3 Your record", "## 5. Closed-loop", "## 6. Are the intervals honest",
            "## How to reproduce")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("report_in")
    p = QuarterCarParams.preset("thesis")
    rec = random_record(p, RandomSettings(duration_s=20.0, fd_rms=50.0, seed=3),
                        SensorSettings(noise=0.01, bias_a_s=0.05, bias_a_u=-0.05, ft_ac_hz=0.1))
    write_records(d / "rig.h5", rec)
    write_records(d / "sweep.h5", sweep_records(p, freqs_hz=(4, 8, 16), settle_s=1.0, dwell_s=1.0))
    return d


def _png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    w, h = struct.unpack(">II", data[16:24])
    return w, h, len(data)


def _assert_drawn(path):
    """A figure, not a blank page: many colours and a real share of non-white pixels."""
    from PIL import Image

    with Image.open(path) as im:
        rgb = np.asarray(im.convert("RGB"))
    ink = np.any(rgb < 200, axis=2).mean()
    colours = len(np.unique(rgb.reshape(-1, 3), axis=0))
    assert ink > 0.01 and colours >= 16, (path.name, ink, colours)


def _run(out, inputs, *extra):
    r = CliRunner().invoke(app, ["report", "--out", str(out), "--data", str(inputs / "rig.h5"),
                                 "--sweep", str(inputs / "sweep.h5"), "--quick", "--json", "--studies",
                                 *extra])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def _sections(md: str, out) -> dict[str, str]:
    """The report's ``## `` sections by heading, the output folder written as OUT."""
    parts = re.split(r"^(?=## )", md.replace(str(out), "OUT"), flags=re.M)
    return {p.splitlines()[0]: p for p in parts}


@pytest.mark.slow
def test_report_sections_tables_figures_and_reproducible(inputs, tmp_path):
    a = _run(tmp_path / "a", inputs)
    md = (tmp_path / "a" / "report.md").read_text()
    for s in SECTIONS:
        assert s in md, f"missing section {s!r}"
    # the user's record is called so, not "synthetic rig record"
    assert md.splitlines()[0] == "# qcar-id report: your record rig.h5", md.splitlines()[0]
    assert md.count("|---|") >= 10, "expected the report's tables"
    links = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", md)
    assert len(links) == len(a["figures"]) >= 8
    total = 0
    for link in links:
        w, h, size = _png_size(tmp_path / "a" / link)
        assert 600 <= w <= 2500 and 300 <= h <= 2500, (link, w, h)
        _assert_drawn(tmp_path / "a" / link)
        total += size
    # compact enough to commit: all figures together under 1.5 MB
    assert total < 1_500_000, total
    # the integrator study as one grid, linked in section 4.1 (tests by rows, integrators
    # by columns: 1600 px wide at page width, taller than half its width)
    s41 = md.split("### 4.1 Integrators")[1].split("### 4.2")[0]
    grid = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", s41)
    assert grid == ["integrators_grid.png"], grid
    w, h, _ = _png_size(tmp_path / "a" / grid[0])
    assert w == 1600 and h > 800, (w, h)
    html = (tmp_path / "a" / "report.html").read_text()
    assert html.count("data:image/png;base64,") == len(links)
    # the thesis's numbers are quoted beside the computed ones, never instead of them
    assert "-9.8" in md and "-15.4" in md and "-21.8" in md
    # the synthetic record's truth against the wide time-domain fit (20 s, 1 % noise, F_d
    # measured, so the scale is identified; standard errors about 0.25 %): each of the seven
    # within 4 standard errors and 1 %, and at least 5 of the seven inside their 95 %
    # intervals (P(<= 4 of 7) < 4e-4 for independent honest intervals)
    fit = a["numbers"]["fit"]
    truth = QuarterCarParams.preset("thesis").to_dict()
    for n, v in truth.items():
        err = fit["wide_time"][n] - v
        assert abs(err) < 4 * fit["std_errors_time"][n], (n, err, fit["std_errors_time"][n])
        assert abs(fit["error_pct_time"][n] - 100 * err / v) < 1e-9
        assert abs(err / v) < 0.01, (n, err / v)
    assert sum(fit["covered"].values()) >= 5, fit["covered"]
    # seeded: a second build (without its Monte Carlo section, the costly part) writes the
    # same numbers, text and figures
    b = _run(tmp_path / "b", inputs, "--mc-seeds", "0")
    assert "montecarlo" not in b["numbers"] and "montecarlo" in a["numbers"]
    na = {k: v for k, v in a["numbers"].items() if k != "montecarlo"}
    for doc in (na, b["numbers"]):
        doc["options"] = {k: v for k, v in doc["options"].items() if k not in ("out", "mc_seeds")}
    assert json.dumps(na, sort_keys=True) == json.dumps(b["numbers"], sort_keys=True)
    sa = _sections(md, tmp_path / "a")
    sb = _sections((tmp_path / "b" / "report.md").read_text(), tmp_path / "b")
    mc = [h for h in sa if h.startswith("## 6.")]
    assert len(mc) == 1 and set(sa) - set(sb) == set(mc)
    key = "## How to reproduce"
    sb[key] = sb[key].replace(" --mc-seeds 0", "")
    assert {h: sa[h] for h in sb} == sb
    fa = sorted(Path(f).name for f in a["figures"])
    fb = sorted(Path(f).name for f in b["figures"])
    assert set(fa) - set(fb) == {"montecarlo.png"} and set(fb) < set(fa)
    for name in fb:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    # an existing report is never replaced without --force, and is left as it was
    before = (tmp_path / "a" / "report.md").stat().st_mtime_ns
    r = CliRunner().invoke(app, ["report", "--out", str(tmp_path / "a"), "--data",
                                 str(inputs / "rig.h5"), "--quick"])
    assert r.exit_code == 2 and "--force" in r.stderr and r.stderr.count("\n") == 1
    assert (tmp_path / "a" / "report.md").stat().st_mtime_ns == before


def test_report_bad_record_is_exit_3(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5")
    r = CliRunner().invoke(app, ["report", "--out", str(tmp_path / "o"), "--data", str(bad)])
    assert r.exit_code == 3
    assert r.stderr.count("\n") == 1 and "not an HDF5 file" in r.stderr
    assert not (tmp_path / "o" / "report.md").exists()


def test_html_renders_the_markdown_inline_markup():
    """What report.md marks as **bold** or `code` is bold / code in report.html too."""
    from html.parser import HTMLParser

    from qcar_id.document import Document

    doc = Document("t")
    doc.para("a `x**y**` code span and **bold** text < 3")
    doc.table(["h `a_s`"], [["-19.6 significant [small] **!**"]], "cap")
    html = doc.to_html()
    assert "**" not in html.replace("<code>x**y**</code>", "")
    assert "<strong>!</strong>" in html and "<strong>bold</strong>" in html
    assert "<code>x**y**</code>" in html and "<code>a_s</code>" in html and "&lt; 3" in html
    HTMLParser().feed(html)  # well-formed enough to parse


def test_report_studies_are_optional_and_off_for_your_record():
    """The thesis's simulation studies run with the shipped record, not with the user's own
    (unless --studies), and the reproduce line keeps the choice."""
    from qcar_id.report import ReportOptions
    from qcar_id.report.build import section_names
    from qcar_id.report.sections.reproduce import reproduce_command

    assert "simulation studies" in section_names(ReportOptions())
    yours = ReportOptions(data=Path("my.h5"))
    assert "simulation studies" not in section_names(yours)
    assert "simulation studies" in section_names(ReportOptions(data=Path("my.h5"), studies=True))
    assert "simulation studies" not in section_names(ReportOptions(studies=False))
    assert "--no-studies" in reproduce_command(ReportOptions(studies=False))
    assert "--no-sweep" in reproduce_command(ReportOptions(sweep=None))


def _cli(args, cwd):
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    return subprocess.run([sys.executable, "-m", "qcar_id", *args], cwd=cwd, capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(root)}, timeout=600)


@pytest.mark.slow
def test_report_outside_the_checkout_says_pass_data(tmp_path):
    # the defaults name datasets of a checkout: elsewhere one line, exit 2, nothing written
    r = _cli(["report", "--quick"], tmp_path)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("qcar-id: error: ")
    assert "pass --data FILE" in r.stderr and "Traceback" not in r.stderr
    assert r.stdout == "" and list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_report_outside_the_checkout_leaves_out_the_default_sweep(tmp_path, inputs):
    # --data given, the default sweep missing: a note on stderr, the section left out
    r = _cli(["report", "--quick", "--mc-seeds", "0", "--params", "thesis", "--data",
              str(inputs / "rig.h5"), "--out", "rep", "--json"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "note: the default sweep datasets/sweep.h5 is not in the current folder" in r.stderr
    doc = json.loads(r.stdout)
    assert "frf" not in doc["numbers"] and "integrators" not in doc["numbers"]["estimator"]
    assert "report: estimator done" in r.stderr  # a line per section off a terminal
    md = (tmp_path / "rep" / "report.md").read_text()
    assert md.startswith("# qcar-id report: your record rig.h5")
    assert "Frequency response" not in md
    # the sections numbered as rendered, 1, 2, 3 ... (issue 24 item 13: was 1, 4, 5)
    import re

    tops = [int(m) for m in re.findall(r"^## (\d+)\. ", md, flags=re.M)]
    assert tops == list(range(1, len(tops) + 1)), tops
    assert "## 2. Disturbance estimator" in md and "### 2.1 Your record" in md
    assert "synthetic rig record" not in md
