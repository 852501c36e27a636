"""``qcar-id import`` round trips, one per reader, on files built to look like real exports.

Every test takes the first seconds of ``datasets/rig_random.h5`` (read with
``read_record``), writes them the way a rig's software would -- other names,
other units (g, mm, mm/s, kN), ``a_u`` inverted (an accelerometer mounted
upside down), the forces in a second file -- imports them with a channel map
and checks that the original comes back to round-off.  Each writer's
docstring says which quirk of that format it reproduces.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io
from typer.testing import CliRunner

from qcar_id._io import sha256_file
from qcar_id.cli import app
from qcar_id.records import G0, read_record

ROOT = Path(__file__).resolve().parents[1]
N = 3000
ORIG = read_record(ROOT / "datasets" / "rig_random.h5").slice(0, N)
FS = ORIG.sample_rate_hz
T = np.arange(N) / FS
# the rig's view: file units and the inverted wheel accelerometer
ACC_S_G = ORIG["a_s"] / G0
ACC_U_G = -ORIG["a_u"] / G0
W_MM = ORIG["w"] * 1e3
WDOT_MMS = ORIG["w_dot"] * 1e3
FT_KN = ORIG["F_t"] / 1e3
FD_KN = ORIG["F_d"] / 1e3
FC_N = -ORIG["F_c"]  # logged with the opposite sign (all zeros here, sign still mapped)
CHANNELS = ("a_s", "a_u", "w", "w_dot", "F_t", "F_d", "F_c")


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def check_round_trip(out: Path, sources: list[Path], *, ac=True):
    rec = read_record(out)
    assert rec.sample_rate_hz == pytest.approx(FS, rel=1e-9)
    assert rec.n == N
    for ch in CHANNELS:
        ref = ORIG[ch]
        np.testing.assert_allclose(rec[ch], ref, rtol=1e-12,
                                   atol=1e-12 * max(float(np.max(np.abs(ref))), 1e-300), err_msg=ch)
    if ac:
        assert rec.ft_ac_coupling_hz == 0.1
    prov = json.loads(rec.attrs["provenance"])
    assert [s["sha256"] for s in prov["sources"]] == [sha256_file(s) for s in sources]
    assert rec.attrs["command"].startswith("qcar-id import")
    return rec, prov


# --- text: LabVIEW "Export to CSV" of two waveform graphs --------------------

def write_labview_csv(path: Path):
    """LabVIEW waveform-graph export: a header block of ``key,value`` lines, a comment,
    names in quotes holding commas, and one time column per plot (repeated time)."""
    names = ["Time - Body acc, ch0 (s)", "Amplitude - Body acc, ch0 (g)",
             "Time - Wheel acc, ch1 (s)", "Amplitude - Wheel acc, ch1 (g)",
             "Time - Road, LVDT", "Amplitude - Road, LVDT (mm)",
             "Time - Road speed", "Amplitude - Road speed (mm/s)"]
    lines = ["LabVIEW Export,", "Operator,rig 2", "Date,2024/03/05", "Sample rate,1000 Hz",
             "# channel 1 mounted upside down", ",".join(f'"{n}"' for n in names)]
    for i in range(N):
        t = f"{T[i]:.6f}"
        lines.append(",".join([t, repr(float(ACC_S_G[i])), t, repr(float(ACC_U_G[i])), t,
                               repr(float(W_MM[i])), t, repr(float(WDOT_MMS[i]))]))
    path.write_text("\n".join(lines) + "\n")
    return path


def write_force_tsv(path: Path):
    """A second logger's TSV: ``%`` comments, a trailing tab on every row, names with units."""
    lines = ["% force log", "time_s\tload_cell_kN\tF_d (kN)\tF_c_N\t"]
    lines += [f"{T[i]:.6f}\t{float(FT_KN[i])!r}\t{float(FD_KN[i])!r}\t{float(FC_N[i])!r}\t"
              for i in range(N)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_labview_csv_and_a_force_file_round_trip(tmp_path):
    rig = write_labview_csv(tmp_path / "rig.csv")
    forces = write_force_tsv(tmp_path / "forces.tsv")
    cfg = tmp_path / "rig.toml"
    cfg.write_text("""
[time]
columns = ["Time - Body acc, ch0 (s)", "time_s"]
[channels.a_s]
column = "Amplitude - Body acc, ch0 (g)"
[channels.a_u]
column = "Amplitude - Wheel acc, ch1 (g)"
scale = -1.0
[channels.w]
column = "#6"
source = 1
[channels.w_dot]
column = "Amplitude - Road speed (mm/s)"
[channels.F_t]
column = "load_cell_kN"
units = "kN"
ac_coupling_hz = 0.1
[channels.F_d]
column = "F_d (kN)"
[channels.F_c]
column = "#4"
source = 2
units = "N"
scale = -1.0
""")
    out = tmp_path / "rec.h5"
    r = run("import", rig, forces, "-o", out, "--config", cfg)
    assert r.exit_code == 0, r.output
    rec, prov = check_round_trip(out, [rig, forces])
    assert prov["channels"]["a_u"]["scale"] == -1.0
    assert prov["channels"]["w"]["units"] == "mm" and prov["channels"]["w"]["column"] == \
        "Amplitude - Road, LVDT (mm)"
    assert prov["map"]["channels"]["F_c"] == {"column": "#4", "source": 2, "units": "N",
                                              "scale": -1.0}


def test_the_same_on_the_command_line(tmp_path):
    rig = write_labview_csv(tmp_path / "rig.csv")
    forces = write_force_tsv(tmp_path / "forces.tsv")
    out = tmp_path / "rec.h5"
    r = run("import", rig, forces, "-o", out,
            "--map", "a_s=Amplitude - Body acc, ch0 (g)", "--map", "a_u=1:#4", "--scale", "a_u=-1",
            "--map", "w=1:#6", "--map", "w_dot=1:#8", "--map", "F_t=load_cell_kN",
            "--map", "F_d=2:#3", "--map", "F_c=2:#4", "--unit", "F_c=N", "--scale", "F_c=-1")
    assert r.exit_code == 0, r.output
    check_round_trip(out, [rig, forces], ac=False)
    # the four repeated LabVIEW time columns were checked to agree
    assert "4 time columns agree" in r.output


def write_lvm(path: Path, *, with_x=True):
    """LabVIEW "Write To Measurement File" (.lvm): a file header and a segment header,
    each ended by ``***End_of_Header***``, ``Delta_X`` per channel, decimal comma,
    tab-separated, an ``X_Value`` column and an empty ``Comment`` column at the end."""
    head = ["LabVIEW Measurement\t", "Writer_Version\t2", "Reader_Version\t2",
            "Separator\tTab", "Decimal_Separator\t,", "Multi_Headings\tNo",
            "X_Columns\tOne", "Time_Pref\tRelative", "Operator\trig", "Date\t2024/03/05",
            "***End_of_Header***", "", "Channels\t2\t\t", "Samples\t3000\t3000\t",
            "Date\t2024/03/05\t2024/03/05\t", "X_Dimension\tTime\tTime\t",
            "X0\t0,0000000000000000E+0\t0,0000000000000000E+0\t",
            "Delta_X\t0,001000\t0,001000\t", "***End_of_Header***"]
    cols = (["X_Value"] if with_x else []) + ["body_g", "road_mm", "Comment"]
    head.append("\t".join(cols))
    fmt = lambda v: repr(float(v)).replace(".", ",")  # noqa: E731
    for i in range(N):
        row = ([f"{T[i]:.6f}".replace(".", ",")] if with_x else []) + [fmt(ACC_S_G[i]),
                                                                       fmt(W_MM[i]), ""]
        head.append("\t".join(row))
    path.write_text("\n".join(head) + "\n")
    return path


@pytest.mark.parametrize("with_x", [True, False])
def test_labview_lvm(tmp_path, with_x):
    src = write_lvm(tmp_path / "run.lvm", with_x=with_x)
    out = tmp_path / "rec.h5"
    r = run("import", src, "-o", out, "--map", "a_s=body_g", "--map", "w=road_mm")
    assert r.exit_code == 0, r.output
    rec = read_record(out)
    assert rec.sample_rate_hz == pytest.approx(FS, rel=1e-12)  # from X_Value or Delta_X
    np.testing.assert_allclose(rec["a_s"], ORIG["a_s"], rtol=1e-12)
    np.testing.assert_allclose(rec["w"], ORIG["w"], rtol=1e-12)


# --- MATLAB v4/v5: plain variables, structs, dSpace ControlDesk ---------------

def test_mat_v5_plain_struct_and_dspace(tmp_path):
    """MAT v5 as MATLAB's ``save`` writes it: every vector 2-D ((N,1) columns, (1,N) rows),
    a struct of fields, and a second file that is a dSpace ControlDesk export: one struct
    with ``X`` (time, ``Name``/``Data``) and ``Y`` (a struct array of signals with
    ``Name`` as Simulink paths, ``Data``, ``Unit``)."""
    rig = tmp_path / "rig.mat"
    scipy.io.savemat(rig, {"t": T[:, None], "acc_body": ACC_S_G[:, None],
                           "acc_wheel": ACC_U_G[None, :],
                           "road": {"pos_mm": W_MM, "vel_mm_s": WDOT_MMS}, "fs": FS})
    sig = np.zeros((1, 3), dtype=[("Name", "O"), ("Type", "O"), ("Data", "O"), ("Unit", "O"),
                                  ("XIndex", "O")])
    for j, (name, data, unit) in enumerate([("Model Root/Rig/Load cell", FT_KN, "kN"),
                                            ("Model Root/Rig/Fd", FD_KN, "kN"),
                                            ("Model Root/Rig/Fc", FC_N, "N")]):
        sig[0, j] = (name, "Signal", data[None, :], unit, 1.0)
    x = np.zeros((1, 1), dtype=[("Name", "O"), ("Type", "O"), ("Data", "O")])
    x[0, 0] = ("Time", "Time", T[None, :])
    forces = tmp_path / "forces.mat"
    scipy.io.savemat(forces, {"rec_0042": {"X": x, "Y": sig, "Description": "ControlDesk"}})
    out = tmp_path / "rec.h5"
    r = run("import", rig, forces, "-o", out, "--map", "a_s=acc_body", "--unit", "a_s=g",
            "--map", "a_u=acc_wheel", "--unit", "a_u=g", "--scale", "a_u=-1",
            "--map", "w=road.pos_mm", "--map", "w_dot=road.vel_mm_s", "--unit", "w_dot=mm/s",
            "--map", "F_t=Model Root/Rig/Load cell", "--map", "F_d=Fd", "--map", "F_c=Fc",
            "--scale", "F_c=-1")
    assert r.exit_code == 0, r.output
    check_round_trip(out, [rig, forces], ac=False)


def test_mat_v4(tmp_path):
    """MAT v4 (``save -v4``): plain matrices only, no header text; the rate in ``dt``."""
    src = tmp_path / "old.mat"
    scipy.io.savemat(src, {"az": ACC_S_G[:, None], "zr": W_MM[:, None],
                           "dt": np.array([[1 / FS]])}, format="4")
    out = tmp_path / "rec.h5"
    r = run("import", src, "-o", out, "--map", "a_s=az", "--unit", "a_s=g",
            "--map", "w=zr", "--unit", "w=mm")
    assert r.exit_code == 0, r.output
    rec = read_record(out)
    assert rec.sample_rate_hz == pytest.approx(FS, rel=1e-12)
    np.testing.assert_allclose(rec["a_s"], ORIG["a_s"], rtol=1e-12)


# --- MATLAB v7.3: HDF5 in MATLAB's layout ------------------------------------

def _mat73_double(parent, name, matlab_shape_data):
    # MATLAB writes column-major: a MATLAB (N, 1) array is an HDF5 (1, N) dataset
    ds = parent.create_dataset(name, data=np.asarray(matlab_shape_data).T)
    ds.attrs["MATLAB_class"] = np.bytes_("double")
    return ds


def _mat73_char(parent, name, text):
    ds = parent.create_dataset(name, data=np.array([[ord(c)] for c in text], dtype=np.uint16))
    ds.attrs["MATLAB_class"] = np.bytes_("char")
    ds.attrs["MATLAB_int_decode"] = np.int32(2)
    return ds


def write_mat73(path: Path):
    """MAT v7.3 (``save -v7.3``): HDF5 behind a 512-byte user block holding MATLAB's text
    header; arrays transposed, ``MATLAB_class`` attributes, a struct as a group, char
    arrays as uint16 codes, and a dSpace struct array whose fields are object references
    into ``#refs#``."""
    with h5py.File(path, "w", userblock_size=512) as f:
        _mat73_double(f, "t", T[:, None])
        _mat73_double(f, "acc_body", ACC_S_G[None, :])
        _mat73_double(f, "acc_wheel", ACC_U_G[:, None])
        road = f.create_group("road")
        road.attrs["MATLAB_class"] = np.bytes_("struct")
        _mat73_double(road, "pos", W_MM[:, None])
        _mat73_double(road, "vel", WDOT_MMS[None, :])
        refs = f.create_group("#refs#")
        run_ = f.create_group("rec")
        run_.attrs["MATLAB_class"] = np.bytes_("struct")
        x = run_.create_group("X")
        x.attrs["MATLAB_class"] = np.bytes_("struct")
        _mat73_char(x, "Name", "Time")
        _mat73_double(x, "Data", T[None, :])
        y = run_.create_group("Y")
        y.attrs["MATLAB_class"] = np.bytes_("struct")
        fields = {"Name": [], "Data": [], "Unit": []}
        for j, (name, data, unit) in enumerate([("Model Root/Load cell", FT_KN, "kN"),
                                                ("Model Root/Fd", FD_KN, "kN"),
                                                ("Model Root/Fc", FC_N, "N")]):
            fields["Name"].append(_mat73_char(refs, f"n{j}", name).ref)
            fields["Data"].append(_mat73_double(refs, f"d{j}", data[None, :]).ref)
            fields["Unit"].append(_mat73_char(refs, f"u{j}", unit).ref)
        for k, v in fields.items():
            ds = y.create_dataset(k, data=np.array(v, dtype=h5py.ref_dtype).reshape(3, 1))
            ds.attrs["MATLAB_class"] = np.bytes_("cell")
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Tue Mar  5 10:00:00 2024 "
                 b"HDF5 schema 1.00 .")
    return path


