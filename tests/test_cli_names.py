"""Help text, option names and the command line's vocabulary (issues 11 and 13)."""

from __future__ import annotations

import json
import re

import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.commands._common import RENAMED, check_outputs, parse_list, parse_range
from qcar_id.errors import OutputExistsError, UsageError

COMMANDS = [[], ["fit"], ["evaluate"], ["info"], ["import"], ["report"], ["simulate", "random"],
            ["simulate", "sweep"], ["simulate", "road"], ["frf", "sweep"], ["frf", "random"],
            ["batch", "info"], ["batch", "score"], ["batch", "fit"], ["batch", "evaluate"],
            ["batch", "montecarlo"], ["study", "integrators"], ["study", "sensitivity"],
            ["study", "montecarlo"]]


def _help(args):
    r = CliRunner().invoke(app, [*args, "--help"], terminal_width=200)
    assert r.exit_code == 0, r.output
    return r.stdout


def _flat(text: str) -> str:
    """Help text as one line: rich's panel borders and wrapping removed."""
    return " ".join(text.replace("\u2502", " ").split())


@pytest.mark.parametrize("args", COMMANDS, ids=lambda a: " ".join(a) or "root")
def test_help_has_no_python_type_names(args):
    text = _help(args)
    for bad in ("<bool>", "<str>", "<int>", "<float>", "<path>", "<list[", "{data}", "{file}",
                "{out}", "{records}", "{sources}"):
        assert bad not in text, (args, bad)


def test_metavars_read_as_the_ecosystems():
    text = _help(["fit"])
    assert re.search(r"Usage: qcar-id fit \[OPTIONS\] FILE\.\.\.", text)
    assert re.search(r"--domain\s+\[time\|frequency\]", text)
    assert re.search(r"--band\s+LO:HI", text)
    assert re.search(r"--out\s+-o\s+FILE", text)
    assert re.search(r"--wide\s{2,}Bounds", text)  # a flag: no value shown
    assert re.search(r"--out\s+(-o\s+)?DIR", _help(["batch", "fit"]))
    assert re.search(r"--road-band\s+LO:HI", _help(["evaluate"]))


@pytest.mark.parametrize("args", [a for a in COMMANDS if a], ids=" ".join)
def test_every_preset_option_lists_the_presets(args):
    from qcar_id.params import PRESETS

    text = " ".join(_help(args).split())
    for opt in ("--params", "--initial"):
        if re.search(rf"{opt} PRESET\|FILE", text):
            assert all(name in text for name in PRESETS), (args, opt)


def test_every_range_is_lo_hi():
    assert parse_range("0.5:15", "--band") == (0.5, 15.0)
    assert parse_range("-40:-20", "--thresholds", unit="dB") == (-40.0, -20.0)
    assert parse_range(None, "--band") is None
    for bad in ("15", "1:2:3", "a:b", "inf:3", "0.5,15"):
        with pytest.raises(UsageError, match="--band must be LO:HI"):
            parse_range(bad, "--band")


def test_parse_list_refuses_unknown_items():
    assert parse_list(" a_s, a_u ,", "--channels") == ("a_s", "a_u")
    with pytest.raises(UsageError, match="a_s, a_u or F_t"):
        parse_list("a_s,x", "--channels", allowed=("a_s", "a_u", "F_t"))


def test_check_outputs_before_any_work(tmp_path):
    with pytest.raises(UsageError, match="--csv and --plot name the same file"):
        check_outputs(("--csv", tmp_path / "a.png"), ("--plot", tmp_path / "a.png"))
    with pytest.raises(UsageError, match="PNG, PDF, SVG"):
        check_outputs(("--plot", tmp_path / "fx.txt"))
    (tmp_path / "x.pdf").write_text("")
    with pytest.raises(OutputExistsError):
        check_outputs(("--plot", tmp_path / "x.pdf"))
    check_outputs(("--plot", tmp_path / "x.pdf"), ("--out", tmp_path / "r.json"), force=True)
    assert not (tmp_path / "r.json").exists()


