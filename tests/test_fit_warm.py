"""The time-domain fit started from the frequency-domain fit (FitOptions.time_warm_start).

The warm start moves only the start of the same NLP with the same convergence test, so it
must end where the fit from the initial values ends: on a bound at the same barrier point,
inside the bounds at the same optimum (to the resolution of the test).
"""

import numpy as np
import pytest

from qcar_id.fit import fit_records
from qcar_id.fit.options import FitOptions
from qcar_id.fit.solver import SolverHandle
from qcar_id.params import PARAM_NAMES, QuarterCarParams
from qcar_id.simulate import RandomSettings, SensorSettings, random_record

TRUTH = QuarterCarParams.preset("thesis")
#: a start 10 % off the truth: the +-20 % bounds around it hold the optimum inside
NEAR = QuarterCarParams.from_array(TRUTH.as_array() * np.array([1.0, 0.9, 1.1, 0.9, 1.1, 0.9, 1.1]))


@pytest.fixture(scope="module")
def rec():
    # 60 s at 200 Hz, shorter than welch_above_s (300 s): warm-started all the same
    return random_record(TRUTH, RandomSettings(duration_s=60.0, fs=200.0, fd_rms=50.0, seed=5),
                         SensorSettings(noise=0.01))


def _pair(rec, **kw):
    cold = fit_records(rec, FitOptions(time_warm_start=False, **kw))
    warm = fit_records(rec, FitOptions(**kw))
    assert cold.success and warm.success
    assert not any("warm-started" in n or "frequency-domain start" in n for n in cold.notes)
    return cold, warm


def _warm_note(res):
    notes = [n for n in res.notes if "warm-started from the frequency-domain fit" in n]
    assert len(notes) == 1, res.notes
    return notes[0]


def test_on_the_bounds_the_same_barrier_point(rec):
    # from thesis-initial the truth lies outside the +-20 % bounds: every parameter ends on
    # a bound, where the answer is the barrier's last point, a few 1e-8 inside the bound
    cold, warm = _pair(rec)
    assert all(cold.at_bound[n] for n in PARAM_NAMES), cold.at_bound
    assert warm.solver["iterations"] < cold.solver["iterations"] - 5
    np.testing.assert_allclose(warm.params.as_array(), cold.params.as_array(), rtol=1e-9, atol=0)
    # on the bound, not at it: the barrier point itself is what must agree
    for i, n in enumerate(PARAM_NAMES):
        assert cold.params.as_array()[i] not in cold.bounds[n], n


def test_interior_optimum_with_the_scale_determined(rec):
    # F_t in the cost fixes the common scale (cond(J'J) ~ 2e2): same optimum to 1e-9 at
    # the default tolerance
    cold, warm = _pair(rec, initial=NEAR, channels=("a_s", "a_u", "F_t"))
    assert not any(cold.at_bound.values())
    assert warm.solver["iterations"] <= cold.solver["iterations"]
    np.testing.assert_allclose(warm.params.as_array(), cold.params.as_array(), rtol=1e-9, atol=0)


@pytest.mark.parametrize("wide", [False, True])
def test_interior_optimum_accelerations_only(rec, wide):
    # accelerations alone determine the common scale poorly (cond(J'J) ~ 2e4): tol 1e-10
    # resolves it to about 1e-6 relative, far inside the standard errors; at tol 1e-12 both
    # starts reach the same optimum to 1e-9
    cold, warm = _pair(rec, initial=NEAR, wide=wide)
    assert not any(cold.at_bound.values())
    for i, n in enumerate(PARAM_NAMES):
        assert abs(warm.params.as_array()[i] - cold.params.as_array()[i]) < 1e-3 * cold.std_errors[n], n
    cold, warm = _pair(rec, initial=NEAR, wide=wide, tol=1e-12)
    np.testing.assert_allclose(warm.params.as_array(), cold.params.as_array(), rtol=1e-9, atol=0)
    # the answer is not the start: the truth lies 10 % away from it
    assert np.max(np.abs(warm.params.as_array() / NEAR.as_array() - 1)) > 0.05


