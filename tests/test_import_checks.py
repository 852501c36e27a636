"""``qcar-id import``: derivations against closed forms, time-base handling, provenance,
and every bad input as one line on stderr, exit 3, no file written."""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.importers.filters import LOWPASS_ORDER
from qcar_id.records import read_record

FS = 1000.0


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def csv(path: Path, cols: dict[str, np.ndarray], *, fmt="{!r}"):
    names = list(cols)
    n = len(next(iter(cols.values())))
    lines = [",".join(names)]
    lines += [",".join(fmt.format(float(cols[k][i])) for k in names) for i in range(n)]
    path.write_text("\n".join(lines) + "\n")
    return path


# --- derivations: closed forms ---------------------------------------------------

def _sine_fit(t, y, w):
    """Least-squares amplitudes of sin and cos at w (rad/s)."""
    a = np.column_stack([np.sin(w * t), np.cos(w * t)])
    return np.linalg.lstsq(a, y, rcond=None)[0]


def test_acceleration_from_position_is_minus_w2_x_zero_phase(tmp_path):
    f, amp, fc = 3.0, 2.0, 12.0  # 2 mm at 3 Hz, corner 12 Hz
    t = np.arange(int(6 * FS)) / FS
    src = csv(tmp_path / "pos.csv", {"time_s": t, "body_mm": amp * np.sin(2 * np.pi * f * t),
                                     "road_mm": amp * np.sin(2 * np.pi * f * t)})
    cfg = tmp_path / "m.toml"
    cfg.write_text(f"""
[channels.x_s]
column = "body_mm"
lowpass_hz = {fc}
[channels.a_s]
derive = "x_s"
lowpass_hz = {fc}
[channels.w]
column = "road_mm"
[channels.w_dot]
derive = "w"
""")
    out = tmp_path / "rec.h5"
    r = run("import", src, "-o", out, "--config", cfg)
    assert r.exit_code == 0, r.output
    rec = read_record(out)
    w = 2 * np.pi * f
    # sosfiltfilt: the Butterworth's squared magnitude, zero phase
    gain = 1.0 / (1.0 + (f / fc) ** (2 * LOWPASS_ORDER))
    inner = slice(int(FS), -int(FS))  # away from the filter's edge transients
    ti = t[inner]
    s, c = _sine_fit(ti, rec["a_s"][inner], w)
    assert s == pytest.approx(-w**2 * amp * 1e-3 * gain, rel=1e-6)
    assert abs(c) < 1e-6 * abs(s)  # phase zero
    np.testing.assert_allclose(rec["a_s"][inner], -w**2 * amp * 1e-3 * gain * np.sin(w * ti),
                               rtol=0, atol=1e-6 * w**2 * amp * 1e-3)
    # w_dot without a low-pass: the five-point derivative, w A cos(w t) to O(dt^4)
    np.testing.assert_allclose(rec["w_dot"][2:-2], w * amp * 1e-3 * np.cos(w * t[2:-2]),
                               rtol=0, atol=1e-7 * w * amp * 1e-3)
    # the two samples at each end: second-order one-sided differences
    np.testing.assert_allclose(rec["w_dot"], w * amp * 1e-3 * np.cos(w * t), rtol=0,
                               atol=1e-3 * w * amp * 1e-3)
    # the low-pass of x_s is recorded in its attributes; a_s says where it came from
    assert rec.channel_attrs["x_s"]["lowpass_hz"] == fc
    assert rec.channel_attrs["x_s"]["lowpass_order"] == LOWPASS_ORDER
    assert rec.channel_attrs["a_s"]["derived_from"] == "x_s"
    assert rec.channel_attrs["a_s"]["derivative_order"] == 2
    prov = json.loads(rec.attrs["provenance"])
    (d_a,) = [d for d in prov["derivations"] if d["channel"] == "a_s"]
    assert d_a["lowpass_hz"] == fc and d_a["lowpass_order"] == LOWPASS_ORDER
    assert "sosfiltfilt" in d_a["lowpass_method"]
    assert prov["filters"]["unfiltered"] == ["w", "w_dot"]
    assert any("corners differ" in n for n in prov["notes"])


