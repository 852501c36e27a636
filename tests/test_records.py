"""Record files: round trips, foreign files, units, atomic writing, and every
malformed input of the schema through the library and the CLI."""

import os

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id._io import sha256_file
from qcar_id.cli import app
from qcar_id.errors import OutputExistsError, RecordError, UsageError
from qcar_id.records import SCHEMA, Record, list_records, read_record, read_records, write_records

N = 500
FS = 250.0
RNG = np.random.default_rng(1)
DATA = {"a_s": RNG.standard_normal(N), "a_u": RNG.standard_normal(N),
        "w": 1e-3 * RNG.standard_normal(N), "w_dot": 1e-2 * RNG.standard_normal(N),
        "F_t": 100 * RNG.standard_normal(N), "F_d": 10 * RNG.standard_normal(N),
        "F_c": np.zeros(N)}
SI = {"a_s": "m/s^2", "a_u": "m/s^2", "w": "m", "w_dot": "m/s", "F_t": "N", "F_d": "N",
      "F_c": "N"}


def plain_file(path, *, units=SI, data=DATA, fs=FS, group=None, skip_attr=None):
    """A record written by plain h5py, the way another program would (no schema)."""
    with h5py.File(path, "w") as f:
        g = f if group is None else f.create_group(group)
        if fs is not None:
            g.attrs["sample_rate_hz"] = fs
        for k, v in data.items():
            ds = g.create_dataset(k, data=v)
            if k != skip_attr:
                ds.attrs["units"] = units[k]
    return path


def test_round_trip_root_and_groups(tmp_path):
    rec = Record(dict(DATA), FS, attrs={"frequency_hz": 5.0, "note": "x"},
                 channel_attrs={"F_t": {"ac_coupling_hz": 0.1}})
    out = write_records(tmp_path / "one.h5", rec)
    back = read_record(out)
    assert back.sample_rate_hz == FS and back.name == "/" and back.n == N
    for k, v in DATA.items():
        np.testing.assert_array_equal(back[k], v)
    assert back.frequency_hz == 5.0 and back.attrs["note"] == "x"
    assert back.ft_ac_coupling_hz == 0.1
    with h5py.File(out) as f:  # on disk: schema, units, gzip + shuffle
        assert f.attrs["schema"] == SCHEMA
        for k in DATA:
            assert f[k].attrs["units"] == SI[k]
            assert f[k].compression == "gzip" and f[k].shuffle
    recs = [Record({"w": DATA["w"]}, FS, name=f"dwell_{i:02d}Hz", attrs={"frequency_hz": float(i)})
            for i in (3, 4)]
    out = write_records(tmp_path / "sweep.h5", recs)
    assert list_records(out) == ["dwell_03Hz", "dwell_04Hz"]
    assert [r.frequency_hz for r in read_records(out)] == [3.0, 4.0]
    assert read_record(out, "dwell_04Hz").name == "dwell_04Hz"
    with pytest.raises(UsageError, match="--group"):
        read_record(out)
    with pytest.raises(RecordError, match="no group 'dwell_05Hz'"):
        read_record(out, "dwell_05Hz")


def test_foreign_file_without_schema_and_unit_conversion(tmp_path):
    units = {"a_s": "g", "a_u": "mm/s^2", "w": "mm", "w_dot": "mm/s", "F_t": "kN", "F_d": "kN",
             "F_c": "N"}
    f = plain_file(tmp_path / "foreign.h5", units=units, group="run1")
    with h5py.File(f, "a") as h:  # float32 and an extra dataset another program might add
        del h["run1/a_s"]
        h["run1"].create_dataset("a_s", data=DATA["a_s"].astype(np.float32))
        h["run1/a_s"].attrs["units"] = np.bytes_(b"g")
        h["run1"].create_dataset("temperature", data=np.ones(N))
    r = read_record(f)
    np.testing.assert_allclose(r["a_s"], DATA["a_s"].astype(np.float32) * 9.80665, rtol=1e-7)
    np.testing.assert_allclose(r["a_u"], DATA["a_u"] * 1e-3)
    np.testing.assert_allclose(r["w"], DATA["w"] * 1e-3)
    np.testing.assert_allclose(r["w_dot"], DATA["w_dot"] * 1e-3)
    np.testing.assert_allclose(r["F_t"], DATA["F_t"] * 1e3)
    np.testing.assert_allclose(r["F_d"], DATA["F_d"] * 1e3)
    assert r.ignored == ("temperature",)
    res = CliRunner().invoke(app, ["info", str(f)])
    assert res.exit_code == 0, res.output
    assert "run1" in res.stdout and "(none; read as qcar-id.record/1)" in res.stdout