def test_the_note_names_the_spectra(rec):
    _, warm = _pair(rec, initial=NEAR)
    # 8 s segments of the 60 s record
    note = _warm_note(warm)
    assert "Welch-averaged spectra, 8 s segments" in note
    assert "the answer is the time-domain optimum" in note
    # a quarter of a shorter record; welch_segment_s when shorter still
    res = fit_records(rec.slice(0, 4000), FitOptions(initial=NEAR))
    assert "Welch-averaged spectra, 5 s segments" in _warm_note(res)
    res = fit_records(rec, FitOptions(initial=NEAR, welch_segment_s=6.0))
    assert "Welch-averaged spectra, 6 s segments" in _warm_note(res)


def test_no_frequency_domain_start_when_the_band_holds_too_few_bins(rec):
    # 1-2 Hz of 8 s segments: 9 bins (< 20): the fit starts from the initial values, as
    # without the warm start, and says so
    cold = fit_records(rec, FitOptions(initial=NEAR, band=(1.0, 2.0), time_warm_start=False))
    res = fit_records(rec, FitOptions(initial=NEAR, band=(1.0, 2.0)))
    assert any(n.startswith("time domain: no frequency-domain start (") and "need >= 20" in n
               and n.endswith("started from the initial values instead") for n in res.notes), res.notes
    assert not any("warm-started" in n for n in res.notes)
    assert res.solver["iterations"] == cold.solver["iterations"]
    np.testing.assert_array_equal(res.params.as_array(), cold.params.as_array())


def test_multi_start_moves_only_the_first_start(rec, monkeypatch):
    calls = []
    real = SolverHandle.solve

    def spy(self, x0, lbx, ubx, p, data, on_eval=None, lam_x0=None):
        out = real(self, x0, lbx, ubx, p, data, on_eval=on_eval, lam_x0=lam_x0)
        calls.append((self.nv, np.array(x0[:7]), lam_x0 is not None, out[0][:7]))
        return out

    monkeypatch.setattr(SolverHandle, "solve", spy)
    opts = dict(initial=NEAR, starts=3, seed=2)
    cold = fit_records(rec, FitOptions(time_warm_start=False, **opts))
    cold_calls, calls[:] = list(calls), []
    warm = fit_records(rec, FitOptions(**opts))
    nv = cold_calls[0][0]  # the time-domain problem's size (the frequency-domain one differs)
    td = [c for c in calls if c[0] == nv]
    assert len(cold_calls) == 3 and len(td) == 3
    assert td[0][2] and not td[1][2] and not td[2][2]
    assert np.any(td[0][1] != 0)  # the first start moved off the initial values ...
    for a, b in zip(td[1:], cold_calls[1:], strict=True):  # ... the Latin-hypercube ones did not
        np.testing.assert_array_equal(a[1], b[1])
        np.testing.assert_array_equal(a[3], b[3])
    assert warm.solver["starts_converged"] == cold.solver["starts_converged"] == 3
    for i, n in enumerate(PARAM_NAMES):
        assert abs(warm.params.as_array()[i] - cold.params.as_array()[i]) < 1e-3 * cold.std_errors[n], n


def test_a_frequency_domain_start_that_does_not_converge_is_not_used(rec, monkeypatch):
    # the first solver a time-domain fit asks for is the frequency-domain start's: cut to one
    # iteration, it ends Maximum_Iterations_Exceeded and the fit must start from the initial
    # values, exactly as without the warm start
    from qcar_id.fit import core

    cold = fit_records(rec, FitOptions(initial=NEAR, time_warm_start=False))
    real, asked = core.get_solver, []

    def first_crippled(kernel, **kw):
        if not asked:
            kw["max_iter"] = 1
        asked.append(kw)
        return real(kernel, **kw)

    monkeypatch.setattr(core, "get_solver", first_crippled)
    res = fit_records(rec, FitOptions(initial=NEAR))
    assert any(n.startswith("time domain: the frequency-domain fit meant as its start did not "
                            "converge (Maximum_Iterations_Exceeded)") for n in res.notes), res.notes
    assert not any("warm-started" in n for n in res.notes)
    assert not any(kw.get("warm") for kw in asked)
    np.testing.assert_array_equal(res.params.as_array(), cold.params.as_array())
