"""Fit files written before one :class:`~qcar_id.FitResult` served every structure.

``tests/data/fits/*.json`` were written by ``qcar_id.fit(...).save`` at commit 9e6b682, when
an extended structure's fit was an ``ExtendedFitResult``: the linear car in the time domain,
the frequency domain (full DFT) and Welch, an extended structure started from the linear
fit (its document has ``linear_fit``) and one started from a model (input paths cut to
their names).  Each loads into a ``FitResult`` whose document is the file, byte for byte.
"""

from __future__ import annotations

import json
import math
import re
import warnings
from pathlib import Path

import pytest

import qcar_id
from qcar_id.params import PARAM_NAMES, PARAM_UNITS

FITS = Path(__file__).resolve().parent / "data" / "fits"
FILES = sorted(FITS.glob("*.json"))
Z95 = 1.959963984540054  # the 97.5 % point of the standard normal


def test_there_are_the_five_kinds():
    assert [f.stem for f in FILES] == ["extended_from_linear", "extended_from_model",
                                       "linear_frequency", "linear_time", "linear_welch"]


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_every_fit_file_loads_into_one_fit_result_and_writes_itself_again(path):
    text = path.read_text(encoding="utf-8")
    doc = json.loads(text)
    r = qcar_id.load_fit(path)
    assert type(r) is qcar_id.FitResult
    assert r.is_extended == ("model" in doc) == path.stem.startswith("extended")
    assert r.to_json() + "\n" == text  # the document it was read from, byte for byte
    back = qcar_id.FitResult.from_json(r.to_json())
    assert back.to_json() == r.to_json() and back.params == r.params
    assert back.structure == r.structure and back.records is None and back.outputs == []
    # the structure and the parameter table from the file's own members
    assert list(r.structure.extensions) == (doc["model"]["extensions"] if r.is_extended else [])
    table = r.to_pandas()
    want = [*PARAM_NAMES, *(doc["model"]["parameters"] if r.is_extended else ())]
    assert list(table.index) == want
    units = {**PARAM_UNITS, **(doc["model"].get("units", {}) if r.is_extended else {})}
    for n in want:
        v = doc["parameters"][n] if n in PARAM_NAMES else doc["model"]["parameters"][n]
        assert table.loc[n, "fitted"] == v
        if n in units:
            assert table.loc[n, "unit"] == units[n]
        se = doc["std_errors"].get(n)
        if se is None:
            assert table.loc[n, "ci95_lo"] is None or math.isnan(table.loc[n, "ci95_lo"])
        elif r.is_extended:  # the interval an extended document implies: v +- 1.96 se
            assert table.loc[n, "ci95_lo"] == v - Z95 * se and table.loc[n, "ci95_hi"] == v + Z95 * se
        else:  # the linear car's own intervals, as written
            assert [table.loc[n, "ci95_lo"], table.loc[n, "ci95_hi"]] == doc["ci95"][n]
    head = r.report().splitlines()[0]
    if r.is_extended:
        assert f"model {','.join(doc['model']['extensions'])}" in head
        assert r.sigma2 == doc["solver"]["sigma2"] and r.fixed == tuple(doc["solver"]["fixed"])
    else:
        assert head.startswith(f"qcar-id fit ({doc['domain']} domain")


def test_the_old_class_name_is_a_deprecated_alias():
    import qcar_id.fit.nonlinear as nl

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert nl.ExtendedFitResult is qcar_id.FitResult
    assert any(issubclass(w.category, DeprecationWarning) for w in caught)
    assert "ExtendedFitResult" not in qcar_id.__all__
    with pytest.raises(AttributeError):
        nl.NoSuchName  # noqa: B018


def _same_shape(a, b, where=""):
    """``b`` has ``a``'s members in ``a``'s order (and perhaps more after them), recursively; numbers within 1e-6 relative
    (another machine's rounding), the rest equal; the run's facts (seconds, the date, the
    paths, the compiled cache's state, versions) aside."""
    if isinstance(a, dict):
        # a later version may add members after the old ones (the chain's edge_samples), never
        # drop or reorder one
        assert isinstance(b, dict) and list(b)[:len(a)] == list(a), f"{where}: {list(a)} != {list(b)}"
        for k in a:
            if k.endswith("_s") and where.endswith("solver") or k in ("created", "versions",
                                                                      "evaluator", "file"):
                continue
            _same_shape(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same_shape(x, y, f"{where}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert b == pytest.approx(a, rel=1e-6, abs=1e-12), f"{where}: {a!r} != {b!r}"
    elif isinstance(a, str) and ".notes[" in where:
        assert re.sub(r"\d+\.\d+ s\b", "", a) == re.sub(r"\d+\.\d+ s\b", "", b), where
    elif isinstance(a, str) and isinstance(b, str):
        # a record's path is where the checkout is: compare from the repository root on
        root = str(Path(__file__).resolve().parents[1]) + "/"
        assert a.replace(root, "") == b.replace(root, ""), f"{where}: {a!r} != {b!r}"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def test_a_fit_writes_the_document_it_wrote_before():
    # the fixtures' own fits again: the same members in the same order, the same numbers
    from qcar_id.simulate import SensorSettings
    from qcar_id.structure import ModelStructure

    root = Path(__file__).resolve().parents[1]
    rig = qcar_id.read_record(root / "datasets" / "rig_random.h5").slice(0, 10000)
    thesis = qcar_id.QuarterCarParams.preset("thesis")
    true = ModelStructure.from_spec("friction=unsprung", thesis,
                                    {"Ff_u": 0.01 * (thesis.m_s + thesis.m_u) * 9.80665})
    rec = qcar_id.simulate_random(thesis, duration_s=2, fs=500, seed=2,
                                  sensors=SensorSettings(noise=0.005), model=true)
    now = {"linear_time": qcar_id.fit(rig, wide=True, detrend=True),
           "extended_from_linear": qcar_id.fit(rec, model="friction=unsprung", initial=thesis,
                                               wide=True, bounds={"Ff_u": (0.0, 100.0)})}
    for name, r in now.items():
        before = json.loads((FITS / f"{name}.json").read_text(encoding="utf-8"))
        _same_shape(before, json.loads(r.to_json()), name)
