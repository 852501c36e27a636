"""The quarter-car model against hand-written matrices, python-control, scipy
and closed forms."""

import control
import numpy as np
import pytest
from _reference import OUT, THESIS, THESIS_INITIAL, appendix, char_poly, ss_freq, two_port
from scipy import linalg, signal

from qcar_id import model
from qcar_id.errors import UsageError
from qcar_id.params import QuarterCarParams

P = QuarterCarParams(**THESIS)
PI = QuarterCarParams(**THESIS_INITIAL)
INPUTS = ("w", "w_dot", "F_d", "F_c")
F_TEST = np.array([0.05, 0.5, 1.0, 3.0, 4.24, 7.0, 15.0, 22.6, 40.0, 120.0, 450.0])


@pytest.mark.parametrize("d", [THESIS, THESIS_INITIAL], ids=["thesis", "initial"])
def test_appendix_matrices_match_hand_written(d):
    got = model.appendix_matrices(QuarterCarParams(**d))
    A, B, F, C, D, E = appendix(d)
    for name, want in zip("ABFCDE", (A, B, F, C, D, E), strict=True):
        np.testing.assert_allclose(getattr(got, name), want, rtol=1e-14, atol=0, err_msg=name)
    assert got.D.shape == (9, 1)  # the appendix's tenth row of D is a misprint


@pytest.mark.parametrize("d", [THESIS, THESIS_INITIAL], ids=["thesis", "initial"])
def test_state_space_is_the_equations_of_motion(d):
    A, B, C, D = model.state_space(QuarterCarParams(**d))
    for got, want in zip((A, B, C, D), two_port(d), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-9)


def test_state_space_agrees_with_appendix_form():
    # appendix form driven by w' (w a state) == two-port with w = w'/s
    A5, B5, F5, C5, D5, E5 = appendix(THESIS)
    Bapp = np.column_stack([F5[:, 1], F5[:, 0], B5[:, 0]])  # [w', F_d, F_c]
    Dapp = np.column_stack([E5[:, 1], E5[:, 0], D5[:, 0]])
    s = 2j * np.pi * F_TEST
    H5 = ss_freq(A5, Bapp, C5, Dapp, s)
    A, B, C, D = model.state_space(P)
    H4 = ss_freq(A, B, C, D, s)
    via_wdot = H4[:, :, 0] / s[:, None] + H4[:, :, 1]
    np.testing.assert_allclose(via_wdot, H5[:, :, 0], rtol=1e-10)
    np.testing.assert_allclose(H4[:, :, 2:], H5[:, :, 1:], rtol=1e-10, atol=1e-18)


def _closed(output, inp, f):
    return model.frequency_response(P, f, output, inp)


def test_frequency_response_against_python_control_every_pair():
    A5, B5, F5, C5, D5, E5 = appendix(THESIS)
    # appendix form: inputs [w', F_d, F_c]; w is its state
    sys5 = control.ss(A5, np.column_stack([F5[:, 1], F5[:, 0], B5[:, 0]]), C5,
                      np.column_stack([E5[:, 1], E5[:, 0], D5[:, 0]]))
    sys4 = control.ss(*two_port(THESIS))
    om = 2 * np.pi * F_TEST
    r5 = sys5.frequency_response(om)
    r4 = sys4.frequency_response(om)
    H5 = r5.magnitude * np.exp(1j * r5.phase)  # (ny, nu, nf)
    H4 = r4.magnitude * np.exp(1j * r4.phase)
    s = 1j * om
    for i, o in enumerate(OUT):
        want = {"w": H4[i, 0] + s * H4[i, 1],  # physical road input, w' = s w
                "w_dot": H5[i, 0], "F_d": H5[i, 1], "F_c": H5[i, 2]}
        for inp in INPUTS:
            got = _closed(o, inp, F_TEST)
            scale = np.abs(want[inp]).max()
            np.testing.assert_allclose(got, want[inp], rtol=1e-9, atol=1e-12 * scale,
                                       err_msg=f"{o}/{inp}")