def test_evaluate_refuses_a_shared_name_and_a_bad_extension_before_work(tmp_path):
    same = tmp_path / "same.png"
    r = CliRunner().invoke(app, ["evaluate", "missing.h5", "--csv", str(same), "--plot", str(same)])
    assert r.exit_code == 2 and "name the same file" in r.stderr and not same.exists()
    r = CliRunner().invoke(app, ["fit", "missing.h5", "--plot", str(tmp_path / "fx.txt")])
    assert r.exit_code == 2 and "--plot" in r.stderr and "internal error" not in r.output


def test_old_spellings_work_with_one_warning_on_stderr(tmp_path):
    out = tmp_path / "r.h5"
    r = CliRunner().invoke(app, ["simulate", "random", str(out), "--duration", "1", "--fs", "200",
                                 "--band", "1:10"])
    assert r.exit_code == 0, r.output
    assert r.stderr.count("warning:") == 1 and "--w-band" in r.stderr
    assert "warning" not in r.stdout

def test_comma_ranges_still_parse_with_a_warning(capsys):
    assert parse_range("-40,-20", "--thresholds", unit="dB", legacy_comma=True) == (-40.0, -20.0)
    err = capsys.readouterr().err
    assert err.startswith("warning:") and "--thresholds LO:HI" in err


def test_renamed_table_lists_every_rename():
    from pathlib import Path

    doc = (Path(__file__).parents[1] / "docs" / "cli" / "renamed.md").read_text()
    for (_cmd, old), new in RENAMED.items():
        assert f"`{old} " in doc and f"`{new} " in doc, (old, new)


def test_new_names_in_help():
    assert "--w-band" in _help(["simulate", "random"])
    assert "--starts-seed" in _help(["fit"])
    mc = _help(["study", "montecarlo"])
    assert "--runs" in mc and "--first-run" in mc and "--seeds" not in mc


def test_frf_random_on_a_sweep_file_says_use_frf_sweep(tmp_path):
    f = tmp_path / "sw.h5"
    r = CliRunner().invoke(app, ["simulate", "sweep", str(f), "--freqs", "3:4:1", "--dwell", "1",
                                 "--settle", "0.5", "--fs", "200"])
    assert r.exit_code == 0, r.output
    assert "note:" not in r.stdout  # notes go to stderr
    r = CliRunner().invoke(app, ["frf", "random", str(f)])
    assert r.exit_code == 2 and "sweep file" in r.stderr and "frf sweep" in r.stderr
    r = CliRunner().invoke(app, ["frf", "sweep", str(f)])
    assert r.exit_code == 0, r.output
    model = next(line for line in r.stdout.splitlines() if line.startswith("model:"))
    assert model.startswith("model: thesis (preset") and "{" not in model


def test_settings_base_round_trip_and_strict_keys():
    from qcar_id.estimator import EstimatorSettings
    from qcar_id.simulate import RandomSettings, SensorSettings

    s = SensorSettings(noise=0.01, noise_channels=("a_s",))
    assert s.to_dict()["noise_channels"] == ["a_s"]
    assert SensorSettings.from_dict(s.to_dict()) == s
    assert RandomSettings.from_dict(RandomSettings().to_dict()) == RandomSettings()
    with pytest.raises(UsageError, match="'brake_hz' \\(did you mean 'break_hz'\\?\\)"):
        EstimatorSettings.from_dict({"brake_hz": 1.0})
    with pytest.raises(UsageError, match="did you mean 'noise'"):
        s.replace(nosie=0.1)
    assert s.replace(noise=0.02).noise == 0.02


def test_progress_line_names_the_command_it_runs_as():
    import io

    from qcar_id.batch.engine import _Progress

    assert _Progress(4, 1, 0, io.StringIO(), "montecarlo").line(1).startswith("batch montecarlo:")
    line = _Progress(4, 1, 0, io.StringIO(), "montecarlo", "study montecarlo").line(1)
    assert line.startswith("study montecarlo: 1/4 completed")


def test_montecarlo_knows_when_the_scale_is_not_identifiable():
    from qcar_id.montecarlo import MonteCarloResult

    def mc(channels, **settings):
        return MonteCarloResult((), 1, 1, settings=settings, fit_options={"channels": channels})

    assert not mc(["a_s", "a_u"], fd_rms=0.0, record=None).scale_identifiable
    assert mc(["a_s", "a_u", "F_t"], fd_rms=0.0).scale_identifiable
    assert mc(["a_s", "a_u"], fd_rms=50.0).scale_identifiable


