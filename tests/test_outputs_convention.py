"""One output convention (docs/cli/outputs.md): ``-o/--out`` for the main output, ``--csv``,
``--plot``, ``--json``; old spellings warn once and work; one ``wrote PATH`` line per file
from one :func:`qcar_id.commands._emit.emit`; no Click type names in any ``--help``."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import typer.main
from typer.testing import CliRunner

from qcar_id.cli import app

ROOT = Path(__file__).resolve().parents[1]
RIG = str(ROOT / "datasets" / "rig_random.h5")
runner = CliRunner()

#: Commands whose main output is a file or folder they are told where to write.
MAIN_OUTPUT = [("fit",), ("validate",), ("evaluate",), ("frf", "sweep"), ("frf", "random"),
               ("import",), ("export",), ("live",), ("report",), ("study", "montecarlo"),
               ("batch", "fit"), ("batch", "evaluate"), ("batch", "montecarlo")]


def _commands(group, path=()):
    yield path, group
    for name, cmd in getattr(group, "commands", {}).items():
        yield from _commands(cmd, (*path, name))


def _find(path):
    cmd = typer.main.get_command(app)
    for word in path:
        cmd = cmd.commands[word]
    return cmd


@pytest.mark.parametrize("path", MAIN_OUTPUT, ids=" ".join)
def test_main_output_is_dash_o_and_dash_dash_out(path):
    outs = [p for p in _find(path).params if "--out" in p.opts]
    assert len(outs) == 1, path
    assert set(outs[0].opts) == {"-o", "--out"}, (path, outs[0].opts)


def test_no_option_but_the_main_output_is_called_out():
    # -o is the main output's and nothing else's, in every command
    for path, cmd in _commands(typer.main.get_command(app)):
        for p in getattr(cmd, "params", []):
            if "-o" in p.opts:
                assert "--out" in p.opts, (path, p.opts)


def test_no_help_shows_click_type_names():
    bad = []
    for path, _cmd in _commands(typer.main.get_command(app)):
        r = runner.invoke(app, [*path, "--help"], terminal_width=200)
        assert r.exit_code == 0, (path, r.output)
        found = set(re.findall(r"\b(INTEGER|FLOAT|TEXT|BOOLEAN)\b", r.output))
        if found:
            bad.append((" ".join(path), sorted(found)))
        # one default style: typer's [default: ...], not a second (default: ...) of ours
        assert "(default: not written)" not in r.output, path
    assert bad == []


def test_old_output_spelling_warns_once_and_works(tmp_path):
    log = tmp_path / "run.h5"
    r = runner.invoke(app, ["live", "--params", "thesis", "--fs", "1000", "--listen",
                            "udp://127.0.0.1:0", "--log", str(log), "--duration", "0.2"])
    assert r.exit_code == 0, r.output
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")]
    assert warnings == ["warning: 'live --log' is deprecated and will be removed in the next "
                        "release; use --out"]
    assert log.is_file()  # written as -o/--out writes it
    import h5py

    with h5py.File(log, "r"):  # a complete HDF5 file, not a temporary left over
        pass
    assert [p.name for p in tmp_path.iterdir()] == ["run.h5"]


def _wrote(stdout: str) -> list[str]:
    return [ln for ln in stdout.splitlines() if ln.startswith("wrote ")]


def test_validate_out_is_the_json_document_and_one_line_per_file(tmp_path):
    out, csv, png = tmp_path / "v.json", tmp_path / "v.csv", tmp_path / "v.png"
    r = runner.invoke(app, ["validate", "thesis", RIG, "-o", str(out), "--csv", str(csv),
                            "--plot", str(png)])
    assert r.exit_code == 0, r.output
    assert _wrote(r.stdout) == [f"wrote {out}", f"wrote {csv}", f"wrote {png}"]
    assert "wrote" not in r.stderr
    j = runner.invoke(app, ["validate", "thesis", RIG, "--json"])
    assert j.exit_code == 0 and _wrote(j.stdout) == []
    doc = json.loads(out.read_text())
    assert doc == json.loads(j.stdout)
    assert csv.read_text().splitlines()[0].count(",") >= 4
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # no temporary file left beside the outputs (written to a temporary name, renamed)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.csv", "v.json", "v.png"]
    # validate's table names its columns
    assert re.search(r"chan\s+Eq 5\.1\s+Eq 5\.2\s+fit", r.stdout)


def test_frf_and_evaluate_long_and_short_out_agree_with_json(tmp_path):
    for cmd in (["frf", "random", RIG], ["evaluate", RIG]):
        a, b = tmp_path / f"{cmd[0]}_a.json", tmp_path / f"{cmd[0]}_b.json"
        r1 = runner.invoke(app, [*cmd, "-o", str(a)])
        r2 = runner.invoke(app, [*cmd, "--out", str(b)])
        j = runner.invoke(app, [*cmd, "--json"])
        assert r1.exit_code == r2.exit_code == j.exit_code == 0, (r1.output, r2.output)
        assert _wrote(r1.stdout) == [f"wrote {a}"] and _wrote(r2.stdout) == [f"wrote {b}"]
        doc = json.loads(j.stdout)
        assert json.loads(a.read_text()).keys() == doc.keys()
        if cmd[0] == "frf":  # deterministic: the same document
            assert json.loads(a.read_text()) == doc
        # an existing output is refused before the work (exit 2), replaced with --force
        r = runner.invoke(app, [*cmd, "-o", str(a)])
        assert r.exit_code == 2 and "--force" in r.output


def test_emit_writes_all_or_none(tmp_path):
    """A figure that fails leaves neither the document nor the table (one command's outputs
    are all written or none), and nothing is printed as written."""
    from qcar_id.commands._emit import emit
    from qcar_id.fit.validate import validate_records
    from qcar_id.records import read_records

    result = validate_records("thesis", read_records(RIG))
    out, csv, png = tmp_path / "v.json", tmp_path / "v.csv", tmp_path / "v.png"

    def draw(path):
        raise OSError(28, "No space left on device")

    from qcar_id.errors import OutputError

    with pytest.raises((OSError, OutputError)):
        emit(result, out=out, csv=csv, plot=png, draw=draw)
    assert list(tmp_path.iterdir()) == []
    emit(result, out=out, csv=csv)
    assert json.loads(out.read_text()) == json.loads(result.to_json())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.csv", "v.json"]
