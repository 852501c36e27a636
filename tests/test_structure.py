"""Model structure as data: parsing, defaults, the "model" member of parameter files."""

from __future__ import annotations

import json

import pytest

from qcar_id.errors import ParameterError, UsageError
from qcar_id.params import QuarterCarParams, load_params
from qcar_id.structure import ModelStructure, load_model, params_document, parse_extensions

THESIS = QuarterCarParams.preset("thesis")


def test_parse_canonical_order_and_linear():
    assert parse_extensions("delay=a_s,friction=suspension,friction=unsprung") == (
        "friction=unsprung", "friction=suspension", "delay=a_s")
    assert parse_extensions("linear") == () and parse_extensions("") == ()


@pytest.mark.parametrize("spec, words", [
    ("fricton=unsprung", ["unknown model extension 'fricton'", "did you mean 'friction'"]),
    ("friction=unsprnug", ["unknown value 'unsprnug'", "did you mean 'unsprung'"]),
    ("delay=x_z", ["did you mean"]),
    ("friction", ["give a value"]),
    ("friction=unsprung,friction=unsprung", ["given twice"]),
    ("damper=asymmetric,damper=asymmetric", ["given twice"]),
    ("delay=w_dot", ["use delay=w"]),
])
def test_parse_errors_are_one_line_and_name_the_closest(spec, words):
    with pytest.raises(UsageError) as e:
        parse_extensions(spec)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_defaults_are_documented_values():
    s = ModelStructure.from_spec("friction=sprung,friction=unsprung,friction=suspension,delay=a_u,"
                                 "damper=asymmetric,spring=cubic,contact=unilateral", THESIS)
    w = (250 + 34) * 9.80665
    assert s.values["Ff_s"] == pytest.approx(0.01 * w) and s.values["Ff_su"] == pytest.approx(0.01 * w)
    assert s.values["v_eps"] == 1e-3 and s.values["tau_a_u"] == 0.0
    assert s.values["b_sr"] == THESIS.b_s and s.values["k3_s"] == 0.0 == s.values["k3_u"]
    assert s.values["F_static"] == pytest.approx(w)
    assert set(s.units()) == set(s.values)


def test_unknown_extension_parameter_names_the_closest():
    with pytest.raises(ParameterError, match=r"unknown extension parameter 'Ff_uu' \(did you mean 'Ff_u'"):
        ModelStructure.from_spec("friction=unsprung", THESIS, {"Ff_uu": 1.0})
    with pytest.raises(ParameterError, match="must be >= 0"):
        ModelStructure.from_spec("friction=unsprung", THESIS, {"Ff_u": -1.0})


def test_file_round_trip_and_linear_loader(tmp_path):
    s = ModelStructure.from_spec("friction=unsprung,delay=a_s", THESIS, {"Ff_u": 1.5, "tau_a_s": 0.003})
    path = tmp_path / "p.json"
    path.write_text(json.dumps(params_document(THESIS, s)))
    p, s2 = load_model(path)
    assert p == THESIS and s2 == s
    assert load_params(path) == THESIS  # the linear loader reads the linear part
    lin = tmp_path / "lin.json"
    lin.write_text(THESIS.to_json())
    assert load_model(lin) == (THESIS, ModelStructure())
    assert load_model("thesis")[1].is_linear


def test_extension_parameters_inside_parameters_are_refused(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"parameters": {**THESIS.to_dict(), "Ff_u": 1.0}}))
    with pytest.raises(ParameterError, match="unknown parameter 'Ff_u'"):
        load_model(path)


def test_malformed_model_member(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"parameters": THESIS.to_dict(),
                                "model": {"extensions": ["friction=unsprng"]}}))
    with pytest.raises(ParameterError, match=r"bad.json.*did you mean 'unsprung'"):
        load_model(path)
