"""``plot(ax=None) -> Figure`` on every result, and :class:`qcar_id._result.ResultProtocol`.

Every result's ``plot`` takes the axes first (``None``: a new figure) and every other
argument as a keyword; it returns the figure it drew, the caller's when given axes.  A fit
keeps the records it was fitted on (and its model outputs) for its plot; one read from a
file holds neither, and says that ``qcar_id.validate`` simulates it again.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

import qcar_id  # noqa: E402
from qcar_id._io import dumps  # noqa: E402
from qcar_id._result import ResultProtocol  # noqa: E402
from qcar_id.errors import UsageError  # noqa: E402
from qcar_id.evaluation.compare import CompareResult  # noqa: E402
from qcar_id.evaluation.scoring import EstimateResult  # noqa: E402
from qcar_id.evaluation.tune import TuneResult  # noqa: E402
from qcar_id.fit.compare import ModelComparison, compare_fits  # noqa: E402
from qcar_id.fit.search import SearchResult  # noqa: E402
from qcar_id.montecarlo import MonteCarloResult, montecarlo_summary  # noqa: E402
from qcar_id.params import PARAM_NAMES  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "datasets" / "rig_random.h5"
CLEAN = ROOT / "datasets" / "reference" / "thesis_random_clean.h5"
THESIS = qcar_id.QuarterCarParams.preset("thesis")

#: the results of the protocol (issue 25) and those that only share its plot
PROTOCOL = (qcar_id.FitResult, qcar_id.ValidateResult, qcar_id.EvaluationResult,
            qcar_id.FrfResult, MonteCarloResult, ModelComparison, SearchResult)
PLOT_ONLY = (EstimateResult, TuneResult, CompareResult)


@pytest.mark.parametrize("cls", PROTOCOL + PLOT_ONLY, ids=lambda c: c.__name__)
def test_plot_takes_the_axes_first_and_the_rest_as_keywords(cls):
    params = list(inspect.signature(cls.plot).parameters.values())
    assert params[0].name == "self"
    ax = params[1]
    assert ax.name == "ax" and ax.default is None and ax.kind is ax.POSITIONAL_OR_KEYWORD
    for p in params[2:]:
        assert p.kind in (p.KEYWORD_ONLY, p.VAR_KEYWORD), f"{cls.__name__}.plot: {p.name}"
    ref = list(inspect.signature(ResultProtocol.plot).parameters)
    assert ref == ["self", "ax", "kwargs"]


@pytest.mark.parametrize("cls", PROTOCOL, ids=lambda c: c.__name__)
def test_every_public_result_class_satisfies_the_protocol(cls):
    # runtime_checkable checks the members are there; the signature test above their shape
    members = ("to_dict", "to_json", "save", "to_pandas", "report", "plot", "from_dict",
               "from_json")
    assert all(callable(getattr(cls, m, None)) for m in members), cls
    assert issubclass(cls, ResultProtocol)


# --- one of each -------------------------------------------------------------------------

@pytest.fixture(scope="module")
def rig():
    return qcar_id.read_record(RIG).slice(0, 10000)


@pytest.fixture(scope="module")
def clean():
    return qcar_id.read_record(CLEAN).slice(0, 12000)


@pytest.fixture(scope="module")
def linear(rig):
    return qcar_id.fit(rig, wide=True, detrend=True)


@pytest.fixture(scope="module")
def extended():
    from qcar_id.simulate import SensorSettings
    from qcar_id.structure import ModelStructure

    true = ModelStructure.from_spec("friction=unsprung", THESIS,
                                    {"Ff_u": 0.01 * (THESIS.m_s + THESIS.m_u) * 9.80665})
    rec = qcar_id.simulate_random(THESIS, duration_s=2, fs=500, seed=2,
                                  sensors=SensorSettings(noise=0.005), model=true)
    return qcar_id.fit(rec, model="friction=unsprung", initial=THESIS, wide=True)


def _montecarlo():
    rng = np.random.default_rng(5)
    truth = THESIS.to_dict()
    items = []
    for i in range(30):
        row = {"seed": i}
        for n in PARAM_NAMES:
            t, s = truth[n], 0.01 * truth[n]
            x = t + s * rng.standard_normal()
            row.update({n: x, f"{n}_se": s, f"{n}_true": t,
                        f"{n}_covered": bool(abs(x - t) <= 1.96 * s)})
        items.append({"status": "ok", "row": row})
    return montecarlo_summary(items)


def _search(best=None):
    steps = tuple({"step": k, "added": a, "extensions": e, "heldout": {"a_s": h, "a_u": 2 * h},
                   "heldout_mean": 1.5 * h, "aic": None, "bic": None, "score": None,
                   "new_params": {}, "time_s": 1.0, "candidates": []}
                  for k, (a, e, h) in enumerate([(None, [], 9.0),
                                                 ("friction=unsprung", ["friction=unsprung"], 3.0)]))
    return SearchResult(steps=steps, best=best or {}, fits_run=3, total_s=4.5, stopped="no gain")


def test_a_search_result_round_trips_alone_and_in_its_fit_document(extended, tmp_path):
    from qcar_id.errors import InputError

    r = _search(best=extended.to_dict())
    back = SearchResult.from_json(r.to_json())
    assert back.to_json() == r.to_json() and back.steps == r.steps and back.best == {}
    assert back.extensions == ("friction=unsprung",) and back.report() == r.report()
    # what qcar-id fit --model auto --out writes: the winner's fit with the search in it
    doc = json.loads(dumps(r.fit_document()))
    again = SearchResult.from_dict(doc)
    assert again.to_json() == r.to_json() and again.best == {k: v for k, v in doc.items()
                                                               if k != "search"}
    assert qcar_id.load_fit(again.best).structure == extended.structure
    assert SearchResult.from_json(r.save(tmp_path / "s.json").read_text()).steps == r.steps
    with pytest.raises(InputError, match="qcar-id.search/1"):
        SearchResult.from_dict(extended.to_dict())  # a fit without a search


@pytest.fixture(scope="module")
def results(linear, extended, clean):
    ev = qcar_id.evaluate(clean, "thesis")
    cmp = qcar_id.evaluate(clean, "thesis", compare=True)
    tune = TuneResult(best=ev.result, candidates=[({}, {"w": -20.0}, -20.0),
                                                  ({}, {"w": -26.0}, -26.0)], targets=("w",))
    return {
        "fit": linear, "extended fit": extended,
        "validate": qcar_id.validate(linear, clean),
        "evaluate": ev, "evaluate compare": cmp,
        "frf": qcar_id.frf_random(clean, THESIS),
        "montecarlo": _montecarlo(),
        "comparison": compare_fits([linear, linear.params], [clean], names=["fit", "thesis"]),
        "search": _search(), "estimate": ev.result, "tune": tune, "estimator comparison": cmp.result,
    }


NAMES = ["fit", "extended fit", "validate", "evaluate", "evaluate compare", "frf", "montecarlo",
         "comparison", "search", "estimate", "tune", "estimator comparison"]


@pytest.mark.parametrize("name", NAMES)
def test_plot_returns_a_new_figure_or_draws_into_the_given_axes(results, name, tmp_path):
    r = results[name]
    if type(r) in PROTOCOL:
        assert isinstance(r, ResultProtocol)
    before = set(plt.get_fignums())
    fig = r.plot(None)
    try:
        assert isinstance(fig, Figure) and fig.axes
        n = len(fig.axes)
    finally:
        plt.close(fig)
    assert set(plt.get_fignums()) <= before  # nothing left open but what the caller holds
    mine, axes = plt.subplots(1, n, squeeze=False)
    try:
        got = r.plot(axes, path=tmp_path / "p.png")
        assert got is mine and len(mine.axes) == n  # drawn into the caller's axes, none added
        assert any(a.has_data() for a in mine.axes)
        assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    finally:
        plt.close(mine)


def test_a_fit_keeps_its_records_for_the_plot(linear, extended, rig):
    assert linear.records == [rig] and len(extended.records) == 1
    fig = extended.plot()
    try:  # the figure names the structure fitted
        assert "model friction=unsprung" in fig.get_suptitle()
    finally:
        plt.close(fig)
    fig = linear.plot()
    try:  # the fitted channel drawn is the model output the fit kept
        line = fig.axes[0].lines[1]
        t = rig.t
        m = (t >= line.get_xdata()[0]) & (t <= line.get_xdata()[-1])
        np.testing.assert_array_equal(line.get_ydata(), linear.outputs[0]["a_s"][m])
    finally:
        plt.close(fig)


def test_a_loaded_fit_says_how_to_plot_it(linear, rig):
    loaded = qcar_id.FitResult.from_json(linear.to_json())
    assert loaded.records is None and loaded.outputs == []
    for kw in ({}, {"records": rig}):  # no model outputs in a document: validate simulates
        with pytest.raises(UsageError, match=r"holds no model outputs.*validate\(result, records\)"):
            loaded.plot(**kw)
    # a fit without its records (dropped to free them) takes them again
    bare = dataclasses.replace(linear, records=None)
    with pytest.raises(UsageError, match=r"keeps no records.*records="):
        bare.plot()
    plt.close(bare.plot(records=[rig]))


def test_results_read_from_documents_say_what_the_plot_needs():
    mc = _montecarlo()
    back = MonteCarloResult.from_json(mc.to_json())
    with pytest.raises(UsageError, match="items="):
        back.plot()
    fig = back.plot(items=mc.items)
    plt.close(fig)
