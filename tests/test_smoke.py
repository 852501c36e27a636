"""Smoke test: the CLI answers and the shipped datasets read."""

from typer.testing import CliRunner

from qcar_id.cli import app


def test_version_and_info():
    r = CliRunner().invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output.startswith("qcar-id ")
    r = CliRunner().invoke(app, ["info", "datasets/rig_random.h5"])
    assert r.exit_code == 0, r.output
    assert "a_s" in r.output and "60000 samples" in r.output
