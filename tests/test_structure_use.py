"""Using a fitted structure: validate extended fits, compare structures, estimators with friction."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.estimator import EstimatorSettings
from qcar_id.estimator.extended import hold_lost_contact
from qcar_id.evaluation import evaluate_record, run_evaluate
from qcar_id.evaluation.compare import evaluate_kalman, open_loop_for
from qcar_id.extended import simulate_extended
from qcar_id.fit import FitOptions
from qcar_id.fit.compare import compare_fits, compare_structures, fit_criteria, parse_model_list
from qcar_id.fit.validate import validate_records
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record, write_records
from qcar_id.simulate import RandomSettings, SensorSettings, random_record
from qcar_id.structure import ModelStructure, params_document

THESIS = QuarterCarParams.preset("thesis")
WEIGHT = (THESIS.m_s + THESIS.m_u) * 9.80665
MODEL = "friction=unsprung,friction=suspension"
TRUE = ModelStructure.from_spec(MODEL, THESIS, {"Ff_u": 0.01 * WEIGHT, "Ff_su": 0.005 * WEIGHT})
START = THESIS.replace(**{n: getattr(THESIS, n) * 1.05 for n in ("m_u", "k_s", "k_u", "b_s", "b_u", "b_sf")})


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def train():
    return random_record(THESIS, RandomSettings(duration_s=8, fs=500, seed=11),
                         SensorSettings(noise=0.005), structure=TRUE)


@pytest.fixture(scope="module")
def held():
    return random_record(THESIS, RandomSettings(duration_s=6, fs=500, seed=12),
                         SensorSettings(noise=0.005), structure=TRUE)


@pytest.fixture(scope="module")
def ranked(train, held):
    return compare_structures([train], "linear,friction=unsprung+friction=suspension",
                              FitOptions(initial=START, wide=True), [held])


def test_model_list_syntax():
    assert parse_model_list("linear, friction=unsprung+friction=suspension") == [
        (), ("friction=unsprung", "friction=suspension")]
    assert parse_model_list(["linear", "friction=sprung"]) == [(), ("friction=sprung",)]
    with pytest.raises(Exception, match="given twice"):
        parse_model_list("friction=unsprung+friction=suspension,friction=suspension+friction=unsprung")
    with pytest.raises(Exception, match="unknown model extension"):
        parse_model_list("linear,frictoin=unsprung")


@pytest.mark.slow
def test_validate_extended_is_the_extended_simulation(held):
    """With the true structure, validate's simulated channels are those of simulate_extended
    (the record starts at rest, so the fitted initial state is ~0), and the held-out error is
    the 0.5 % sensor noise; the linear part of the same file is several times worse."""
    clean = simulate_extended(THESIS, TRUE, fs=500, w=held["w"], w_dot=held["w_dot"])
    rec = Record(channels={"a_s": clean["a_s"], "a_u": clean["a_u"], "w": held["w"],
                           "w_dot": held["w_dot"]}, sample_rate_hz=500.0)
    exact = validate_records(params_document(THESIS, TRUE), [rec], offsets=False)
    v = validate_records(params_document(THESIS, TRUE), [held], offsets=False)
    assert v.settings["hold"] == "rk4" and v.settings["model"] == list(TRUE.extensions)
    for c in ("a_s", "a_u"):
        sim = exact.signals[0]["simulated"][c]
        assert np.max(np.abs(sim - clean[c])) < 1e-6 * np.std(clean[c]), c
        assert v.records[0]["channels"][c]["percent"] == pytest.approx(0.5, rel=0.1), c
    lin = validate_records(params_document(THESIS, ModelStructure()), [held], offsets=False)
    for c in ("a_s", "a_u"):
        assert lin.records[0]["channels"][c]["percent"] > 4 * v.records[0]["channels"][c]["percent"], c


@pytest.mark.slow
def test_compare_structures_ranks_friction_first_with_aic(ranked):
    best, lin = ranked.rows
    assert best["name"] == "friction=unsprung+friction=suspension" and best["rank"] == 1
    assert lin["name"] == "linear"
    assert best["k"] == 9 and lin["k"] == 7 and best["n_obs"] == lin["n_obs"] == 2 * 4000
    for r in ranked.rows:  # AIC/BIC of the Gaussian likelihood from the training cost
        n, f = r["n_obs"], r["cost"]
        assert r["aic"] == pytest.approx(n * math.log(2 * f) + 2 * r["k"])
        assert r["bic"] == pytest.approx(n * math.log(2 * f) + r["k"] * math.log(n))
    assert best["delta_aic"] == 0 and lin["delta_aic"] > 100
    for c in ("a_s", "a_u"):
        assert best["heldout"][c] == pytest.approx(0.5, rel=0.15), c
        assert lin["heldout"][c] > 4 * best["heldout"][c], c
    # the linear fit's held-out error per octave is far above the friction fit's in every band
    lb = {b["lo_hz"]: b["db"] for b in ranked.validations["linear"].records[0]["channels"]["a_u"]["bands"]}
    fb = ranked.validations[best["name"]].records[0]["channels"]["a_u"]["bands"]
    assert all(b["db"] < lb[b["lo_hz"]] - 6 for b in fb if b["lo_hz"] in lb)
    assert "best on the held-out records: friction=unsprung+friction=suspension" in ranked.report()


@pytest.mark.slow
def test_validate_several_fit_files_cli(ranked, held, tmp_path):
    paths = []
    for name, res in ranked.fits.items():
        p = tmp_path / f"{name.split('=')[0]}_{len(paths)}.json"
        p.write_text(res.to_json())
        paths.append(p)
    rec = tmp_path / "held.h5"
    write_records(rec, held)
    r = run("validate", *paths, rec, "--plot", tmp_path / "cmp.png", "--csv", tmp_path / "cmp.csv")
    assert r.exit_code == 0, r.output
    assert "qcar-id compare: 2 fits" in r.output and (tmp_path / "cmp.png").stat().st_size > 1000
    r = run("validate", *paths, rec, "--json")
    doc = json.loads(r.stdout)
    assert doc["schema"] == "qcar-id.compare-models/1"
    assert doc["rows"][0]["model"] == list(TRUE.extensions)
    crit = fit_criteria(json.loads(paths[1].read_text()))
    assert doc["rows"][0]["aic"] == pytest.approx(crit["aic"])


def test_compare_models_cli_bad_list_is_one_line(train, tmp_path):
    rec = tmp_path / "t.h5"
    write_records(rec, train)
    r = run("fit", rec, "--compare-models", "linear,friction=unsprung+frcition=suspension",
            "--validate", rec)
    assert r.exit_code == 2, r.output
    assert "frcition" in r.output and "Traceback" not in r.output


def test_kalman_with_friction_scores_better_on_w_and_F_t():
    """A car with unsprung friction at 1 % of the static load: the Kalman estimator with the
    true friction (an extended filter) estimates w and F_t better than with the linear part."""
    true = ModelStructure.from_spec("friction=unsprung", THESIS, {"Ff_u": 0.01 * WEIGHT})
    rec = random_record(THESIS, RandomSettings(duration_s=15, fs=500, seed=5, band_hz=(1, 20)),
                        SensorSettings(noise=0.005), structure=true)
    lin = evaluate_kalman(rec, THESIS)
    ext = evaluate_kalman(rec, THESIS, structure=true)
    assert ext.metrics["F_t"]["db"] < lin.metrics["F_t"]["db"] - 6
    assert ext.metrics["w"]["db"] < lin.metrics["w"]["db"] - 0.5
    assert ext.metrics["w_dot"]["db"] < lin.metrics["w_dot"]["db"] - 2
    assert "extended" in ext.description


def test_open_loop_with_friction_estimates_w_dot_better():
    """The open-loop inverse adds the friction at its estimated velocities: w' (Eq. 3.16,
    which carries F_t / b_u directly) improves by far; w and F_t stay limited by the
    integrators' position error on this stiff car."""
    rec = random_record(THESIS, RandomSettings(duration_s=3, fs=1000, seed=5), SensorSettings(),
                        structure=TRUE)
    st = EstimatorSettings(integrator="ideal", far_pole_factor=None)  # the exact inverse
    lin = evaluate_record(rec, THESIS, st, skip_s=0.5)
    ext = evaluate_record(rec, THESIS, st, skip_s=0.5, estimator=open_loop_for(rec, THESIS, TRUE, st))
    assert ext.metrics["w_dot"]["db"] < lin.metrics["w_dot"]["db"] - 6
    assert ext.settings["model"]["extensions"] == list(TRUE.extensions)


