"""The simulation studies (thesis sec. 4.4, 4.5) and ``qcar-id study``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.params import PARAM_NAMES, QuarterCarParams
from qcar_id.studies import (
    THESIS_TABLE_4_4,
    StudySettings,
    classify,
    integrator_study,
    integrators_report,
    sensitivity_report,
    sensitivity_study,
    study_records,
)

P = QuarterCarParams.preset("thesis")
SHORT = dict(duration_s=10.0, seed=4)
runner = CliRunner()


@pytest.fixture(scope="module")
def tustin_records():
    return study_records(P, StudySettings(plant="tustin", **SHORT))


@pytest.fixture(scope="module")
def exact_records():
    return study_records(P, StudySettings(plant="exact", **SHORT))


def _row(res, test, integ):
    return next(r for r in res.rows if r["test"] == test and r["integrator"] == integ)


def test_records_superpose_and_tustin_w_is_trapezoid_of_w_dot(tustin_records, exact_records):
    for recs in (tustin_records, exact_records):
        for ch in ("a_s", "a_u", "F_t"):  # linear plant, shared noise streams: test 3 = 1 + 2
            np.testing.assert_allclose(recs[3][ch], recs[1][ch] + recs[2][ch],
                                       atol=1e-9 * np.abs(recs[3][ch]).max())
        assert not np.any(recs[1]["F_d"]) and not np.any(recs[2]["w"])
    r = tustin_records[1]
    trap = np.concatenate([[0.0], np.cumsum(0.5 * (r["w_dot"][1:] + r["w_dot"][:-1]))]) / 1000.0
    np.testing.assert_allclose(r["w"], trap + 0.5 * r["w_dot"][0] / 1000.0, atol=1e-12)


def test_integrator_study_exact_plant(exact_records):
    res = integrator_study(P, StudySettings(plant="exact", **SHORT), records=exact_records)
    ideal, cpx = _row(res, 1, "ideal"), _row(res, 1, "complex")
    assert ideal["db"]["w"] > 0 and ideal["db"]["F_t"] > 0  # drift
    assert ideal["db"]["w_dot"] < -30
    assert cpx["db"]["w"] < -5 and cpx["db"]["F_t"] < -10 and cpx["db"]["w_dot"] < -30
    assert cpx["settings"]["break_hz"] == 0.1 and cpx["settings"]["zeta"] == 0.3
    assert _row(res, 2, "complex")["settings"]["break_hz"] == 0.03
    assert _row(res, 2, "single")["settings"]["break_hz"] == 0.05
    assert _row(res, 3, "single")["settings"]["break_hz"] == 0.02
    t2 = _row(res, 2, "complex")
    assert set(t2["ref_from_test3"]) == {"w", "w_dot"} and t2["db"]["w"] < -40
    assert set(_row(res, 1, "single")["ref_from_test3"]) == {"F_d"}
    text = integrators_report(res)
    assert "Test 3" in text and "drift" in text and "*" in text


def test_integrator_study_tustin_plant_ideal_is_exact(tustin_records):
    res = integrator_study(P, StudySettings(plant="tustin", **SHORT), records=tustin_records)
    for test in (1, 3):
        db = _row(res, test, "ideal")["db"]
        assert db["w"] < -100 and db["F_t"] < -100 and db["F_d"] < -100
        assert db["w_dot"] < -35  # the far poles of Z_u' (2 % of v_u)


def test_sensitivity_against_closed_forms(tustin_records):
    res = sensitivity_study(P, StudySettings(plant="tustin", **SHORT), records=tustin_records)
    r1, r3 = tustin_records[1], tustin_records[3]
    # F_d = m_s a_s + ...: m_s -20 % changes F_d by exactly 0.2 m_s a_s; test 1 has no
    # F_d, so its power in test 3 is the reference
    want = 10 * np.log10(np.mean((0.2 * P.m_s * r1["a_s"]) ** 2) / np.mean(r3["F_d"] ** 2))
    assert res.cell(1, "m_s", "F_d")["db"] == pytest.approx(want, abs=1e-6)
    assert res.cell(1, "m_s", "F_d")["ref_from_test3"]
    # F_t = m_u a_u + F_s: m_u -20 % changes F_t by 0.2 m_u a_u
    want = 10 * np.log10(np.mean((0.2 * P.m_u * r1["a_u"]) ** 2) / np.mean(r1["F_t"] ** 2))
    assert res.cell(1, "m_u", "F_t")["db"] == pytest.approx(want, abs=1e-6)
    # m_s enters neither F_t nor w: no change at all
    assert res.cell(1, "m_s", "w")["db"] == float("-inf")
    assert res.cell(1, "m_s", "w")["class"] == "negligible"


def test_sensitivity_main_findings_and_disagreements(tustin_records):
    res = sensitivity_study(P, StudySettings(plant="tustin", **SHORT), records=tustin_records)
    assert all(f["holds"] for f in res.findings), res.findings
    assert res.cell(1, "k_u", "w")["class"] == "significant"
    assert res.cell(1, "m_s", "F_d")["class"] == "significant"
    assert res.cell(1, "b_u", "w")["class"] != "significant"
    # every thesis word is set beside its cell, and disagreements are named
    assert res.cell(2, "k_s", "w_dot")["thesis"] is None  # cut off in the thesis's text
    assert res.cell(1, "m_s", "F_d")["thesis"] == "significant" and res.cell(1, "m_s", "F_d")["agrees"]
    text = sensitivity_report(res)
    # each cell's agreement, recomputed from its dB, the -40/-20 dB limits and the
    # thesis's word ("good" means no visible change; "less significant" lies between)
    allowed = {"good": {"negligible"}, "negligible": {"negligible"}, "small": {"small"},
               "less significant": {"small", "significant"}, "significant": {"significant"}}
    compared = [c for c in res.cells if c["thesis"] is not None]
    want_dis = []
    for c in compared:
        cls = "negligible" if not c["db"] >= -40 else "small" if c["db"] < -20 else "significant"
        assert c["class"] == cls and c["agrees"] == (cls in allowed[c["thesis"]])
        if not c["agrees"]:
            want_dis.append(c)
    assert res.disagreements == want_dis
    assert f"agreement with Table 4-4: {len(compared) - len(want_dis)} of {len(compared)} cells" in text
    for c in res.disagreements:
        assert f"test {c['test']}, {c['param']} ->" in text
    assert text.count("holds ") == 3
    # a disagreement the closed form settles: F_d = m_s a_s + b_sf v_s - F_s (Eq. 3.13), so
    # b_sf -20 % moves F_d by 0.2 b_sf v_s, v_s the trapezoid integral of a_s (the ideal
    # integrator on the Tustin plant): -11 dB, significant where the thesis says negligible
    from scipy.integrate import cumulative_trapezoid

    v_s = cumulative_trapezoid(tustin_records[1]["a_s"], dx=1e-3, initial=0.0)
    want = 10 * np.log10(np.mean((0.2 * P.b_sf * v_s) ** 2) / np.mean(tustin_records[3]["F_d"] ** 2))
    c = res.cell(1, "b_sf", "F_d")
    assert c["db"] == pytest.approx(want, abs=1e-6)
    assert c["class"] == "significant" and c["thesis"] == "negligible" and c in res.disagreements
    assert f"test 1, b_sf -> F_d: {c['db']:.1f} dB (significant); thesis: negligible" in text


def test_thesis_table_covers_every_parameter_test_and_estimate():
    # Table 4-4 as typed: every car parameter, tests 1-3, all four estimates; the one
    # word the thesis's text cuts off (k_s, test 2, w') is the only gap
    assert set(THESIS_TABLE_4_4) == set(PARAM_NAMES)
    for name, tests in THESIS_TABLE_4_4.items():
        assert set(tests) == {1, 2, 3}, name
        for test, words in tests.items():
            assert set(words) == {"w", "w_dot", "F_t", "F_d"}, (name, test)
    gaps = [(n, t, k) for n, ts in THESIS_TABLE_4_4.items() for t, ws in ts.items()
            for k, v in ws.items() if v is None]
    assert gaps == [("k_s", 2, "w_dot")]


def test_classify_thresholds():
    assert classify(float("-inf")) == "negligible"
    assert classify(-40.1) == "negligible" and classify(-40.0) == "small"
    assert classify(-20.1) == "small" and classify(-20.0) == "significant"
    assert classify(-25, (-30, -20)) == "small"


def test_cli_studies_reproducible():
    args = ["study", "integrators", "--duration", "4", "--seed", "7", "--json"]
    a, b = runner.invoke(app, args), runner.invoke(app, args)
    assert a.exit_code == 0, a.output
    assert a.stdout == b.stdout  # stderr holds the progress lines, with their times
    doc = json.loads(a.stdout)
    assert len(doc["rows"]) == 9 and doc["study"]["seed"] == 7
    c = runner.invoke(app, ["study", "integrators", "--duration", "4", "--seed", "8", "--json"])
    assert json.loads(c.stdout)["rows"] != doc["rows"]
    r = runner.invoke(app, ["study", "sensitivity", "--duration", "4", "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert len(doc["cells"]) == 3 * 7 * 4 and doc["study"]["plant"] == "tustin"
    r = runner.invoke(app, ["study", "sensitivity", "--duration", "4"])
    assert r.exit_code == 0 and "Table 4-4" in r.output and "[significant]" in r.output
    r = runner.invoke(app, ["study", "integrators", "--duration", "4"])
    assert r.exit_code == 0 and "Test 1: random w only" in r.output


def test_cli_study_errors():
    r = runner.invoke(app, ["study", "integrators", "--plant", "rk4"])
    assert r.exit_code == 2 and "plant" in r.output
    r = runner.invoke(app, ["study", "sensitivity", "--thresholds", "-20,-40", "--duration", "2"])
    assert r.exit_code == 2 and "thresholds" in r.output
    r = runner.invoke(app, ["study", "sensitivity", "--step", "0", "--duration", "2"])
    assert r.exit_code == 2 and "step" in r.output


@pytest.mark.slow
def test_cli_integrators_plot_dir_reuses_the_study_series(tmp_path, monkeypatch):
    # the figures come from the study's own estimates: one estimator run per row, no re-run
    from qcar_id.estimator import OpenLoopEstimator

    calls = []
    orig = OpenLoopEstimator.estimate

    def counted(self, *a, **k):
        calls.append(self.settings.integrator)
        return orig(self, *a, **k)

    monkeypatch.setattr(OpenLoopEstimator, "estimate", counted)
    r = runner.invoke(app, ["study", "integrators", "--duration", "2", "--plot-dir", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert len(calls) == 9 and r.output.count("wrote ") == 9
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs == sorted(f"test{t}_{i}.png" for t in (1, 2, 3) for i in ("ideal", "single", "complex"))
    assert all((tmp_path / n).read_bytes()[:4] == b"\x89PNG" for n in pngs)
    (tmp_path / "nope").write_text("")  # a file: no folder there (a missing one is created)
    r = runner.invoke(app, ["study", "integrators", "--plot-dir", str(tmp_path / "nope")])
    assert r.exit_code == 2


def test_estimate_result_is_the_rows_series(exact_records):
    from qcar_id.estimator import EstimatorSettings, OpenLoopEstimator

    res = integrator_study(P, StudySettings(plant="exact", **SHORT), records=exact_records)
    er = res.estimate_result(2, "complex")
    row = _row(res, 2, "complex")
    # the same estimates an independent run of the row's settings gives
    est = OpenLoopEstimator(P, fs=1000.0, settings=EstimatorSettings.from_dict(row["settings"]))
    out = est.estimate(exact_records[2]["a_s"], exact_records[2]["a_u"])
    for k in ("w", "w_dot", "F_t", "F_d"):
        np.testing.assert_array_equal(er.estimates[k], out[k])
        assert er.metrics[k]["db"] == row["db"][k]
        assert er.metrics[k]["percent"] == pytest.approx(100 * 10 ** (row["db"][k] / 20))
    # test 2 has no road: w, w' are drawn against nothing, their dB against test 3's power
    assert set(er.measured) == {"F_t", "F_d"} and "w, w_dot" in er.notes[0]


def test_cli_existing_plot_refused_before_the_study(tmp_path, monkeypatch):
    import warnings

    import qcar_id.studies.integrators as studies

    (tmp_path / "test1_ideal.png").write_bytes(b"keep")

    def boom(*a, **k):
        raise AssertionError("study ran before the plots were checked")

    monkeypatch.setattr(studies, "study_records", boom)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = runner.invoke(app, ["study", "integrators", "--plot-dir", str(tmp_path)])
    assert r.exit_code == 2 and not caught
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("qcar-id: error: ") and "--force" in lines[0]
    assert (tmp_path / "test1_ideal.png").read_bytes() == b"keep"


def test_integrator_grid_panels_carry_their_rows_db(exact_records):
    """One figure: 3 tests x 3 integrators, each panel w and F_t on log axes with units,
    its title the row's dB; nothing drawn as a dense trace (block RMS, one point per 0.5 s)."""
    from qcar_id.studies import plot_integrator_grid

    res = integrator_study(P, StudySettings(plant="exact", **SHORT), records=exact_records)
    fig = plot_integrator_grid(res)
    subs = fig.subfigs
    assert len(subs) == 9
    for sf, row in zip(subs, res.rows, strict=True):
        title = sf._suptitle.get_text()
        assert f"Test {row['test']}" in title
        for k in ("w", "F_t"):
            assert f"{k} {row['db'][k]:.1f} dB" in title, (title, row["db"])
        axes = sf.axes
        assert [ax.get_ylabel() for ax in axes] == ["w error RMS (mm)", "F_t error RMS (N)"]
        assert all(ax.get_yscale() == "log" and ax.get_xlabel() in ("", "time (s)") for ax in axes)
        for ax in axes:
            for line in ax.get_lines():
                assert len(line.get_xdata()) <= SHORT["duration_s"] / 0.5 + 1
