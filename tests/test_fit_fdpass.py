"""The frequency-domain fit's C loop over the DFT bins (qcar_id/fit/_fdpass.py).

The loop (csrc/fdpass.c) with the model CasADi generates from the one definition, checked
against the CasADi per-bin function it replaces (to rounding), against the hand-written
scalar loop with its hand-derived model (tests/fdpass_scalar.c, to rounding), and against
an independent reference: the residuals from the numpy state space of
:func:`qcar_id.model.state_space` (``C (sI - A)^-1 B + D``, the denominator as
``m_s m_u det(sI - A)``), their Jacobian by central differences, and ``J'r``, ``J'J``
from that Jacobian.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from qcar_id.fit import _compile, _fdpass
from qcar_id.fit._fdpass import bin_pass
from qcar_id.fit.freqdomain import _rj_function, n_coefficients
from qcar_id.model import INPUTS, OUTPUTS, ss_frequency_response, state_space
from qcar_id.params import QuarterCarParams

pytestmark = pytest.mark.skipif(_compile._compiler() is None, reason="no C compiler")

PREF = np.array([246.0, 45, 33000, 385000, 1400, 100, 10])
# channels, AC-coupled flags, transient degree (< 0: Welch pseudo-bins, no transient)
CASES = [
    (("a_s", "a_u"), (False, False), 4),
    (("a_s", "F_t"), (False, True), 2),
    (("x_s", "x_u", "F_t"), (False, False, True), -1),
    (("a_u",), (False,), 0),
]


def _table(channels, ac_flags, K, rng):
    """A bin table as FreqDomainRecord builds it (nd x K), random spectra, 0.2-40 Hz."""
    om = 2 * np.pi * np.sort(rng.uniform(0.2, 40.0, K))
    rows = [om, om / om.max()]
    for level in (1e-2, 1e-1, 50.0, 10.0):  # W (m), Wdot (m/s), F_d, F_c (N) spectra
        rows += [rng.normal(0, level, K), rng.normal(0, level, K)]
    zk = np.exp(-1j * om / 1000.0)
    for a in ac_flags:
        if a:  # a first-order digital high-pass at 0.1 Hz, 1 kHz
            b0, a1 = 0.99969, -0.99937
            H = b0 * (1 - zk) / (1 + a1 * zk)
            inv_wc = 1.0 / (2 * np.pi * 0.1)
        else:
            H, inv_wc = np.ones(K, dtype=complex), 0.0
        rows += [rng.normal(0, 3.0, K), rng.normal(0, 3.0, K), H.real, H.imag, np.full(K, inv_wc),
                 rng.uniform(0.5, 2.0, K) * 1e-2]
    return np.vstack(rows)


def _reference_residuals(V, channels, ac_flags, deg, table, filt=()):
    """Residuals (re, im per channel, bin by bin) from the numpy state space (``filt[c]``:
    channel c's transient term through its H too)."""
    th = PREF * np.exp(V[:7])
    A, B, C, D = state_space(QuarterCarParams.from_array(th))
    rows = [OUTPUTS.index(c) for c in channels]
    om, sig = table[0], table[1]
    s = 1j * om
    G = ss_frequency_response(A, B, C[rows], D[rows], s)  # K x ny x 4
    U = np.stack([table[2 + 2 * j] + 1j * table[3 + 2 * j] for j in range(len(INPUTS))], axis=1)
    den = th[0] * th[1] * np.array([np.linalg.det(si * np.eye(4) - A) for si in s]) / (th[2] * th[3])
    out = []
    q = 7
    for i, a in enumerate(ac_flags):
        Yr, Yi, Hr, Hi, inv_wc, wgt = table[10 + 6 * i:16 + 6 * i]
        model = (Hr + 1j * Hi) * np.einsum("ku,ku->k", G[:, i, :], U)
        nc = n_coefficients(deg, a)
        if nc:
            coef = V[q:q + 2 * nc:2] + 1j * V[q + 1:q + 2 * nc:2]
            poly = sum(cm * (1j * sig) ** m for m, cm in enumerate(coef))
            tr = poly / (den * (1 + 1j * om * inv_wc)) / wgt
            model = model + (tr * (Hr + 1j * Hi) if filt and filt[i] else tr)
            q += 2 * nc
        e = wgt * (model - (Yr + 1j * Yi))
        out.append(np.stack([e.real, e.imag], axis=1))
    return np.stack(out, axis=1).ravel()  # bin, channel, (re, im)


@pytest.mark.slow
@pytest.mark.parametrize(("channels", "ac_flags", "deg"), CASES)
def test_c_loop_matches_the_casadi_bin_function(channels, ac_flags, deg):
    rng = np.random.default_rng(7)
    K = 300  # more than one 256-bin chunk of the CasADi map
    table = _table(channels, ac_flags, K, rng)
    c_pass = bin_pass(channels, ac_flags, deg, K)
    ca_map, _ = _rj_function(channels, ac_flags, deg, K)
    assert c_pass.size1_in(0) == ca_map.size1_in(0) and c_pass.nnz_in(2) == ca_map.nnz_in(2)
    nv = c_pass.size1_in(0)
    for trial in range(3):
        V = rng.normal(0, 0.2, nv) * (trial > 0)
        got = c_pass.evaluate(V, PREF, table)
        want = ca_map.evaluate(V, PREF, table)
        assert got[0] == pytest.approx(want[0], rel=1e-12)
        for a, b in zip(got[1:], want[1:], strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.max(np.abs(b)))


@pytest.mark.parametrize(("channels", "ac_flags", "deg"), CASES)
def test_c_loop_against_the_state_space_and_finite_differences(channels, ac_flags, deg):
    rng = np.random.default_rng(11)
    K = 40
    table = _table(channels, ac_flags, K, rng)
    c_pass = bin_pass(channels, ac_flags, deg, K)
    nv = c_pass.size1_in(0)
    V = rng.normal(0, 0.2, nv)
    cost, g, H, r = c_pass.evaluate(V, PREF, table.ravel(order="F"))
    r_ref = _reference_residuals(V, channels, ac_flags, deg, table)
    np.testing.assert_allclose(r, r_ref, rtol=0, atol=1e-9 * np.max(np.abs(r_ref)))
    assert cost == pytest.approx(np.sum(r_ref**2), rel=1e-9)
    h = 1e-6
    J = np.column_stack([
        (_reference_residuals(V + h * e, channels, ac_flags, deg, table)
         - _reference_residuals(V - h * e, channels, ac_flags, deg, table)) / (2 * h)
        for e in np.eye(nv)])
    np.testing.assert_allclose(g, J.T @ r_ref, rtol=0, atol=1e-6 * np.max(np.abs(J.T @ r_ref)))
    JtJ = J.T @ J
    np.testing.assert_allclose(H.reshape(nv, nv, order="F"), JtJ, rtol=0,
                               atol=1e-6 * np.max(np.abs(JtJ)))


#: channels, AC flags, degree, and which channels' transient terms go through their H
FILTERED = [
    (("a_s", "F_t"), (False, True), 2, (True, True)),
    (("a_s", "a_u"), (False, False), 4, (False, True)),
]


@pytest.mark.parametrize(("channels", "ac_flags", "deg", "filt"), FILTERED)
def test_a_filtered_transient_term_against_casadi_and_the_state_space(channels, ac_flags, deg, filt):
    # a channel filtered or derived on import: its leakage goes through its H too
    rng = np.random.default_rng(13)
    K = 40
    table = _table(channels, ac_flags, K, rng)
    for ch in range(len(channels)):  # a low-pass H on every channel, not only the AC one
        H = 1 / (1 + 1j * table[0] / (2 * np.pi * 15.0))
        table[12 + 6 * ch], table[13 + 6 * ch] = H.real, H.imag
    c_pass = bin_pass(channels, ac_flags, deg, K, filt)
    ca_map, _ = _rj_function(channels, ac_flags, deg, K, filt)
    nv = c_pass.size1_in(0)
    V = rng.normal(0, 0.2, nv)
    V[7:] *= 25  # transient terms of the size of the residuals
    got = c_pass.evaluate(V, PREF, table)
    want = ca_map.evaluate(V, PREF, table)
    assert got[0] == pytest.approx(want[0], rel=1e-12)
    for a, b in zip(got[1:], want[1:], strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.max(np.abs(b)))
    r_ref = _reference_residuals(V, channels, ac_flags, deg, table, filt)
    np.testing.assert_allclose(got[3], r_ref, rtol=0, atol=1e-9 * np.max(np.abs(r_ref)))
    # the filter matters here: without it the residuals differ
    assert np.max(np.abs(bin_pass(channels, ac_flags, deg, K).evaluate(V, PREF, table)[3] - r_ref)) \
        > 1e-2 * np.max(np.abs(r_ref))


#: the scalar loop with the hand-derived model (main at 2f3e631), an independent reference
SCALAR = Path(__file__).resolve().parent / "fdpass_scalar.c"
#: its channel codes (its ``KIND`` table)
KIND = {"a_s": 0, "a_u": 1, "x_s": 2, "x_u": 3, "F_t": 4}


def _build(tag, channels, ac_flags, deg, K, source):
    ncf = [n_coefficients(deg, a) for a in ac_flags]
    lib = _compile.compiled_c(f"test_fd_{tag}_" + "_".join(channels) + "_" + "_".join(map(str, ncf)),
                              source(channels, ncf))
    return _fdpass.BinPass(*_fdpass._entry(lib, len(channels), ncf), K)


def _scalar(channels, ncf):
    kinds = ", ".join(str(KIND[c]) for c in channels)
    return (_fdpass._header(channels, ncf) + f"static const int KIND[{len(channels)}] = {{{kinds}}};\n"
            + SCALAR.read_text())


def _outputs(a, b, channels, ac_flags, K):
    rng = np.random.default_rng(5)
    table = _table(channels, ac_flags, K, rng)
    for trial in range(3):
        V = rng.normal(0, 0.3, a.nv) * (trial > 0)
        yield from zip(a.evaluate(V, PREF, table), b.evaluate(V, PREF, table), strict=True)


@pytest.mark.parametrize(("channels", "ac_flags", "deg"), CASES)
def test_generated_pass_is_the_hand_derived_scalar_loop_to_rounding(channels, ac_flags, deg):
    # K = 257: a last chunk of one bin at every vector width (the lanes past the end unused)
    K = 257
    ref = _build("scalar", channels, ac_flags, deg, K, _scalar)
    for x, y in _outputs(bin_pass(channels, ac_flags, deg, K), ref, channels, ac_flags, K):
        x, y = np.atleast_1d(x), np.atleast_1d(y)
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12 * np.max(np.abs(y)))


