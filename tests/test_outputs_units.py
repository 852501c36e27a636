"""Outputs a person reads: evaluate's summary without references, units in every CSV (issue 13)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.records import Record, read_record, write_records

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def test_evaluate_accelerations_only_summarises_the_estimates(tmp_path):
    rec = read_record(ROOT / "datasets/clean_random.h5")
    path = tmp_path / "acc.h5"
    write_records(path, Record({k: rec[k] for k in ("a_s", "a_u")}, rec.sample_rate_hz))
    csv = tmp_path / "est.csv"
    r = runner.invoke(app, ["evaluate", str(path), "--csv", str(csv)])
    assert r.exit_code == 0, r.output
    assert "nothing to score" in r.output and "the estimates themselves" in r.output
    assert not any(ln.startswith("scored") for ln in r.output.splitlines())
    assert "span       55 s after skipping 5 s" in r.output
    df = pd.read_csv(csv)
    k0 = 5000  # the default 5 s skip at 1 kHz
    for name, col, unit in (("w", "w_hat [m]", "m"), ("w'", "w_dot_hat [m/s]", "m/s"),
                            ("F_t", "F_t_hat [N]", "N")):
        x = df[col].to_numpy()[k0:]
        row = next(ln for ln in r.output.splitlines() if ln.split()[:1] == [name])
        parts = row.split()
        assert parts[2] == unit and parts[4] == unit
        np.testing.assert_allclose(float(parts[1]), np.sqrt(np.mean(x**2)), rtol=1e-3)
        np.testing.assert_allclose(float(parts[3]), np.max(np.abs(x)), rtol=1e-3)
    assert "tire lift-off:" in r.output


def test_frf_csv_has_units(tmp_path):
    csv = tmp_path / "frf.csv"
    r = runner.invoke(app, ["frf", "sweep", str(ROOT / "datasets/sweep.h5"), "--csv", str(csv)])
    assert r.exit_code == 0, r.output
    df = pd.read_csv(csv)
    assert {"frequency_hz [Hz]", "output", "magnitude_unit", "measured_phase_deg [deg]",
            "magnitude_ratio_db [dB]"} <= set(df.columns)
    assert set(df.loc[df["output"] == "a_s", "magnitude_unit"]) == {"(m/s^2)/m"}
    assert set(df.loc[df["output"] == "F_t", "magnitude_unit"]) <= {"N/m"}
