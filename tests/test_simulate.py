"""Simulation against a much finer integration and the independent reference
record; the synthetic generators against their closed-form specifications."""

import json
from pathlib import Path

import _measured as measured
import numpy as np
import pytest
from _reference import THESIS, derivative_mismatch, ode_check, rel_rms, two_port
from scipy import integrate, signal

from qcar_id import model
from qcar_id.params import QuarterCarParams
from qcar_id.records import read_record, read_records
from qcar_id.simulate import (
    RandomSettings,
    SensorSettings,
    apply_sensors,
    random_record,
    road_record,
    sweep_notes,
    sweep_records,
)

P = QuarterCarParams(**THESIS)
REF = Path(__file__).resolve().parent.parent / "datasets" / "reference"

# smooth analytic inputs with exact derivatives
W_TERMS = [(1.2e-3, 1.7, 0.3), (0.6e-3, 4.1, 1.1), (0.25e-3, 11.3, 2.0), (0.05e-3, 23.0, 0.7)]
FD_TERMS = [(40.0, 0.9, 0.2), (15.0, 3.3, 1.4)]


def _sines(terms, t, deriv=0):
    out = np.zeros_like(np.asarray(t, dtype=float))
    for a, f, ph in terms:
        om = 2 * np.pi * f
        out = out + a * om**deriv * np.sin(om * t + ph + deriv * np.pi / 2)
    return out


def _fine_solution(t, with_fd=True):
    """solve_ivp (DOP853, rtol 1e-11) of the hand-written equations of motion,
    from rest; outputs y = C x + D u at the sample times."""
    A, B, C, D = two_port(THESIS)

    def u(tt):
        fd = _sines(FD_TERMS, tt) if with_fd else 0.0 * tt
        return np.array([_sines(W_TERMS, tt), _sines(W_TERMS, tt, 1), fd, 0.0 * tt])

    sol = integrate.solve_ivp(lambda tt, x: A @ x + B @ u(tt), (t[0], t[-1]), np.zeros(4),
                              method="DOP853", t_eval=t, rtol=1e-11, atol=1e-14)
    assert sol.success
    U = u(t)
    return (C @ sol.y + D @ U).T, U


@pytest.fixture(scope="module")
def fine():
    fs = 1000.0
    t = np.arange(int(2.0 * fs)) / fs
    Y, U = _fine_solution(t)
    return fs, t, Y, U


@pytest.mark.parametrize("method,tol", [("hermite", 1e-5), ("foh", 1.5e-2), ("tustin", 1.5e-2),
                                        ("zoh", 0.3)])
def test_simulate_against_fine_integration(fine, method, tol):
    fs, t, Y, U = fine
    got = model.simulate(P, fs=fs, w=U[0], w_dot=U[1], F_d=U[2], method=method)
    for i, name in enumerate(model.OUTPUTS):
        err = rel_rms(got[name], Y[:, i])
        assert err < tol, (method, name, err)


def test_hermite_is_fourth_order(fine):
    # halving dt divides the error by about 16 (cubic Hermite interpolation of w)
    errs = []
    for fs in (100.0, 200.0):
        t = np.arange(int(2.0 * fs)) / fs
        Y, U = _fine_solution(t, with_fd=False)
        got = model.simulate(P, fs=fs, w=U[0], w_dot=U[1], method="hermite")
        errs.append(rel_rms(got["a_u"], Y[:, 1]))
    assert 10 < errs[0] / errs[1] < 24, errs


def test_simulate_starts_at_rest_when_inputs_do_not():
    # w(0) != 0: the car is at rest, so x_s(0) = x_u(0) = 0 and F_t(0) = k_u w(0) + b_u w'(0)
    fs = 1000.0
    t = np.arange(200) / fs
    w = 1e-3 * np.cos(2 * np.pi * 3 * t)
    wd = -1e-3 * 2 * np.pi * 3 * np.sin(2 * np.pi * 3 * t)
    for method in ("hermite", "tustin", "zoh", "foh"):
        y = model.simulate(P, fs=fs, w=w, w_dot=wd, method=method)
        assert abs(y["x_s"][0]) < 1e-15 and abs(y["x_u"][0]) < 1e-15, method
        assert y["F_t"][0] == pytest.approx(THESIS["k_u"] * w[0] + THESIS["b_u"] * wd[0]), method


