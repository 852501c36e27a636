"""Sine-dwell and random-record FRFs against independent references.

References: python-control evaluating ``qcar_id.model.state_space`` (not the
closed form the product uses), the independent simulator's sweep and random
records in ``datasets/reference/`` with their truth, and closed forms for
noise and distortion shares.
"""

from __future__ import annotations

import json
from pathlib import Path

import _measured as measured
import control
import numpy as np
import pytest

from qcar_id import model
from qcar_id.errors import RecordError
from qcar_id.frf import (
    fit_sine,
    frf_report,
    model_response,
    random_frf,
    sweep_frf,
)
from qcar_id.frf.response import wrap_deg
from qcar_id.params import QuarterCarParams, load_params
from qcar_id.records import Record, read_record, read_records
from qcar_id.simulate import RandomSettings, SensorSettings, random_record, sweep_records

THESIS = QuarterCarParams.preset("thesis")
# a car unlike the thesis's, so nothing passes by coincidence with the default params
OTHER = THESIS.replace(m_s=300.0, k_s=150000.0, b_s=3000.0, b_sf=500.0, m_u=45.0)
ROOT = Path(__file__).resolve().parents[1]
REF = ROOT / "datasets" / "reference"


def _truth(name: str) -> QuarterCarParams:
    with open(f"{REF}/{name}.truth.json") as fh:
        return load_params(json.load(fh)["true_params"])


def _control_response(p: QuarterCarParams, f_hz, output: str, ac_hz: float | None = None):
    """Response to w (w_dot = s w) from python-control on the two-port state space."""
    A, B, C, D = model.state_space(p)
    i = model.OUTPUTS.index(output)
    # input w_dot only, w as the integral of w_dot: an extra state; then H_w = s H_wdot
    Aa = np.zeros((5, 5))
    Aa[:4, :4] = A
    Aa[:4, 4] = B[:, 0]
    Ba = np.zeros((5, 1))
    Ba[:4, 0] = B[:, 1]
    Ba[4, 0] = 1.0
    Ca = np.hstack([C[i : i + 1], D[i : i + 1, 0:1]])
    sys = control.ss(Aa, Ba, Ca, D[i : i + 1, 1:2])
    if ac_hz:
        sys = control.series(sys, control.tf([1.0, 0.0], [1.0, 2 * np.pi * ac_hz]))
    om = 2 * np.pi * np.asarray(f_hz, dtype=float)
    resp = control.frequency_response(sys, om)
    h_wdot = np.asarray(resp.complex).reshape(-1)
    return 1j * om * h_wdot


def _rel(a, b):
    return np.abs(np.asarray(a) / np.asarray(b) - 1)


def _by(result, output):
    pts = [p for p in result.points if p.output == output]
    return (np.array([p.frequency_hz for p in pts]), np.array([p.measured for p in pts]),
            np.array([p.model for p in pts]), pts)


@pytest.fixture(scope="module")
def other_sweep():
    freqs = [3.0, 4.0, 5.5, 7.3, 10.0, 13.0, 16.7, 19.0]
    return freqs, sweep_records(OTHER, freqs_hz=freqs, settle_s=2.5, dwell_s=2.0)


# --- model side ----------------------------------------------------------------------

@pytest.mark.parametrize("p", [THESIS, OTHER], ids=["thesis", "other"])
@pytest.mark.parametrize("output", ["a_s", "a_u", "F_t"])
def test_model_response_equals_python_control(p, output):
    f = np.logspace(-1, 2, 60)
    ref = _control_response(p, f, output)
    assert np.max(_rel(model_response(p, f, output), ref)) < 1e-9
    # the AC-coupled F_t: same first-order high-pass in series, built by python-control
    if output == "F_t":
        got = model_response(p, f, "F_t", ft_ac_coupling_hz=0.1)
        # python-control 0.10.2 with numpy 2.4 evaluates this series connection to 4e-9 at
        # 0.1 Hz (its own rounding: exact rational arithmetic below puts ours at 4e-16)
        assert np.max(_rel(got, _control_response(p, f, "F_t", ac_hz=0.1))) < 1e-8
        assert np.max(_rel(got, _exact_ft_ac(p, f, 0.1))) < 1e-12
        # and it matters: 1.9 degrees at 3 Hz
        h0, h1 = model_response(p, [3.0], "F_t"), model_response(p, [3.0], "F_t",
                                                                  ft_ac_coupling_hz=0.1)
        assert np.degrees(np.angle(h1 / h0))[0] == pytest.approx(np.degrees(np.arctan(0.1 / 3)),
                                                                 rel=1e-9)


