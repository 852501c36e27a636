"""AC coupling as a measurement-chain operation (:mod:`qcar_id.chain`): the analog first-order
high-pass ``s / (s + 2 pi f_c)`` of an AC-coupled sensor, against its closed-form response
at the bilinear transform's warped frequency, the linear fit's own AC lane (applied once,
not twice), and an independent simulator (``solve_ivp``, the coupling integrated as an
analog state) scored by ``validate`` of an extended model."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from qcar_id.chain import ChannelChain, MeasurementChain
from qcar_id.errors import RecordError
from qcar_id.importers.filters import LOWPASS_METHOD, LOWPASS_ORDER
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record

FS = 500.0
LP = {"lowpass_order": LOWPASS_ORDER, "lowpass_method": LOWPASS_METHOD}
P = QuarterCarParams.preset("thesis")


def _record(attrs, n=4000):
    rng = np.random.default_rng(1)
    ch = {c: rng.normal(size=n) for c in ("w", "w_dot", "a_s", "a_u", "x_s", "x_u", "F_t")}
    return Record(ch, FS, name="rig", attrs={}, channel_attrs=attrs)


def test_from_record_reads_the_coupling_and_the_linear_f_t_keeps_it_in_the_model():
    rec = _record({"F_t": {"ac_coupling_hz": 0.5}, "a_s": {"ac_coupling_hz": 0.2},
                   "x_u": {"ac_coupling_hz": 0.3},
                   "a_u": {"derived_from": "x_u", "derivative_order": 2, "lowpass_hz": 20.0, **LP}})
    lin = MeasurementChain.from_record(rec, ("F_t", "a_s", "a_u"), linear=True)
    ft, a_s, a_u = lin.channels
    # the linear fit's F_t carries its coupling in the matrices: said, not applied
    assert ft.ac_coupling_hz == 0.5 and ft.ac_in_model and not ft.applies_ac and ft.is_identity
    assert a_s.applies_ac and a_s.ac_coupling_hz == 0.2
    # a channel derived from an AC-coupled one went through the coupling first
    assert a_u.source == "x_u" and a_u.ac_coupling_hz == 0.3 and a_u.applies_ac
    assert "(in the model)" in lin.describe() and "AC coupling 0.3 Hz" in lin.describe()
    assert MeasurementChain.from_dict(json.loads(json.dumps(lin.to_dict()))) == lin
    ext = MeasurementChain.from_record(rec, ("F_t",))
    assert ext.channels[0].applies_ac and not ext.is_identity
    # the linear model's F_t alone: the chain is the identity (the plain fit, the same numbers)
    assert MeasurementChain.from_record(_record({"F_t": {"ac_coupling_hz": 0.5}}), ("F_t", "a_s"),
                                        linear=True).is_identity
    Y = np.random.default_rng(2).normal(size=(4000, 1))
    np.testing.assert_array_equal(
        MeasurementChain(FS, (ChannelChain("F_t", "F_t", ac_coupling_hz=0.5, ac_in_model=True),)
                         ).apply(Y)[0], Y)


@pytest.mark.parametrize("f", [0.05, 0.5, 2.0, 40.0])
def test_response_is_the_analog_high_pass_at_the_warped_frequency_and_apply_gives_it(f):
    fc = 0.5
    ch = MeasurementChain(FS, (ChannelChain("F_t", "F_t", ac_coupling_hz=fc),))
    H = ch.frequency_response([f])[0, 0]
    # bilinear transform prewarped at fc: the analog response at fc tan(pi f/fs) / tan(pi fc/fs)
    fa = fc * np.tan(np.pi * f / FS) / np.tan(np.pi * fc / FS)
    Ha = 1j * fa / (1j * fa + fc)
    assert H == pytest.approx(Ha, rel=1e-12, abs=1e-14)
    if f >= 0.5:  # at the analog frequency itself, within the warp (f/fs)^2
        assert abs(H / (1j * f / (1j * f + fc)) - 1) < 2 * (np.pi * f / FS) ** 2
    # the time domain: a long sine through apply, its steady part, by least squares
    settle_s = 40 / (2 * np.pi * fc)  # 40 time constants: the start's transient is e^-40
    t = np.arange(int((settle_s + max(10.0, 4 / f)) * FS)) / FS
    Yc = ch.apply(np.sin(2 * np.pi * f * t)[:, None])[0][:, 0]
    tail = t >= settle_s
    M = np.column_stack([np.sin(2 * np.pi * f * t[tail]), np.cos(2 * np.pi * f * t[tail])])
    (s, c), *_ = np.linalg.lstsq(M, Yc[tail], rcond=None)
    assert s + 1j * c == pytest.approx(H, abs=1e-9)


def test_the_chains_coupling_is_the_linear_fits_ac_lane():
    # the model's F_t through the chain (extended rules) equals the discrete model with the
    # AC lane of the linear fit's matrices, the lane's state at rest at the first sample
    from scipy.signal import lfilter_zi

    from qcar_id.fit._nummats import discrete_matrices
    from qcar_id.fit.inputs import highpass1
    from qcar_id.model.discrete import simulate_discrete

    fc, N = 0.5, 3000
    rng = np.random.default_rng(4)
    w = np.cumsum(rng.normal(size=N)) * 1e-4
    u = np.column_stack([w, np.gradient(w, 1 / FS), np.zeros(N), np.zeros(N)])
    pref = P.as_array()
    ac = {"F_t": (*highpass1(fc, fs=FS), fc)}
    plain = discrete_matrices(1 / FS, "hermite", ("F_t",))(np.zeros(7), pref)
    lane = discrete_matrices(1 / FS, "hermite", ("F_t",), ac)(np.zeros(7), pref)
    Ad, B0, B1, C, D = plain[2:7]
    x0 = np.array([1e-3, 0.0, 2e-3, 0.0])
    y = simulate_discrete(Ad, B0, B1, C, D, u, x0)
    ch = MeasurementChain(FS, (ChannelChain("F_t", "F_t", ac_coupling_hz=fc),))
    got = ch.apply(y)[0]
    Ad2, B02, B12, C2, D2 = lane[2:7]
    b, a = ch.ac_coefficients(fc)
    assert np.allclose(b, ac["F_t"][0], rtol=1e-15) and np.allclose(a, ac["F_t"][1], rtol=1e-15)
    ref = simulate_discrete(Ad2, B02, B12, C2, D2, u, np.r_[x0, lfilter_zi(b, a)[0] * y[0, 0]])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10 * np.abs(ref).max())


def test_a_coupling_the_chain_cannot_apply_is_a_record_error():
    for bad in (0.0, -1.0, 300.0, "x"):
        with pytest.raises(RecordError, match=r"rig: channel a_s has ac_coupling_hz .*Nyquist frequency 250 Hz"):
            MeasurementChain.from_record(_record({"a_s": {"ac_coupling_hz": bad}}), ("a_s",))
    with pytest.raises(RecordError, match="rig: input w is AC-coupled"):
        MeasurementChain.from_record(_record({"w": {"ac_coupling_hz": 0.1}}), ("a_s",))
    lin = MeasurementChain.from_record(_record({"w": {"ac_coupling_hz": 0.1}}), ("a_s",), linear=True)
    assert any("input w is AC-coupled" in w for w in lin.warnings)


MODEL = "friction=unsprung,friction=suspension"
WEIGHT = (P.m_s + P.m_u) * 9.80665
FF_U, FF_SU, V_EPS = 0.01 * WEIGHT, 0.006 * WEIGHT, 1e-3


def _friction_rig(fc, duration=8.0, seed=3, friction=(FF_U, FF_SU), skip_s=3.0):
    """The friction car (qcar_id's law ``F tanh(v / v_eps)`` written out) by ``solve_ivp``, its
    tire force and its body acceleration each through an analog AC coupling ``s / (s + 2 pi
    fc)`` integrated as one more state: ``w``, ``w_dot``, ``a_s``, ``a_u``, ``F_t`` and the
    coupled ``a_s_ac``, ``F_t_ac`` at 500 Hz, from ``skip_s`` into the run (the record begins
    mid-run: the couplings' states are not at rest then)."""
    ff_u, ff_su = friction
    rng = np.random.default_rng(seed)
    f = np.geomspace(0.3, 25.0, 50)
    amp = 1.0 / f
    amp *= 3e-3 / np.sqrt(0.5 * np.sum(amp**2))
    ph = rng.uniform(0, 2 * np.pi, f.size)
    om = 2 * np.pi * f
    ms, mu, ks, ku, bs, bu, bsf = P.as_array()

    amp_om = amp * om

    def road(t):
        t = np.atleast_1d(t)[None, :]
        return (np.sum(amp[:, None] * np.sin(om[:, None] * t + ph[:, None]), axis=0),
                np.sum(amp_om[:, None] * np.cos(om[:, None] * t + ph[:, None]), axis=0))

    def forces(t, z):
        xs, vs, xu, vu = z[:4]
        ang = om * t + ph  # the road at one time (the integrator's calls: kept cheap)
        w, wd = amp @ np.sin(ang), amp_om @ np.cos(ang)
        d, dd = xu - xs, vu - vs
        fsu = ff_su * np.tanh(dd / V_EPS)
        Ft = ku * (w - xu) + bu * (wd - vu)
        a_s = (ks * d + bs * dd - bsf * vs + fsu) / ms
        a_u = (-(ks * d + bs * dd) + Ft - ff_u * np.tanh(vu / V_EPS) - fsu) / mu
        return a_s, a_u, Ft

    def rhs(t, z):
        a_s, a_u, Ft = forces(t, z)
        wc = 2 * np.pi * fc
        return [z[1], a_s, z[3], a_u, wc * (Ft - z[4]), wc * (a_s - z[5])]

    w0, wd0 = (v[0] for v in road(0.0))
    z0 = [w0, wd0, w0, wd0, 0.0, 0.0]
    t = np.arange(int((duration + skip_s) * FS)) / FS
    sol = solve_ivp(rhs, (0, t[-1]), z0, t_eval=t, method="DOP853", rtol=1e-10, atol=1e-12)
    assert sol.success
    a_s, a_u, Ft = np.array([forces(tk, zk) for tk, zk in zip(t, sol.y.T, strict=True)]).T
    w, wd = road(t)
    keep = slice(int(skip_s * FS), None)
    out = {"w": w, "w_dot": wd, "a_s": a_s, "a_u": a_u, "F_t": Ft,
           "F_t_ac": Ft - sol.y[4], "a_s_ac": a_s - sol.y[5]}
    return {c: v[keep] for c, v in out.items()}


FC = 0.5


@pytest.fixture(scope="module")
def rig():
    return _friction_rig(FC, duration=6.0)


@pytest.fixture(scope="module")
def linear_rig():
    return _friction_rig(FC, duration=6.0, friction=(0.0, 0.0), seed=4)


def _rec(rig, coupled, noise=0.0, name="ac", seed=9):
    """A record of ``a_s``, ``a_u``, ``F_t``, the ``coupled`` ones AC-coupled and declared so."""
    rng = np.random.default_rng(seed)
    ch = {c: rig[c + "_ac" if c in coupled else c] for c in ("w", "w_dot", "a_s", "a_u", "F_t")}
    ch = {c: v + (noise * np.std(v) * rng.normal(size=v.size) if c in ("a_s", "a_u", "F_t") else 0.0)
          for c, v in ch.items()}
    return Record(ch, FS, name=name, channel_attrs={c: {"ac_coupling_hz": FC} for c in coupled})


def test_validate_of_an_extended_model_puts_its_f_t_through_the_coupling(rig):
    from qcar_id.fit.validate import validate_records

    doc = {**json.loads(P.to_json()),
           "model": {"extensions": MODEL.split(","),
                     "parameters": {"Ff_u": FF_U, "Ff_su": FF_SU, "v_eps": V_EPS}}}
    coupled = _rec(rig, ("F_t", "a_s"))
    undeclared = Record(coupled.channels, FS, name="dc")
    got = validate_records(doc, [coupled], channels=("a_s", "F_t"), offsets=False)
    bad = validate_records(doc, [undeclared], channels=("a_s", "F_t"), offsets=False)
    # the true model through the couplings (their states at the start estimated with the
    # car's): the discretisation's error only
    for c in ("a_s", "F_t"):
        e_ac = got.records[0]["channels"][c]["percent"]
        e_dc = bad.records[0]["channels"][c]["percent"]
        assert e_ac < 0.05, (c, e_ac)
        assert e_dc > 100 * e_ac, (c, e_dc, e_ac)


def test_extended_fit_of_coupled_channels_recovers_friction_and_validate_gives_its_figure(rig):
    from qcar_id.fit import FitOptions
    from qcar_id.fit.nonlinear import fit_extended
    from qcar_id.fit.validate import validate_records

    rec = _rec(rig, ("F_t", "a_s"), noise=0.01)
    r = fit_extended([rec], MODEL, FitOptions(channels=("a_s", "F_t"), wide=True,
                                              initial=P.replace(k_s=1.05 * P.k_s, b_s=0.95 * P.b_s)))
    assert r.success, r.status
    assert r.structure.values["Ff_u"] == pytest.approx(FF_U, rel=0.02)
    assert r.structure.values["Ff_su"] == pytest.approx(FF_SU, rel=0.02)
    for k, v in P.ratios().items():
        assert r.ratios[k] == pytest.approx(v, rel=1e-2), k  # 1 % noise, 6 s
    (chain,) = r.to_dict()["provenance"]["chain"]  # the fit file says what they went through
    assert [(c["channel"], c["ac_coupling_hz"], c["ac_in_model"]) for c in chain["channels"]] == [
        ("a_s", FC, False), ("F_t", FC, False)]
    v = validate_records(r.to_dict(), [rec])
    for q in r.quality:  # the training record scores as the fit scored it
        got = v.records[0]["channels"][q["channel"]]["percent"]
        assert got == pytest.approx(q["percent"], rel=1e-6), q["channel"]


@pytest.mark.parametrize("domain", ["time", "frequency"])
def test_linear_fit_of_a_coupled_a_s_recovers_the_car_and_validate_gives_its_figure(linear_rig, domain):
    # the linear car (no friction), a_s from an AC-coupled accelerometer, F_t from AC-coupled
    # load cells (the matrices' lane), a_u DC: the chain's coupling on a_s, fitted with its state
    from qcar_id.fit import FitOptions, fit_records
    from qcar_id.fit.validate import validate_records

    rec = _rec(linear_rig, ("a_s", "F_t"), noise=0.005, name="lin")
    chain = MeasurementChain.from_record(rec, ("a_s", "a_u", "F_t"), linear=True)
    assert [(c.applies_ac, c.ac_in_model) for c in chain.channels] == [
        (True, False), (False, False), (False, True)]
    res = fit_records(rec, FitOptions(channels=("a_s", "a_u", "F_t"), domain=domain, tol=1e-12,
                                      initial=P.replace(k_s=1.1 * P.k_s, b_s=0.9 * P.b_s)))
    assert res.success
    for k, v in P.ratios().items():
        assert res.ratios[k] == pytest.approx(v, rel=5e-3), k
    # the fit file says the F_t coupling is the matrices' (applied once: the ratios above)
    (doc,) = res.provenance["chain"]
    assert [(c["channel"], c["ac_coupling_hz"], c["ac_in_model"]) for c in doc["channels"]] == [
        ("a_s", FC, False), ("a_u", None, False), ("F_t", FC, True)]
    if domain == "time":
        v = validate_records(json.loads(res.to_json()), rec)
        for q in res.quality:
            got = v.records[0]["channels"][q["channel"]]["percent"]
            assert got == pytest.approx(q["percent"], rel=1e-6), q["channel"]


@pytest.mark.slow
def test_the_command_line_fits_and_validates_an_extended_model_on_a_coupled_f_t(rig, tmp_path):
    from typer.testing import CliRunner

    from qcar_id.cli import app
    from qcar_id.records import write_records

    path = tmp_path / "ac.h5"
    write_records(path, _rec(rig, ("F_t",), noise=0.01))
    out = tmp_path / "fit.json"
    r = CliRunner().invoke(app, ["fit", str(path), "--model", MODEL, "--channels", "a_s,F_t", "--wide",
                                 "-o", str(out)])
    assert r.exit_code == 0, r.output
    doc = json.loads(out.read_text())
    assert doc["model"]["parameters"]["Ff_u"] == pytest.approx(FF_U, rel=0.02)
    r = CliRunner().invoke(app, ["validate", str(out), str(path)])
    assert r.exit_code == 0, r.output
    assert "F_t" in r.stdout