@pytest.fixture(scope="module")
def ref_clean():
    return read_record(REF / "thesis_random_clean.h5")


def test_hermite_reproduces_independent_reference_record(ref_clean):
    r = ref_clean
    truth = json.loads((REF / "thesis_random_clean.truth.json").read_text())
    p = QuarterCarParams(**truth["true_params"])
    y = model.simulate(p, fs=r.sample_rate_hz, w=r["w"], w_dot=r["w_dot"], F_d=r["F_d"],
                       method="hermite")
    for ch in ("a_s", "a_u", "F_t"):  # measured 7.5e-6, 2.5e-5, 6.0e-6
        assert measured.in_band("hermite_reproduces_reference", rel_rms(y[ch], r[ch])), ch
    # a 1 kHz Tustin model is within 0.1 % / 0.25 % (reference README, docs/measured.toml;
    # measured 0.096 % / 0.240 %): the model error is visible, and it is the size stated
    y = model.simulate(p, fs=r.sample_rate_hz, w=r["w"], w_dot=r["w_dot"], method="tustin")
    e_s, e_u = rel_rms(y["a_s"], r["a_s"]), rel_rms(y["a_u"], r["a_u"])
    assert measured.in_band("tustin_model_error_a_s", e_s, 100), e_s
    assert measured.in_band("tustin_model_error_a_u", e_u, 100), e_u


def test_reference_w_dot_is_the_derivative_of_w(ref_clean):
    # independent check of the record and of excitation.derivative (spline slope)
    from qcar_id.excitation import derivative

    r = ref_clean
    assert derivative_mismatch(r["w"], r["w_dot"], r.sample_rate_hz, 50.0) < 1e-3
    # w's spectrum falls only as f^-3 above 15 Hz: a spline slope is good to ~1 %
    assert rel_rms(derivative(r["w"], fs=r.sample_rate_hz)[10:-10], r["w_dot"][10:-10]) < 2e-2


# --- synthetic generators -------------------------------------------------------

def test_random_record_rms_settings_and_reproducibility():
    s = RandomSettings(duration_s=20.0, fs=500.0, w_rms=1.5e-3, fd_rms=30.0, seed=4)
    a = random_record(P, s)
    b = random_record(P, s)
    c = random_record(P, RandomSettings(duration_s=20.0, fs=500.0, w_rms=1.5e-3, fd_rms=30.0,
                                        seed=5))
    for ch in a.channels:
        np.testing.assert_array_equal(a[ch], b[ch])
    assert not np.allclose(a["w"], c["w"])
    # RMS of a 20 s band-limited record: statistical, within 25 %
    assert np.sqrt(np.mean(a["w"] ** 2)) == pytest.approx(1.5e-3, rel=0.25)
    assert np.sqrt(np.mean(a["F_d"] ** 2)) == pytest.approx(30.0, rel=0.35)
    assert np.all(a["F_c"] == 0)


def test_random_record_follows_the_equations_of_motion():
    rec = random_record(P, RandomSettings(duration_s=2.0, fs=1000.0, fd_rms=50.0, seed=2))
    err = ode_check(rec, P)
    assert max(err.values()) < 1e-4, err
    # with a wrong car the same check fails (it can fail)
    err = ode_check(rec, P.replace(k_s=P.k_s * 1.05))
    assert max(err.values()) > 1e-2, err
    # w_dot is the derivative of w
    assert derivative_mismatch(rec["w"], rec["w_dot"], rec.sample_rate_hz, 50.0) < 1e-3
    # and a w_dot that is not (a 1 ms delay) fails the same check
    assert derivative_mismatch(rec["w"][1:], rec["w_dot"][:-1], rec.sample_rate_hz, 50.0) > 1e-2


