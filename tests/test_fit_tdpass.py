"""The compiled time-domain pass (qcar_id/fit/_tdpass.py) against a numpy reference.

The reference is the recursion written out with numpy on random matrices
(state, output, sensitivities ``S = d x / d V``, cost, ``J'e``, each channel's
``J'J`` and the per-channel sums), independent of the C loop's vector layout
(parameter lanes, zero pad, initial-state lanes padded to whole vectors).
Sizes cover the quarter car with and without an AC-coupling state (4 and 5
states), one to three channels, the 7-column and the full loop.  The build for
this machine (``-march=native``) and the portable build must give the same
numbers to the bit (each column is summed in the same order in every vector
width, no contraction); a machine signature names the native object, and a
compiler that refuses the native flags leaves the portable build.
"""

from __future__ import annotations

import numpy as np
import pytest

from qcar_id.fit import _compile, _tdpass


def _problem(n, ny, m, nrow, seed):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    Ad = 0.97 * q @ np.diag(rng.uniform(0.5, 1.0, n)) @ q.T  # stable, not diagonal
    mats = [Ad, rng.standard_normal((n, 4)), rng.standard_normal((n, 4)),
            rng.standard_normal((ny, n)), rng.standard_normal((ny, 4))]
    dmats = [0.1 * rng.standard_normal(a.shape + (7,)) for a in mats]
    yoff = rng.standard_normal(ny)
    rows = rng.standard_normal((nrow, 8 + 2 * ny))
    rows[:, 8 + ny:] = rng.uniform(0.5, 2.0, (nrow, ny))  # weights
    rows[::7, 8 + ny] = 0.0  # masked samples of the first channel
    xi = rng.standard_normal(n)
    S = np.zeros((n, m))
    S[:, :7] = 0.1 * rng.standard_normal((n, 7))
    if m > 7:
        S[:, 7:] = np.diag(rng.uniform(0.5, 2.0, n))
    acc = 0.01 * rng.standard_normal(_tdpass.acc_size(ny, m))  # a pass continued
    return [np.ascontiguousarray(a) for a in (*mats, *dmats, yoff)], rows, xi, S, acc


def _reference(args, rows, xi, S, acc, ny, m):
    """The recursion sample by sample in numpy (its own sums, in its own order)."""
    Ad, B0, B1, C, D, dAd, dB0, dB1, dC, dD, yoff = args
    x, S = xi.copy(), S.copy()
    p = 1 + m
    cost, g = acc[0], acc[1:p].copy()
    H = acc[p:p + ny * m * m].reshape(ny, m, m).copy()
    q = p + ny * m * m
    sWJ = acc[q:q + ny * m].reshape(ny, m).copy()
    sWe, sW2 = acc[q + ny * m:q + ny * m + ny].copy(), acc[q + ny * m + ny:].copy()
    for r in rows:
        u, u1, y, wt = r[:4], r[4:8], r[8:8 + ny], r[8 + ny:]
        e = wt * (yoff + C @ x + D @ u - y)
        J = C @ S
        J[:, :7] += np.einsum("cij,i->cj", dC, x) + np.einsum("clj,l->cj", dD, u)
        J *= wt[:, None]
        cost += e @ e
        g += J.T @ e
        H += J[:, :, None] * J[:, None, :]
        sWJ += wt[:, None] * J
        sWe += wt * e
        sW2 += wt * wt
        Sn = Ad @ S
        Sn[:, :7] += (np.einsum("ilj,l->ij", dAd, x) + np.einsum("ilj,l->ij", dB0, u)
                      + np.einsum("ilj,l->ij", dB1, u1))
        x, S = Ad @ x + B0 @ u + B1 @ u1, Sn
    return x, S, cost, g, H, sWJ, sWe, sW2


def _run(fn, args, rows, xi, S, acc, splits=()):
    xi, S, acc = xi.copy(), S.copy(), acc.copy()
    edges = [0, *splits, rows.shape[0]]
    for a, b in zip(edges[:-1], edges[1:], strict=True):  # a pass over chunks continues where it left
        fn(b - a, *args, np.ascontiguousarray(rows[a:b]), xi, S, acc)
    return xi, S, acc


SIZES = [(4, 2, 11), (4, 2, 7), (5, 2, 12), (5, 3, 7), (4, 1, 11), (5, 1, 12), (4, 3, 11)]


