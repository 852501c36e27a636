"""The front door (``import qcar_id``): lazy names, result round trips, and the CLI equal to it.

Round trips: ``type(r).from_json(r.to_json())`` holds every field of ``r`` (the signals kept
for plots aside, which no document holds), numbers to the bit.  CLI equals library: the
document ``qcar-id ... --json`` prints is ``qcar_id.<job>(...).to_dict()`` but for the
timings, the date, the command line and the paths.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import qcar_id
from qcar_id._io import dumps
from qcar_id.cli import app
from qcar_id.errors import ParameterError, UsageError
from qcar_id.fit.result import LinearFitSummary
from qcar_id.params import PARAM_NAMES

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "datasets" / "rig_random.h5"
CLEAN = ROOT / "datasets" / "reference" / "thesis_random_clean.h5"
#: the fields no document holds: signals, records and items for plots
SIGNALS = {"outputs", "signals", "records", "items"}


def same(a, b, where="") -> None:
    """``a`` and ``b`` equal, floats to the bit (NaN equal to NaN), arrays by np.array_equal."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True), where
    elif dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            if f.name not in SIGNALS:
                same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), f"{where}: keys {list(a)} != {list(b)}"
        for k in a:
            same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), f"{where}: {a!r} != {b!r}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert a == b or (math.isnan(a) and math.isnan(b)), f"{where}: {a!r} != {b!r}"
    else:
        assert a == b and type(a) is type(b), f"{where}: {a!r} != {b!r}"


def json_form(x):
    """What a document holds of ``x`` (non-finite numbers as null): the nested members of a
    result are compared in this form (a NaN deep in ``solver`` comes back as ``None``)."""
    return json.loads(dumps(x))


def roundtrip(r):
    back = type(r).from_json(r.to_json())
    # the top-level fields typed as they were; nested JSON members as the document holds them
    for f in dataclasses.fields(r):
        if f.name in SIGNALS:
            continue
        a, b = getattr(r, f.name), getattr(back, f.name)
        if f.name == "linear" and a is not None:  # an extended fit keeps its linear fit's summary
            assert isinstance(b, LinearFitSummary)
            same(a.params, b.params), same(json_form(a.quality), b.quality)
            same(json_form(a.solver), b.solver)
        elif f.name == "settings":  # a validation's: the fit's at_bound is in its verdict only
            same({k: v for k, v in a.items() if k != "at_bound"}, b, f.name)
        elif isinstance(a, (dict, list)) and not isinstance(a, np.ndarray) and f.name not in (
                "bounds", "ci95", "at_bound", "std_errors", "ratios", "ratio_std_errors"):
            same(json_form(a), b, f.name)
        else:
            same(a, b, f.name)
    assert back.to_json() == r.to_json()
    return back


# --- the package itself --------------------------------------------------------------------