def test_writing_is_atomic_and_respects_force(tmp_path):
    out = tmp_path / "x.h5"
    rec = Record({"w": DATA["w"]}, FS)
    write_records(out, rec)
    before = sha256_file(out)
    with pytest.raises(OutputExistsError, match="--force"):
        write_records(out, Record({"w": 2 * DATA["w"]}, FS))
    assert sha256_file(out) == before
    # a failure during writing leaves the old file and no temporary behind
    with pytest.raises(UsageError, match="unknown channel"):
        write_records(out, Record({"w": DATA["w"], "speed": DATA["w"]}, FS), force=True)
    assert sha256_file(out) == before
    assert sorted(os.listdir(tmp_path)) == ["x.h5"]
    write_records(out, Record({"w": 2 * DATA["w"]}, FS), force=True)
    np.testing.assert_array_equal(read_record(out)["w"], 2 * DATA["w"])
    with pytest.raises(UsageError, match="does not exist"):
        write_records(tmp_path / "nope" / "x.h5", rec)


def test_reading_never_modifies_the_input(tmp_path):
    f = plain_file(tmp_path / "in.h5")
    st = os.stat(f)
    h = sha256_file(f)
    read_records(f)
    read_record(f)
    CliRunner().invoke(app, ["info", str(f)])
    assert sha256_file(f) == h and os.stat(f).st_mtime_ns == st.st_mtime_ns


def test_require_names_missing_channel(tmp_path):
    f = plain_file(tmp_path / "in.h5", data={"a_s": DATA["a_s"], "w": DATA["w"]})
    r = read_record(f)
    with pytest.raises(RecordError, match=r"fit needs channel\(s\) a_u.*has a_s, w") as info:
        r.require("a_s", "a_u", purpose="fit")
    assert str(f) in str(info.value)


# --- every malformed file: library error and CLI exit 3, one line -----------

