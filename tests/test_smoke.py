"""Smoke test: the CLI answers and the shipped datasets read."""

from pathlib import Path

from typer.testing import CliRunner

from qcar_id.cli import app

ROOT = Path(__file__).resolve().parents[1]


def test_version_and_info():
    r = CliRunner().invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output.startswith("qcar-id ")
    r = CliRunner().invoke(app, ["info", str(ROOT / "datasets" / "rig_random.h5")])
    assert r.exit_code == 0, r.output
    assert "a_s" in r.output and "60000 samples" in r.output
