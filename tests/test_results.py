"""Every score of docs/measured.toml (rendered in docs/results.md) re-measured through the
CLI on the shipped datasets, two-sided within the file's ``margin_db``; every claim of the
file is read by the test it names."""

from __future__ import annotations

import json

import pytest
from _measured import ESTIMATES, ROOT, load, margin_db, rows
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.params import QuarterCarParams

DATA = ROOT / "datasets"


@pytest.fixture(scope="module")
def ms_low(tmp_path_factory):
    """The thesis car with m_s 20 % low: the model error of the "model-error" rows."""
    p = QuarterCarParams.preset("thesis").to_dict()
    p["m_s"] *= 0.8
    path = tmp_path_factory.mktemp("measured") / "ms_low.json"
    path.write_text(json.dumps(p))
    return path


def _id(row):
    return f"{row['record']}:{row['about']}"


@pytest.mark.parametrize("row", rows(), ids=_id)
def test_documented_score(row, ms_low):
    args = [a.format(ms_low=ms_low) for a in row["args"]]
    r = CliRunner().invoke(app, ["evaluate", str(DATA / f"{row['record']}.h5"), *args, "--json"])
    assert r.exit_code == 0, r.output
    metrics = json.loads(r.stdout)["metrics"]
    for name in ESTIMATES:
        if name in row:
            got = metrics[name]["db"]
            assert abs(got - row[name]) <= margin_db(), (name, got, row[name])


@pytest.mark.parametrize("name", sorted(load()["claim"]))
def test_claim_is_read_by_its_test(name):
    c = load()["claim"][name]
    lo, hi = c["band"]
    assert lo <= c["value"] <= hi, (name, c)
    text = (ROOT / c["test"]).read_text(encoding="utf-8")
    assert f'"{name}"' in text, f"{c['test']} does not read claim {name!r}"