def test_mat_v73(tmp_path):
    src = write_mat73(tmp_path / "rig73.mat")
    out = tmp_path / "rec.h5"
    r = run("import", src, "-o", out, "--map", "a_s=acc_body", "--unit", "a_s=g",
            "--map", "a_u=acc_wheel", "--unit", "a_u=g", "--scale", "a_u=-1",
            "--map", "w=road.pos", "--unit", "w=mm", "--map", "w_dot=road.vel",
            "--unit", "w_dot=mm/s", "--map", "F_t=Load cell", "--map", "F_d=Model Root/Fd",
            "--map", "F_c=Fc", "--scale", "F_c=-1", "--config", _ac_only(tmp_path))
    assert r.exit_code == 0, r.output
    check_round_trip(out, [src])
    # info on it says it is MATLAB v7.3 and points to import
    r = run("info", src)
    assert r.exit_code == 3 and "qcar-id import" in r.stderr


def _ac_only(tmp_path):
    p = tmp_path / "ac.toml"
    p.write_text('[channels.F_t]\nac_coupling_hz = 0.1\ncolumn = "Load cell"\n')
    return p


# --- NI TDMS ------------------------------------------------------------------

def test_tdms(tmp_path):
    """NI TDMS from LabVIEW: channels in groups, unit in ``unit_string``, the time as
    waveform properties ``wf_increment``/``wf_start_offset`` (no time channel), forces in
    another file."""
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

    def wf(group, name, data, unit):
        return ChannelObject(group, name, data, properties={
            "unit_string": unit, "wf_increment": 1 / FS, "wf_start_offset": 0.0,
            "wf_samples": N})

    rig, forces = tmp_path / "rig.tdms", tmp_path / "forces.tdms"
    with TdmsWriter(rig) as w:
        w.write_segment([RootObject({"name": "rig"}), GroupObject("Accelerations"),
                         wf("Accelerations", "Body", ACC_S_G, "g"),
                         wf("Accelerations", "Wheel", ACC_U_G, "g"),
                         wf("Actuator", "Position", W_MM, "mm"),
                         wf("Actuator", "Velocity", WDOT_MMS, "mm/s")])
    with TdmsWriter(forces) as w:
        w.write_segment([RootObject(), wf("Forces", "Load cell", FT_KN, "kN"),
                         wf("Forces", "Fd", FD_KN, "kN"), wf("Forces", "Fc", FC_N, "N")])
    out = tmp_path / "rec.h5"
    r = run("import", rig, forces, "-o", out, "--map", "a_s=Accelerations/Body",
            "--map", "a_u=Wheel", "--scale", "a_u=-1", "--map", "w=Position",
            "--map", "w_dot=Velocity", "--map", "F_t=Load cell", "--map", "F_d=Fd",
            "--map", "F_c=Fc", "--scale", "F_c=-1", "--config", _ac_only(tmp_path))
    assert r.exit_code == 0, r.output
    check_round_trip(out, [rig, forces])


