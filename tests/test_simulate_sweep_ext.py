"""``simulate sweep`` of the extended car (issue 14) against independent references: the shipped
linear sweep (bit for bit), the closed-form phase ``-2 pi f tau`` of a pure delay, and the
describing function of Coulomb friction."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.params import QuarterCarParams
from qcar_id.records import read_records
from qcar_id.structure import ModelStructure, params_document

THESIS = QuarterCarParams.preset("thesis")
SHIPPED = Path(__file__).resolve().parents[1] / "datasets" / "sweep.h5"
FAST = ["--settle", "1", "--dwell", "1"]


def _run(*args):
    r = CliRunner().invoke(app, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return r


def _car(tmp_path, name, spec=None, values=None):
    s = ModelStructure() if spec is None else ModelStructure.from_spec(spec, THESIS, values)
    f = tmp_path / f"{name}.json"
    f.write_text(json.dumps(params_document(THESIS, s)))
    return f


def _sweep(tmp_path, car, name, *opts):
    out = tmp_path / f"{name}.h5"
    _run("simulate", "sweep", out, "--params", car, *opts)
    return out


def _frf(path):
    doc = json.loads(_run("frf", "sweep", path, "--json").stdout)
    return {(p["output"], p["frequency_hz"]): p["measured"] for p in doc["points"]}


def test_linear_car_file_gives_the_shipped_sweep_bit_for_bit(tmp_path):
    # datasets/make.sh: `simulate sweep sweep.h5 --seed 13`, made before sweep took extensions.
    # Bit for bit against the same command without a car file, run here; against the shipped
    # file to rounding: with numpy 2.4 / scipy 1.17 the shipped file's own command moves its
    # samples by up to 4e-14 of a channel's peak (what a new numpy/scipy broke, 2026-12-25).
    out = _sweep(tmp_path, _car(tmp_path, "linear"), "lin", "--seed", "13")
    plain = tmp_path / "plain.h5"
    _run("simulate", "sweep", plain, "--seed", "13")
    got, here, want = read_records(out), read_records(plain), read_records(SHIPPED)
    assert [r.name for r in got] == [r.name for r in want] and len(got) == 17
    for g, h, w in zip(got, here, want, strict=True):
        assert set(g.channels) == set(w.channels) == set(h.channels)
        for c in w.channels:
            assert np.array_equal(g[c], h[c]), (g.name, c)
            peak = float(np.max(np.abs(w[c]))) or 1.0
            assert np.max(np.abs(g[c] - w[c])) <= 1e-12 * peak, (g.name, c)
    with h5py.File(out) as h:
        assert "model" not in h[got[0].name].attrs


def test_delay_on_a_s_is_a_phase_of_minus_2_pi_f_tau(tmp_path):
    tau, freqs = 2.5e-3, (4.0, 8.0, 12.0)
    opts = ["--freqs", ",".join(map(str, freqs)), *FAST]
    lin = _frf(_sweep(tmp_path, _car(tmp_path, "lin"), "lin", *opts))
    out = _sweep(tmp_path, _car(tmp_path, "del", "delay=a_s", {"tau_a_s": tau}), "del", *opts)
    ext = _frf(out)
    for f in freqs:
        dphi = np.deg2rad(ext["a_s", f]["phase_deg"] - lin["a_s", f]["phase_deg"])
        assert dphi == pytest.approx(-2 * np.pi * f * tau, abs=2e-5), f
        assert ext["a_s", f]["magnitude"] == pytest.approx(lin["a_s", f]["magnitude"], rel=1e-5)
        # the channels without a delay are the linear car's (RK4 against the exact simulation)
        for ch in ("a_u", "F_t"):
            assert ext[ch, f]["phase_deg"] == pytest.approx(lin[ch, f]["phase_deg"], abs=1e-5)
    with h5py.File(out) as h:
        assert json.loads(h["dwell_04Hz"].attrs["model"])["extensions"] == ["delay=a_s"]


def _describing_function_a_u(p, f, Ff, W):
    """``a_u / w`` of the car with the friction on the unsprung mass replaced by its describing
    function, an equivalent damper ``4 Ff / (pi omega |X_u|)`` to ground (solved by iteration)."""
    ms, mu, ks, ku, bs, bu, bsf = p.as_array()
    om = 2 * np.pi * f
    c = 0.0
    for _ in range(200):
        M = np.array([[-om**2 * ms + 1j * om * (bs + bsf) + ks, -(ks + 1j * om * bs)],
                      [-(ks + 1j * om * bs), -om**2 * mu + 1j * om * (bs + bu + c) + ks + ku]])
        Xs, Xu = np.linalg.solve(M, [0.0, (ku + 1j * om * bu)])
        c = 0.5 * c + 0.5 * 4 * Ff / (np.pi * om * abs(Xu) * W)
    return -(om**2) * Xu


def test_coulomb_friction_makes_the_frf_depend_on_the_amplitude(tmp_path):
    Ff, freqs = 60.0, (3.0, 6.0)
    opts = ["--freqs", "3,6", *FAST]
    res = {}
    for car in ("lin", "fric"):
        spec = ("friction=unsprung", {"Ff_u": Ff}) if car == "fric" else (None, None)
        path = _car(tmp_path, car, *spec)
        for A in (1e-3, 4e-3):
            res[car, A] = _frf(_sweep(tmp_path, path, f"{car}{A:g}", "--amplitude", A, *opts))
    for f in freqs:
        lin = [res["lin", A]["a_u", f]["magnitude"] for A in (1e-3, 4e-3)]
        fric = [res["fric", A]["a_u", f]["magnitude"] for A in (1e-3, 4e-3)]
        assert lin[0] == pytest.approx(lin[1], rel=1e-9)  # linear: no amplitude dependence
        assert abs(fric[0] / fric[1] - 1) > 0.05  # friction: a visible one (7 %, 11 %)
        for A, m in zip((1e-3, 4e-3), fric, strict=True):
            want = abs(_describing_function_a_u(THESIS, f, Ff, A))
            # the describing function neglects the harmonics: within 0.9 % here
            assert m == pytest.approx(want, rel=0.015), (f, A)