def test_sensor_effects_against_references():
    rng = np.random.default_rng(0)
    fs = 1000.0
    n = 200_000
    t = np.arange(n) / fs
    clean = {"a_s": np.sin(2 * np.pi * 3 * t), "a_u": 2 * np.sin(2 * np.pi * 17 * t + 1),
             "w": 1e-3 * np.sin(t), "w_dot": 1e-3 * np.cos(t), "F_t": 100 + 50 * np.sin(2 * t),
             "F_d": np.zeros(n), "F_c": np.zeros(n)}
    # noise: standard deviation = fraction of the clean channel RMS
    out, _ = apply_sensors(clean, SensorSettings(noise=0.05), fs=fs, rng=rng)
    for ch in ("a_s", "a_u"):
        rms = np.sqrt(np.mean(clean[ch] ** 2))
        assert np.std(out[ch] - clean[ch]) == pytest.approx(0.05 * rms, rel=0.02)
    np.testing.assert_array_equal(out["w"], clean["w"])
    # bias
    out, _ = apply_sensors(clean, SensorSettings(bias_a_s=0.05, bias_a_u=-0.02), fs=fs, rng=rng)
    np.testing.assert_allclose(out["a_s"] - clean["a_s"], 0.05, atol=1e-15)
    np.testing.assert_allclose(out["a_u"] - clean["a_u"], -0.02, atol=1e-15)
    # AC coupling: first-order Butterworth high-pass (scipy) on F_t, the DC part removed
    out, chattrs = apply_sensors(clean, SensorSettings(ft_ac_hz=0.1), fs=fs, rng=rng)
    b, a = signal.butter(1, 0.1, btype="highpass", fs=fs)
    np.testing.assert_allclose(out["F_t"], signal.lfilter(b, a, clean["F_t"]), rtol=1e-9, atol=1e-9)
    assert chattrs["F_t"]["ac_coupling_hz"] == 0.1
    assert abs(np.mean(out["F_t"][n // 2:])) < 1.0
    # bilinear high-pass written out: H(z) = K (1 - z^-1) / (1 - p z^-1), K = (1 + p) / 2
    k = np.tan(np.pi * 0.1 / fs)
    pole = (1 - k) / (1 + k)
    np.testing.assert_allclose(b, (1 + pole) / 2 * np.array([1, -1]), rtol=1e-12)
    np.testing.assert_allclose(a, [1, -pole], rtol=1e-12)
    # quantisation: multiples of 2 FS / 2^bits, within half a step of the input
    fsc = 5 * 9.80665
    out, _ = apply_sensors(clean, SensorSettings(adc_bits=12, adc_full_scale=fsc), fs=fs, rng=rng)
    q = 2 * fsc / 2**12
    for ch in ("a_s", "a_u"):
        np.testing.assert_allclose(out[ch] / q, np.round(out[ch] / q), atol=1e-9)
        assert np.max(np.abs(out[ch] - clean[ch])) <= q / 2 + 1e-12
        assert len(np.unique(out[ch])) > 10


def test_sensor_noise_does_not_change_the_excitation():
    s = RandomSettings(duration_s=2.0, fs=500.0, seed=8)
    a = random_record(P, s)
    b = random_record(P, s, SensorSettings(noise=0.02))
    np.testing.assert_array_equal(a["w"], b["w"])
    assert not np.array_equal(a["a_s"], b["a_s"])


def test_iso8608_road_psd_and_class_ratio():
    fs, v = 1000.0, 20.0
    gd0 = {"B": 64e-6, "D": 1024e-6}  # ISO 8608 G_d(n0 = 0.1 /m), m^3
    psd, recs = {}, {}
    for cls in ("B", "D"):
        rec = recs[cls] = road_record(P, road_class=cls, speed_m_s=v, duration_s=60.0, fs=fs,
                                      oversample=2, seed=3)
        f, pw = signal.welch(rec["w"], fs=fs, nperseg=8192)
        band = (f > 1.0) & (f < 20.0)
        expected = gd0[cls] * 0.1**2 * v / f[band] ** 2
        ratio = pw[band] / expected
        # mid band: the spectrum follows the 1/f^2 law within a factor
        assert 0.6 < np.median(ratio) < 1.6, (cls, np.median(ratio))
        assert np.all((ratio > 0.25) & (ratio < 4.0)), cls
        psd[cls] = pw[band]
        # (at fs = 1 kHz: the road's w_dot has little power to alias above 500 Hz)
        assert derivative_mismatch(rec["w"], rec["w_dot"], fs, 20.0) < 1e-3
    # each class step is x4 in PSD: D over B is 16.  The same seed draws the same noise and
    # the car is linear, so class D is class B scaled by sqrt(16) = 4, sample for sample
    scale = np.sqrt(gd0["D"] / gd0["B"])
    assert scale == 4.0
    for ch in ("w", "w_dot", "a_s", "a_u", "F_t"):
        np.testing.assert_allclose(recs["D"][ch], scale * recs["B"][ch], rtol=1e-12, atol=0,
                                   err_msg=ch)
    np.testing.assert_allclose(psd["D"] / psd["B"], 16.0, rtol=1e-12)


def test_sweep_whole_cycles_amplitude_and_exact_w_dot():
    recs = sweep_records(P, freqs_hz=[3.0, 7.0, 19.0], fs=1000.0, settle_s=1.0, dwell_s=2.0)
    assert [r.name for r in recs] == ["dwell_03Hz", "dwell_07Hz", "dwell_19Hz"]
    for r in recs:
        f = r.frequency_hz
        cycles = r.n * f / r.sample_rate_hz
        assert cycles == pytest.approx(round(cycles), abs=1e-9) and cycles >= 2 * f - 1e-9
        t = r.t
        # w = A sin(2 pi f t + phase) with A = 2 mm: least squares on sin/cos
        X = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)])
        coef, *_ = np.linalg.lstsq(X, r["w"], rcond=None)
        assert np.hypot(*coef) == pytest.approx(2e-3, rel=1e-9)
        np.testing.assert_allclose(r["w"], X @ coef, atol=1e-12)
        # w_dot exact: derivative of the same sine
        Xd = 2 * np.pi * f * np.column_stack([np.cos(2 * np.pi * f * t), -np.sin(2 * np.pi * f * t)])
        np.testing.assert_allclose(r["w_dot"], Xd @ coef, atol=1e-12)
        # steady state: a_s amplitude matches the closed-form frequency response
        H = model.frequency_response(P, [f], "a_s", "w")[0]
        ca, *_ = np.linalg.lstsq(X, r["a_s"], rcond=None)
        assert np.hypot(*ca) == pytest.approx(2e-3 * abs(H), rel=1e-3)