@pytest.mark.filterwarnings("ignore::scipy.signal.BadCoefficients")
def test_frequency_response_against_scipy_freqresp():
    A, B, C, D = two_port(THESIS)
    om = 2 * np.pi * F_TEST

    def fr(i, j):  # scipy.signal.freqresp of one output/input pair of the state space
        if not (np.any(C[i] @ B[:, j]) or D[i, j]):  # no path: zero (C (sI-A)^-1 b = 0)
            Ak = [C[i] @ np.linalg.matrix_power(A, k) @ B[:, j] for k in range(4)]
            if not np.any(Ak):
                return np.zeros(om.size, complex)
        return signal.freqresp(signal.StateSpace(A, B[:, [j]], C[[i]], D[[i]][:, [j]]), om)[1]

    for i, o in enumerate(OUT):
        for j, inp in enumerate(INPUTS):
            h = fr(i, j)
            if inp == "w":  # the closed form's "w" is the physical road input (w' = s w)
                h = h + 1j * om * fr(i, 1)
            if inp == "w_dot":  # w = w'/s
                h = h + fr(i, 0) / (1j * om)
            got = _closed(o, inp, F_TEST)
            # scipy freqresp converts to a polynomial TF (badly conditioned): looser than control
            np.testing.assert_allclose(got, h, rtol=1e-5, atol=1e-12 * np.abs(h).max(),
                                       err_msg=f"{o}/{inp}")


def test_lti_and_ss_frequency_response_match_reference():
    A, B, C, D = two_port(THESIS)
    sys = model.lti(P, ("a_s", "F_t"))
    np.testing.assert_allclose(sys.C, C[[0, 7]], rtol=1e-13)
    np.testing.assert_allclose(sys.D, D[[0, 7]], rtol=1e-13)
    s = 2j * np.pi * F_TEST
    got = model.ss_frequency_response(*model.state_space(P), s)
    np.testing.assert_allclose(got, ss_freq(A, B, C, D, s), rtol=1e-10, atol=1e-14)


def test_static_gains_closed_form():
    f0 = [0.0]
    # F_d is carried to the ground through both springs: all of it reaches the tire.
    # Sign: F_t = k_u (w - x_u) + ... is compression, F_d is upward, so F_t = -F_d.
    assert _closed("F_t", "F_d", f0)[0] == pytest.approx(-1.0, rel=1e-12)
    # a static road lift moves both masses by the same amount
    assert _closed("x_s", "w", f0)[0] == pytest.approx(1.0, rel=1e-12)
    assert _closed("x_u", "w", f0)[0] == pytest.approx(1.0, rel=1e-12)
    assert abs(_closed("a_s", "w", f0)[0]) == 0.0
    assert abs(_closed("a_u", "w", f0)[0]) == 0.0
    # static F_d: x_s = F_d (1/k_s + 1/k_u), x_u = F_d / k_u (series springs)
    ks, ku = THESIS["k_s"], THESIS["k_u"]
    assert _closed("x_s", "F_d", f0)[0] == pytest.approx(1 / ks + 1 / ku, rel=1e-12)
    assert _closed("x_u", "F_d", f0)[0] == pytest.approx(1 / ku, rel=1e-12)
    assert _closed("F_s", "F_d", f0)[0] == pytest.approx(-1.0, rel=1e-12)
    # F_c acts between the masses: no static tire force, spring takes it all
    assert abs(_closed("F_t", "F_c", f0)[0]) < 1e-12
    assert _closed("F_s", "F_c", f0)[0] == pytest.approx(-1.0, rel=1e-12)
    # static road lift with both masses riding along: no tire or spring force
    assert abs(_closed("F_t", "w", f0)[0]) < 1e-9
    assert abs(_closed("F_s", "w", f0)[0]) < 1e-9
    assert _closed("w", "F_d", f0)[0] == 0


