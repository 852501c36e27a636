"""What ``qcar-id import`` does to a channel, repeated by the measurement chain
(:mod:`qcar_id.chain`) on the model output: the ``scale`` of a derived channel, the
resampling's anti-alias low-pass, the crop after the filter; the records are made here from
closed-form signals (sums of sines: the exact "model output" at any rate) and imported by the
command itself."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.chain import MeasurementChain
from qcar_id.cli import app
from qcar_id.records import read_record

FS = 500.0


def _run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def _sines(t, f, seed):
    rng = np.random.default_rng(seed)
    ph = rng.uniform(0, 2 * np.pi, f.size)
    return np.sum((1.0 / f)[:, None] * np.sin(2 * np.pi * f[:, None] * t[None, :] + ph[:, None]), axis=0)


def _csv(path: Path, cols: dict[str, np.ndarray]) -> Path:
    np.savetxt(path, np.column_stack(list(cols.values())), delimiter=",", header=",".join(cols),
               comments="", fmt="%.17g")
    return path


def test_the_scale_of_a_derived_channel_is_repeated_and_a_measured_ones_is_not(tmp_path):
    t = np.arange(4000) / FS
    x_s = 1e-3 * _sines(t, np.geomspace(0.5, 20, 15), 1)
    w = 1e-3 * _sines(t, np.geomspace(0.5, 20, 15), 2)
    # the encoder counts the other way (scale -1: a calibration, the car's x_s is -column);
    # a_s derived from it, then scaled by 2 (a gain the rig's software applied)
    src = _csv(tmp_path / "enc.csv", {"time_s": t, "w_m": w, "xs_m": -x_s})
    out = tmp_path / "enc.h5"
    r = _run("import", src, "-o", out, "--map", "w=w_m", "--map", "x_s=xs_m", "--unit", "w=m",
             "--unit", "x_s=m", "--scale", "x_s=-1", "--derive", "a_s=x_s", "--scale", "a_s=2",
             "--lowpass", "a_s=25")
    assert r.exit_code == 0, r.output
    rec = read_record(out)
    np.testing.assert_allclose(rec["x_s"], x_s, rtol=0, atol=1e-15)
    chain = MeasurementChain.from_record(rec, ("a_s", "x_s"), linear=True)
    assert [(c.source, c.scale) for c in chain.channels] == [("x_s", 2.0), ("x_s", 1.0)]
    assert "scale 2" in chain.describe()
    # the chain on the car's own x_s gives the imported a_s: the import's operations, scale too
    Yc = chain.apply(x_s[:, None])[0]
    peak = np.abs(rec["a_s"]).max()
    assert np.abs(Yc[:, 0] - rec["a_s"]).max() <= 1e-9 * peak
    np.testing.assert_array_equal(Yc[:, 1], x_s)
    # and its response: twice the stencil's times the filter's
    one = MeasurementChain(FS, (type(chain.channels[0])("a_s", "x_s", 25.0, 2),))
    np.testing.assert_allclose(chain.frequency_response([3.0, 11.0])[0],
                               2 * one.frequency_response([3.0, 11.0])[0], rtol=1e-14)


def _resampled(tmp_path, both, crop=()):
    """``a_s`` (a closed-form sum of sines up to 190 Hz, amplitude 1/f) logged at 2 kHz and
    ``w`` at 500 Hz (or, ``both``, at 2 kHz too), imported onto 500 Hz: the import's anti-alias
    low-pass at 200 Hz on the 2 kHz channels."""
    f = np.geomspace(2.0, 190.0, 40)
    t2 = np.arange(16000) / 2000.0
    t5 = np.arange(4000) / FS
    a = _csv(tmp_path / "acc.csv", {"time_s": t2, "a_s": _sines(t2, f, 3)})
    tw = t2 if both else t5
    wsrc = _csv(tmp_path / "pan.csv", {"time_s": tw, "w_m": 1e-3 * _sines(tw, f[:20], 4)})
    out = tmp_path / f"rs{int(both)}{len(crop)}.h5"
    r = _run("import", a, wsrc, "-o", out, "--map", "a_s=a_s", "--map", "w=w_m", "--unit",
             "a_s=m/s^2", "--unit", "w=m", "--resample", "500",
             *(("--start", crop[0], "--stop", crop[1]) if crop else ()))
    assert r.exit_code == 0, r.output
    rec = read_record(out)
    return rec, _sines(rec.t + rec.attrs["time_offset_s"], f, 3)


@pytest.mark.parametrize("linear", [True, False])
def test_the_anti_alias_low_pass_is_approximated_at_the_records_rate(tmp_path, linear):
    rec, exact = _resampled(tmp_path, both=False)
    prov = json.loads(rec.attrs["provenance"])
    assert prov["channels"]["a_s"]["anti_alias_hz"] == 200.0 and "anti_alias_hz" not in prov["channels"]["w"]
    chain = MeasurementChain.from_record(rec, ("a_s",), linear=linear)
    assert chain.channels[0].anti_alias_hz == 200.0 and "anti-alias 200 Hz" in chain.describe()
    assert any("the same Butterworth at the record's rate, an approximation" in w for w in chain.warnings)
    # the exact signal at the record's rate (what the model puts out) through the chain, against
    # what the import made of it: closer than unfiltered, not exact (docs/model.md has the numbers)
    inner = slice(100, -100)
    ref = rec["a_s"][inner]
    err = lambda y: float(np.sqrt(np.mean((y[inner] - ref) ** 2) / np.mean(ref**2)))  # noqa: E731
    e_chain, e_raw = err(chain.apply(exact[:, None])[0][:, 0]), err(exact)
    print(f"anti-alias: chain {100 * e_chain:.3f} %, unfiltered {100 * e_raw:.3f} %")
    assert e_chain < 0.75 * e_raw and e_chain > 1e-4


def test_an_anti_alias_every_input_went_through_is_in_the_model_output(tmp_path):
    rec, _ = _resampled(tmp_path, both=True)
    for linear in (True, False):
        chain = MeasurementChain.from_record(rec, ("a_s",), linear=linear)
        assert chain.is_identity and any("carries the same filter" in n for n in chain.notes)


def _cropped(tmp_path, **crop):
    """A 12 s encoder run of the car (w, x_s, x_u at 500 Hz), imported with a_s, a_u derived
    from the positions and low-passed at 15 Hz, and ``crop`` (start_s, stop_s) applied."""
    from qcar_id.params import QuarterCarParams
    from qcar_id.simulate import RandomSettings, SensorSettings, random_record

    r = random_record(QuarterCarParams.preset("thesis"), RandomSettings(duration_s=12, fs=FS, seed=5),
                      SensorSettings(), positions=True)
    rng = np.random.default_rng(5)
    src = _csv(tmp_path / "run.csv", {"time_s": r.t, "w_m": r["w"], "xs_m": r["x_s"] + 2e-6 * rng.normal(size=r.n),
                                      "xu_m": r["x_u"] + 2e-6 * rng.normal(size=r.n)})
    out = tmp_path / f"run{len(crop)}.h5"
    args = ["import", src, "-o", out, "--map", "w=w_m", "--map", "x_s=xs_m", "--map", "x_u=xu_m",
            "--unit", "w=m", "--unit", "x_s=m", "--unit", "x_u=m", "--derive", "w_dot=w",
            "--derive", "a_s=x_s", "--derive", "a_u=x_u", "--lowpass", "a_s=15", "--lowpass", "a_u=15"]
    for k, v in crop.items():
        args += [f"--{k.split('_')[0]}", v]
    res = _run(*args)
    assert res.exit_code == 0, res.output
    return read_record(out)


def test_the_import_crops_before_it_filters_so_the_chain_repeats_it_exactly(tmp_path):
    from qcar_id.importers.filters import derivative, lowpass

    rec = _cropped(tmp_path, start_s=2.0, stop_s=10.0)
    prov = json.loads(rec.attrs["provenance"])
    assert prov["time"]["crop_samples"] == [1000, 999] and rec.n == 4001
    chain = MeasurementChain.from_record(rec, ("a_s", "a_u"), linear=True)
    assert chain.edge_samples == (0, 0) and not any("--start/--stop" in w for w in chain.warnings)
    # the chain on the cropped record's own positions is the record, ends included
    got = chain.apply(np.column_stack([rec["x_s"], rec["x_u"]]))[0]
    for j, c in enumerate(("a_s", "a_u")):
        peak = np.abs(rec[c]).max()
        assert np.abs(got[:, j] - rec[c]).max() <= 1e-9 * peak, c
    # what filtering before the crop gave instead: the ends off by a large part of the peak
    x_full = np.loadtxt(tmp_path / "run.csv", delimiter=",", skiprows=1)[:, 2]
    before = derivative(lowpass(x_full, 15.0, fs=FS), 2, fs=FS)[1000:-999]
    d = np.abs(got[:, 0] - before) / np.abs(before).max()
    print(f"filtered before the crop: the ends {d[:50].max():.3g}, {d[-50:].max():.3g} of the peak off")
    assert d[:50].max() > 0.05


def test_a_crop_after_the_resamplings_low_pass_is_warned_with_its_settling(tmp_path):
    from qcar_id.importers.filters import settling_samples

    rec, _ = _resampled(tmp_path, both=False, crop=("1.0", "7.0"))
    prov = json.loads(rec.attrs["provenance"])
    n = settling_samples(200.0, fs=FS)
    assert prov["channels"]["a_s"]["settling_samples"] == n and all(prov["time"]["crop_samples"])
    chain = MeasurementChain.from_record(rec, ("a_s",))
    assert chain.edge_samples == (n, n)
    (warn,) = [w for w in chain.warnings if "--start/--stop" in w]
    assert f"the first {n} samples" in warn and "\n" not in warn
    assert MeasurementChain.from_dict(json.loads(json.dumps(chain.to_dict()))) == chain


def test_in_sample_validate_of_a_cropped_filtered_import_is_the_fits_figure(tmp_path):
    from qcar_id.fit import FitOptions, fit_records
    from qcar_id.fit.validate import validate_records
    from qcar_id.params import QuarterCarParams

    rec = _cropped(tmp_path, start_s=2.0, stop_s=10.0)
    P = QuarterCarParams.preset("thesis")
    res = fit_records(rec, FitOptions(initial=P.replace(k_s=1.1 * P.k_s, b_s=0.9 * P.b_s), tol=1e-12))
    assert res.success and not any("--start/--stop" in w for w in res.warnings)
    v = validate_records(json.loads(res.to_json()), rec)
    for q in res.quality:
        got = v.records[0]["channels"][q["channel"]]["percent"]
        assert got == pytest.approx(q["percent"], rel=1e-6), q["channel"]


@pytest.mark.slow
def test_in_sample_validate_of_a_cropped_filtered_import_is_the_extended_fits_figure(tmp_path):
    from qcar_id.fit import FitOptions
    from qcar_id.fit.nonlinear import fit_extended
    from qcar_id.fit.validate import validate_records
    from qcar_id.params import QuarterCarParams

    rec = _cropped(tmp_path, start_s=2.0, stop_s=10.0)
    P = QuarterCarParams.preset("thesis")
    r = fit_extended([rec], "friction=suspension", FitOptions(initial=P, wide=True))
    assert r.success, r.status
    v = validate_records(r.to_dict(), rec)
    for q in r.quality:
        got = v.records[0]["channels"][q["channel"]]["percent"]
        assert got == pytest.approx(q["percent"], rel=1e-6), q["channel"]


def test_the_anti_alias_response_is_the_butterworth_squared_at_the_records_rate():
    from scipy.signal import butter, sosfreqz

    from qcar_id.chain import ChannelChain

    f = np.array([5.0, 50.0, 150.0, 200.0, 240.0])
    ch = MeasurementChain(FS, (ChannelChain("a_s", "a_s", anti_alias_hz=200.0, scale=-3.0),))
    _, h = sosfreqz(butter(4, 200.0, output="sos", fs=FS), worN=f, fs=FS)
    np.testing.assert_allclose(ch.frequency_response(f)[0], -3.0 * np.abs(h) ** 2, rtol=1e-12)
    assert abs(ch.frequency_response([200.0])[0, 0] + 1.5) < 1e-9  # -6.02 dB at the corner, x -3
