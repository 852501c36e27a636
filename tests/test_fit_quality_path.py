"""The frequency-domain fit's quality lines: the model simulated over the record in the time
domain (its initial state and offsets fitted by least squares), computed with the
time-domain fit's numpy matrices, against a plain loop over the samples."""

from __future__ import annotations

import numpy as np
import pytest

from qcar_id.fit import freqdomain as fd
from qcar_id.fit import timedomain as td
from qcar_id.fit._nummats import discrete_matrices

PREF = np.array([246.0, 45, 33000, 385000, 1400, 100, 10])
AC = {"F_t": (np.array([0.99, -0.99]), np.array([1.0, -0.98]), 0.3)}


@pytest.mark.parametrize(("hold", "channels", "ac"), [
    ("hermite", ("a_s", "a_u"), {}), ("tustin", ("a_s", "F_t"), AC), ("hermite", ("x_s", "F_t"), AC)])
def test_the_simulation_matrices_are_the_time_domain_fits(hold, channels, ac):
    light = discrete_matrices(1e-3, hold, channels, ac)
    # one object per model: the time-domain fit's matrices in this process, to the last bit
    assert discrete_matrices(1e-3, hold, channels, ac) is light
    full = td._matrices_function(1e-3, hold, channels, ac)  # the CasADi function, reference
    rng = np.random.default_rng(1)
    for _ in range(3):
        z = rng.normal(0, 0.3, 7)
        for a, b in zip(light(z, PREF)[2:], full(z, PREF)[2:], strict=True):
            b = np.asarray(b)
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-11 * np.abs(b).max())


def _loop_simulation(Ad, B0, B1, C, D, u, xi0):
    xi = np.array(xi0, dtype=float)
    out = np.empty((u.shape[0], C.shape[0]))
    for k in range(u.shape[0]):
        u1 = u[k + 1] if k + 1 < u.shape[0] else u[k]
        out[k] = C @ xi + D @ u[k]
        xi = Ad @ xi + B0 @ u[k] + B1 @ u1
    return out


def test_the_quality_simulation_is_the_least_squares_fit_of_a_plain_loop():
    rng = np.random.default_rng(7)
    N, fs = 3000, 1000.0
    t = np.arange(N) / fs
    w = 2e-3 * np.sin(2 * np.pi * 3 * t) + 1e-3 * np.sin(2 * np.pi * 11 * t + 0.4)
    wd = np.gradient(w, 1 / fs)
    u = np.column_stack([w, wd, np.zeros(N), np.zeros(N)])
    y = np.column_stack([rng.normal(0, 1, N) + 0.3, rng.normal(0, 5, N) - 1.0])
    scale = np.sqrt(np.mean(y**2, axis=0))
    part = fd.FreqDomainRecord(u, y, scale, fs, ("a_s", "a_u"), {}, (1.0, 40.0), 2)
    V = np.zeros(part.nv)
    V[:7] = [0.02, -0.05, 0.1, 0.0, -0.1, 0.05, 0.2]
    got = part.simulate(V, PREF)
    # reference: the matrices of the time-domain fit, the loop, free responses by powers, lstsq
    _, _, *mats = (np.asarray(x) for x in td._matrices_function(1 / fs, "hermite", part.channels,
                                                                {})(V[:7], PREF))
    Ad, B0, B1, C, D = mats
    n = Ad.shape[0]
    y0 = _loop_simulation(Ad, B0, B1, C, D, u, np.zeros(n))
    cols = []
    for i in range(n):
        e = np.zeros(n)
        e[i] = 1.0
        cols.append(_loop_simulation(Ad, np.zeros_like(B0), np.zeros_like(B1), C, np.zeros_like(D),
                                     u, e).ravel(order="F"))
    for j in range(2):  # an offset per motion channel
        o = np.zeros((N, 2))
        o[:, j] = 1.0
        cols.append(o.ravel(order="F"))
    A = np.column_stack(cols)
    wv = np.repeat(1 / scale, N)
    coef = np.linalg.lstsq(A * wv[:, None], (y - y0).ravel(order="F") * wv, rcond=None)[0]
    want = y0 + (A @ coef).reshape(N, 2, order="F")
    assert np.max(np.abs(got - want)) <= 1e-9 * np.max(np.abs(want))
    # the printed figures (RMS error in %) agree far below their printed digits
    for j in range(2):
        e_got = np.sqrt(np.mean((y[:, j] - got[:, j]) ** 2))
        e_want = np.sqrt(np.mean((y[:, j] - want[:, j]) ** 2))
        assert e_got == pytest.approx(e_want, rel=1e-10)