# --- ASAM MDF -----------------------------------------------------------------

@pytest.mark.parametrize("version,ext", [("4.10", "mf4"), ("3.30", "mdf")])
def test_mdf(tmp_path, version, ext):
    """ASAM MDF: each channel group has its own master (time) channel, units on the
    channels; forces in a second file."""
    from asammdf import MDF, Signal

    def mdf(path, sigs):
        m = MDF(version=version)
        m.append([Signal(d, T, name=n, unit=u) for n, d, u in sigs])
        m.save(path, overwrite=True)
        m.close()
        return path

    rig = mdf(tmp_path / f"rig.{ext}", [("AccBody", ACC_S_G, "g"), ("AccWheel", ACC_U_G, "g"),
                                       ("ZRoad", W_MM, "mm"), ("VRoad", WDOT_MMS, "mm/s")])
    forces = mdf(tmp_path / f"forces.{ext}", [("LoadCell", FT_KN, "kN"), ("Fd", FD_KN, "kN"),
                                             ("Fc", FC_N, "N")])
    out = tmp_path / "rec.h5"
    r = run("import", rig, forces, "-o", out, "--map", "a_s=AccBody", "--map", "a_u=AccWheel",
            "--scale", "a_u=-1", "--map", "w=ZRoad", "--map", "w_dot=VRoad",
            "--map", "F_t=LoadCell", "--map", "F_d=Fd", "--map", "F_c=Fc", "--scale", "F_c=-1")
    assert r.exit_code == 0, r.output
    check_round_trip(out, [rig, forces], ac=False)