def _bad(tmp_path, kind):
    p = tmp_path / f"{kind}.h5"
    if kind == "text":
        p.write_text("time,a_s\n0,1\n")
    elif kind == "empty":
        p.write_bytes(b"")
    elif kind == "truncated":
        plain_file(p, data={k: RNG.standard_normal(20000) for k in DATA})
        size = p.stat().st_size
        with open(p, "r+b") as fh:
            fh.truncate(size // 2)
    elif kind == "no_record":
        with h5py.File(p, "w") as f:
            f.create_group("empty_group")
            f.create_dataset("speed", data=np.ones(3))
    elif kind == "no_rate":
        plain_file(p, fs=None)
    elif kind == "zero_rate":
        plain_file(p, fs=0.0)
    elif kind == "negative_rate":
        plain_file(p, fs=-1000.0)
    elif kind == "nan_rate":
        plain_file(p, fs=float("nan"))
    elif kind == "two_d":
        plain_file(p, data=dict(DATA, a_s=np.ones((N, 2))))
    elif kind == "lengths":
        plain_file(p, data=dict(DATA, w=np.ones(N - 1)))
    elif kind == "nan":
        a = DATA["a_u"].copy()
        a[123] = np.nan
        a[300] = np.inf
        plain_file(p, data=dict(DATA, a_u=a))
    elif kind == "inf":
        a = DATA["F_t"].copy()
        a[7] = -np.inf
        plain_file(p, data=dict(DATA, F_t=a))
    elif kind == "unknown_units":
        plain_file(p, units=dict(SI, w="furlong"))
    elif kind == "missing_units":
        plain_file(p, skip_attr="w_dot")
    elif kind == "wrong_dim_units":
        plain_file(p, units=dict(SI, F_t="m"))
    elif kind == "string_channel":
        plain_file(p, data=dict(DATA, w=np.array([b"x"] * N)))
    return p


BAD = {
    "text": r"not an HDF5 file",
    "empty": r"empty file \(0 bytes\)",
    "truncated": r"truncated",
    "no_record": r"no record found",
    "no_rate": r"missing attribute sample_rate_hz",
    "zero_rate": r"sample_rate_hz must be positive.*got 0\.0",
    "negative_rate": r"sample_rate_hz must be positive.*got -1000\.0",
    "nan_rate": r"sample_rate_hz must be positive.*got nan",
    "two_d": r"channel a_s: must be 1-D, has shape \(500, 2\)",
    "lengths": r"lengths differ.*500.*w has 499",
    "nan": r"channel a_u: non-finite value nan at index 123 \(first of 2\)",
    "inf": r"channel F_t: non-finite value -inf at index 7",
    "unknown_units": r"channel w: unknown units 'furlong'; accepted: m, mm",
    "missing_units": r"channel w_dot: missing string attribute 'units'",
    "wrong_dim_units": r"channel F_t: unknown units 'm'",
    "string_channel": r"channel w: must be numeric",
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_bad_file_library_error(tmp_path, kind):
    p = _bad(tmp_path, kind)
    with pytest.raises(RecordError, match=BAD[kind]) as info:
        read_records(p)
    assert str(p) in str(info.value)


@pytest.mark.parametrize("kind", sorted(BAD))
def test_bad_file_cli_exit_3_one_line(tmp_path, kind):
    p = _bad(tmp_path, kind)
    h = sha256_file(p)
    res = CliRunner().invoke(app, ["info", str(p)])
    assert res.exit_code == 3, (res.exit_code, res.output)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("qcar-id: error: ") and str(p) in lines[0]
    assert "Traceback" not in res.output and res.stdout == ""
    assert sha256_file(p) == h


def test_missing_file_and_folder(tmp_path):
    for arg in (tmp_path / "nope.h5", tmp_path):
        res = CliRunner().invoke(app, ["info", str(arg)])
        assert res.exit_code == 3 and len(res.stderr.strip().splitlines()) == 1


def test_sweep_file_with_rate_on_root_too(tmp_path):
    # another writer may put sample_rate_hz on the root as well as on each dwell
    p = tmp_path / "sweep.h5"
    with h5py.File(p, "w") as f:
        f.attrs["sample_rate_hz"] = FS
        for fr in (3, 4):
            g = f.create_group(f"dwell_{fr:02d}Hz")
            g.attrs["sample_rate_hz"] = FS
            g.attrs["frequency_hz"] = float(fr)
            g.create_dataset("w", data=DATA["w"]).attrs["units"] = "m"
    assert list_records(p) == ["dwell_03Hz", "dwell_04Hz"]
    res = CliRunner().invoke(app, ["info", str(p)])
    assert res.exit_code == 0, res.output


def test_writer_refuses_what_the_reader_would_reject(tmp_path):
    w = DATA["w"].copy()
    w[4] = np.nan
    with pytest.raises(UsageError, match="channel w: non-finite value nan at index 4"):
        write_records(tmp_path / "x.h5", Record({"w": w}, FS))
    with pytest.raises(UsageError, match="1-D"):
        write_records(tmp_path / "x.h5", Record({"w": np.ones((3, 2))}, FS))
    assert not (tmp_path / "x.h5").exists() and os.listdir(tmp_path) == []
