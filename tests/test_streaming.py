"""Commands that stream a record read it in chunks, with the whole-record results."""

import glob

import h5py
import numpy as np
import pytest

import qcar_id.records as records
from qcar_id.errors import RecordError
from qcar_id.records import file_summary, read_records, records_summary

SHIPPED = sorted(glob.glob("datasets/*.h5") + glob.glob("datasets/reference/*.h5"))


@pytest.fixture(params=[records.CHUNK_SAMPLES, 1000], ids=["default-chunk", "small-chunk"])
def chunk(request, monkeypatch):
    monkeypatch.setattr(records, "CHUNK_SAMPLES", request.param)
    return request.param


@pytest.mark.parametrize("path", SHIPPED)
def test_info_summary_chunked_equals_whole(path, chunk):
    whole = records_summary(path, read_records(path))
    got = file_summary(path)
    assert [r["name"] for r in got["records"]] == [r["name"] for r in whole["records"]]
    for a, b in zip(got["records"], whole["records"], strict=True):
        assert {k: v for k, v in a.items() if k != "channels"} == \
            {k: v for k, v in b.items() if k != "channels"}
        assert list(a["channels"]) == list(b["channels"])
        for ch, st in a["channels"].items():
            ref = b["channels"][ch]
            assert st["units"] == ref["units"]
            assert st.get("ac_coupling_hz") == ref.get("ac_coupling_hz")
            # np.mean sums pairwise, the chunks add partial sums: equal to rounding
            for k in ("mean", "rms"):
                assert st[k] == pytest.approx(ref[k], rel=1e-12, abs=1e-15 * ref["rms"])


def _write(path, data, *, shape=None, units="m/s^2"):
    with h5py.File(path, "w") as f:
        f.attrs["sample_rate_hz"] = 100.0
        x = np.asarray(data, dtype=float)
        ds = f.create_dataset("a_s", data=x.reshape(shape) if shape else x, chunks=True)
        ds.attrs["units"] = units
        f.create_dataset("a_u", data=np.ones(x.size)).attrs["units"] = "g"


def test_column_vector_and_units_as_the_reader(tmp_path, chunk):
    x = np.sin(np.arange(5000) * 0.01) + 0.2
    _write(tmp_path / "m.h5", x, shape=(1, 5000), units="mm/s^2")
    s = file_summary(tmp_path / "m.h5")["records"][0]["channels"]
    assert s["a_s"]["mean"] == pytest.approx(1e-3 * np.mean(x), rel=1e-12)
    assert s["a_s"]["rms"] == pytest.approx(1e-3 * np.sqrt(np.mean(x**2)), rel=1e-12)
    assert s["a_u"]["mean"] == pytest.approx(9.80665, rel=1e-15)


def test_non_finite_value_same_error_as_the_reader(tmp_path, chunk):
    x = np.zeros(5000)
    x[3210] = np.nan
    x[4000] = np.inf
    _write(tmp_path / "bad.h5", x)
    with pytest.raises(RecordError) as whole:
        read_records(tmp_path / "bad.h5")
    with pytest.raises(RecordError) as got:
        file_summary(tmp_path / "bad.h5")
    assert str(got.value) == str(whole.value)
    assert "at index 3210 (first of 2)" in str(got.value)


def test_info_reads_the_file_chunkwise(tmp_path, monkeypatch):
    """``qcar-id info`` never holds a whole channel: every read is at most a chunk."""
    from typer.testing import CliRunner

    from qcar_id.cli import app

    x = np.arange(50_000, dtype=float)
    _write(tmp_path / "r.h5", x)
    monkeypatch.setattr(records, "CHUNK_SAMPLES", 4096)
    sizes = []
    orig = h5py.Dataset.__getitem__

    def spy(self, key):
        out = orig(self, key)
        sizes.append(np.size(out))
        return out

    monkeypatch.setattr(h5py.Dataset, "__getitem__", spy)
    res = CliRunner().invoke(app, ["info", str(tmp_path / "r.h5"), "--json"])
    assert res.exit_code == 0, res.output
    assert sizes and max(sizes) <= 8192 < x.size
    assert '"samples": 50000' in res.output


# --- simulate: chunked writing --------------------------------------------------------------

@pytest.mark.parametrize("sensors", [
    {},
    {"noise": 0.02, "noise_channels": ("a_s", "a_u", "F_t"), "bias_a_s": 0.1, "ft_ac_hz": 0.5},
])
def test_chunked_simulate_equals_one_shot(tmp_path, sensors):
    from qcar_id.params import QuarterCarParams
    from qcar_id.simulate import RandomSettings, SensorSettings, random_record, write_random_record

    p = QuarterCarParams.preset("thesis")
    st = RandomSettings(duration_s=20.0, fs=500.0, fd_rms=30.0, seed=7)
    ss = SensorSettings(**sensors)
    records.write_records(tmp_path / "one.h5", random_record(p, st, ss))
    one = records.read_record(tmp_path / "one.h5")
    n = write_random_record(tmp_path / "c.h5", p, st, ss, chunk=1234)
    got = records.read_record(tmp_path / "c.h5")
    assert n == one.n == got.n
    assert list(got.channels) == list(one.channels)
    for c, x in one.channels.items():
        np.testing.assert_allclose(got[c], x, rtol=0, atol=1e-12 * np.max(np.abs(x)), err_msg=c)
    assert got.attrs == one.attrs
    assert got.channel_attrs == one.channel_attrs


