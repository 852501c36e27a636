"""qcar_id.model's small polynomial class against numpy.polynomial.Polynomial, which it
stands in for in transfer_function (so a fit need not import numpy.polynomial): the same
numbers to the last bit, operation by operation and for every transfer function."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial import Polynomial

from qcar_id import model
from qcar_id.model import linear  # the private _P lives there
from qcar_id.params import load_params


def _same(a, b):
    assert a.coef.dtype == b.coef.dtype == np.float64
    assert np.array_equal(a.coef, b.coef), (a.coef, b.coef)


def test_each_operation_is_numpys_to_the_last_bit():
    rng = np.random.default_rng(11)
    for _ in range(200):
        c1 = rng.normal(0, 10.0 ** rng.integers(-3, 6), rng.integers(1, 6))
        c2 = rng.normal(0, 10.0 ** rng.integers(-3, 6), rng.integers(1, 6))
        if rng.random() < 0.3:
            c1[-1] = 0.0  # trailing zeros are trimmed, as numpy does
        if rng.random() < 0.2:
            c2[:] = 0.0
        x = float(rng.normal(0, 100))
        P1, P2, Q1, Q2 = Polynomial(c1), Polynomial(c2), linear._P(c1), linear._P(c2)
        _same(Q1, P1)
        for op in (lambda a, b: a + b, lambda a, b: a - b, lambda a, b: a * b):
            _same(op(Q1, Q2), op(P1, P2))
            _same(op(Q1, x), op(P1, x))
            _same(op(x, Q1), op(x, P1))
            _same(op(np.float64(x), Q1), op(np.float64(x), P1))
        for k in (0, 1, 2, 3):
            _same(Q1**k, P1**k)


@pytest.mark.parametrize("preset", ["thesis", "thesis-initial"])
def test_transfer_functions_are_those_of_numpy_polynomial(preset, monkeypatch):
    p = load_params(preset)
    rng = np.random.default_rng(3)
    params = [p] + [p.from_array(p.as_array() * np.exp(rng.normal(0, 0.3, 7))) for _ in range(3)]
    got = {(q, o, i): model.transfer_function(q, o, i)
           for q in params for o in model.OUTPUTS for i in model.INPUTS}
    # transfer_function looks _P up in qcar_id.model.linear
    monkeypatch.setattr(linear, "_P", Polynomial)
    for (q, o, i), (num, den) in got.items():
        rnum, rden = model.transfer_function(q, o, i)
        assert np.array_equal(num, rnum) and np.array_equal(den, rden), (o, i)
