"""Monte Carlo pieces that need no fit: re-simulation, noise streams, statistics."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from qcar_id.montecarlo import (
    MonteCarloSettings,
    _clean_record,
    montecarlo_specs,
    montecarlo_summary,
    noisy_record,
    wilson_interval,
)
from qcar_id.params import PARAM_NAMES, QuarterCarParams
from qcar_id.records import read_record

ROOT = Path(__file__).resolve().parents[1]
REF = ROOT / "datasets" / "reference"
SENSORS = {"noise": 0.01, "noise_channels": ["a_s", "a_u"], "bias_a_s": 0.0, "bias_a_u": 0.0,
           "adc_bits": None, "ft_ac_hz": None}


def test_wilson_interval_matches_scipy():
    for k, n in ((0, 10), (19, 20), (190, 200), (100, 100)):
        ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)


def _items(truth, sigma_rel, se_factor, n, rng):
    """Synthetic fit rows: estimates N(truth, sigma), reported se = se_factor * sigma."""
    items = []
    for i in range(n):
        row = {"seed": i}
        for name in PARAM_NAMES:
            t = truth[name]
            s = sigma_rel * t
            x = t + s * rng.standard_normal()
            se = se_factor * s
            row.update({name: x, f"{name}_se": se, f"{name}_lo": x - 1.959964 * se,
                        f"{name}_hi": x + 1.959964 * se, f"{name}_true": t,
                        f"{name}_covered": bool(x - 1.959964 * se <= t <= x + 1.959964 * se)})
        items.append({"status": "ok", "row": row})
    return items


def test_summary_coverage_against_the_normal_law():
    truth = QuarterCarParams.preset("thesis").to_dict()
    rng = np.random.default_rng(3)
    n = 4000
    honest = montecarlo_summary(_items(truth, 0.01, 1.0, n, rng) + [{"status": "failed", "row": {}}])
    assert honest.seeds == n + 1 and honest.converged == n and honest.failed == {"failed": 1}
    sd = np.sqrt(0.95 * 0.05 / n)
    for p in honest.parameters:
        assert abs(p.coverage - 0.95) < 4 * sd
        assert p.std_percent == pytest.approx(1.0, rel=0.05)  # chi distribution: ~1.1 % sd
        assert abs(p.bias_percent) < 4 * 1.0 / np.sqrt(n)
        assert p.se_ratio == pytest.approx(1.0, rel=0.05)
        assert p.coverage_lo < p.coverage < p.coverage_hi
    # standard errors half the true spread: coverage 2 Phi(1.96 / 2) - 1 = 67.3 %
    over = montecarlo_summary(_items(truth, 0.01, 0.5, n, rng))
    expect = 2 * stats.norm.cdf(1.959964 * 0.5) - 1
    p_sd = np.sqrt(expect * (1 - expect) / n)
    for p in over.parameters:
        assert abs(p.coverage - expect) < 4 * p_sd
    df = over.to_pandas()
    assert list(df.index) == list(PARAM_NAMES) and "coverage" in df.columns
    doc = over.to_json()  # strict JSON: no NaN / Infinity tokens
    assert "NaN" not in doc and "Infinity" not in doc
    assert json.loads(doc)["schema"] == "qcar-id.montecarlo/1"


def test_noise_streams_are_independent_and_reproducible():
    truth = QuarterCarParams.preset("thesis")
    clean = _clean_record({"kind": "random", "truth": truth.to_dict(), "duration_s": 4.0,
                           "fs": 1000.0, "w_rms": 1e-3, "band_hz": [0.5, 15.0], "fd_rms": 0.0,
                           "seed": 0})
    a = noisy_record(clean, SENSORS, noise_seed=7, seed=1)
    a2 = noisy_record(clean, SENSORS, noise_seed=7, seed=1)
    b = noisy_record(clean, SENSORS, noise_seed=7, seed=2)
    np.testing.assert_array_equal(a["a_s"], a2["a_s"])
    np.testing.assert_array_equal(a["w"], b["w"])  # the excitation is the same record
    ea, eb = a["a_s"] - clean["a_s"], b["a_s"] - clean["a_s"]
    rms = np.sqrt(np.mean(clean["a_s"] ** 2))
    assert np.std(ea) == pytest.approx(0.01 * rms, rel=0.05)  # 4000 samples: ~1.1 % sd
    assert abs(np.corrcoef(ea, eb)[0, 1]) < 4 / np.sqrt(ea.size)


def test_resimulation_through_a_record_matches_the_independent_simulator():
    ref = read_record(REF / "thesis_random_clean.h5")
    truth = json.loads((REF / "thesis_random_clean.truth.json").read_text())["true_params"]
    clean = _clean_record({"kind": "record", "truth": truth}, ref)
    for ch in ("a_s", "a_u", "F_t"):
        err = np.sqrt(np.mean((clean[ch] - ref[ch]) ** 2) / np.mean(ref[ch] ** 2))
        assert err < 1e-4, (ch, err)


def test_specs_one_job_per_seed_keyed_by_seed():
    s = MonteCarloSettings(truth=QuarterCarParams.preset("thesis").to_dict(), seeds=5,
                           first_seed=10)
    specs = montecarlo_specs(s, {"domain": "time"})
    assert [sp.options["seed"] for sp in specs] == [10, 11, 12, 13, 14]
    assert len({sp.key for sp in specs}) == 5 and all(sp.path is None for sp in specs)
    again = montecarlo_specs(s, {"domain": "time"})
    assert [sp.key for sp in again] == [sp.key for sp in specs]
    other = montecarlo_specs(MonteCarloSettings(truth=s.truth, seeds=5, first_seed=10,
                                                noise=0.02), {"domain": "time"})
    assert not {sp.key for sp in other} & {sp.key for sp in specs}


def test_specs_refuse_a_template_file_of_several_records_before_any_job():
    from qcar_id.errors import UsageError

    truth = QuarterCarParams.preset("thesis").to_dict()
    sweep = ROOT / "datasets" / "sweep.h5"  # 17 dwell records
    with pytest.raises(UsageError, match=r"sweep\.h5: holds 17 records .*choose one with --group"):
        montecarlo_specs(MonteCarloSettings(truth=truth, seeds=2, record=str(sweep)), {})
    one = montecarlo_specs(MonteCarloSettings(truth=truth, seeds=2, record=str(sweep),
                                              group="dwell_05Hz"), {})
    assert [sp.group for sp in one] == ["dwell_05Hz", "dwell_05Hz"]


def test_montecarlo_is_a_study_and_a_batch_command():
    from typer.testing import CliRunner

    from qcar_id.cli import app

    for group in ("study", "batch"):
        r = CliRunner().invoke(app, [group, "montecarlo", "--help"])
        assert r.exit_code == 0 and "--runs" in r.output and "--noise" in r.output
    r = CliRunner().invoke(app, ["study", "montecarlo", "--seeds", "0", "-o", "x"])
    assert r.exit_code == 2


@pytest.mark.slow
def test_se_ratio_interval_covers_the_true_ratio_95_percent_of_studies():
    # honest rows (true SE / spread = 1): the 95 % interval on the ratio holds 1 in 95 % of
    # 200-seed studies, although single studies show 0.90 or 1.10 (the spread's sampling error)
    truth = QuarterCarParams.preset("thesis").to_dict()
    rng = np.random.default_rng(7)
    studies = 300
    hits, ratios = 0, []
    for _ in range(studies):
        mc = montecarlo_summary(_items(truth, 0.01, 1.0, 200, rng))
        p = mc["k_s"]
        ratios.append(p.se_ratio)
        hits += p.se_ratio_lo < 1.0 < p.se_ratio_hi
        assert p.se_ratio_lo < p.se_ratio < p.se_ratio_hi
    assert abs(hits / studies - 0.95) < 4 * np.sqrt(0.95 * 0.05 / studies)
    # the spread of the ratio across studies is the chi law's: about 1 / sqrt(2 * 199) = 5 %
    assert np.std(ratios) == pytest.approx(1 / np.sqrt(2 * 199), rel=0.2)