def test_high_frequency_limits_closed_form():
    d = THESIS
    f = np.array([1e5, 1e6])
    s = 2j * np.pi * f
    # above the modes the masses stand still: accelerations from forces -> 1/m
    np.testing.assert_allclose(_closed("a_s", "F_d", f), 1 / d["m_s"], rtol=1e-3)
    np.testing.assert_allclose(_closed("a_u", "F_c", f), -1 / d["m_u"], rtol=1e-3)
    # the tire sees the road through its damper: F_t/w -> b_u s, a_u/w -> b_u s / m_u
    np.testing.assert_allclose(_closed("F_t", "w", f), d["b_u"] * s, rtol=1e-2)
    np.testing.assert_allclose(_closed("a_u", "w", f), d["b_u"] * s / d["m_u"], rtol=1e-2)
    np.testing.assert_allclose(_closed("F_t", "w_dot", f), d["b_u"], rtol=1e-2)
    # sprung acceleration from the road through both dampers: x_u -> b_u w / (m_u s),
    # a_s -> b_s s x_u / m_s = b_s b_u w / (m_s m_u), a constant
    np.testing.assert_allclose(_closed("a_s", "w", f), d["b_s"] * d["b_u"] / (d["m_s"] * d["m_u"]),
                               rtol=1e-2)


def test_transfer_function_degrees():
    expect = {("a_u", "w"): (5, 4), ("a_s", "w"): (4, 4), ("a_s", "w_dot"): (3, 4),
              ("a_u", "w_dot"): (4, 4), ("F_t", "F_d"): (2, 4), ("x_s", "F_c"): (2, 4),
              ("x_u", "F_d"): (1, 4), ("F_t", "w"): (5, 4)}
    for (o, i), (nn, nd) in expect.items():
        num, den = model.transfer_function(P, o, i)
        assert (len(num) - 1, len(den) - 1) == (nn, nd), (o, i)
        assert num[0] != 0 and den[0] != 0
    # the common denominator is det(M s^2 + C s + K)
    num, den = model.transfer_function(P, "a_s", "F_d")
    np.testing.assert_allclose(den / den[0], char_poly(THESIS) / char_poly(THESIS)[0], rtol=1e-12)
    with pytest.raises(UsageError, match="unknown output"):
        model.transfer_function(P, "a_x", "w")
    with pytest.raises(UsageError, match="unknown input"):
        model.frequency_response(P, [1.0], "a_s", "road")


@pytest.mark.parametrize("d", [THESIS, THESIS_INITIAL], ids=["thesis", "initial"])
def test_modes_against_characteristic_polynomial(d):
    roots = np.roots(char_poly(d))
    roots = roots[roots.imag > 0]
    wn = np.abs(roots)
    order = np.argsort(wn)
    f_ref = wn[order] / (2 * np.pi)
    z_ref = -roots.real[order] / wn[order]
    got = model.modes(QuarterCarParams(**d))
    assert [m.name for m in got] == ["sprung", "unsprung"]
    np.testing.assert_allclose([m.frequency_hz for m in got], f_ref, rtol=1e-10)
    np.testing.assert_allclose([m.zeta for m in got], z_ref, rtol=1e-9)
    if d is THESIS:  # NOTES.md: about 4.2 Hz / zeta 0.39 and 22.6 Hz / zeta 0.66
        assert f_ref[0] == pytest.approx(4.24, abs=0.01)
        assert f_ref[1] == pytest.approx(22.6, abs=0.05)
        assert z_ref[0] == pytest.approx(0.39, abs=0.005)
        assert z_ref[1] == pytest.approx(0.66, abs=0.005)


# --- discretisation -----------------------------------------------------------

def _dfreq(Ad, Bd, Cd, Dd, f, dt):
    z = np.exp(2j * np.pi * np.asarray(f) * dt)
    return ss_freq(Ad, Bd, Cd, Dd, z)


def test_tustin_against_cont2discrete_bilinear():
    fs = 1000.0
    dm = model.discretize(P, fs=fs, method="tustin")
    ref = signal.cont2discrete(two_port(THESIS), 1 / fs, method="bilinear")
    # different state coordinates are allowed: compare the transfer behaviour
    f = np.array([0.5, 4.2, 22.6, 100.0, 400.0])
    np.testing.assert_allclose(_dfreq(dm.Ad, dm.Bd, dm.Cd, dm.Dd, f, 1 / fs),
                               _dfreq(*ref[:4], f, 1 / fs), rtol=1e-9, atol=1e-12)
    assert dm.dt == 1 / fs