def test_derive_works_on_the_channel_before_its_own_lowpass(tmp_path):
    # x_s low-passed at 2 Hz would remove a 5 Hz sine; a_s derived with its own 20 Hz keeps it
    t = np.arange(int(4 * FS)) / FS
    w = 2 * np.pi * 5.0
    src = csv(tmp_path / "p.csv", {"t": t, "x_mm": np.sin(w * t)})
    out = tmp_path / "r.h5"
    r = run("import", src, "-o", out, "--map", "x_s=x_mm", "--lowpass", "x_s=2",
            "--derive", "a_s=x_s", "--lowpass", "a_s=20")
    assert r.exit_code == 0, r.output
    rec = read_record(out)
    inner = slice(1000, -1000)
    gain20 = 1 / (1 + (5 / 20) ** 8)
    s, _ = _sine_fit(t[inner], rec["a_s"][inner], w)
    assert s == pytest.approx(-w**2 * 1e-3 * gain20, rel=1e-6)
    assert np.max(np.abs(rec["x_s"][inner])) < 2e-3 * 1e-3  # x_s itself: filtered away


# --- time base ------------------------------------------------------------------

def test_gap_is_an_error_unless_resampled_and_crop(tmp_path):
    t = np.arange(2000) / FS
    t = np.where(t >= 1.0, t + 0.05, t)  # 50 ms missing
    x = np.sin(2 * np.pi * t)
    src = csv(tmp_path / "g.csv", {"time_s": t, "a_s": x})
    out = tmp_path / "r.h5"
    r = run("import", src, "-o", out, "--unit", "a_s=m/s^2")
    assert r.exit_code == 3 and not out.exists()
    assert "a gap: worst interval 0.051 s at 0.999 s" in r.stderr and "--resample" in r.stderr
    r = run("import", src, "-o", out, "--unit", "a_s=m/s^2", "--resample", "500",
            "--start", "0.2", "--stop", "1.8")
    assert r.exit_code == 0, r.output
    rec = read_record(out)
    assert rec.sample_rate_hz == 500.0 and rec.n == 801
    tt = 0.2 + np.arange(801) / 500
    # anti-aliasing low-pass at 200 Hz and linear interpolation: a 1 Hz sine is kept
    far = np.abs(tt - 1.025) > 0.1  # across the gap it is a straight line, by design
    np.testing.assert_allclose(rec["a_s"][far], np.sin(2 * np.pi * tt[far]), atol=1e-5)
    lo, hi = np.sin(2 * np.pi * 0.999), np.sin(2 * np.pi * 1.05)
    mid = (tt > 1.0) & (tt < 1.048)
    np.testing.assert_allclose(rec["a_s"][mid], lo + (hi - lo) * (tt[mid] - 0.999) / 0.051,
                               atol=2e-3)
    assert rec.attrs["time_offset_s"] == pytest.approx(0.2)
    assert "resampled onto 500 Hz" in r.output