def test_wrap_deg_half_open_interval():
    x = np.array([-180.0, 180.0, 540.0, -540.0, 0.0, 179.5, -179.5, 360.0, 190.0])
    np.testing.assert_allclose(wrap_deg(x), [180, 180, 180, 180, 0, 179.5, -179.5, 0, -170])


# --- sine dwells ---------------------------------------------------------------------

def test_noise_free_sweep_equals_python_control(other_sweep):
    freqs, recs = other_sweep
    res = sweep_frf(recs, OTHER)
    assert [d.frequency_hz for d in res.dwells] == freqs
    for o in ("a_s", "a_u", "F_t"):
        f, meas, mod, _ = _by(res, o)
        ref = _control_response(OTHER, f, o)
        assert np.max(np.abs(np.abs(meas) / np.abs(ref) - 1)) < 1e-3, o
        assert np.max(np.abs(wrap_deg(np.degrees(np.angle(meas / ref))))) < 0.1, o
        assert np.max(_rel(mod, ref)) < 1e-9
    # w_dot channel is the derivative: j 2 pi f
    f, meas, _, _ = _by(res, "w_dot")
    np.testing.assert_allclose(meas, 2j * np.pi * f, rtol=1e-6)
    assert max(d.quality for d in res.dwells) < 1e-6


def test_reference_sweep_against_true_model():
    """The independent simulator's dwells against the model with the true parameters."""
    res = sweep_frf(read_records(f"{REF}/thesis_sweep_clean.h5"), _truth("thesis_sweep_clean"))
    assert len(res.dwells) == 17 and {d.frequency_source for d in res.dwells} == {"attribute"}
    for o in ("a_s", "a_u", "F_t"):
        f, meas, _, _ = _by(res, o)
        ref = _control_response(_truth("thesis_sweep_clean"), f, o)
        # measured 4.0e-11 (a_s), 1.9e-11 (a_u), 3.4e-11 (F_t); README: 3e-10 dB, 2e-9 deg
        assert np.max(_rel(meas, ref)) < 2e-10, o
    # wrong parameters are visible: the thesis-initial set misses by far more than 0.1 %
    bad = sweep_frf(read_records(f"{REF}/thesis_sweep_clean.h5"), "thesis-initial")
    assert max(s["max_abs_magnitude_db"] for s in bad.summary().values() if s["points"]) > 1.0


def test_phase_relative_to_F_t_as_fig_5_11(other_sweep):
    _, recs = other_sweep
    res = sweep_frf(recs, OTHER)
    for o in ("a_s", "a_u"):
        f, _, _, pts = _by(res, o)
        ref = _control_response(OTHER, f, o) / _control_response(OTHER, f, "F_t")
        got = np.array([p.measured_ref_F_t for p in pts])
        assert np.max(np.abs(wrap_deg(np.degrees(np.angle(got / ref))))) < 0.1


@pytest.mark.parametrize("ac_hz", [0.1, 1.0])
def test_ac_coupled_F_t_needs_the_high_pass_in_the_model(ac_hz):
    # the load-cell high-pass starts from rest inside the record: its transient is fitted
    recs = sweep_records(OTHER, freqs_hz=[3.0, 6.0, 12.0], settle_s=2.5, dwell_s=3.0,
                         sensors=SensorSettings(ft_ac_hz=ac_hz))
    res = sweep_frf(recs, OTHER)
    assert res.ft_ac_coupling_hz == ac_hz
    f, meas, mod, _ = _by(res, "F_t")
    ref = _control_response(OTHER, f, "F_t", ac_hz=ac_hz)
    assert np.max(_rel(meas, ref)) < 1e-3 and np.max(_rel(mod, ref)) < 1e-9
    # against the DC-coupled model the 3 Hz phase would be off by atan(f_c / 3 Hz)
    dc = _control_response(OTHER, f[:1], "F_t")
    assert abs(np.degrees(np.angle(meas[0] / dc[0]))) > 0.8 * np.degrees(np.arctan(ac_hz / 3))