@pytest.mark.parametrize("n,ny,m", SIZES)
def test_pass_matches_a_numpy_recursion(n, ny, m):
    fn = _tdpass.pass_function(n, ny, m)
    if fn is None:
        pytest.skip("no C compiler: the C loop is not used")
    args, rows, xi, S, acc = _problem(n, ny, m, 300, seed=n * 100 + ny * 10 + m)
    lower = np.tril_indices(m, -1)
    x_c, S_c, acc_c = _run(fn, args, rows, xi, S, acc, splits=(1, 130))
    x_r, S_r, cost, g, H, sWJ, sWe, sW2 = _reference(args, rows, xi, S, acc, ny, m)
    np.testing.assert_allclose(x_c, x_r, rtol=1e-12, atol=1e-12 * np.abs(x_r).max())
    np.testing.assert_allclose(S_c, S_r, rtol=1e-12, atol=1e-12 * np.abs(S_r).max())
    parts = _tdpass_unpack(acc_c, ny, m)
    np.testing.assert_allclose(parts[0], cost, rtol=1e-12)
    for got, want in zip(parts[1:], (g, None, sWJ, sWe, sW2), strict=True):
        if want is not None:
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())
    Hc = parts[2]
    for c in range(ny):
        up = np.triu_indices(m)
        np.testing.assert_allclose(Hc[c][up], H[c][up], rtol=0, atol=1e-12 * np.abs(H[c]).max())
        # only the upper triangle is summed: the entries below it are left as they were
        p = 1 + m
        before = acc[p:p + ny * m * m].reshape(ny, m, m)[c]
        np.testing.assert_array_equal(Hc[c][lower], before[lower])
    # chunks of any length give the same numbers to the bit as one call
    np.testing.assert_array_equal(_run(fn, args, rows, xi, S, acc)[2], acc_c)


def _tdpass_unpack(acc, ny, m):
    p = 1 + m
    q = p + ny * m * m
    return (acc[0], acc[1:p], acc[p:q].reshape(ny, m, m), acc[q:q + ny * m].reshape(ny, m),
            acc[q + ny * m:q + ny * m + ny], acc[q + ny * m + ny:])


def _portable(n, ny, m):
    head = f"#define QN {n}\n#define QY {ny}\n#define QM {m}\n"
    lib = _compile.compiled_c(f"test_td_portable_n{n}_y{ny}_m{m}", head + _tdpass._SOURCE)
    return None if lib is None else _tdpass._wrap(lib)


@pytest.mark.parametrize("n,ny,m", [(4, 2, 11), (5, 2, 7)])
def test_native_and_portable_builds_agree_to_the_bit(n, ny, m, tmp_path, monkeypatch):
    monkeypatch.setenv("QCAR_ID_CACHE", str(tmp_path))
    native, portable = _tdpass.pass_function(n, ny, m), _portable(n, ny, m)
    if native is None or portable is None:
        pytest.skip("no C compiler: the C loop is not used")
    if _compile._machine() is None:
        pytest.skip("no CPU identification: only the portable build exists")
    args, rows, xi, S, acc = _problem(n, ny, m, 500, seed=7)
    got, want = _run(native, args, rows, xi, S, acc), _run(portable, args, rows, xi, S, acc)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_native_object_is_named_by_the_machine_and_refused_flags_fall_back(tmp_path,
                                                                              monkeypatch):
    if _compile._compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("QCAR_ID_CACHE", str(tmp_path))
    src = "double qcar_twice(double x) { return 2.0 * x; }\n"
    monkeypatch.setattr(_compile, "_MACHINE", ["aaaa0000aaaa0000"])
    assert _compile.compiled_c("twice", src, native=True) is not None
    monkeypatch.setattr(_compile, "_MACHINE", ["bbbb1111bbbb1111"])  # another CPU
    assert _compile.compiled_c("twice", src, native=True) is not None
    names = sorted(p.name for p in tmp_path.glob("twice*.so"))
    assert len(names) == 2 and names[0].startswith("twice-aaaa") and names[1].startswith("twice-bbbb")
    # a compiler that refuses the native flags: the portable object, the refusal recorded
    monkeypatch.setattr(_compile, "_MACHINE", ["cccc2222cccc2222"])
    monkeypatch.setattr(_compile, "_CFLAGS_NATIVE", ("-fno-such-flag-qcar",) + _compile._CFLAGS_C)
    lib = _compile.compiled_c("twice", src, native=True)
    assert lib is not None
    import ctypes

    lib.qcar_twice.restype = ctypes.c_double
    lib.qcar_twice.argtypes = [ctypes.c_double]
    assert lib.qcar_twice(1.25) == 2.5
    assert list(tmp_path.glob("twice-cccc*.failed"))
    assert [p for p in tmp_path.glob("twice-*.so") if not p.name.startswith(("twice-aaaa",
                                                                             "twice-bbbb"))]
    # no machine identification: the portable object only
    monkeypatch.setattr(_compile, "_MACHINE", [None])
    assert _compile.compiled_c("twice", src, native=True) is not None


def test_the_wrapper_follows_new_arrays_between_calls():
    """The wrapper reuses the addresses of the arrays of its previous call: a new array in
    the same place (or a freed one's successor) is read from its own memory."""
    fn = _tdpass.pass_function(4, 2, 7)
    if fn is None:
        pytest.skip("no C compiler: the C loop is not used")
    args, rows, xi, S, acc = _problem(4, 2, 7, 200, seed=11)
    want = _run(fn, args, rows, xi, S, acc, splits=(50,))
    for _ in range(3):  # fresh copies of everything each time: no stale address is used
        got = _run(fn, [a.copy() for a in args], rows.copy(), xi.copy(), S.copy(), acc.copy(),
                   splits=(50,))
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="C-contiguous float64"):
        fn(10, *args, np.asfortranarray(rows[:10]), xi, S, acc)
