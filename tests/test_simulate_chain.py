"""``qcar-id simulate ... --like MEASURED.h5`` / ``--derive`` / ``--lowpass``: a synthetic record
whose channels went through the import's chain (issue 23), read back by ``fit``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt
from typer.testing import CliRunner

from qcar_id.chain import ChannelChain, MeasurementChain
from qcar_id.cli import app
from qcar_id.errors import UsageError
from qcar_id.importers.filters import LOWPASS_METHOD, LOWPASS_ORDER
from qcar_id.params import QuarterCarParams
from qcar_id.records import Record, read_record, read_records, write_records
from qcar_id.simulate import (
    ImportChain,
    RandomSettings,
    SensorSettings,
    apply_import_chain,
    random_record,
    write_random_record,
)

runner = CliRunner()
LP = {"lowpass_hz": 12.0, "lowpass_order": LOWPASS_ORDER, "lowpass_method": LOWPASS_METHOD}


def _measured(tmp_path):
    """A record as ``qcar-id import`` writes a tabletop rig's: encoders, a_s/a_u derived and
    low-passed at 12 Hz, w_dot derived from the raw w, an AC-coupled load cell, 500 Hz."""
    n, fs = 2000, 500.0
    z = np.zeros(n)
    chans = {c: z + 1e-3 * np.sin(np.arange(n) * 0.05) for c in
             ("a_s", "a_u", "x_s", "x_u", "w", "w_dot", "F_t")}
    attrs = {"a_s": {**LP, "derived_from": "x_s", "derivative_order": 2},
             "a_u": {**LP, "derived_from": "x_u", "derivative_order": 2},
             "w_dot": {"derived_from": "w", "derivative_order": 1},
             "F_t": {"ac_coupling_hz": 0.1}}
    path = tmp_path / "measured.h5"
    write_records(path, Record(chans, fs, name="/", channel_attrs=attrs))
    return path


def _five_point_2(x, dt):
    y = np.gradient(np.gradient(x, dt, edge_order=2), dt, edge_order=2)
    y[2:-2] = (-x[4:] + 16 * x[3:-1] - 30 * x[2:-2] + 16 * x[1:-3] - x[:-4]) / (12 * dt ** 2)
    return y


def test_like_copies_the_chain_and_fit_recovers_the_car(tmp_path):
    like = _measured(tmp_path)
    out = tmp_path / "sim.h5"
    r = runner.invoke(app, ["simulate", "random", str(out), "--like", str(like), "--duration", "30",
                            "--seed", "3", "--encoder-m", "1e-6"])
    assert r.exit_code == 0, r.output
    assert "a_s = d^2/dt^2 x_s, low-pass 12 Hz" in r.output
    rec = read_record(out)
    assert rec.sample_rate_hz == 500.0 and rec.ft_ac_coupling_hz == 0.1
    for c in ("w", "x_s", "x_u"):  # encoders: whole counts of 1 um
        counts = rec[c] / 1e-6
        assert np.abs(counts - np.round(counts)).max() < 1e-6 and np.ptp(counts) > 100, c
    # the chain the fits read is the declared one
    chain = MeasurementChain.from_record(rec, ("a_s", "a_u"), linear=True)
    assert chain.channels == (ChannelChain("a_s", "x_s", 12.0, 2), ChannelChain("a_u", "x_u", 12.0, 2))
    m = read_record(like)
    for c in ("a_s", "a_u", "w_dot"):
        assert rec.channel_attrs[c] == m.channel_attrs[c]
    assert "lowpass_hz" not in rec.channel_attrs.get("w", {})
    # the written a_s is the encoder's x_s through scipy's filter and the five-point stencil
    sos = butter(4, 12.0, btype="low", output="sos", fs=500.0)
    ref = _five_point_2(sosfiltfilt(sos, rec["x_s"]), 1 / 500.0)
    assert rec["a_s"] == pytest.approx(ref, abs=1e-9 * np.abs(ref).max())
    # fitted through the chain: the true ratios p / m_s within 0.5 %
    fit = tmp_path / "fit.json"
    r = runner.invoke(app, ["fit", str(out), "--wide", "-o", str(fit)])
    assert r.exit_code == 0, r.output
    assert "derived from x_s (derivative 2) and low-pass filtered at 12 Hz" in r.output
    got = json.loads(fit.read_text())["parameters"]
    true = json.loads(rec.attrs["params"])
    for k in ("m_u", "k_s", "k_u", "b_s", "b_u", "b_sf"):
        assert got[k] / got["m_s"] == pytest.approx(true[k] / true["m_s"], rel=5e-3), k
    # validate reads the same chain: the fit's own in-sample figures
    r = runner.invoke(app, ["validate", str(fit), str(out), "--json"])
    assert r.exit_code == 0, r.output
    val = json.loads(r.stdout)["records"][0]["channels"]
    for q in json.loads(fit.read_text())["quality"]["channels"]:
        assert val[q["channel"]]["percent"] == pytest.approx(q["percent"], rel=1e-6)


def test_explicit_options_override_like_and_are_checked(tmp_path):
    like = _measured(tmp_path)
    out = tmp_path / "sim.h5"
    r = runner.invoke(app, ["simulate", "road", str(out), "--like", str(like), "--duration", "4",
                            "--lowpass", "a_s=20", "--lowpass", "F_t=30", "--fs", "1000"])
    assert r.exit_code == 0, r.output
    rec = read_record(out)
    assert rec.sample_rate_hz == 1000.0
    assert rec.channel_attrs["a_s"]["lowpass_hz"] == 20.0 and rec.channel_attrs["a_u"]["lowpass_hz"] == 12.0
    assert rec.channel_attrs["F_t"] == {**LP, "lowpass_hz": 30.0, "ac_coupling_hz": 0.1}
    r = runner.invoke(app, ["simulate", "random", str(tmp_path / "x.h5"), "--derive", "a_s=x_s"])
    assert r.exit_code == 2 and "second derivative needs a low-pass" in r.output
    r = runner.invoke(app, ["simulate", "sweep", str(tmp_path / "y.h5"), "--derive", "F_t=w"])
    assert r.exit_code == 2 and "can derive w_dot from w" in r.output
    r = runner.invoke(app, ["simulate", "random", str(tmp_path / "z.h5"), "--lowpass", "a_s"])
    assert r.exit_code == 2 and "CHANNEL=HZ" in r.output
    bad = tmp_path / "bad.h5"
    m = read_record(like)
    write_records(bad, Record(dict(m.channels), 500.0, channel_attrs={
        "a_s": {"lowpass_hz": 12.0, "lowpass_method": "moving average"}}))
    r = runner.invoke(app, ["simulate", "random", str(tmp_path / "w.h5"), "--like", str(bad)])
    assert r.exit_code == 3 and "channel a_s was low-pass filtered at 12 Hz" in r.output
    # a measured record with encoders gets them, raw or low-passed
    enc = tmp_path / "enc.h5"
    write_records(enc, Record(dict(m.channels), 500.0, channel_attrs={"x_u": dict(LP)}))
    r = runner.invoke(app, ["simulate", "random", str(tmp_path / "t.h5"), "--like", str(enc),
                            "--duration", "2"])
    assert r.exit_code == 0, r.output
    t = read_record(tmp_path / "t.h5")
    assert "x_s" in t and t.channel_attrs["x_u"] == LP and "lowpass_hz" not in t.channel_attrs.get("x_s", {})
    # a file of several runs: one chain for all, or refused
    runs = tmp_path / "runs.h5"
    write_records(runs, [Record(dict(m.channels), 500.0, name=n, channel_attrs=m.channel_attrs)
                         for n in ("run1", "run2")])
    r = runner.invoke(app, ["simulate", "random", str(tmp_path / "v.h5"), "--like", str(runs),
                            "--duration", "2"])
    assert r.exit_code == 0, r.output
    assert read_record(tmp_path / "v.h5").channel_attrs["a_s"] == m.channel_attrs["a_s"]
    write_records(runs, [Record(dict(m.channels), 500.0, name="run1", channel_attrs=m.channel_attrs),
                         Record(dict(m.channels), 500.0, name="run2")], force=True)
    r = runner.invoke(app, ["simulate", "random", str(tmp_path / "u.h5"), "--like", str(runs)])
    assert r.exit_code == 3 and "went through different chains" in r.output, r.output


def test_library_chain_and_encoders(tmp_path):
    p = QuarterCarParams.preset("thesis")
    rec = random_record(p, RandomSettings(duration_s=3, seed=1))
    chain = ImportChain(lowpass_hz=(("w", 20.0),), derive=(("w_dot", "w"),))
    assert chain.describe() == "w_dot = d/dt w; w = low-pass 20 Hz"
    out = apply_import_chain(rec, chain)
    dt = 1 / rec.sample_rate_hz
    x = rec["w"]
    wd = np.gradient(x, dt, edge_order=2)
    wd[2:-2] = (x[:-4] - 8 * x[1:-3] + 8 * x[3:-1] - x[4:]) / (12 * dt)
    assert out["w_dot"] == pytest.approx(wd, abs=1e-12)  # from the raw w, as the import does
    sos = butter(4, 20.0, btype="low", output="sos", fs=rec.sample_rate_hz)
    assert out["w"] == pytest.approx(sosfiltfilt(sos, x), abs=1e-15)
    assert rec.channel_attrs == {} and np.array_equal(rec["w"], x)  # the input untouched
    assert json.loads(out.attrs["import_chain"]) == chain.to_dict()
    assert apply_import_chain(rec, ImportChain()) is rec
    with pytest.raises(UsageError, match="encoder resolution must be > 0 m"):
        SensorSettings(encoder_m=0.0)
    # the chunked writer quantises the encoder as the one-shot record does
    s = SensorSettings(encoder_m=1e-5)
    one = random_record(p, RandomSettings(duration_s=3, seed=1), s)
    path = tmp_path / "chunked.h5"
    write_random_record(path, p, RandomSettings(duration_s=3, seed=1), s, chunk=1000)
    assert np.array_equal(read_record(path)["w"], one["w"])
    assert np.array_equal(one["w"], np.round(rec["w"] / 1e-5) * 1e-5)
    with pytest.raises(UsageError, match="corner must be > 0 Hz"):
        ImportChain(lowpass_hz=(("w", -1.0),))


# --- the library writers of the three commands (issue 25: one call each) -------------------

def test_the_library_writers_write_the_chained_records_and_say_what_they_did(tmp_path):
    import qcar_id.simulate as sl

    p = QuarterCarParams.preset("thesis")
    chain = ImportChain(lowpass_hz=(("w", 20.0),), derive=(("w_dot", "w"),))
    fs = 500.0
    settings = RandomSettings(duration_s=2.0, fs=fs, seed=4)
    res = sl.write_random(tmp_path / "r.h5", p, settings, chain=chain,
                          root_attrs={"command": "x"})
    got = read_record(tmp_path / "r.h5")
    # w low-passed as the import does: scipy's zero-phase Butterworth of the clean record
    clean = random_record(p, settings)
    sos = butter(LOWPASS_ORDER, 20.0, fs=fs, output="sos")
    assert np.allclose(got["w"], sosfiltfilt(sos, clean["w"]), rtol=0, atol=1e-9 * np.abs(clean["w"]).max())
    assert np.array_equal(got["a_s"], clean["a_s"])  # untouched by the chain
    assert (res.path, res.records, res.samples) == (str(tmp_path / "r.h5"), 1, 1000)
    assert res.report() == f"wrote {tmp_path / 'r.h5'}: 1 record(s), 1000 samples"
    assert res.notes == (f"channels as qcar-id import would write them: {chain.describe()}",)

    # a sweep: one group per dwell, the dwells' notes after the chain's; nothing without a chain
    res = sl.write_sweep(tmp_path / "s.h5", p, freqs_hz=[3.0, 4.0], fs=fs, settle_s=1.0,
                         dwell_s=1.0)
    recs = read_records(tmp_path / "s.h5")
    assert [r.frequency_hz for r in recs] == [3.0, 4.0] and res.records == 2
    assert res.samples == sum(r.n for r in recs) and res.notes == ()
    res = sl.write_road(tmp_path / "w.h5", p, duration_s=1.0, fs=fs)
    assert (res.records, res.samples, res.notes) == (1, 500, ())


def test_the_library_writers_check_the_disk_before_simulating(tmp_path, monkeypatch):
    import shutil

    import qcar_id.simulate as sl
    from qcar_id.errors import OutputError

    p = QuarterCarParams.preset("thesis")
    free = shutil.disk_usage(tmp_path).free
    too_long = 10 * free / sl.record_bytes(1000.0)  # ten times the free space at 1 kHz
    with pytest.raises(OutputError, match="free"):
        sl.write_road(tmp_path / "x.h5", p, duration_s=too_long, fs=1000.0)
    assert list(tmp_path.iterdir()) == []
    # above BIG_OUTPUT the caller hears the size first
    monkeypatch.setattr(sl, "BIG_OUTPUT", 1.0)
    notes = []
    sl.write_random(tmp_path / "r.h5", p, RandomSettings(duration_s=1.0, fs=200.0),
                    on_note=notes.append)
    assert len(notes) == 1 and notes[0].startswith(f"{tmp_path / 'r.h5'} will take about ")
    assert "(200 samples;" in notes[0]