def test_two_percent_noise_within_one_percent_and_quality_rises():
    freqs = [3.0, 5.0, 8.0, 12.0, 19.0]
    quality = []
    for noise in (0.0, 0.02, 0.05):
        recs = sweep_records(OTHER, freqs_hz=freqs, settle_s=2.5, dwell_s=3.0, seed=7,
                             sensors=SensorSettings(noise=noise))
        res = sweep_frf(recs, OTHER)
        quality.append([d.channels["a_s"].outside_share for d in res.dwells])
        if noise == 0.02:
            for o in ("a_s", "a_u", "F_t"):
                f, meas, _, _ = _by(res, o)
                ref = _control_response(OTHER, f, o)
                assert np.max(np.abs(np.abs(meas / ref) - 1)) < 0.01, o
                assert np.max(np.abs(np.degrees(np.angle(meas / ref)))) < 1.0, o
            # white noise of 2 % of RMS: share n^2 / (1 + n^2) of the power (closed form)
            share = np.array(quality[-1])
            np.testing.assert_allclose(share, 0.02**2 / (1 + 0.02**2), rtol=0.15)
    q = np.array(quality)
    assert np.all(q[0] < 1e-9) and np.all(q[1] > 100 * q[0]) and np.all(q[2] > 4 * q[1])


def test_harmonic_distortion_is_seen_and_kept_out_of_the_fundamental():
    (rec,) = sweep_records(OTHER, freqs_hz=[6.0], settle_s=2.5, dwell_s=2.0)
    a = rec["a_s"]
    amp = np.sqrt(2 * np.mean(a**2))
    ph = np.angle(np.fft.rfft(a)[12])  # 12 periods in 2 s: bin 12 is the fundamental
    distorted = a + 0.3 * amp * np.cos(2 * (2 * np.pi * 6.0 * rec.t) + ph) + 0.4
    chans = dict(rec.channels, a_s=distorted)
    rec2 = Record(chans, rec.sample_rate_hz, rec.name, None, dict(rec.attrs))
    res = sweep_frf([rec2], OTHER)
    fit = res.dwells[0].channels["a_s"]
    assert fit.harmonic_share == pytest.approx(0.09 / 1.09, rel=1e-4)
    assert fit.outside_share == pytest.approx(0.09 / 1.09, rel=1e-4)
    assert fit.offset == pytest.approx(0.4, rel=1e-4)
    _, meas, _, _ = _by(res, "a_s")
    assert _rel(meas, _control_response(OTHER, [6.0], "a_s"))[0] < 1e-5
    assert any("outside the fundamental" in w for w in res.warnings)


def test_frequency_estimated_when_attribute_missing():
    (rec,) = sweep_records(OTHER, freqs_hz=[7.3], settle_s=2.5, dwell_s=2.0)
    bare = Record(dict(rec.channels), rec.sample_rate_hz, "dwell_x")
    res = sweep_frf(bare, OTHER)
    d = res.dwells[0]
    assert d.frequency_source == "estimated"
    assert d.frequency_hz == pytest.approx(7.3, rel=1e-6)
    _, meas, _, _ = _by(res, "a_u")
    assert _rel(meas, _control_response(OTHER, [7.3], "a_u"))[0] < 1e-3
    assert "estimated" in frf_report(res)


def test_fit_sine_closed_form():
    fs, f = 1000.0, 7.3
    t = np.arange(2740) / fs  # 20 periods, a non-integer number of samples per period
    x = 1.5 * np.cos(2 * np.pi * f * t + 0.7) + 0.2 + 0.05 * t
    fit = fit_sine(x, fs=fs, frequency_hz=f)
    assert fit.phasor == pytest.approx(1.5 * np.exp(0.7j), rel=1e-9)
    assert fit.outside_share < 1e-20


def test_too_few_periods_or_no_w_is_an_input_error():
    (rec,) = sweep_records(THESIS, freqs_hz=[3.0], settle_s=0.5, dwell_s=3.0)
    with pytest.raises(RecordError, match="whole period"):
        sweep_frf(rec.slice(0, 600))  # 1.8 periods of 3 Hz
    with pytest.raises(RecordError, match="whole period"):
        sweep_frf(rec, settle_s=2.5)
    no_w = Record({k: v for k, v in rec.channels.items() if k != "w"}, rec.sample_rate_hz)
    with pytest.raises(RecordError, match="needs channel"):
        sweep_frf(no_w)


def test_json_document_and_pandas(other_sweep):
    _, recs = other_sweep
    res = sweep_frf(recs, OTHER)
    doc = json.loads(res.to_json())
    assert doc["kind"] == "sweep" and len(doc["points"]) == 4 * len(recs)
    for p in doc["points"]:
        assert set(p) >= {"frequency_hz", "output", "measured", "model"}
        for side in ("measured", "model"):
            assert p[side]["magnitude"] > 0 and -180 < p[side]["phase_deg"] <= 180
        assert 0 <= p["quality"] < 1
    assert all("quality" in d and "channels" in d for d in doc["dwells"])
    df = res.to_pandas()
    assert len(df) == len(res.points)
    assert set(df["output"]) == {"a_s", "a_u", "F_t", "w_dot"}
    # the JSON magnitude is the SI response per metre: a_s/w at 3 Hz from python-control
    p0 = next(p for p in doc["points"] if p["output"] == "a_s" and p["frequency_hz"] == 3.0)
    assert p0["measured"]["magnitude"] == pytest.approx(
        abs(_control_response(OTHER, [3.0], "a_s")[0]), rel=1e-3)