def test_jitter_within_tolerance_is_reported(tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(1000) / FS + rng.uniform(-2e-6, 2e-6, 1000)
    src = csv(tmp_path / "j.csv", {"time_s": t, "w_mm": np.zeros(1000)})
    out = tmp_path / "r.h5"
    r = run("import", src, "-o", out, "--map", "w=w_mm")
    assert r.exit_code == 0, r.output
    prov = json.loads(read_record(out).attrs["provenance"])
    assert 0.1 < prov["time"]["jitter_percent"] < 0.5
    assert prov["time"]["sample_rate_hz"] == pytest.approx(FS, rel=1e-5)


def test_remove_static_and_ac_coupling(tmp_path):
    t = np.arange(1000) / FS
    ft = 2.5 + 0.1 * np.sin(2 * np.pi * 4 * t)  # kN, 2.5 kN static
    src = csv(tmp_path / "f.csv", {"time_s": t, "load_kN": ft})
    cfg = tmp_path / "m.toml"
    cfg.write_text('[channels.F_t]\ncolumn = "load_kN"\nremove_static = true\n'
                   'ac_coupling_hz = 0.1\n')
    out = tmp_path / "r.h5"
    r = run("import", src, "-o", out, "--config", cfg)
    assert r.exit_code == 0, r.output
    rec = read_record(out)
    np.testing.assert_allclose(rec["F_t"], 1e3 * (ft - ft.mean()), atol=1e-9)
    assert rec.channel_attrs["F_t"]["static_removed"] == pytest.approx(1e3 * ft.mean())
    assert rec.ft_ac_coupling_hz == 0.1
    assert "static part 2500" in r.output


# --- bad input: one line, exit 3, nothing written -----------------------------

def _bad(tmp_path, kind):
    t = np.arange(100) / FS
    good = csv(tmp_path / "good.csv", {"time_s": t, "acc_g": np.ones(100), "x_mm": np.ones(100)})
    if kind == "unknown column":
        return [good, "--map", "a_s=acc_gg"], "no column for a_s 'acc_gg'; columns, closest " \
                                             "first: 'acc_g', "
    if kind == "unknown unit":
        return [good, "--map", "a_s=acc_g", "--unit", "a_s=furlong/s^2"], \
            "unknown unit 'furlong/s^2' for a_s (m/s^2); accepted: m/s^2"
    if kind == "no unit":
        csv(tmp_path / "nu.csv", {"time_s": t, "acc": np.ones(100)})
        return [tmp_path / "nu.csv", "--map", "a_s=acc"], "give --unit a_s=UNIT"
    if kind == "unknown channel":
        return [good, "--map", "a_z=acc_g"], "unknown channel 'a_z'; channels, closest first: " \
                                             "'a_s'"
    if kind == "unreadable":
        p = tmp_path / "blob.bin"
        p.write_bytes(bytes(range(256)) * 8)
        return [p, "--map", "a_s=x"], "cannot read: binary file"
    if kind == "corrupt mat":
        p = tmp_path / "bad.mat"
        p.write_bytes(b"MATLAB 5.0 MAT-file" + b"\x00" * 200)
        return [p, "--map", "a_s=x"], "cannot read as a MATLAB file"
    if kind == "unequal lengths":
        csv(tmp_path / "short.csv", {"F_t_kN": np.ones(99)})
        csv(tmp_path / "long.csv", {"acc_g": np.ones(100)})
        return [tmp_path / "long.csv", tmp_path / "short.csv", "--fs", "1000", "--map",
                "a_s=acc_g", "--map", "F_t=F_t_kN"], "unequal lengths: a_s"
    if kind == "non-numeric cell":
        p = tmp_path / "cell.csv"
        lines = good.read_text().splitlines()
        lines[42] = "0.041,1.0,1.0e-3x"
        p.write_text("\n".join(lines) + "\n")
        return [p, "--map", "a_s=acc_g"], "line 43, column 3 ('x_mm'): not a number: '1.0e-3x'"
    if kind == "time bases disagree":
        csv(tmp_path / "late.csv", {"time_s": t + 0.5, "F_t_kN": np.ones(100)})
        return [good, tmp_path / "late.csv", "--map", "a_s=acc_g", "--map", "F_t=F_t_kN"], \
            "time bases disagree: a_s"
    if kind == "bad toml":
        p = tmp_path / "m.toml"
        p.write_text("[channels.a_s\ncolumn = 1\n")
        return [good, "--config", p], "not a valid TOML channel map"
    if kind == "toml unknown key":
        p = tmp_path / "m.toml"
        p.write_text('[channels.a_s]\ncolum = "acc_g"\n')
        return [good, "--config", p], "unknown key 'colum'; keys, closest first: 'column'"
    if kind == "missing file":
        return [tmp_path / "nope.csv", "--map", "a_s=x"], "no such file"
    if kind == "nan":
        csv(tmp_path / "nan.csv", {"time_s": t, "acc_g": np.r_[np.ones(10), np.nan, np.ones(89)]})
        return [tmp_path / "nan.csv", "--map", "a_s=acc_g"], "non-finite value nan at sample 10"
    if kind == "ambiguous":
        return [good, good, "--map", "a_s=acc_g"], "say which with source = N"
    if kind == "second derivative without lowpass":
        return [good, "--map", "x_s=x_mm", "--derive", "a_s=x_s"], "needs lowpass_hz"
    raise AssertionError(kind)


KINDS = ["unknown column", "unknown unit", "no unit", "unknown channel", "unreadable",
         "corrupt mat", "unequal lengths", "non-numeric cell", "time bases disagree", "bad toml",
         "toml unknown key", "missing file", "nan", "ambiguous",
         "second derivative without lowpass"]


@pytest.mark.parametrize("kind", KINDS)
def test_bad_input_is_one_line_exit_3_nothing_written(tmp_path, kind):
    args, needle = _bad(tmp_path, kind)
    out = tmp_path / "out" / "rec.h5"
    out.parent.mkdir()
    r = run("import", *args, "-o", out)
    assert r.exit_code == 3, (r.exit_code, r.output)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qcar-id: error: "), r.stderr
    assert needle in lines[0], lines[0]
    assert "Traceback" not in r.output and r.stdout == ""
    assert os.listdir(out.parent) == []


def test_output_exists_is_exit_2_before_reading(tmp_path):
    out = tmp_path / "rec.h5"
    out.write_bytes(b"x")
    r = run("import", tmp_path / "nope.csv", "-o", out, "--map", "a_s=x")
    assert r.exit_code == 2 and "--force" in r.stderr and out.read_bytes() == b"x"


# --- read side: records.py and info --------------------------------------------

def test_matlab_shaped_vectors_are_read_as_1d(tmp_path):
    p = tmp_path / "m.h5"
    with h5py.File(p, "w") as f:
        f.attrs["sample_rate_hz"] = FS
        f.create_dataset("a_s", data=np.arange(5.0)[None, :]).attrs["units"] = "g"
        f.create_dataset("w", data=np.arange(5.0)[:, None]).attrs["units"] = "mm"
    rec = read_record(p)
    np.testing.assert_array_equal(rec["a_s"], np.arange(5.0) * 9.80665)
    np.testing.assert_array_equal(rec["w"], np.arange(5.0) * 1e-3)


def test_foreign_names_and_wrong_group_list_what_is_there(tmp_path):
    p = tmp_path / "f.h5"
    with h5py.File(p, "w") as f:
        f.attrs["sample_rate_hz"] = FS
        f.create_dataset("acc_body", data=np.ones(5))
    r = run("info", p)
    assert r.exit_code == 3
    assert "no channel datasets; it holds 1 dataset(s): 'acc_body' (5,)" in r.stderr
    assert "qcar-id import" in r.stderr
    q = tmp_path / "s.h5"
    with h5py.File(q, "w") as f:
        for name in ("dwell_03Hz", "dwell_07Hz", "other"):
            g = f.create_group(name)
            g.attrs["sample_rate_hz"] = FS
            g.create_dataset("w", data=np.ones(5)).attrs["units"] = "m"
    r = run("info", q, "--group", "dwell_7Hz")
    assert r.exit_code == 3
    assert "closest first: 'dwell_07Hz', 'dwell_03Hz', 'other'" in r.stderr


def test_info_on_a_csv_says_what_it_holds(tmp_path):
    p = csv(tmp_path / "rig.csv", {"time_s": np.arange(3) / FS, "acc_body_g": np.zeros(3)})
    r = run("info", p)
    assert r.exit_code == 3 and len(r.stderr.strip().splitlines()) == 1
    assert "2 numeric column(s) of 3 samples: 'time_s', 'acc_body_g'" in r.stderr
    assert f"qcar-id import {p}" in r.stderr


def test_info_prints_mean_beside_rms(tmp_path):
    t = np.arange(1000) / FS
    src = csv(tmp_path / "a.csv", {"time_s": t, "acc_g": 1.0 + 0 * t})
    out = tmp_path / "r.h5"
    assert run("import", src, "-o", out, "--map", "a_s=acc_g").exit_code == 0
    r = run("info", out, "--json")
    c = json.loads(r.stdout)["records"][0]["channels"]["a_s"]
    assert c["mean"] == pytest.approx(9.80665) and c["rms"] == pytest.approx(9.80665)
    r = run("info", out)
    assert "mean" in r.stdout and "9.8066" in r.stdout