def test_import_loads_nothing_heavy():
    code = ("import sys, qcar_id; heavy = [m for m in ('numpy', 'casadi', 'h5py', 'scipy', "
            "'matplotlib', 'pandas', 'typing') if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_all_names_resolve_and_match_the_tables():
    assert sorted(qcar_id.__all__) == sorted({"__version__", "fit", *qcar_id._WHERE, *qcar_id._ALIAS})
    for name in qcar_id.__all__:
        assert getattr(qcar_id, name) is not None
        assert name in dir(qcar_id)
    assert qcar_id.frf_sweep.__name__ == "sweep_frf" and qcar_id.frf_random.__name__ == "random_frf"
    # the subpackage qcar_id.fit and the function are one object: calling the package fits
    importlib.import_module("qcar_id.fit.core")  # a submodule's import must not hide the function

    assert callable(qcar_id.fit) and qcar_id.fit.FitOptions is qcar_id.FitOptions
    with pytest.raises(AttributeError, match="no attribute 'fitt'"):
        qcar_id.fitt  # noqa: B018


# --- fits ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def rig():
    return qcar_id.read_record(RIG)


@pytest.fixture(scope="module")
def fit_time(rig):
    return qcar_id.fit(rig, wide=True, detrend=True)


def test_fit_returns_a_fit_result_with_the_cli_document(fit_time, tmp_path):
    assert isinstance(fit_time, qcar_id.FitResult) and fit_time.success
    res = CliRunner().invoke(app, ["fit", str(RIG), "--wide", "--detrend", "--json"])
    assert res.exit_code == 0, res.output
    cli = json.loads(res.stdout)
    lib = json_form(fit_time.to_dict())
    _drop_run_facts(cli), _drop_run_facts(lib)
    assert cli == lib


def _drop_run_facts(doc):
    """Timings (also in a note), the date, the command line and its progress bar: facts of
    the run, not of the answer."""
    doc["solver"] = {k: v for k, v in doc["solver"].items() if not k.endswith("_s")}  # seconds
    doc["notes"] = [re.sub(r"\d+\.\d+ s\b", "T s", n) for n in doc["notes"]]
    doc["provenance"].pop("created", None)
    doc["provenance"].pop("command", None)
    if "extra" in doc["provenance"]:  # an extended fit's: the command line alone here
        doc["provenance"]["extra"].pop("command", None)
        if not doc["provenance"]["extra"]:
            del doc["provenance"]["extra"]
    doc["provenance"]["options"].pop("progress", None)
    for item in doc["provenance"].get("inputs", []):
        item["file"] = Path(item["file"]).name
    return doc


def test_fit_time_domain_round_trip(fit_time, tmp_path):
    back = roundtrip(fit_time)
    assert back.outputs == [] and back.correlation.shape == (7, 7)
    path = fit_time.save(tmp_path / "fit.json")
    same(qcar_id.load_fit(path).params, fit_time.params)
    assert qcar_id.load_fit(path).to_json() == fit_time.to_json()


@pytest.mark.parametrize("welch", [None, 0.0], ids=["full-dft", "welch"])
def test_fit_frequency_domain_round_trip(rig, welch):
    r = qcar_id.fit(rig, domain="frequency", wide=True, welch_above_s=welch)
    assert r.domain == "frequency" and r.success
    roundtrip(r)


def test_fixed_and_bounds_as_dict_and_lmfit_like(rig):
    class P:  # what lmfit.Parameter offers: .min, .max, .vary
        def __init__(self, lo, hi, vary=True):
            self.min, self.max, self.vary = lo, hi, vary

    p0 = qcar_id.QuarterCarParams.preset("thesis-initial")
    a = qcar_id.fit(rig, bounds={"k_u": (p0.k_u / 2, p0.k_u * 2)}, fixed=("m_s",),
                    domain="frequency", max_iter=0)
    b = qcar_id.fit(rig, bounds={"k_u": P(p0.k_u / 2, p0.k_u * 2), "m_s": P(1, 1e4, vary=False)},
                    domain="frequency", max_iter=0)
    assert a.bounds["k_u"] == (p0.k_u / 2, p0.k_u * 2) == b.bounds["k_u"]
    assert a.fixed == b.fixed == ("m_s",) and a.bounds["m_s"] == (p0.m_s, p0.m_s)
    with pytest.raises(UsageError, match="no parameter 'k_t'"):
        qcar_id.fit(rig, bounds={"k_t": (1, 2)})
    with pytest.raises(UsageError, match="did you mean 'detrend'"):
        qcar_id.fit(rig, detrand=True)
    with pytest.raises(UsageError, match="give \\(lo, hi\\) in SI units"):
        qcar_id.fit(rig, bounds={"k_u": "12"})
    with pytest.raises(UsageError, match="lies outside"):
        qcar_id.fit(rig, bounds={"k_u": (1.0, 2.0)})


@pytest.fixture(scope="module")
def extended():
    from qcar_id.simulate import SensorSettings
    from qcar_id.structure import ModelStructure

    thesis = qcar_id.QuarterCarParams.preset("thesis")
    true = ModelStructure.from_spec("friction=unsprung", thesis,
                                    {"Ff_u": 0.01 * (thesis.m_s + thesis.m_u) * 9.80665})
    rec = qcar_id.simulate_random(thesis, duration_s=3, fs=500, seed=2,
                                  sensors=SensorSettings(noise=0.005), model=true)
    return rec, qcar_id.fit(rec, model="friction=unsprung", initial=thesis, wide=True,
                            bounds={"Ff_u": (0.0, 100.0)})


def test_extended_fit_has_the_same_protocol_and_round_trips(extended, tmp_path):
    rec, r = extended
    # one class for every structure: the structure is data on it
    assert type(r) is qcar_id.FitResult and r.success and r.is_extended
    assert r.structure.extensions == ("friction=unsprung",) and r.records == [rec]
    assert list(r.to_pandas().index) == [*PARAM_NAMES, "Ff_u", "v_eps"]
    back = roundtrip(r)
    assert back.linear.params == r.linear.params and back.structure == r.structure
    loaded = qcar_id.load_fit(r.save(tmp_path / "ext.json"))
    with pytest.raises(UsageError, match=r"holds no model outputs.*validate\(result, records\)"):
        loaded.plot(records=rec)
    assert type(loaded) is qcar_id.FitResult and loaded.report() == r.report()
    assert loaded.report().startswith("qcar-id fit (time domain, model friction=unsprung, RK4")


def test_load_fit_reads_documents_of_earlier_versions(fit_time):
    doc = json_form(fit_time.to_dict())
    # before 806064c the quality was the list of channels and there were no checks; before
    # f82f399 no channel_sigma2; before 9835d30 no rank, no undetermined
    old = {k: v for k, v in doc.items() if k not in ("checks", "channel_sigma2", "rank", "undetermined")}
    old["quality"] = doc["quality"]["channels"]
    r = qcar_id.load_fit(old)
    assert r.quality == doc["quality"]["channels"] and r.rank is None and r.checks == ()
    assert r.verdict["verdict"] == "not judged" and r.params == fit_time.params
    assert "verdict: not judged" in r.report()


def test_load_fit_reads_extended_documents_of_earlier_versions(extended):
    # the first extended document (6c56598): quality {"channels"} alone, no verdict, no
    # at_bound, whiteness, checks, warnings
    _, r = extended
    doc = json_form(r.to_dict())
    old = {k: doc[k] for k in ("schema", "parameters", "units", "model", "initial", "std_errors",
                               "ratios", "solver", "notes", "domain", "provenance", "linear_fit")}
    old["quality"] = {"channels": doc["quality"]["channels"]}
    back = qcar_id.load_fit(old)
    assert type(back) is qcar_id.FitResult and back.structure == r.structure
    assert back.verdict["verdict"] == "not judged" and back.whiteness == [] and back.at_bound == {}
    assert "verdict: not judged" in back.report()


def test_load_fit_refuses_what_is_not_a_fit(tmp_path):
    plain = tmp_path / "p.json"
    plain.write_text(qcar_id.QuarterCarParams.preset("thesis").to_json())
    with pytest.raises(ParameterError, match=r"p\.json: not a fit result"):
        qcar_id.load_fit(plain)
    with pytest.raises(ParameterError, match="no such fit file"):
        qcar_id.load_fit(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(ParameterError, match="not valid JSON"):
        qcar_id.load_fit(bad)


# --- validate and evaluate -------------------------------------------------------------------

def test_validate_round_trip_and_cli(fit_time, tmp_path):
    v = qcar_id.validate(fit_time, CLEAN)
    assert isinstance(v, qcar_id.ValidateResult)
    back = roundtrip(v)
    assert back.signals == []
    path = fit_time.save(tmp_path / "fit.json")
    res = CliRunner().invoke(app, ["validate", str(path), str(CLEAN), "--json"])
    assert res.exit_code == 0, res.output
    cli = json.loads(res.stdout)
    lib = json_form(qcar_id.validate(path, CLEAN).to_dict())
    assert cli == lib
    # the result object or its file: one validation
    lib_obj = json_form(v.to_dict())
    lib_obj["settings"]["source"] = lib["settings"]["source"]
    assert lib_obj == lib


def test_evaluate_returns_the_cli_document_and_writes_nothing(fit_time, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = qcar_id.evaluate(CLEAN, fit_time)
    assert isinstance(run, qcar_id.EvaluationResult) and run.written == ()
    assert list(tmp_path.iterdir()) == []
    path = fit_time.save(tmp_path / "fit.json")
    res = CliRunner().invoke(app, ["evaluate", str(CLEAN), "--params", str(path), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == json_form(run.to_dict())
    assert len(run.to_pandas()) == qcar_id.read_record(CLEAN).n


def test_simulate_and_frf_front_door():
    p = qcar_id.QuarterCarParams.preset("thesis")
    recs = qcar_id.simulate_sweep(p, freqs_hz=[4.0, 10.0])
    frf = qcar_id.frf_sweep(recs, p)
    assert isinstance(frf, qcar_id.FrfResult) and len(recs) == 2
    rec = qcar_id.simulate_random(p, duration_s=20, fs=200, seed=1)
    assert rec.n == 4000 and rec.sample_rate_hz == 200
    assert isinstance(qcar_id.frf_random(rec, p), qcar_id.FrfResult)


def test_montecarlo_result_round_trip(tmp_path):
    from qcar_id.montecarlo import MonteCarloResult, montecarlo_summary

    # synthetic seeds (as tests/test_result_api.py): estimates N(truth, 1 %), one without an
    # SE for m_s (so its coverage counts fewer seeds), one failed
    rng = np.random.default_rng(5)
    truth = qcar_id.QuarterCarParams.preset("thesis").to_dict()
    items = []
    for i in range(12):
        row = {"seed": i}
        for n in PARAM_NAMES:
            t, s = truth[n], 0.01 * truth[n]
            x = t + s * rng.standard_normal()
            row.update({n: x, f"{n}_se": None if (n == "m_s" and i == 0) else s, f"{n}_true": t,
                        f"{n}_covered": bool(abs(x - t) <= 1.959964 * s)})
        items.append({"status": "ok", "row": row})
    items.append({"status": "failed", "row": {}})
    mc = montecarlo_summary(items)
    back = MonteCarloResult.from_json(mc.to_json())
    same(mc, back)
    assert MonteCarloResult.from_dict(json.loads(mc.save(tmp_path / "mc.json").read_text())
                                      ).report() == mc.report()


def test_model_comparison_round_trip(fit_time, tmp_path):
    from qcar_id.fit.compare import ModelComparison, compare_fits

    start = tmp_path / "start.json"
    start.write_text(json.dumps({"parameters": qcar_id.QuarterCarParams.preset("thesis-initial").to_dict()}))
    cmp = compare_fits([fit_time.save(tmp_path / "fit.json"), start],
                       [qcar_id.read_record(CLEAN)])
    back = ModelComparison.from_json(cmp.to_json())
    assert back.fits == {} and back.channels == cmp.channels and back.records == cmp.records
    assert back.rows == json_form(cmp.rows) and back.to_json() == cmp.to_json()
    for name, v in cmp.validations.items():
        assert back.validations[name].to_json() == v.to_json()
    assert back.report() == cmp.report()


@pytest.mark.parametrize("kind", ["sweep", "random"])
def test_frf_result_round_trip(kind):
    from qcar_id.frf import FrfResult

    p = qcar_id.QuarterCarParams.preset("thesis")
    if kind == "sweep":
        r = qcar_id.frf_sweep(qcar_id.read_records(ROOT / "datasets" / "sweep.h5"), p)
        assert r.dwells and any(pt.measured_ref_F_t is not None for pt in r.points)
    else:
        r = qcar_id.frf_random(qcar_id.read_record(RIG), p)
        assert any(pt.h2 is not None for pt in r.points)
    back = FrfResult.from_json(r.to_json())
    same(r, back)  # complex values and the model curve to the bit
    assert back.report() == r.report()


def test_extended_fit_cli_equals_library(extended, tmp_path):
    rec, _ = extended
    path = tmp_path / "short.h5"
    qcar_id.write_records(path, rec)
    args = ["fit", str(path), "--model", "friction=unsprung", "--initial", "thesis", "--wide",
            "--bound", "Ff_u=0:100", "--json"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    cli = json.loads(res.stdout)
    lib = json_form(qcar_id.fit(qcar_id.read_record(path), model="friction=unsprung",
                                initial="thesis", wide=True, bounds={"Ff_u": (0.0, 100.0)}).to_dict())
    for doc in (cli, lib):
        _drop_run_facts(doc)
        doc["solver"].pop("evaluator", None)  # compiled on the first call, cached on the second
        doc["linear_fit"]["solver"] = {k: v for k, v in doc["linear_fit"]["solver"].items()
                                       if not k.endswith("_s")}
    assert cli == lib


#: what an evaluation's document does not hold: the time series (the record length is kept)
EVAL_SIGNALS = {"estimates", "compared", "measured", "samples", "liftoff"}


def same_evaluation(a, b):
    """Every field of two EstimateResults equal (floats to the bit), the series aside; the
    lift-off flags equal sample by sample."""
    assert type(a) is type(b) and b.n == a.n and b.t.size == a.t.size
    for f in dataclasses.fields(a):
        if f.name not in EVAL_SIGNALS:
            same(getattr(a, f.name), getattr(b, f.name), f.name)
    assert (a.liftoff is None) == (b.liftoff is None)
    if a.liftoff is not None:
        same(a.liftoff, b.liftoff, "liftoff")  # flags array_equal, every number to the bit


@pytest.mark.parametrize("kw", [{}, {"static_load_n": 300.0}, {"compare": True}],
                         ids=["open-loop", "liftoff", "compare"])
def test_evaluation_result_round_trip(kw):
    # static load 300 N: hundreds of lift-off episodes, more than intervals_s lists
    run = qcar_id.evaluate(CLEAN, "thesis", **kw)
    back = qcar_id.EvaluationResult.from_json(run.to_json())
    assert back.kind == run.kind and back.model == run.model and back.checks == run.checks
    assert back.to_json() == run.to_json()
    if run.kind == "compare":
        assert list(back.result.results) == list(run.result.results)
        for n, r in run.result.results.items():
            same_evaluation(r, back.result.results[n])
            same(run.result.liftoff[n], back.result.liftoff[n], n)
    else:
        same_evaluation(run.result, back.result)
    if kw.get("static_load_n"):
        assert run.result.liftoff.to_dict()["episodes"] > 100
    with pytest.raises(UsageError, match="time series were not kept"):
        back.to_pandas() if run.kind != "compare" else back.result.results["kalman"].to_pandas()


def test_evaluation_documents_of_earlier_versions_are_refused_by_name():
    doc = json.loads(qcar_id.evaluate(CLEAN, "thesis").to_json())
    del doc["sample_rate_hz"], doc["samples"]
    with pytest.raises(qcar_id.errors.InputError, match="without sample_rate_hz and samples"):
        qcar_id.EvaluationResult.from_dict(doc)


def test_fit_documents_record_their_options_and_read_them_back(fit_time, extended):
    # the front door's fit(rig, wide=True, detrend=True): those two, the rest the defaults
    want = qcar_id.FitOptions(wide=True, detrend=True)
    assert fit_time.options == want
    doc = json_form(fit_time.to_dict())
    assert doc["provenance"]["options"] == json_form(want.to_document())
    assert qcar_id.load_fit(doc).options == want
    # a document whose options lack the fields added since (welch_*, time_warm_start, ...)
    old = json.loads(json.dumps(doc))
    for k in ("welch_above_s", "welch_segment_s", "welch_weights", "time_warm_start"):
        del old["provenance"]["options"][k]
    assert qcar_id.load_fit(old).options == want
    # the extended fit: the same options plus its structure
    _, r = extended
    prov = json_form(r.to_dict())["provenance"]["options"]
    assert prov["model"] == ["friction=unsprung"] and isinstance(prov["free"], list)
    assert r.options.initial == qcar_id.QuarterCarParams.preset("thesis") and r.options.wide
    assert qcar_id.load_fit(json_form(r.to_dict())).options == r.options


@pytest.mark.slow
def test_tuned_evaluation_round_trip():
    run = qcar_id.evaluate(CLEAN, "thesis", tune=True)
    back = qcar_id.EvaluationResult.from_json(run.to_json())
    assert back.kind == "tune" and back.to_json() == run.to_json()
    same_evaluation(run.result.best, back.result.best)
    same(run.result.candidates, [tuple(c) for c in back.result.candidates], "candidates")
    assert back.result.targets == run.result.targets and back.result.settings == run.result.settings