# --- random records ------------------------------------------------------------------

def test_h1_long_random_record_within_two_percent():
    """600 s of the thesis car (116 averages of 10 s): H1 within 2 % where coherence > 0.95.

    The thesis car, not OTHER: with OTHER's lighter sprung mode (zeta 0.19) the
    Hann window's smoothing bias at 10 s segments reaches 2 % at the resonance
    (README, "frf": limits), with coherence still 0.99.
    """
    rec = random_record(THESIS, RandomSettings(duration_s=600, fs=200.0, oversample=2, seed=3))
    res = random_frf(rec, THESIS, nperseg=2048, band_hz=(1.0, 25.0))
    for o in ("a_s", "a_u", "F_t"):
        f, h1, _, pts = _by(res, o)
        coh = np.array([p.coherence for p in pts])
        good = coh > 0.95
        assert good.mean() > 0.8, o  # the check covers most of the band
        ref = _control_response(THESIS, f[good], o)
        assert np.max(_rel(h1[good], ref)) < 0.02, o


def _bendat_piersol_random_error(coherence, n_samples: int, nperseg: int):
    """Normalised random error of |H1|, sqrt(1 - g^2) / (|g| sqrt(2 n_d)) (Bendat & Piersol),
    computed here from the coherence alone: n_d is the number of Welch segments (Hann,
    50 % overlap) divided by Welch's variance inflation 1 + 2 rho^2 for overlapped
    segments, with rho = 1/6 the closed-form overlap correlation of a Hann window at
    half overlap (sum of w(n) w(n + N/2) over sum of w(n)^2; Harris 1978: 16.7 %)."""
    step = nperseg // 2
    segments = 1 + (n_samples - nperseg) // step
    n_d = segments / (1 + 2 * (1 / 6) ** 2)
    g2 = np.asarray(coherence, dtype=float)
    return np.sqrt(1 - g2) / (np.sqrt(g2) * np.sqrt(2 * n_d))


# docs/measured.toml: "within 5 % of the true model (median 0.2 %, every point within 0.01 +
# 4 random_error); on rig_random.h5 ... within 8 % (median 0.3 %)".  Measured: worst 4.80 %
# / 7.97 %, median over the three outputs 0.16 % / 0.15 % (per output: clean a_s 0.16 %,
# a_u 0.31 %, F_t 0.08 %; rig 0.15 %, 0.28 %, 0.07 %), worst err / (0.01 + 4 eps) 0.56 / 0.67.
H1_CLAIMS = {"reference/thesis_random_clean": ("frf_random_clean_worst", "frf_random_clean_median"),
             "rig_random": ("frf_random_rig_worst", "frf_random_rig_median")}


@pytest.mark.parametrize("name", ["reference/thesis_random_clean", "rig_random"])
def test_h1_on_shipped_records_within_random_error(name):
    """Independent clean record and the rig-like one (F_d, noise, AC-coupled F_t)."""
    rec = read_record(ROOT / "datasets" / f"{name}.h5")
    p = THESIS
    res = random_frf(rec, p, band_hz=(1.0, 25.0))
    nperseg = res.settings["nperseg"]
    assert nperseg == 4096 and res.settings["noverlap"] == 2048  # README: 4 s at 1 kHz
    ac = rec.ft_ac_coupling_hz
    worst, median_max = (measured.claim(c)["band"][1] / 100 for c in H1_CLAIMS[name])
    pooled = []
    for o in ("a_s", "a_u", "F_t"):
        f, h1, _, pts = _by(res, o)
        coh = np.array([q.coherence for q in pts])
        eps = _bendat_piersol_random_error(coh, rec.n, nperseg)
        # the product's random_error is the same quantity (measured: equal to round-off)
        got = np.array([q.random_error for q in pts])
        np.testing.assert_allclose(got, eps, rtol=0.1)
        good = coh > 0.95
        assert good.mean() > 0.75, o
        ref = _control_response(p, f[good], o, ac_hz=ac if o == "F_t" else None)
        err = _rel(h1[good], ref)
        assert np.all(err < 0.01 + 4 * eps[good]), (o, err.max())
        assert err.max() < worst, (o, err.max())
        assert np.median(err) < 0.005, (o, np.median(err))
        pooled.extend(err)
    assert np.median(pooled) < median_max, np.median(pooled)
    if name == "rig_random":
        assert res.ft_ac_coupling_hz == 0.1


