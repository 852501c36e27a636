"""qcar-id fit --model: the extended car fitted by output error in the time domain (CasADi, IPOPT)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.extended import simulate_extended
from qcar_id.fit import FitOptions
from qcar_id.fit.nonlinear import fit_extended
from qcar_id.params import QuarterCarParams, load_params
from qcar_id.records import write_records
from qcar_id.simulate import RandomSettings, SensorSettings, random_record
from qcar_id.structure import ModelStructure, load_model

THESIS = QuarterCarParams.preset("thesis")
WEIGHT = (THESIS.m_s + THESIS.m_u) * 9.80665
MODEL = "friction=unsprung,friction=suspension"
TRUE = ModelStructure.from_spec(MODEL, THESIS, {"Ff_u": 0.01 * WEIGHT, "Ff_su": 0.005 * WEIGHT})
# 5 % off on the stiffnesses and dampings; m_s at its value (accelerations leave the scale free)
START = THESIS.replace(**{n: getattr(THESIS, n) * 1.05 for n in ("m_u", "k_s", "k_u", "b_s", "b_u", "b_sf")})


@pytest.fixture(scope="module")
def record():
    return random_record(THESIS, RandomSettings(duration_s=16, fs=500, seed=11),
                         SensorSettings(noise=0.005), structure=TRUE)


@pytest.fixture(scope="module")
def result(record):
    return fit_extended([record], MODEL, FitOptions(initial=START, wide=True))


@pytest.mark.slow
def test_friction_and_ratios_recovered(result):
    assert result.success and result.solver["status"] == "Solve_Succeeded"
    for n in ("Ff_u", "Ff_su"):
        assert result.structure.values[n] == pytest.approx(TRUE.values[n], rel=0.02), n
        assert result.ratios[f"{n}/m_s"] == pytest.approx(TRUE.values[n] / THESIS.m_s, rel=0.02), n
    for k, v in THESIS.ratios().items():
        assert result.ratios[k] == pytest.approx(v, rel=2e-3), k
    assert result.structure.values["v_eps"] == 1e-3  # held


@pytest.mark.slow
def test_linear_fit_is_visibly_worse(result):
    # the linear fit run first, on the same record: several times the noise floor
    lin = {q["channel"]: q["percent"] for q in result.linear.quality}
    ext = {q["channel"]: q["percent"] for q in result.quality}
    for c in ("a_s", "a_u"):
        assert ext[c] == pytest.approx(0.5, rel=0.1), c  # the 0.5 % noise, nothing more
        assert lin[c] > 4 * ext[c], c


@pytest.mark.slow
def test_fitted_model_resimulates_the_record(result, record):
    """The fit's own outputs agree with the independent numpy simulator at the fitted values."""
    y = simulate_extended(result.params, result.structure, fs=record.sample_rate_hz,
                          w=record["w"], w_dot=record["w_dot"])
    a = result.outputs[0]["a_u"]
    assert np.sqrt(np.mean((a - y["a_u"]) ** 2)) < 2e-3 * np.sqrt(np.mean(y["a_u"] ** 2))


@pytest.mark.slow
def test_document_is_a_parameter_file_with_model(result, tmp_path):
    path = tmp_path / "fit.json"
    path.write_text(result.to_json())
    p, s = load_model(path)
    assert p == result.params and s.extensions == ("friction=unsprung", "friction=suspension")
    assert load_params(path) == result.params


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    path = tmp_path_factory.mktemp("ext") / "r.h5"
    write_records(path, random_record(THESIS, RandomSettings(duration_s=3, fs=500, seed=2),
                                      SensorSettings(noise=0.005), structure=TRUE))
    return path


def test_cli_fit_model(short, tmp_path):
    init = tmp_path / "init.json"
    init.write_text(START.to_json())
    out = tmp_path / "fit.json"
    r = run("fit", short, "--model", MODEL, "--initial", init, "--wide", "--out", out)
    assert r.exit_code == 0, r.output
    assert "model friction=unsprung,friction=suspension" in r.output and "Ff_su" in r.output
    doc = json.loads(out.read_text())
    assert doc["model"]["extensions"] == ["friction=unsprung", "friction=suspension"]
    assert doc["solver"]["success"] is True
    assert doc["model"]["parameters"]["Ff_u"] == pytest.approx(TRUE.values["Ff_u"], rel=0.05)


@pytest.mark.parametrize("args, code, words", [
    (["--model", "friction=unsprng"], 2, "did you mean 'unsprung'"),
    (["--model", "fricton=unsprung"], 2, "did you mean 'friction'"),
    (["--model", "friction=unsprung", "--fix", "Ff_s"], 2, "no parameter 'Ff_s'"),
    (["--model", "friction=unsprung", "--bound", "Ff_su=0:5"], 2, "no parameter 'Ff_su'"),
    (["--model", "friction=unsprung", "--fix", "Ff_x"], 2, "no parameter 'Ff_x'"),
    (["--model", "friction=unsprung", "--bound", "k_z=1:2"], 2, "no parameter 'k_z'"),
    (["--model", "friction=unsprung", "--free", "Ff_u"], 2, "only v_eps"),
    (["--model", "delay=x_s"], 3, "x_s"),
    (["--model", "delay=F_t", "--channels", "a_s,a_u"], 2, "not among the fitted --channels"),
    (["--model", "delay=a_s", "--bound", "tau_a_s=0:1"], 2, "more than 24 samples"),
    (["--model", "friction=unsprung", "--channels", "a_s,x_s"], 3, "x_s"),
])
def test_cli_bad_model_input_is_one_line(short, args, code, words):
    r = run("fit", short, *args)
    assert r.exit_code == code, r.output
    assert words in r.output
    assert "Traceback" not in r.output


@pytest.mark.slow
def test_validate_simulates_an_extended_fit_with_its_extensions(result, short, tmp_path):
    path = tmp_path / "fit.json"
    path.write_text(result.to_json())
    r = run("validate", path, short)
    assert r.exit_code == 0, r.output
    assert "model friction=unsprung,friction=suspension" in r.output and "hold rk4" in r.output