def test_shipped_datasets_follow_their_recorded_parameters():
    here = Path(__file__).resolve().parent.parent / "datasets"
    rec = read_record(here / "clean_random.h5")
    p = QuarterCarParams(**json.loads(rec.attrs["params"]))
    err = ode_check(rec, p, t_end=3.0)
    assert max(err.values()) < 1e-4, err
    sweep = read_records(here / "sweep.h5")
    assert [r.frequency_hz for r in sweep] == [float(f) for f in range(3, 20)]


def test_shipped_rig_record_has_the_documented_sensor_effects():
    # datasets/README.md: 1 % noise on a_s/a_u, bias +0.05/-0.05 m/s^2, 16-bit ADC over
    # +-5 g, F_t AC-coupled at 0.1 Hz (first-order high-pass)
    rec = read_record(Path(__file__).resolve().parent.parent / "datasets" / "rig_random.h5")
    p = QuarterCarParams(**json.loads(rec.attrs["params"]))
    fs = rec.sample_rate_hz
    y = model.simulate(p, fs=fs, w=rec["w"], w_dot=rec["w_dot"], F_d=rec["F_d"])
    b, a = signal.butter(1, 0.1, btype="highpass", fs=fs)
    assert rec.ft_ac_coupling_hz == 0.1
    assert rel_rms(rec["F_t"], signal.lfilter(b, a, y["F_t"])) < 1e-4
    q = 2 * 5 * 9.80665 / 2**16
    for ch, bias in (("a_s", 0.05), ("a_u", -0.05)):
        e = rec[ch] - y[ch]
        assert np.mean(e) == pytest.approx(bias, abs=2e-3)
        assert np.std(e) == pytest.approx(0.01 * np.sqrt(np.mean(y[ch] ** 2)), rel=0.03)
        np.testing.assert_allclose(rec[ch] / q, np.round(rec[ch] / q), atol=1e-6)
    assert np.sqrt(np.mean(rec["F_d"] ** 2)) == pytest.approx(50.0, rel=0.3)