@pytest.mark.parametrize("vw", [2, 4, 8])
@pytest.mark.parametrize(("channels", "ac_flags", "deg"), CASES[:2])
def test_every_vector_width_gives_the_same_bits(channels, ac_flags, deg, vw):
    # the portable flags with each width the source knows (8, 4 or 2 lanes a vector): every
    # lane of the generated model runs the scalar code's operations, and no sum of the loop
    # is split across lanes, so the build for this machine is matched to the bit
    K = 70
    got = _build(f"vw{vw}", channels, ac_flags, deg, K,
                 lambda ch, ncf: f"#define VW {vw}\n" + _fdpass.translation_unit(ch, ncf))
    for x, y in _outputs(got, bin_pass(channels, ac_flags, deg, K), channels, ac_flags, K):
        np.testing.assert_array_equal(x, y)


def test_the_generated_model_is_the_definitions_at_one_bin():
    # the CasADi function the C is generated from, against the numpy state space and
    # central differences in z = log(theta)
    import casadi as ca  # noqa: F401

    channels = ("a_s", "x_u", "F_t")
    f = _fdpass.physics_function(channels)
    rng = np.random.default_rng(3)
    th = PREF * np.exp(rng.normal(0, 0.2, 7))
    om = 2 * np.pi * 3.7
    U = rng.normal(0, 1, 4) + 1j * rng.normal(0, 1, 4)
    d = np.concatenate([[om, 0.5], np.column_stack([U.real, U.imag]).ravel()])
    out = np.asarray(f(th, d)).ravel().reshape(len(channels) + 1, _fdpass.BLOCK)

    def ref(z):
        t = th * np.exp(z)
        A, B, C, D = state_space(QuarterCarParams.from_array(t))
        rows = [OUTPUTS.index(c) for c in channels]
        G = ss_frequency_response(A, B, C[rows], D[rows], np.array([1j * om]))[0] @ U
        den = t[0] * t[1] * np.linalg.det(1j * om * np.eye(4) - A) / (t[2] * t[3])
        return np.append(G, den)

    val = ref(np.zeros(7))
    h = 1e-6
    dz = np.column_stack([(ref(h * e) - ref(-h * e)) / (2 * h) for e in np.eye(7)])
    for i in range(len(channels) + 1):
        np.testing.assert_allclose(out[i, 16] + 1j * out[i, 17], val[i], rtol=1e-10)
        got = out[i, :7] + 1j * out[i, 8:15]
        np.testing.assert_allclose(got, dz[i], rtol=0, atol=1e-6 * np.max(np.abs(dz[i])))
        assert out[i, 7] == 0.0 and out[i, 15] == 0.0


