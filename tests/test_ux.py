"""What a first-time user hit (issue 13): each case as a CLI test."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.errors import ParameterError
from qcar_id.params import PARAM_NAMES, load_params

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets"
runner = CliRunner()


def _cli(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "qcar_id", *args], capture_output=True,
                          text=True, cwd=cwd or ROOT, env=env, timeout=600)


@pytest.mark.parametrize("typo, closest", [("b_sff", "b_sf"), ("k_t", "k_u"), ("ms", "m_s")])
def test_parameter_file_with_an_unknown_key_is_refused(tmp_path, typo, closest):
    doc = load_params("thesis").to_dict()
    doc[typo] = 1.0
    for shape in (doc, {"parameters": doc}):
        f = tmp_path / "p.json"
        f.write_text(json.dumps(shape))
        with pytest.raises(ParameterError, match=rf"unknown parameter '{typo}' \(did you mean "
                           rf"'{closest}'\?\)"):
            load_params(f)
    res = runner.invoke(app, ["simulate", "random", str(tmp_path / "o.h5"), "--params", str(f),
                              "--duration", "1"])
    assert res.exit_code == 3
    assert res.stderr.count("\n") == 1 and typo in res.stderr and closest in res.stderr
    assert not (tmp_path / "o.h5").exists()


def test_a_fit_result_stays_a_parameter_file(tmp_path):
    out = tmp_path / "fit.json"
    res = runner.invoke(app, ["fit", str(DATA / "clean_random.h5"), "--out", str(out)])
    assert res.exit_code == 0, res.output
    p = load_params(out)
    assert set(p.to_dict()) == set(PARAM_NAMES)


@pytest.mark.parametrize("cmd", [[], ["fit"], ["simulate", "random"], ["batch", "fit"],
                                 ["study", "montecarlo"], ["frf", "sweep"]])
def test_dash_h_is_help(cmd):
    short, long_ = runner.invoke(app, [*cmd, "-h"]), runner.invoke(app, [*cmd, "--help"])
    assert short.exit_code == 0 and short.output == long_.output
    assert "Usage:" in short.output


def test_debug_after_the_subcommand_shows_the_traceback():
    res = _cli("fit", "no-such-file.h5", "--debug")
    assert res.returncode != 0
    assert "Traceback" in res.stderr and "RecordError" in res.stderr
    plain = _cli("fit", "no-such-file.h5")
    assert plain.returncode == 3 and plain.stderr.count("\n") == 1


def test_fit_json_verbose_keeps_stdout_a_json_document():
    res = _cli("fit", str(DATA / "clean_random.h5"), "--json", "--verbose")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)  # IPOPT's log went to stderr
    assert doc["schema"].startswith("qcar-id.fit")
    assert "This is Ipopt" in res.stderr and "iter" in res.stderr


def test_at_bound_is_judged_in_the_scaled_variable():
    import math

    from qcar_id.fit.result import bound_side

    lo, hi = math.log(0.0006 / 0.6), math.log(600.0 / 0.6)  # --wide around b_u = 0.6 N s/m
    # the measured miss: b_u = 0.000600128 against its lower bound 0.0006
    assert bound_side(math.log(0.000600128 / 0.6), lo, hi) == "lower"
    assert bound_side(math.log(0.000600005 / 0.6), lo, hi) == "lower"
    assert bound_side(math.log(599.9 / 0.6), lo, hi) == "upper"
    assert bound_side(math.log(0.0006 * 1.01 / 0.6), lo, hi) is None  # 1 % inside: free
    assert bound_side(0.0, -0.02, 0.02) is None  # m_s +-2 %, in the middle
    assert bound_side(0.02 - 1e-3, -0.02, 0.02) is None  # 0.1 % inside a narrow range: free


@pytest.mark.parametrize("domain", ["time", "frequency"])
def test_a_fit_pressed_against_a_bound_flags_it_in_both_domains(domain, tmp_path):
    # the truth b_u is 726 N s/m: a lower bound above it holds b_u there
    start = tmp_path / "start.json"
    start.write_text(load_params("thesis").replace(b_u=1000.0).to_json())
    res = runner.invoke(app, ["fit", str(DATA / "clean_random.h5"), "--domain", domain,
                              "--initial", str(start), "--bound", "b_u=800:5000", "--json"])
    assert res.exit_code in (0, 4), res.output
    doc = json.loads(res.stdout)
    assert doc["at_bound"].get("b_u") == "lower", doc["at_bound"]
