"""stdout holds results only: the ``warning:`` and ``note:`` lines of the library's report
texts (fit, validate, frf, evaluate, import, batch, study, info) go to stderr."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from qcar_id.cli import app

CSV = Path(__file__).resolve().parents[1] / "datasets" / "rig_csv"


def _lines(text: str, *prefixes: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.lstrip().startswith(prefixes)]


def test_import_and_evaluate_notes_go_to_stderr(tmp_path):
    rec = tmp_path / "run1.h5"
    r = CliRunner().invoke(app, ["import", str(CSV / "run1.csv"), "--config", str(CSV / "rig.toml"),
                                 "-o", str(rec)])
    assert r.exit_code == 0, r.output
    # the importer's report says what it did to the data; its notes are not results
    assert _lines(r.stdout, "warning: ", "note: ") == [], r.stdout
    assert "note: F_t: static part" in r.stderr
    assert f"wrote {rec}" in r.stdout
    r = CliRunner().invoke(app, ["evaluate", str(rec)])
    assert r.exit_code == 0, r.output
    assert _lines(r.stdout, "warning: ", "note: ") == [], r.stdout
    assert "note: not measured, not scored: F_d" in r.stderr
    assert "RMS error" in r.stdout  # the scores stay on stdout


def test_echo_report_splits_results_from_warnings(capsys):
    from qcar_id.commands._common import echo_report

    echo_report("table\n  a 1\n\nwarning: poor\nnote: n1\n")
    out, err = capsys.readouterr()
    assert out == "table\n  a 1\n"
    assert err == "warning: poor\nnote: n1\n"