def test_every_channel_set_generates_in_the_vector_form():
    # no set of fitted channels falls back to the CasADi function for a statement form the
    # vector rewrite does not know
    from itertools import combinations

    names = ("a_s", "a_u", "x_s", "x_u", "F_t")
    for n in range(1, 6):
        for channels in combinations(names, n):
            src = _fdpass.generated_source(channels)
            assert src.count("res[0][") == _fdpass.BLOCK * (n + 1)


def test_a_generated_statement_of_another_form_is_refused(monkeypatch):
    # an operation the vector form does not have (exp of a vector) is not compiled silently
    import casadi as ca

    real = _fdpass.physics_function

    def with_exp(channels):
        f = real(channels)
        th, d = ca.SX.sym("theta", 7), ca.SX.sym("d", 10)
        return ca.Function("qcar_fd_physics", [th, d], [ca.exp(f(th, d))])

    monkeypatch.setattr(_fdpass, "physics_function", with_exp)
    with pytest.raises(ValueError, match="statement"):
        _fdpass.generated_source(("a_s",))


def test_c_loop_refuses_a_table_of_the_wrong_size():
    c_pass = bin_pass(("a_s", "a_u"), (False, False), 4, 50)
    with pytest.raises(ValueError, match="table entries"):
        c_pass.evaluate(np.zeros(27), PREF, np.zeros(22 * 49))


def test_without_a_compiler_the_casadi_function_is_used(monkeypatch):
    monkeypatch.setenv("QCAR_ID_NO_COMPILE", "1")
    assert bin_pass(("a_s", "a_u"), (False, False), 4, 50) is None
    from qcar_id.fit.freqdomain import _BinMap, bin_evaluator

    ev, how = bin_evaluator(("a_s", "a_u"), (False, False), 4, 50)
    assert isinstance(ev, _BinMap) and how == "interpreted"
