"""qcar-id export: the fitted model read back by tools qcar-id did not write (scipy.io.loadmat,
python-control, the system C compiler) and checked against qcar-id's closed-form FRF."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id import model
from qcar_id.cli import app
from qcar_id.export import c_source, streaming_estimator, to_control
from qcar_id.params import QuarterCarParams
from qcar_id.records import read_record

control = pytest.importorskip("control")

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "datasets" / "reference" / "thesis_random_rig.h5"
FRICTION = ROOT / "docs" / "examples" / "friction_car.json"
#: a fitted car away from the thesis values (every parameter moved), as a fit file holds it
FITTED = QuarterCarParams(m_s=262.5, m_u=31.7, k_s=301234.0, k_u=401987.0, b_s=4987.0,
                          b_u=803.0, b_sf=2999.0)
F_HZ = np.geomspace(0.05, 200.0, 60)


@pytest.fixture(scope="module")
def fit_file(tmp_path_factory):
    """A ``qcar-id.fit/1`` document as ``qcar-id fit --out`` writes it (the members export
    reads: parameters, solver, provenance with the records' sample rate)."""
    path = tmp_path_factory.mktemp("fit") / "fit.json"
    doc = {"schema": "qcar-id.fit/1", "parameters": FITTED.to_dict(),
           "solver": {"success": True, "status": "Solve_Succeeded", "hold": "hermite",
                      "channels": ["a_s", "a_u"]},
           "provenance": {"inputs": [{"file": str(RIG), "group": "/", "samples": 60000,
                                      "sample_rate_hz": 1000.0}], "options": {}}}
    path.write_text(json.dumps(doc))
    return path


def two_port_from_closed_form(p, f):
    """The two-port FRF (ny x 4 per frequency) from qcar-id's closed-form transfer functions.

    The closed form's ``w`` input moves the road with ``w' = s w``; the two-port's ``w`` and
    ``w_dot`` enter through the tire spring ``k_u`` and damper ``b_u``: ``H_w = k_u/(k_u +
    b_u s) H_road`` and ``H_wdot = b_u/(k_u + b_u s) H_road`` (``H_w + s H_wdot = H_road``),
    except the output ``w``, which is the input ``w`` itself.
    """
    s = 2j * np.pi * f
    G = np.empty((f.size, len(model.OUTPUTS), 4), dtype=complex)
    for i, out in enumerate(model.OUTPUTS):
        road = model.frequency_response(p, f, out, "w")
        if out == "w":
            G[:, i, 0], G[:, i, 1] = 1.0, 0.0
        else:
            G[:, i, 0] = p.k_u / (p.k_u + p.b_u * s) * road
            G[:, i, 1] = p.b_u / (p.k_u + p.b_u * s) * road
        if out == "F_t":  # F_t = k_u (w - x_u) + b_u (w' - v_u): the inputs' own feed-through
            xu = model.frequency_response(p, f, "x_u", "w")
            G[:, i, 0] = p.k_u * (1 - xu)
            G[:, i, 1] = p.b_u * (1 - xu)
        G[:, i, 2] = model.frequency_response(p, f, out, "F_d")
        G[:, i, 3] = model.frequency_response(p, f, out, "F_c")
    return G


def control_frf(sys, f):
    """python-control's frequency response, (len(f), ny, nu)."""
    resp = sys.frequency_response(2 * np.pi * f)
    return np.moveaxis(np.asarray(resp.frdata if hasattr(resp, "frdata") else resp.fresp), -1, 0)


def assert_frf_close(G, ref, rtol=1e-9):
    err = np.abs(G - ref)
    scale = np.abs(ref).max(axis=0, keepdims=True)  # per channel: relative to its peak
    assert np.all(err <= rtol * scale + 1e-300), float((err / np.maximum(scale, 1e-300)).max())


def test_closed_form_two_port_agrees_with_the_road_input():
    """The reference above is right: H_w + s H_wdot is qcar-id's physical road FRF."""
    G = two_port_from_closed_form(FITTED, F_HZ)
    s = 2j * np.pi * F_HZ
    for i, out in enumerate(model.OUTPUTS):
        if out == "w":
            continue
        assert_frf_close((G[:, i, 0] + s * G[:, i, 1])[:, None],
                         model.frequency_response(FITTED, F_HZ, out, "w")[:, None])


def test_to_control_equals_qcar_ids_closed_form_frf(fit_file):
    sys = to_control(fit_file)
    assert sys.input_labels == ["w", "w_dot", "F_d", "F_c"]
    assert sys.output_labels == list(model.OUTPUTS)
    assert sys.state_labels == ["x_s", "v_s", "x_u", "v_u"]
    assert sys.isctime()
    assert_frf_close(control_frf(sys, F_HZ), two_port_from_closed_form(FITTED, F_HZ))
    # the thin re-export in qcar_id.model is the same call
    assert np.array_equal(model.to_control(FITTED).A, sys.A)


def test_to_control_discrete_is_python_controls_own_zoh(fit_file):
    sysd = to_control(fit_file, fs=1000.0)
    ref = control.c2d(control.ss(*model.state_space(FITTED)), 1e-3, method="zoh")
    assert sysd.dt == pytest.approx(1e-3)
    for a, b in ((sysd.A, ref.A), (sysd.B, ref.B), (sysd.C, ref.C), (sysd.D, ref.D)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12 * np.abs(b).max())


def test_mat_read_back_gives_the_fitted_frf(fit_file, tmp_path):
    from scipy import io

    out = tmp_path / "car.mat"
    res = CliRunner().invoke(app, ["export", str(fit_file), "--to", "mat", "-o", str(out)])
    assert res.exit_code == 0, res.output
    m = io.loadmat(out)
    names = [str(x[0][0]) for x in m["inputs"]]
    assert names == ["w", "w_dot", "F_d", "F_c"]
    assert [str(x[0][0]) for x in m["outputs"]] == list(model.OUTPUTS)
    assert [str(x[0][0]) for x in m["output_units"]][:2] == ["m/s^2", "m/s^2"]
    assert float(m["fs"][0, 0]) == 1000.0  # the fit's records' rate
    assert float(m["params"]["k_u"][0, 0][0, 0]) == FITTED.k_u
    sys = control.ss(m["A"], m["B"], m["C"], m["D"])
    assert_frf_close(control_frf(sys, F_HZ), two_port_from_closed_form(FITTED, F_HZ))
    # the discrete model: python-control's frequency response of Ad..Dd at Ts equals its own
    # c2d of the continuous one
    sysd = control.ss(m["Ad"], m["Bd"], m["Cd"], m["Dd"], float(m["Ts"][0, 0]))
    refd = control.c2d(control.ss(*model.state_space(FITTED)), 1e-3, method="zoh")
    fd = F_HZ[F_HZ < 400]
    assert_frf_close(control_frf(sysd, fd), control_frf(refd, fd))


def test_json_and_control_files_rebuild_the_same_model(fit_file, tmp_path):
    js, py = tmp_path / "car.json", tmp_path / "car.py"
    for fmt, out in (("json", js), ("control", py)):
        res = CliRunner().invoke(app, ["export", str(fit_file), "--to", fmt, "-o", str(out)])
        assert res.exit_code == 0, res.output
    doc = json.loads(js.read_text())
    assert doc["schema"] == "qcar-id.export/1"
    assert [s["unit"] for s in doc["states"]] == ["m", "m/s", "m", "m/s"]
    sys = control.ss(*(np.array(doc["continuous"][k]) for k in "ABCD"))
    assert_frf_close(control_frf(sys, F_HZ), two_port_from_closed_form(FITTED, F_HZ))
    ns: dict = {}
    exec(compile(py.read_text(), str(py), "exec"), ns)
    assert_frf_close(control_frf(ns["sys_c"], F_HZ), two_port_from_closed_form(FITTED, F_HZ))
    assert ns["sys_d"].dt == pytest.approx(1e-3)
    assert np.array_equal(ns["sys_d"].A, np.array(doc["discrete"]["A"]))


def test_a_nonlinear_fit_exports_its_linear_part_and_says_so(tmp_path):
    out = tmp_path / "f.json"
    res = CliRunner().invoke(app, ["export", str(FRICTION), "--to", "json", "-o", str(out),
                                   "--fs", "500"])
    assert res.exit_code == 0, res.output
    notes = [ln for ln in res.output.splitlines() if ln.startswith("note:")]
    assert any("friction=unsprung" in n and "linear part" in n for n in notes)
    doc = json.loads(out.read_text())
    p = QuarterCarParams.from_mapping(json.loads(FRICTION.read_text())["parameters"])
    np.testing.assert_array_equal(np.array(doc["continuous"]["A"]), model.state_space(p)[0])
    assert doc["discrete"]["fs_hz"] == 500.0 and "linear part" in doc["notes"][0]


# --- the C step ---------------------------------------------------------------

MAIN_C = r"""
#include <stdio.h>
#include "%(h)s"
int main(void)
{
    %(prefix)s_state s;
    double in[3], out[4];
    %(prefix)s_reset(&s);
    while (fread(in, sizeof(double), 3, stdin) == 3) {
        %(prefix)s_step(&s, in[0], in[1], in[2], out);
        fwrite(out, sizeof(double), 4, stdout);
    }
    return 0;
}
"""


def _compile(tmp_path, header, source, prefix):
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        pytest.skip("no C compiler on this machine")
    (tmp_path / f"{prefix}.h").write_text(header)
    (tmp_path / f"{prefix}.c").write_text(source)
    (tmp_path / "main.c").write_text(MAIN_C % {"h": f"{prefix}.h", "prefix": prefix})
    exe = tmp_path / "step"
    # strict C99, every warning an error: the file must build on a rig's compiler as it is
    subprocess.run([cc, "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2",
                    "-o", str(exe), str(tmp_path / f"{prefix}.c"), str(tmp_path / "main.c")],
                   check=True, capture_output=True, text=True)
    return exe


def _run_c(exe, a_s, a_u, F_c):
    u = np.ascontiguousarray(np.column_stack([a_s, a_u, F_c]), dtype="<f8")
    proc = subprocess.run([str(exe)], input=u.tobytes(), capture_output=True, check=True)
    return np.frombuffer(proc.stdout, dtype="<f8").reshape(-1, 4)


@pytest.fixture(scope="module")
def rig():
    return read_record(RIG).slice(0, 20000)


@pytest.mark.parametrize("name", ["open-loop", "kalman"])
def test_c_step_equals_the_python_streaming_step(name, rig, tmp_path):
    est = streaming_estimator(FITTED, name, fs=rig.sample_rate_hz, levels_from=rig)
    prefix = "qcar_" + name.replace("-", "")
    header, source = c_source(est, prefix=prefix)
    assert "malloc" not in source and "#include <" not in source  # no allocation, no libc
    exe = _compile(tmp_path, header, source, prefix)
    a_s, a_u, F_c = rig["a_s"], rig["a_u"], rig["F_c"]
    got = _run_c(exe, a_s, a_u, F_c)
    est.reset()
    ref = np.array([est.step(float(x), float(y), float(z)) for x, y, z in zip(a_s, a_u, F_c, strict=True)])
    assert got.shape == ref.shape
    scale = np.abs(ref).max(axis=0)
    assert np.all(np.abs(got - ref) <= 1e-12 * scale), (np.abs(got - ref) / scale).max(axis=0)


def test_c_kalman_predict_is_the_prior_without_a_measurement(rig, tmp_path):
    """The gap step of the C Kalman filter: x- <- Ad x- + Bd F_c, estimates H x-."""
    est = streaming_estimator(FITTED, "kalman", fs=rig.sample_rate_hz, levels_from=rig)
    header, source = c_source(est, prefix="qk")
    main = MAIN_C.replace("%(prefix)s_step(&s, in[0], in[1], in[2], out);",
                          "if (in[0] != in[0]) qk_predict(&s, in[2], out); "
                          "else qk_step(&s, in[0], in[1], in[2], out);")
    assert main != MAIN_C
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler on this machine")
    (tmp_path / "qk.h").write_text(header)
    (tmp_path / "qk.c").write_text(source)
    (tmp_path / "main.c").write_text(main % {"h": "qk.h", "prefix": "qk"})
    subprocess.run([cc, "-std=c99", "-O2", "-o", str(tmp_path / "x"), str(tmp_path / "qk.c"),
                    str(tmp_path / "main.c")], check=True)
    n = 3000
    a_s, a_u, F_c = (rig[c][:n].copy() for c in ("a_s", "a_u", "F_c"))
    a_s[1000:1050] = np.nan  # 50 lost samples
    got = _run_c(tmp_path / "x", a_s, a_u, F_c)
    d = est.design
    x = np.zeros(d.Ad.shape[0])
    est.reset()
    for k in range(n):
        if k < 1000:
            est.step(a_s[k], a_u[k], F_c[k])
        elif k < 1050:
            if k == 1000:
                x = est._v[:d.Ad.shape[0]].copy()
            ref = d.H[:4] @ x
            np.testing.assert_allclose(got[k], ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
            x = d.Ad @ x + d.Bd[:, 0] * F_c[k]


# --- bad input ----------------------------------------------------------------

def _one_line(res, code):
    err = res.stderr if hasattr(res, "stderr") else res.output
    assert res.exit_code == code, res.output
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("qcar-id: error:"), err
    return lines[0]


def test_a_file_that_is_no_fit_is_one_line_exit_3(tmp_path):
    bad = tmp_path / "notes.json"
    bad.write_text(json.dumps({"comment": "not a fit"}))
    line = _one_line(CliRunner().invoke(app, ["export", str(bad), "--to", "mat", "-o",
                                              str(tmp_path / "x.mat")]), 3)
    assert str(bad) in line
    assert not (tmp_path / "x.mat").exists()


def test_unknown_format_and_missing_rate_are_one_line_exit_2(fit_file, tmp_path):
    line = _one_line(CliRunner().invoke(app, ["export", str(fit_file), "--to", "xls"]), 2)
    assert "'xls'" in line and "--to" in line and "mat, control, json, c" in line
    line = _one_line(CliRunner().invoke(app, ["export", "thesis", "--to", "c", "-o",
                                              str(tmp_path / "s")]), 2)
    assert "--fs" in line
    line = _one_line(CliRunner().invoke(app, ["export", str(fit_file), "--to", "c", "-o",
                                              str(tmp_path / "k"), "--estimator", "kalman"]), 2)
    assert "--levels-from" in line and "--noise-std-a-s" in line
    assert not any(tmp_path.iterdir())


def test_existing_output_needs_force(fit_file, tmp_path):
    out = tmp_path / "m.json"
    out.write_text("{}")
    line = _one_line(CliRunner().invoke(app, ["export", str(fit_file), "--to", "json", "-o",
                                              str(out)]), 2)
    assert "--force" in line and out.read_text() == "{}"
