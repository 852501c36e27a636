"""Parameters: presets against the thesis tables, validation, parameter files."""

import dataclasses
import json

import numpy as np
import pytest
from _reference import THESIS, THESIS_INITIAL

from qcar_id.errors import ParameterError
from qcar_id.params import PARAM_NAMES, PRESETS, QuarterCarParams, load_params


def test_presets_are_the_thesis_tables():
    assert PRESETS["thesis"].to_dict() == THESIS  # Table 4-2
    assert PRESETS["thesis-initial"].to_dict() == THESIS_INITIAL  # Table 5-1, initial
    assert load_params("thesis") == QuarterCarParams(**THESIS)
    assert PARAM_NAMES == ("m_s", "m_u", "k_s", "k_u", "b_s", "b_u", "b_sf")


def test_frozen_and_array_round_trip():
    p = QuarterCarParams(**THESIS)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.m_s = 1.0
    np.testing.assert_array_equal(p.as_array(), [THESIS[n] for n in PARAM_NAMES])
    assert QuarterCarParams.from_array(p.as_array()) == p
    assert p.scaled(2.0).k_u == 2 * THESIS["k_u"]
    assert p.ratios()["k_s/m_s"] == THESIS["k_s"] / THESIS["m_s"]
    assert p.replace(m_u=40.0).m_u == 40.0
    with pytest.raises(ParameterError, match="unknown parameter"):
        p.replace(m_x=1.0)


@pytest.mark.parametrize("name", PARAM_NAMES)
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "abc", "250", None, True])
def test_each_parameter_validated_with_its_name(name, bad):
    d = dict(THESIS, **{name: bad})
    with pytest.raises(ParameterError, match=rf"\b{name}\b"):
        QuarterCarParams(**d)


def test_parameter_files(tmp_path):
    flat = tmp_path / "flat.json"
    flat.write_text(json.dumps(THESIS_INITIAL))
    nested = tmp_path / "fit.json"
    nested.write_text(json.dumps({"status": "ok", "parameters": THESIS, "cost": 1.0}))
    assert load_params(flat) == QuarterCarParams(**THESIS_INITIAL)
    assert load_params(str(nested)) == QuarterCarParams(**THESIS)
    # its own to_json is a valid parameter file
    own = tmp_path / "own.json"
    own.write_text(QuarterCarParams(**THESIS).to_json())
    assert load_params(own) == QuarterCarParams(**THESIS)
    assert load_params({"parameters": THESIS}) == QuarterCarParams(**THESIS)


@pytest.mark.parametrize("text,match", [
    ("{not json", r"not valid JSON \(line 1"),
    ("[1, 2, 3]", "must be a JSON object"),
    (json.dumps({k: v for k, v in THESIS.items() if k != "b_sf"}), "missing parameter.*b_sf"),
    (json.dumps(dict(THESIS, k_s=-5.0)), r"k_s must be positive.*-5\.0"),
    (json.dumps({"parameters": dict(THESIS, m_u="heavy")}), "m_u must be a number"),
])
def test_bad_parameter_files_name_file_and_problem(tmp_path, text, match):
    f = tmp_path / "P.json"
    f.write_text(text)
    with pytest.raises(ParameterError, match=match) as info:
        load_params(f)
    assert str(f) in str(info.value)


def test_unknown_preset():
    with pytest.raises(ParameterError, match="thesis-initial"):
        load_params("thesis-final")