def test_chunked_simulate_adc_and_cli(tmp_path, monkeypatch):
    """The CLI switches to the chunked writer above LONG_SAMPLES; quantised channels agree."""
    from typer.testing import CliRunner

    import qcar_id.simulate as sl
    from qcar_id.cli import app

    args = ["simulate", "random", "--duration", "8", "--fs", "400", "--noise", "0.01",
            "--adc-bits", "12", "--seed", "3"]
    r1 = CliRunner().invoke(app, [*args, str(tmp_path / "one.h5")])
    monkeypatch.setattr(sl, "LONG_SAMPLES", 1000)
    monkeypatch.setattr(sl, "CHUNK", 700)
    r2 = CliRunner().invoke(app, [*args, str(tmp_path / "chunked.h5")])
    assert r1.exit_code == 0 and r2.exit_code == 0, (r1.output, r2.output)
    assert "3200 samples" in r2.output
    a, b = records.read_record(tmp_path / "one.h5"), records.read_record(tmp_path / "chunked.h5")
    q = 2 * 5 * 9.80665 / 2**12
    for c in a.channels:
        d = np.abs(a[c] - b[c])
        if c in ("a_s", "a_u"):  # a rounding at a level's edge may move one sample by one count
            assert np.mean(d > 1e-12) < 1e-3 and d.max() <= q * 1.0000001
        else:
            assert d.max() <= 1e-12 * np.abs(a[c]).max()


# --- frf random: one pass over the segments ---------------------------------------------------

@pytest.mark.parametrize(("nperseg", "noverlap", "window"), [(None, None, "hann"),
                                                             (2000, 500, "hamming")])
def test_random_frf_equals_scipy_welch(nperseg, noverlap, window):
    from scipy import signal

    from qcar_id.frf import random_frf

    rec = records.read_record("datasets/rig_random.h5")
    res = random_frf(rec, nperseg=nperseg, noverlap=noverlap, window=window)
    kw = dict(fs=rec.sample_rate_hz, window=window, nperseg=res.settings["nperseg"],
              noverlap=res.settings["noverlap"], detrend="constant")
    f, Pww = signal.welch(rec["w"], **kw)
    lo, hi = res.settings["band_hz"]
    sel = (f >= lo) & (f <= hi) & (f > 0)
    for o in {pt.output for pt in res.points}:
        pts = [pt for pt in res.points if pt.output == o]
        _, Pwy = signal.csd(rec["w"], rec[o], **kw)
        _, Pyy = signal.welch(rec[o], **kw)
        h1, coh = (Pwy / Pww)[sel], (np.abs(Pwy) ** 2 / (Pww * Pyy))[sel]
        np.testing.assert_allclose([pt.frequency_hz for pt in pts], f[sel], rtol=1e-15)
        np.testing.assert_allclose([pt.measured for pt in pts], h1, rtol=1e-10)
        np.testing.assert_allclose([pt.h2 for pt in pts], (Pyy / np.conj(Pwy))[sel], rtol=1e-10)
        np.testing.assert_allclose([pt.coherence for pt in pts], coh, rtol=1e-10)


# --- evaluate: the record read once, the checks in the library call --------------------------

def test_evaluate_reads_the_record_once_and_reports_checks(monkeypatch, tmp_path):
    from typer.testing import CliRunner

    from qcar_id.checks import check_records
    from qcar_id.cli import app
    from qcar_id.evaluation import run_evaluate

    rec = records.read_record("datasets/rig_random.h5")
    # a record with a gravity offset on a_s: one data-check finding
    shifted = records.Record({**rec.channels, "a_s": rec["a_s"] + 9.80665}, rec.sample_rate_hz,
                             attrs=rec.attrs)
    records.write_records(tmp_path / "g.h5", shifted)
    expected = check_records([records.read_record(tmp_path / "g.h5")], "thesis")
    assert expected, "the shifted record should raise a data-check finding"
    seen = []
    run = run_evaluate(tmp_path / "g.h5", on_checks=seen.append)
    assert [f.message for f in run.checks] == [f.message for f in expected]
    assert len(seen) == 1 and [f.message for f in seen[0]] == [f.message for f in expected]
    calls = []
    orig = records.read_record

    def counting(*a, **k):
        calls.append(a)
        return orig(*a, **k)

    monkeypatch.setattr(records, "read_record", counting)
    res = CliRunner().invoke(app, ["evaluate", str(tmp_path / "g.h5"), "--json"])
    assert res.exit_code == 0, res.output
    assert len(calls) == 1
    assert expected[0].message in res.output  # stderr (mixed into the runner's output)