def test_one_meaning_of_noise_the_old_kalman_spelling_warns(tmp_path):
    """--noise is a fraction of the channel RMS (simulate, study montecarlo); the Kalman
    filter's absolute standard deviations are --noise-std-a-s / --noise-std-a-u."""
    rec = tmp_path / "r.h5"
    r = CliRunner().invoke(app, ["simulate", "random", str(rec), "--duration", "4", "--fs", "200",
                                 "--noise", "0.01"])
    assert r.exit_code == 0, r.output
    ev = _help(["evaluate"])
    assert "--noise-std-a-s" in ev and "--noise-a-s" not in ev and "absolute" in ev
    assert "fraction of channel RMS" in _flat(_help(["simulate", "random"]))
    r = CliRunner().invoke(app, ["evaluate", str(rec), "--estimator", "kalman", "--noise-a-s",
                                 "0.02", "--json"])
    assert r.exit_code == 0, r.output
    assert "'evaluate --noise-a-s' is deprecated" in r.stderr and "--noise-std-a-s" in r.stderr
    assert json.loads(r.stdout)["settings"]["settings"]["noise_a_s"] == 0.02


def test_one_meaning_of_skip_batch_score_skips_as_evaluate(tmp_path):
    """--skip's default in batch score is evaluate's: 5 s, or half a record shorter than 10 s."""
    from qcar_id.batch.jobs import score_job
    from qcar_id.params import QuarterCarParams
    from qcar_id.simulate import RandomSettings, random_record

    rec = random_record(QuarterCarParams.preset("thesis"), RandomSettings(duration_s=4.0, fs=200.0))
    p = QuarterCarParams.preset("thesis").to_dict()
    assert score_job(rec, {"params": p}).result["skip_s"] == 2.0
    assert score_job(rec, {"params": p, "skip_s": 0.5}).result["skip_s"] == 0.5
    assert "default 5, or half a record shorter than 10 s" in _flat(_help(["batch", "score"]))


@pytest.mark.slow
def test_plot_dir_is_created_like_every_output_folder(tmp_path):
    figs = tmp_path / "new" / "figs"
    r = CliRunner().invoke(app, ["study", "integrators", "--duration", "2", "--fs", "200",
                                 "--plant", "tustin", "--plot-dir", str(figs)])
    assert r.exit_code == 0, r.output
    assert len(list(figs.glob("test*_*.png"))) == 9
    (tmp_path / "file").write_text("")
    r = CliRunner().invoke(app, ["study", "integrators", "--plot-dir", str(tmp_path / "file" / "x")])
    assert r.exit_code == 2 and "is a file" in r.stderr and r.stderr.count("\n") == 1


def _commands(cmd, path=()):
    if getattr(cmd, "commands", None):
        for name, sub in cmd.commands.items():
            yield from _commands(sub, (*path, name))
    else:
        yield " ".join(path), cmd


def test_every_default_is_shown_in_help():
    """Each option that takes a value and may be left out shows its default in --help:
    ``[default: X]`` or help text that says what leaving it out means."""
    import typer.main

    from qcar_id.commands import _help as help_mod

    root = typer.main.get_command(app)
    help_mod.tidy(root)  # as the root group does before it parses anything
    missing, n = [], 0
    for path, cmd in _commands(root):
        ctx = typer.Context(cmd, info_name=path)
        for p in cmd.params:
            if p.param_type_name != "option" or p.is_flag or p.required or p.hidden:
                continue
            n += 1
            record = p.get_help_record(ctx)
            if record is None or "default" not in record[1].lower():
                missing.append(f"{path} {p.opts[-1]}")
    assert n > 200, n  # the walk reached every command
    assert missing == [], missing
    # and the rendered help shows them (rich's panel, not only click's record)
    text = _flat(_help(["fit"]))
    assert "[default: time]" in text and "[default: not written]" in text
    assert "(default: not written)" not in text  # one default style
