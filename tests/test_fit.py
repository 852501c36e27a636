"""qcar-id fit: accuracy against independent references, solver behaviour, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import _measured as measured
import casadi as ca
import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.fit import FitOptions, fit_records, fit_report, parse_bound, resolve_bounds
from qcar_id.fit.symbolic import discretize_sx
from qcar_id.model import discretize
from qcar_id.params import PARAM_NAMES, QuarterCarParams, load_params
from qcar_id.records import read_record, write_records
from qcar_id.simulate import RandomSettings, SensorSettings, random_record

ROOT = Path(__file__).resolve().parents[1]
REF = ROOT / "datasets" / "reference" / "thesis_random_clean.h5"
TRUTH = QuarterCarParams.from_mapping(json.loads(
    (ROOT / "datasets" / "reference" / "thesis_random_clean.truth.json").read_text())["true_params"])
# 10 % off in alternating directions, inside the default bounds around itself
OFF = np.array([1.1, 0.9, 1.1, 0.9, 1.1, 0.9, 1.1])


def _start(p):
    return QuarterCarParams.from_array(p.as_array() * OFF)


def _ratio_err(p, truth):
    t = truth.ratios()
    return max(abs(v / t[k] - 1) for k, v in p.ratios().items())


def _check_whiteness(r, rec):
    """The reported residual whiteness against numpy: autocorrelation of the mean-removed
    residual at lags 1..25 and the 99 % band +-z_0.995 / sqrt(N) (z from scipy.stats)."""
    from scipy.stats import norm

    n_outside = []
    for wq in r.whiteness:
        e = rec[wq["channel"]] - r.outputs[0][wq["channel"]]
        e = e - e.mean()
        rho = np.array([np.dot(e[:-k], e[k:]) for k in range(1, 26)]) / np.dot(e, e)
        band = norm.ppf(0.995) / np.sqrt(e.size)  # 2.576 / sqrt(N)
        assert wq["lags"] == 25 and wq["band"] == pytest.approx(band, rel=1e-9)
        assert wq["max_abs"] == pytest.approx(np.abs(rho).max(), rel=1e-9)
        assert wq["n_outside"] == int(np.sum(np.abs(rho) > band))
        n_outside.append(wq["n_outside"])
    return n_outside


@pytest.fixture(scope="module")
def ref15():
    return read_record(REF).slice(0, 15000)


def test_symbolic_discretisation_matches_scipy_and_model():
    th = ca.SX.sym("th", 7)
    p = TRUTH
    for hold in ("hermite", "tustin"):
        f = ca.Function("f", [th], list(discretize_sx(th, 1e-3, hold, ["a_s", "a_u", "F_t"])))
        Ad, B0, B1, C, D = (np.array(x) for x in f(p.as_array()))
        dm = discretize(p, fs=1000.0, method=hold)  # scipy cont2discrete / expm references
        assert np.allclose(Ad, dm.Ad, rtol=0, atol=1e-12)
        Bd = Ad @ B1 + B0 if hold == "hermite" else B0
        Dd = D + C @ B1 if hold == "hermite" else D
        assert np.abs(Bd - dm.Bd).max() < 1e-12 * np.abs(dm.Bd).max()
        assert np.abs(Dd - dm.Dd[[0, 1, 7]]).max() < 1e-12 * np.abs(dm.Dd).max()


def test_bound_grammar():
    assert parse_bound("10%", 100.0, "k_s") == pytest.approx((90.0, 110.0))
    assert parse_bound("0.1x:10x", 100.0, "k_s") == pytest.approx((10.0, 1000.0))
    assert parse_bound("50:200", 100.0, "k_s") == (50.0, 200.0)
    b = resolve_bounds(FitOptions(), load_params("thesis-initial"))
    assert b["m_s"] == pytest.approx((246 * 0.98, 246 * 1.02))
    assert b["k_u"] == pytest.approx((385000 * 0.8, 385000 * 1.2))
    from qcar_id.errors import UsageError

    with pytest.raises(UsageError):
        parse_bound("200:300", 100.0, "k_s")  # initial outside


def test_time_hermite_and_tustin_on_independent_reference(ref15):
    p0 = _start(TRUTH)
    r = fit_records([ref15], FitOptions(initial=p0))
    assert r.success and r.solver["iterations"] < 30
    assert _ratio_err(r.params, TRUTH) < 3e-5  # measured 7.8e-6 (issue: 0.05 %)
    assert r.quality[0]["db"] < -95  # measured -102.3 dB
    assert not r.scale_identified and r.std_errors["m_s"] is None
    rt = fit_records([ref15], FitOptions(initial=p0, hold="tustin"))
    assert rt.success
    err_t = _ratio_err(rt.params, TRUTH)
    assert 1e-4 < err_t < 0.015  # Tustin's model error: visible, within 1.5 %
    assert "m_s" in fit_report(r) and "converged" in fit_report(r)
    # noise-free record: the residual is model error, strongly correlated, so the check must
    # flag it (measured: 24, 24 of 25 lags outside for Hermite, 24, 23 for Tustin; lag-1
    # autocorrelation 0.86-0.93 against a band of 0.021)
    for fit in (r, rt):
        outside = _check_whiteness(fit, ref15)
        assert min(outside) >= 20, outside
        assert not any(w["white"] for w in fit.whiteness)
        assert "(white)" not in fit_report(fit)


def test_frequency_domain_on_independent_reference_and_agrees_with_time(ref15):
    rec = read_record(REF).slice(0, 20000)
    rf = fit_records([rec], FitOptions(initial=_start(TRUTH), domain="frequency"))
    assert rf.success
    assert _ratio_err(rf.params, TRUTH) < 2e-4  # measured 5.9e-5 (issue: 0.05 %)
    rt = fit_records([rec], FitOptions(initial=_start(TRUTH)))
    assert _ratio_err(rf.params, rt.params) < 2e-4  # the two domains agree
    df = rf.to_pandas()
    assert list(df.index) == ["m_s", "m_u", "k_s", "k_u", "b_s", "b_u", "b_sf"]
    assert df.loc["k_s", "fitted"] == pytest.approx(rf.params.k_s)


def test_wide_bounds_from_thesis_initial_reach_table_4_2_on_the_rig_reference():
    """docs/measured.toml: with --wide the fit from thesis-initial reaches Table 4-2 on the
    rig-like reference record (known F_d, 1 % noise, bias, 16-bit ADC) within 0.32 %."""
    ref = ROOT / "datasets" / "reference"
    truth = json.loads((ref / "thesis_random_rig.truth.json").read_text())["true_params"]
    r = fit_records([read_record(ref / "thesis_random_rig.h5")], FitOptions(wide=True, detrend=True))
    assert r.success and r.scale_identified  # the known F_d fixes the scale
    err = {k: abs(v / truth[k] - 1) for k, v in r.params.to_dict().items()}
    # measured 0.313 % (b_u), the others 0.23-0.27 %
    assert measured.in_band("fit_wide_rig_reference", max(err.values()), 100), err
    assert not any(r.at_bound.values())


@pytest.mark.slow
def test_force_channel_fixes_the_scale_and_ac_coupling():
    rec = random_record(TRUTH, RandomSettings(duration_s=10, seed=3), SensorSettings(ft_ac_hz=0.1))
    opts = FitOptions(initial=_start(TRUTH), channels=("a_s", "a_u", "F_t"), bounds=(("m_s", "20%"),))
    r = fit_records([rec], opts)
    assert r.success and r.scale_identified
    for k, v in r.params.to_dict().items():
        assert abs(v / getattr(TRUTH, k) - 1) < 1e-3, k  # issue: every absolute parameter within 0.1 %
    assert any("AC-coupled" in n for n in r.notes)


@pytest.mark.slow
def test_noise_accuracy_and_intervals_cover_truth():
    covered = 0
    total = 0
    for seed in (1, 2, 3):
        rec = random_record(TRUTH, RandomSettings(duration_s=20, seed=seed), SensorSettings(noise=0.01))
        # m_s +-2 % around its 1.1x start sets the common scale near 1.078x, which presses b_u
        # (0.9x start, +20 %: 1.08x) to within 4e-5 of its upper bound: since the at-bound flag
        # matches IPOPT's bound push (issue 13) it is flagged there and has no standard error.
        # Bounds of 30 % keep every parameter free, as this coverage check needs.
        wider = tuple((n, "30%") for n in PARAM_NAMES if n != "m_s")
        r = fit_records([rec], FitOptions(initial=_start(TRUTH), bounds=wider))
        assert r.success and not any(r.at_bound.values()), r.at_bound
        assert _ratio_err(r.params, TRUTH) < 5e-3  # issue: 0.5 % with 1 % noise
        rf = fit_records([rec], FitOptions(initial=_start(TRUTH), domain="frequency"))
        assert rf.success and _ratio_err(rf.params, TRUTH) < 5e-3
        t = TRUTH.ratios()
        for k, v in r.params.ratios().items():
            se = r.ratio_std_errors[k]
            total += 1
            covered += abs(v - t[k]) <= 1.96 * se
        assert all(w["white"] for w in r.whiteness)  # noise-dominated residual is white
        assert max(_check_whiteness(r, rec)) <= 1
    assert covered >= 0.8 * total


def test_joint_fit_multistart_and_detrend():
    recs = [random_record(TRUTH, RandomSettings(duration_s=6, seed=s),
                          SensorSettings(bias_a_s=0.05, bias_a_u=-0.03)) for s in (5, 6)]
    r = fit_records(recs, FitOptions(initial=_start(TRUTH), starts=3, seed=1, detrend=True,
                                     bounds=(("m_u", "30%"), ("k_s", "30%"))))
    assert r.success and r.solver["starts"] == 3 and r.solver["starts_at_best"] >= 1
    assert _ratio_err(r.params, TRUTH) < 5e-4
    assert len(r.offsets) == 2
    assert r.offsets[0]["a_s"] == pytest.approx(0.05, abs=1e-4)
    assert r.offsets[1]["a_u"] == pytest.approx(-0.03, abs=1e-4)


def test_thesis_start_cannot_reach_table_4_2_and_failure_is_reported():
    rec = random_record(TRUTH, RandomSettings(duration_s=4, seed=7))
    r = fit_records([rec], FitOptions())  # thesis-initial, thesis bounds
    flagged = [k for k, v in r.at_bound.items() if v]
    assert {"k_s", "b_s", "b_u", "b_sf"} <= set(flagged)
    assert any("bound" in w for w in r.warnings)
    bad = fit_records([rec], FitOptions(max_iter=1))
    assert not bad.success and bad.solver["status"] != "Solve_Succeeded"
    doc = json.loads(bad.to_json())
    assert doc["solver"]["success"] is False


def test_cli_fit_json_out_plot_and_exit_codes(tmp_path):
    rec = random_record(TRUTH, RandomSettings(duration_s=4, seed=8))
    path = tmp_path / "r.h5"
    write_records(path, rec)
    out = tmp_path / "fit.json"
    png = tmp_path / "fit.png"
    runner = CliRunner()
    res = runner.invoke(app, ["fit", str(path), "--initial", "thesis", "--bound", "k_s=10%",
                              "--out", str(out), "--plot", str(png), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    for key in ("parameters", "std_errors"):
        assert key in doc
    assert doc["solver"]["success"] is True and isinstance(doc["solver"]["iterations"], int)
    pf = load_params(out)  # a valid parameter file; accelerations fix the ratios, not the scale
    assert pf.k_s / pf.m_s == pytest.approx(TRUTH.k_s / TRUTH.m_s, rel=1e-4)
    assert png.stat().st_size > 10000
    res = runner.invoke(app, ["fit", str(path), "--bound", "k_s=oops"])
    assert res.exit_code == 2 and "--bound" in res.output
    res = runner.invoke(app, ["fit", str(path), "--channels", "a_s,F_x"])
    assert res.exit_code == 2
    (tmp_path / "bad.h5").write_bytes(b"nope")
    res = runner.invoke(app, ["fit", str(tmp_path / "bad.h5")])
    assert res.exit_code == 3
    fail = tmp_path / "fail.json"
    res = runner.invoke(app, ["fit", str(path), "--out", str(fail), "--max-iter", "1"])
    assert res.exit_code == 4
    assert json.loads(fail.read_text())["solver"]["success"] is False  # written, marked failed
    res = runner.invoke(app, ["fit", str(path), "--initial", "thesis", "--bound", "m_s=20%",
                              "--domain", "frequency", "--band", "0.5:30"])
    assert res.exit_code == 0, res.output
    assert "not identifiable" in res.output  # the scale warning, in words


def test_numpy_helpers_match_scipy_and_the_model():
    from scipy import signal

    from qcar_id.fit.inputs import highpass1
    from qcar_id.model import simulate, state_space
    from qcar_id.model.discrete import free_responses, simulate_discrete
    from qcar_id.model.linear import _hermite_discretize

    b, a = highpass1(0.1, fs=1000.0)
    bs, as_ = signal.butter(1, 0.1, btype="highpass", fs=1000.0)
    assert np.allclose(b, bs, rtol=1e-14) and np.allclose(a, as_, rtol=1e-14)
    rec = read_record(REF).slice(0, 5000)
    A, B, C, D = state_space(TRUTH)
    Ad, G0, G1 = _hermite_discretize(A, B, 1e-3)
    u = np.column_stack([rec["w"], rec["w_dot"], rec["F_d"], rec["F_c"]])
    y = simulate_discrete(Ad, G0, G1, C[[0, 1]], D[[0, 1]], u, np.zeros(4))
    ref = simulate(TRUTH, fs=1000.0, w=rec["w"], w_dot=rec["w_dot"])
    assert np.abs(y[:, 0] - ref["a_s"]).max() < 1e-10 * np.abs(ref["a_s"]).max()
    fr = free_responses(Ad, C[[0, 1]], 60)
    assert np.allclose(fr[59, :, 2], C[[0, 1]] @ np.linalg.matrix_power(Ad, 59)[:, 2], rtol=1e-10)


def test_one_solver_serves_records_of_one_structure_and_holds_no_data(monkeypatch):
    """The records reach the cached IPOPT solver as its NLP parameter p, not inside it."""
    from qcar_id.fit import core

    handles = []
    real = core.get_solver

    def recording(kernel, **k):
        h = real(kernel, **k)
        # the time-domain solvers (the frequency-domain warm start's own depend on each
        # record's band); the warm-started one (the only one a warm-started single start
        # asks for) is another solver of the same structure
        if not any(type(kk).__name__ == "FreqKernel" for kk in kernel.kernels):
            handles.append((bool(k.get("warm")), h))
        return h

    monkeypatch.setattr(core, "get_solver", recording)
    other = TRUTH.replace(k_s=TRUTH.k_s * 1.3, b_s=TRUTH.b_s * 0.7, m_u=TRUTH.m_u * 1.2)
    for truth, seed in ((TRUTH, 11), (other, 12), (TRUTH, 13)):
        rec = random_record(truth, RandomSettings(duration_s=4, seed=seed))
        r = fit_records([rec], FitOptions(initial=_start(truth)))
        assert r.success and _ratio_err(r.params, truth) < 5e-4
    assert len(handles) == 3 and len({kind for kind, _ in handles}) == 1
    assert handles[0][1] is handles[1][1] is handles[2][1]  # built once, fed each record's data

    def arrays(obj, depth=0, seen=None):
        seen = set() if seen is None else seen
        if id(obj) in seen or depth > 16:
            return
        seen.add(id(obj))
        if isinstance(obj, np.ndarray):
            yield obj
        elif isinstance(obj, dict):
            for v in obj.values():
                yield from arrays(v, depth + 1, seen)
        elif isinstance(obj, (list, tuple)):
            for v in obj:
                yield from arrays(v, depth + 1, seen)
        elif hasattr(obj, "__dict__"):
            yield from arrays(vars(obj), depth + 1, seen)

    assert max((a.size for a in arrays(handles[0][1])), default=0) < 1000  # a record has 48 000 numbers