def test_tustin_frequency_warping_closed_form():
    fs = 200.0
    dt = 1 / fs
    A, B, C, D = two_port(THESIS)
    f = np.array([1.0, 4.24, 22.6, 60.0, 90.0])
    dm = model.discretize(P, fs=fs, method="tustin")
    Hd = _dfreq(dm.Ad, dm.Bd, dm.Cd, dm.Dd, f, dt)
    # bilinear: H_d(e^{j w dt}) = H_c(j (2/dt) tan(w dt / 2))
    wa = (2 / dt) * np.tan(np.pi * f * dt)
    np.testing.assert_allclose(Hd, ss_freq(A, B, C, D, 1j * wa), rtol=1e-9, atol=1e-12)
    # prewarped at f0: H_d(e^{j w dt}) = H_c(j w0 tan(w dt/2) / tan(w0 dt/2)), exact at f0
    f0 = 22.6
    w0 = 2 * np.pi * f0
    dm = model.discretize(P, fs=fs, method="tustin", prewarp_hz=f0)
    Hd = _dfreq(dm.Ad, dm.Bd, dm.Cd, dm.Dd, f, dt)
    wa = w0 * np.tan(np.pi * f * dt) / np.tan(w0 * dt / 2)
    np.testing.assert_allclose(Hd, ss_freq(A, B, C, D, 1j * wa), rtol=1e-9, atol=1e-12)
    at_f0 = _dfreq(dm.Ad, dm.Bd, dm.Cd, dm.Dd, [f0], dt)
    np.testing.assert_allclose(at_f0, ss_freq(A, B, C, D, [1j * w0]), rtol=1e-9, atol=1e-12)
    with pytest.raises(UsageError, match="prewarp"):
        model.discretize(P, fs=fs, method="tustin", prewarp_hz=fs)