def test_h2_and_coherence_identities():
    rec = read_record(f"{REF}/thesis_random_clean.h5")
    res = random_frf(rec, THESIS, band_hz=(2.0, 20.0))
    for p in res.points:
        # |H2| / |H1| = 1 / coherence and both carry the phase of P_wy
        assert abs(p.h2) / abs(p.measured) == pytest.approx(1 / p.coherence, rel=1e-9)
        assert np.angle(p.h2 / p.measured) == pytest.approx(0.0, abs=1e-9)


def test_random_frf_of_a_sine_dwell_warns():
    (rec,) = sweep_records(THESIS, freqs_hz=[5.0], settle_s=1.0, dwell_s=8.0)
    res = random_frf(rec, THESIS, nperseg=1024)
    assert any("narrow-band" in w for w in res.warnings)
    clean = random_frf(read_record(f"{REF}/thesis_random_clean.h5"), THESIS)
    assert not any("narrow-band" in w for w in clean.warnings)


def test_random_record_too_short():
    rec = read_record(f"{REF}/thesis_random_clean.h5").slice(0, 5000)
    with pytest.raises(RecordError, match="too short"):
        random_frf(rec)


def test_settle_time_removes_the_start_transient():
    """A dwell recorded from rest: the transient spoils the fit until settle_s skips it."""
    (rec,) = sweep_records(OTHER, freqs_hz=[4.0], settle_s=0.0, dwell_s=5.0)
    ref = _control_response(OTHER, [4.0], "a_s")
    raw = sweep_frf(rec, OTHER)
    settled = sweep_frf(rec, OTHER, settle_s=2.5)
    _, m_raw, _, _ = _by(raw, "a_s")
    _, m_set, _, _ = _by(settled, "a_s")
    assert _rel(m_raw, ref)[0] > 1e-3 and raw.dwells[0].quality > 1e-4
    assert _rel(m_set, ref)[0] < 1e-4 and settled.dwells[0].quality < 1e-8
    assert settled.dwells[0].start_s >= 2.5 and settled.dwells[0].periods == 10


def test_random_band_above_nyquist_is_capped_with_a_warning():
    rec = read_record(f"{REF}/thesis_random_clean.h5")
    res = random_frf(rec, THESIS, band_hz=(2.0, 600.0))
    assert max(p.frequency_hz for p in res.points) <= rec.sample_rate_hz / 2
    assert any("above fs/2 = 500 Hz" in w for w in res.warnings), res.warnings
    assert not any("fs/2" in w for w in random_frf(rec, THESIS, band_hz=(2.0, 20.0)).warnings)


def _exact_ft_ac(p, f, ac_hz):
    """``F_t / w`` through a first-order high-pass at ``ac_hz``, in exact rational complex
    arithmetic (the 2 x 2 impedance solved by Cramer's rule) at the float ``s = j 2 pi f``."""
    from fractions import Fraction as Q

    def mul(a, b):
        return (a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0])

    def add(*xs):
        return (sum(x[0] for x in xs), sum(x[1] for x in xs))

    def div(a, b):
        d = b[0] * b[0] + b[1] * b[1]
        return ((a[0] * b[0] + a[1] * b[1]) / d, (a[1] * b[0] - a[0] * b[1]) / d)

    ms, mu, ks, ku, bs, bu, bsf = (Q(x) for x in (p.m_s, p.m_u, p.k_s, p.k_u, p.b_s, p.b_u,
                                                  p.b_sf))
    out = []
    for fr in f:
        s = (Q(0), Q(2 * np.pi * fr))
        s2 = mul(s, s)
        a11 = add((ms * s2[0], ms * s2[1]), ((bs + bsf) * s[0], (bs + bsf) * s[1]), (ks, Q(0)))
        a12 = (-(bs * s[0] + ks), -bs * s[1])
        a22 = add((mu * s2[0], mu * s2[1]), ((bs + bu) * s[0], (bs + bu) * s[1]),
                  (ks + ku, Q(0)))
        tire = (ku + bu * s[0], bu * s[1])
        det = add(mul(a11, a22), mul((-a12[0], -a12[1]), a12))
        xu = div(mul(a11, tire), det)
        ft = mul(tire, (1 - xu[0], -xu[1]))
        hp = div(s, (s[0] + Q(2 * np.pi * ac_hz), s[1]))
        v = mul(ft, hp)
        out.append(complex(float(v[0]), float(v[1])))
    return np.array(out)
