"""Option and settings dataclasses share one strict serialisation (qcar_id._settings.Settings).

Every class: ``from_dict(json(to_dict()))`` equals the object (non-default values in every
field kind: tuples of pairs, paths, parameter objects); an unknown key names the closest
field; fit documents record ``FitOptions`` that way and read them back (issue 25).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from qcar_id._settings import Settings
from qcar_id.errors import UsageError
from qcar_id.estimator.kalman import KalmanSettings
from qcar_id.estimator.openloop import EstimatorSettings
from qcar_id.fit.options import FitOptions
from qcar_id.montecarlo import MonteCarloSettings
from qcar_id.params import QuarterCarParams
from qcar_id.report.options import ReportOptions
from qcar_id.simulate import RandomSettings, SensorSettings
from qcar_id.studies.common import StudySettings

P = QuarterCarParams(m_s=250.5, m_u=35.25, k_s=15000.0, k_u=150000.0, b_s=1100.0, b_u=50.0, b_sf=0.1)

#: one object per class, with fields away from their defaults
CASES = [
    FitOptions(domain="frequency", channels=("a_s", "x_s"), initial=P,
               bounds=(("k_s", (1.0e4, 2.0e4)), ("b_s", "30%"), ("b_u", "0.1x:10x")),
               fixed=("m_s",), band=(0.5, 25.0), starts=3, seed=7, welch_above_s=None,
               tol=1e-8, extra={"argv": ["fit", "x.h5"]}),
    FitOptions(initial="thesis"),
    ReportOptions(out=Path("out/r"), sweep=None, params="thesis", quick=True, studies=False),
    StudySettings(duration_s=12.5, band_hz=(0.5, 30.0), plant="tustin", skip_s=1.0),
    EstimatorSettings(),
    KalmanSettings(),
    SensorSettings(),
    RandomSettings(),
    MonteCarloSettings(truth=P.to_dict(), seeds=5, band_hz=(1.0, 20.0)),
]


@pytest.mark.parametrize("obj", CASES, ids=lambda o: type(o).__name__)
def test_every_option_class_round_trips_through_json(obj):
    assert isinstance(obj, Settings)
    doc = json.loads(json.dumps(obj.to_dict()))
    back = type(obj).from_dict(doc)
    assert back == obj
    # field by field, types too (a path stays a path, a pair a tuple), extra included
    for k in doc:
        assert getattr(back, k) == getattr(obj, k) and type(getattr(back, k)) is type(getattr(obj, k)), k


@pytest.mark.parametrize("cls, key, hint", [(FitOptions, "chanels", "channels"),
                                            (ReportOptions, "mc_seed", "mc_seeds"),
                                            (StudySettings, "duration", "duration_s")])
def test_an_unknown_key_names_the_closest_field(cls, key, hint):
    with pytest.raises(UsageError, match=rf"'{key}' \(did you mean '{hint}'\?\)"):
        cls.from_dict({key: 1})


def test_fit_document_options_are_to_dict_and_read_back():
    o = CASES[0]
    rec = o.to_document()
    assert "extra" not in rec and rec["initial"] == P.to_dict() and rec["bounds"][0] == ["k_s", [1.0e4, 2.0e4]]
    back = FitOptions.from_provenance(json.loads(json.dumps(rec)))
    assert back == o  # extra is not compared (provenance only)
    # the extended fit adds its structure; before this version it wrote initial as text
    old_ext = {"channels": ["a_s", "a_u"], "detrend": True, "wide": False, "starts": 2, "seed": 1,
               "initial": repr(P), "model": ["friction=unsprung"], "free": ["Ff_u"]}
    back = FitOptions.from_provenance(old_ext)
    assert back == FitOptions(detrend=True, starts=2, seed=1)
    with pytest.raises(UsageError, match="did you mean 'detrend'"):
        FitOptions.from_provenance({"detrnd": True})


def test_batch_form_is_to_dict_with_the_start_resolved():
    from qcar_id.batch.jobs import fit_options_from_dict, fit_options_to_dict
    o = FitOptions(initial="thesis", bounds=(("k_s", (1.0e4, 2.0e4)),), verbose=True)
    d = fit_options_to_dict(o)
    assert set(d) == set(o.to_dict()) - {"verbose", "progress", "extra"}
    assert d["initial"] == QuarterCarParams.preset("thesis").to_dict()
    back = fit_options_from_dict(json.loads(json.dumps(d)))
    assert back == o.replace(initial=QuarterCarParams.preset("thesis"), verbose=False)