@pytest.mark.parametrize("method", ["zoh", "foh"])
def test_zoh_foh_against_cont2discrete(method):
    fs = 1000.0
    dm = model.discretize(P, fs=fs, method=method)
    ref = signal.cont2discrete(two_port(THESIS), 1 / fs, method=method)
    f = np.array([0.5, 4.2, 22.6, 100.0, 400.0])
    np.testing.assert_allclose(_dfreq(dm.Ad, dm.Bd, dm.Cd, dm.Dd, f, 1 / fs),
                               _dfreq(*ref[:4], f, 1 / fs), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(dm.Ad, linalg.expm(two_port(THESIS)[0] / fs), rtol=1e-10, atol=1e-14)


def test_discretize_rejects_bad_settings():
    with pytest.raises(UsageError, match="unknown discretisation"):
        model.discretize(P, fs=1000.0, method="euler")
    for fs in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(UsageError, match="sample rate"):
            model.discretize(P, fs=fs)


@pytest.mark.parametrize("prewarp_hz", [None, 4.24, 22.6])
def test_tustin_against_python_control_sample_system(prewarp_hz):
    fs = 250.0
    sysc = control.ss(*two_port(THESIS))
    pw = None if prewarp_hz is None else 2 * np.pi * prewarp_hz
    sysd = control.sample_system(sysc, 1 / fs, method="tustin", prewarp_frequency=pw)
    dm = model.discretize(P, fs=fs, method="tustin", prewarp_hz=prewarp_hz)
    f = np.array([0.5, 4.24, 10.0, 22.6, 80.0, 120.0])
    np.testing.assert_allclose(_dfreq(dm.Ad, dm.Bd, dm.Cd, dm.Dd, f, 1 / fs),
                               _dfreq(sysd.A, sysd.B, sysd.C, sysd.D, f, 1 / fs),
                               rtol=1e-9, atol=1e-12)


def _random_cars(n, seed=0):
    rng = np.random.default_rng(seed)
    base = np.array([THESIS[k] for k in ("m_s", "m_u", "k_s", "k_u", "b_s", "b_u", "b_sf")])
    return [QuarterCarParams.from_array(base * rng.uniform(0.2, 5.0, 7)) for _ in range(n)]


def test_w_dot_responses_at_dc_for_any_car():
    # a constant road velocity V lifts the whole car at V: v_s = v_u = V, no acceleration,
    # and the guide friction b_sf V is carried by the spring/damper and the tire
    for p in _random_cars(40):
        f0 = [0.0]
        assert model.frequency_response(p, f0, "F_t", "w_dot")[0] == pytest.approx(p.b_sf, rel=1e-9)
        assert model.frequency_response(p, f0, "F_s", "w_dot")[0] == pytest.approx(p.b_sf, rel=1e-9)
        assert model.frequency_response(p, f0, "v_s", "w_dot")[0] == pytest.approx(1.0, rel=1e-9)
        assert model.frequency_response(p, f0, "v_u", "w_dot")[0] == pytest.approx(1.0, rel=1e-9)
        assert model.frequency_response(p, f0, "a_s", "w_dot")[0] == 0
        assert model.frequency_response(p, f0, "F_t", "w")[0] == 0
        for o in ("a_s", "a_u", "v_s", "v_u", "F_t", "F_s"):  # the 1/s cancels: proper, order 4
            assert len(model.transfer_function(p, o, "w_dot")[1]) == 5, o


def test_frequency_response_against_python_control_random_cars():
    om = 2 * np.pi * np.array([0.01, 1.0, 5.0, 30.0, 200.0])
    for p in _random_cars(8, seed=1):
        d = p.to_dict()
        A5, B5, F5, C5, D5, E5 = appendix(d)
        sys5 = control.ss(A5, np.column_stack([F5[:, 1], F5[:, 0], B5[:, 0]]), C5,
                          np.column_stack([E5[:, 1], E5[:, 0], D5[:, 0]]))
        r = sys5.frequency_response(om)
        H = r.magnitude * np.exp(1j * r.phase)
        for i, o in enumerate(OUT):
            for j, inp in enumerate(("w_dot", "F_d", "F_c")):
                got = model.frequency_response(p, om / (2 * np.pi), o, inp)
                np.testing.assert_allclose(got, H[i, j], rtol=1e-8,
                                           atol=1e-12 * np.abs(H[i, j]).max(), err_msg=f"{o}/{inp}")


def test_the_one_definition_and_its_derivative_lanes_against_the_reference_matrices():
    # qcar_id.model.equations.lanes: the matrices of the car and their derivatives with
    # respect to z = log(theta), against the matrices built from M, B, K in tests/_reference
    # (not from the package) and their central differences in z
    from qcar_id.model.equations import lanes

    names = ("m_s", "m_u", "k_s", "k_u", "b_s", "b_u", "b_sf")
    rng = np.random.default_rng(23)
    for _ in range(10):
        d = {n: THESIS[n] * float(np.exp(rng.normal(0, 0.5))) for n in names}
        got = lanes(np.array([d[n] for n in names]))
        ref = two_port(d)
        for X, R in zip(got, ref, strict=True):
            np.testing.assert_allclose(X[0], R, rtol=1e-14, atol=0)
        h = 1e-6
        for j, n in enumerate(names):
            up = two_port({**d, n: d[n] * np.exp(h)})
            dn = two_port({**d, n: d[n] * np.exp(-h)})
            for X, U, L in zip(got, up, dn, strict=True):
                fd = (U - L) / (2 * h)
                np.testing.assert_allclose(X[1 + j], fd, rtol=0, atol=1e-7 * max(np.abs(fd).max(), 1.0))


def test_the_nonlinear_right_hand_side_without_extensions_is_the_one_definition():
    # qcar_id.extended.rhs writes the forces again with its extensions; with none it must be
    # qcar_id.model.equations.car (the architecture test allows that one other place)
    from qcar_id.extended import rhs
    from qcar_id.model.equations import car
    from qcar_id.structure import ModelStructure

    names = ("m_s", "m_u", "k_s", "k_u", "b_s", "b_u", "b_sf")
    rng = np.random.default_rng(5)
    for _ in range(50):
        th = {n: THESIS[n] * float(np.exp(rng.normal(0, 0.5))) for n in names}
        x = tuple(rng.normal(0, 0.01, 4))
        u = tuple(rng.normal(0, 0.01, 2)) + tuple(rng.normal(0, 100.0, 2))
        xdot, Ft, Fs = rhs(x, u, th, ModelStructure())
        cxdot, y = car(x, u, [th[n] for n in names])
        np.testing.assert_allclose(xdot, cxdot, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose((Ft, Fs), (y[7], y[8]), rtol=1e-13, atol=1e-12)