@pytest.mark.parametrize("f,cycles,whole", [(6.5, 13, True), (7.5, 15, True), (2.4, 6, True),
                                            (19.0, 38, True), (3.3, 7, False)])
def test_sweep_fractional_frequencies_keep_whole_cycles(f, cycles, whole):
    # counted by hand: at 1 kHz a cycle of 6.5 Hz is 2000/13 samples, of 2.4 Hz 1250/3
    # samples (4.8 cycles needed for 2 s: 5 is not whole, 6 is), of 3.3 Hz 10000/33
    # samples (33 cycles, more than twice the 7 needed: kept at 7, rounded to 2121 samples,
    # which hold 6.9993 cycles: the attribute says so instead of claiming 7, review 3)
    (r,) = sweep_records(P, freqs_hz=[f], fs=1000.0, settle_s=0.5, dwell_s=2.0)
    assert r.n == round(cycles * 1000.0 / f)
    if whole:
        assert r.attrs["cycles"] == cycles
        assert r.n * f / r.sample_rate_hz == pytest.approx(cycles, abs=1e-9)
        assert sweep_notes([r]) == []
    else:
        assert r.attrs["cycles"] == pytest.approx(r.n * f / r.sample_rate_hz, abs=1e-12)
        assert abs(r.attrs["cycles"] - cycles) > 1e-4  # not whole, and not claimed whole
        (note,) = sweep_notes([r])
        assert f"{r.n} samples" in note and "33 cycles" in note


def test_closed_form_frf_matches_independent_reference_sweep():
    # Fourier coefficients at the dwell frequency of the reference dwells (whole cycles,
    # steady state after 2 s settling) against the closed-form frequency response
    truth = json.loads((REF / "thesis_sweep_clean.truth.json").read_text())
    p = QuarterCarParams(**truth["true_params"])
    recs = read_records(REF / "thesis_sweep_clean.h5")
    assert len(recs) == 17
    for r in recs:
        f = r.frequency_hz
        ph = np.exp(-2j * np.pi * f * r.t)
        cw = np.mean(r["w"] * ph)
        assert abs(2 * cw) == pytest.approx(2e-3, rel=1e-6)  # +-2 mm
        for ch in ("a_s", "a_u", "F_t"):
            H = np.mean(r[ch] * ph) / cw
            want = model.frequency_response(p, [f], ch, "w")[0]
            assert abs(H / want - 1) < 1e-6, (f, ch)


def test_integer_frequencies_at_1khz_with_a_dwell_of_a_second_are_whole():
    # README: a cycle of f Hz is 1000/f samples, whole every f/gcd(f, 1000) <= f cycles,
    # and a dwell of d >= 1 s needs ceil(d f) >= f cycles: a whole count lies in [c, 2c].
    # Counted here with exact integers, independent of the generator's float search.
    from math import ceil, gcd

    from qcar_id.excitation import _whole_cycles, whole_cycle_count

    for f in range(1, 500):
        q = f // gcd(f, 1000)
        assert whole_cycle_count(f, fs=1000.0) == q
        for d in (1.0, 1.5, 3.0):
            c = ceil(d * f - 1e-9)
            k, whole = _whole_cycles(d * f, f, 1000.0)
            assert whole and k == q * ceil(c / q) and c <= k <= 2 * c
    # and a short dwell need not be: 0.2 s of 3 Hz needs 1 cycle, whole only every 3
    assert _whole_cycles(0.2 * 3, 3.0, 1000.0) == (1, False)