# --- HDF5 with foreign names ---------------------------------------------------

def test_foreign_hdf5(tmp_path):
    """Another tool's HDF5: nested groups, its own names, ``unit`` attributes, a rate
    attribute ``fs``, vectors stored (N, 1)."""
    src = tmp_path / "daq.h5"
    with h5py.File(src, "w") as f:
        g = f.create_group("daq/run1")
        g.attrs["fs"] = FS
        for name, data, unit in [("acc_body", ACC_S_G, "g"), ("acc_wheel", ACC_U_G, "g"),
                                 ("road", W_MM, "mm"), ("road_vel", WDOT_MMS, "mm/s"),
                                 ("ft", FT_KN, "kN"), ("fd", FD_KN, "kN"), ("fc", FC_N, "N")]:
            g.create_dataset(name, data=data[:, None]).attrs["unit"] = unit
    r = run("info", src)  # not a record: says what it holds
    assert r.exit_code == 3 and "'daq/run1/acc_body' (3000, 1)" in r.stderr
    assert "qcar-id import" in r.stderr
    out = tmp_path / "rec.h5"
    args = []
    for ch, name in [("a_s", "acc_body"), ("a_u", "acc_wheel"), ("w", "road"),
                     ("w_dot", "road_vel"), ("F_t", "ft"), ("F_d", "fd"), ("F_c", "fc")]:
        args += ["--map", f"{ch}=daq/run1/{name}"]
    r = run("import", src, "-o", out, *args, "--scale", "a_u=-1", "--scale", "F_c=-1")
    assert r.exit_code == 0, r.output
    check_round_trip(out, [src], ac=False)


def test_a_record_imports_itself_by_channel_names(tmp_path):
    """A qcar-id record is HDF5 too: its channels map themselves by name."""
    src = ROOT / "datasets" / "rig_random.h5"
    out = tmp_path / "crop.h5"
    r = run("import", src, "-o", out, "--stop", (N - 1) / FS)
    assert r.exit_code == 0, r.output
    rec = read_record(out)
    assert rec.n == N
    for ch in CHANNELS:
        np.testing.assert_array_equal(rec[ch], ORIG[ch])
    assert rec.ft_ac_coupling_hz == 0.1  # the record's AC coupling is not lost