def test_evaluate_says_what_it_does_with_the_structure(held, tmp_path):
    rec, prm = tmp_path / "r.h5", tmp_path / "friction.json"
    write_records(rec, held)
    prm.write_text(json.dumps(params_document(THESIS, TRUE)))
    r = CliRunner().invoke(app, ["evaluate", str(rec), "--params", str(prm), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["model"]["extensions"] == list(TRUE.extensions)
    assert "friction at the estimated velocities" in doc["model"]["notes"][0]
    assert "note: open-loop estimator with the model's extensions" in r.stderr
    # the linear file: no note, no model member
    plain = run_evaluate(rec, "thesis")
    assert plain.notes == () and "model" not in plain.to_dict()


def test_hold_lost_contact_closed_form():
    F0 = 100.0
    out = {"F_t": np.array([0.0, -50.0, -120.0, -130.0, 20.0, -150.0]),
           "w": np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), "w_dot": np.ones(6)}
    contact = hold_lost_contact(out, F0)
    assert contact.tolist() == [True, True, False, False, True, False]
    assert out["w"].tolist() == [1.0, 2.0, 2.0, 2.0, 5.0, 5.0]
    assert out["w_dot"].tolist() == [1.0, 1.0, 0.0, 0.0, 1.0, 0.0]
    assert out["F_t"].tolist() == [0.0, -50.0, -100.0, -100.0, 20.0, -100.0]


def test_unilateral_contact_liftoff_report_says_estimates_held():
    """Free fall: a road that drops away faster than g leaves the tire in the air; the
    lift-off report of the estimator with contact=unilateral says the tire force is not trusted."""
    s = ModelStructure.from_spec("contact=unilateral", THESIS)
    fs = 1000.0
    t = np.arange(int(2 * fs)) / fs
    f0 = 12.0
    w = 0.02 * np.sin(2 * np.pi * f0 * t)  # 0.02 (2 pi 12)^2 = 114 m/s^2 > g
    wd = 0.02 * 2 * np.pi * f0 * np.cos(2 * np.pi * f0 * t)
    out = simulate_extended(THESIS, s, fs=fs, w=w, w_dot=wd)
    rec = Record(channels={"a_s": out["a_s"], "a_u": out["a_u"], "w": w, "w_dot": wd,
                           "F_t": out["F_t"]}, sample_rate_hz=fs)
    res = evaluate_record(rec, THESIS, skip_s=0.5, estimator=open_loop_for(rec, THESIS, s))
    assert res.liftoff.count > 0
    assert "not trusted" in res.liftoff.to_dict()["handling"]
    from qcar_id.liftoff import liftoff_report

    assert "the tire force is not trusted" in liftoff_report(res.liftoff)
    lost = res.estimates["contact"] == 0
    assert np.all(res.estimates["w_dot"][lost] == 0.0)


def test_compare_fits_accepts_documents_and_names(held):
    docs = [params_document(THESIS, TRUE), params_document(THESIS, ModelStructure())]
    c = compare_fits(docs, [held], names=["friction", "linear"], offsets=False)
    assert [r["name"] for r in c.rows] == ["friction", "linear"]
    assert c.rows[0]["aic"] is None and "AIC/BIC not given" in " ".join(c.notes)


@pytest.mark.parametrize("spec, vals, tol", [
    ("delay=a_u", {"tau_a_u": 0.004}, 1e-6),   # an output delay: the same spline shift
    ("delay=w,friction=unsprung", {"tau_w": 0.0023}, 0.05),  # the road shifted at the samples
])
def test_validate_simulates_the_delays(spec, vals, tol):
    s = ModelStructure.from_spec(spec, THESIS, vals)
    rec = random_record(THESIS, RandomSettings(duration_s=4, fs=500, seed=3), SensorSettings(), structure=s)
    v = validate_records(params_document(THESIS, s), [rec], offsets=False)
    undelayed = ModelStructure.from_spec([e for e in s.extensions if not e.startswith("delay")], THESIS,
                                         {k: x for k, x in vals.items() if not k.startswith("tau")})
    lin = validate_records(params_document(THESIS, undelayed), [rec], offsets=False)
    for c in ("a_s", "a_u"):
        assert v.records[0]["channels"][c]["percent"] < tol, c
    assert max(lin.records[0]["channels"][c]["percent"] for c in ("a_s", "a_u")) > 10


def test_kalman_level_band_is_a_setting(held):
    from qcar_id.estimator.kalman import KalmanSettings, kalman_for_record, settings_from_dict

    s = KalmanSettings(level_band_hz=(1.0, 20.0))
    assert settings_from_dict(s.to_dict()) == s
    wide = kalman_for_record(held, THESIS).design.derived["road_scale"]
    narrow = kalman_for_record(held, THESIS, s).design.derived["road_scale"]
    assert narrow != pytest.approx(wide, rel=1e-3)
    with pytest.raises(Exception, match="level_band_hz"):
        KalmanSettings(level_band_hz=(5.0, 1.0))
