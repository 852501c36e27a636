"""Ctrl-C ends a command at once: exit 130, ``qcar-id: interrupted`` last on stderr, no output.

Each test runs the real CLI in a subprocess, waits until the work has started (a line on
stderr), sends SIGINT as a terminal would, and checks the exit code, stderr and that no output
file was left.  CasADi catches exceptions raised inside its callbacks, so before the fix a Ctrl-C
during `fit` ended one IPOPT solve as "NonIpopt_Exception_Thrown" and the fit went on.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets"

# a runner started in the background ignores SIGINT and its children inherit that: restore
# Python's handler, as in a terminal
_CLI = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "from qcar_id.cli import main; sys.argv[0] = 'qcar-id'; main()")


def _interrupt(args: list[str], ready: str, cwd: Path, timeout_s: float = 240.0, slow: str = ""):
    """Run ``qcar-id ARGS``, SIGINT once ``ready`` shows on stderr; (rc, stderr, seconds).

    ``slow`` is Python run before the CLI starts, to stretch a step of a command that is
    over too fast to be interrupted reliably (the work itself is the real one).
    """
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    code = _CLI if not slow else _CLI.replace("from qcar_id.cli", f"{slow}; from qcar_id.cli")
    proc = subprocess.Popen([sys.executable, "-c", code, *args], cwd=cwd, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines: queue.Queue[str | None] = queue.Queue()

    def pump():
        for line in proc.stderr:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    seen: list[str] = []
    t_end = time.monotonic() + timeout_s
    while True:
        try:
            line = lines.get(timeout=max(0.1, t_end - time.monotonic()))
        except queue.Empty:
            proc.kill()
            raise AssertionError(f"{ready!r} never showed on stderr: {''.join(seen)}") from None
        if line is None:
            raise AssertionError(f"finished before {ready!r} showed: rc {proc.wait()}, {''.join(seen)}")
        seen.append(line)
        if ready in line:
            break
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        rc = proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError("still running 30 s after Ctrl-C") from None
    waited = time.monotonic() - t0
    while (line := lines.get(timeout=5)) is not None:
        seen.append(line)
    return rc, "".join(seen), waited


def _check(rc, err, waited, out_files, cwd=None):
    assert rc == 130, err
    last = [ln for ln in err.splitlines() if ln.strip()][-1]
    assert last == "qcar-id: interrupted", err
    assert "Traceback" not in err and "NonIpopt" not in err, err
    assert waited < 5.0, f"took {waited:.1f} s to stop"
    for f in out_files:
        assert not f.exists(), f"{f} left behind"
    if cwd is not None:  # nothing at all: no file, no empty output folder
        assert sorted(p.name for p in cwd.iterdir()) == [], list(cwd.iterdir())


def test_ctrl_c_stops_a_multistart_fit(tmp_path):
    out, plot = tmp_path / "fit.json", tmp_path / "fit.png"
    rc, err, waited = _interrupt(
        ["fit", str(DATA / "rig_random.h5"), "--wide", "--detrend", "--starts", "40",
         "--out", str(out), "--plot", str(plot)], "fit: start 1/40 done", tmp_path)
    _check(rc, err, waited, [out, plot])
    assert "start 40/40" not in err  # it did not go on with the other starts


def test_ctrl_c_stops_a_single_fit_mid_solve(tmp_path):
    # --verbose streams IPOPT's log to stderr: interrupt between two iterations of one solve
    out = tmp_path / "fit.json"
    rc, err, waited = _interrupt(
        ["fit", str(DATA / "rig_random.h5"), "--wide", "--verbose", "--out", str(out)],
        "iter    objective", tmp_path)
    _check(rc, err, waited, [out])


# a step of the work made slower, so Ctrl-C lands inside it (a real subprocess, the real work)
def _slowed(module: str, name: str, seconds: float, say: str = "") -> str:
    shout = f"print({say!r}, file=sys.stderr, flush=True), " if say else ""
    return (f"import time, {module} as _m; _f = _m.{name}; "
            f"_m.{name} = lambda *a, **k: ({shout}time.sleep({seconds}), _f(*a, **k))[-1]")


@pytest.mark.slow
def test_ctrl_c_stops_evaluate_tune(tmp_path):
    out = tmp_path / "run"
    csv, plot = out / "ev.csv", out / "ev.png"
    out.mkdir()
    rc, err, waited = _interrupt(
        ["evaluate", str(DATA / "rig_random.h5"), "--tune", "--csv", str(csv), "--plot", str(plot)],
        "evaluate --tune: grid done", tmp_path)
    _check(rc, err, waited, [csv, plot])
    assert list(out.iterdir()) == []
    assert "pattern search done" not in err


@pytest.mark.slow
def test_ctrl_c_stops_frf_sweep(tmp_path):
    csv, plot = tmp_path / "sw.csv", tmp_path / "sw.png"
    rc, err, waited = _interrupt(
        ["frf", "sweep", str(DATA / "sweep.h5"), "--csv", str(csv), "--plot", str(plot)],
        "frf sweep: dwell_03Hz done (1/17)", tmp_path,
        slow=_slowed("qcar_id.frf.sweep", "_fit_dwell", 0.5))
    _check(rc, err, waited, [csv, plot], cwd=tmp_path)
    assert "dwell_19Hz done" not in err


@pytest.mark.slow
def test_ctrl_c_stops_frf_random(tmp_path):
    # frf random is over in a second: Ctrl-C lands in its one pass over the record's chunks
    # (the Welch sums), made slower here
    csv, plot = tmp_path / "r.csv", tmp_path / "r.png"
    rc, err, waited = _interrupt(
        ["frf", "random", str(DATA / "rig_random.h5"), "--csv", str(csv), "--plot", str(plot)],
        "cross spectrum", tmp_path,
        slow=_slowed("qcar_id.frf.random", "_lazy_pass", 2.0, say="cross spectrum"))
    _check(rc, err, waited, [csv, plot], cwd=tmp_path)


@pytest.mark.slow
def test_ctrl_c_stops_study_sensitivity(tmp_path):
    rc, err, waited = _interrupt(["study", "sensitivity"], "study sensitivity: test records done",
                                 tmp_path)
    _check(rc, err, waited, [], cwd=tmp_path)
    assert "test 3 done" not in err


@pytest.mark.slow
def test_ctrl_c_stops_study_integrators_without_a_half_plot_folder(tmp_path):
    figs = tmp_path / "figs" / "run1"
    # Ctrl-C while the figures are drawn (a figure made slower): none is left, nor the folders
    rc, err, waited = _interrupt(
        ["study", "integrators", "--duration", "4", "--plot-dir", str(figs)], "drawing", tmp_path,
        slow=_slowed("qcar_id.evaluation.plot", "save_estimates_plot", 2.0, say="drawing"))
    _check(rc, err, waited, [figs], cwd=tmp_path)


@pytest.mark.slow
def test_ctrl_c_stops_report_without_an_output_folder(tmp_path):
    out = tmp_path / "rep"
    rc, err, waited = _interrupt(
        ["report", "--quick", "--mc-seeds", "0", "--out", str(out), "--data",
         str(DATA / "rig_random.h5"), "--sweep", str(DATA / "sweep.h5")],
        "report: record done", tmp_path)
    _check(rc, err, waited, [out], cwd=tmp_path)
    assert "report: files done" not in err


def test_outputs_appear_together_or_not_at_all(tmp_path):
    """The shared mechanism behind the commands above (qcar_id._io): a folder made for the
    outputs goes again, with what was written into it, when the block is interrupted; a
    folder that existed stays, without the new files."""
    import pytest

    from qcar_id._io import all_or_none, output_folder, write_text_atomic

    kept = tmp_path / "kept.txt"
    kept.write_text("mine")
    new = tmp_path / "a" / "b"
    with pytest.raises(KeyboardInterrupt), output_folder(new) as d, \
            all_or_none(d / "x.csv", d / "x.png", kept):
        write_text_atomic(d / "x.csv", "1,2\n")
        raise KeyboardInterrupt
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept.txt"] and kept.read_text() == "mine"
    with pytest.raises(KeyboardInterrupt), output_folder(tmp_path) as d, all_or_none(d / "y.csv"):
        write_text_atomic(d / "y.csv", "1\n")
        raise KeyboardInterrupt
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept.txt"]
    with output_folder(new) as d, all_or_none(d / "z.csv"):
        write_text_atomic(d / "z.csv", "1\n")
    assert (new / "z.csv").read_text() == "1\n"


# --- issue 24 item 2: an interrupt that lands where Python swallows it is not lost -------

def test_an_interrupt_swallowed_in_a_callback_is_raised_at_the_next_safe_point(tmp_path):
    """Python prints "Exception ignored" for a KeyboardInterrupt raised in a weakref callback
    or a ``__del__`` and goes on; the CLI's handler notes the signal, so the next safe point
    raises it again and no output is renamed into place."""
    from qcar_id._io import INTERRUPTED, atomic_path, check_interrupt, on_interrupt
    from qcar_id.cli import _interrupts

    out = tmp_path / "o.txt"
    with pytest.raises(SystemExit) as ended, _interrupts():
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)  # the handler runs here
        except KeyboardInterrupt:
            pass  # what a weakref callback does with it
        assert INTERRUPTED[0] == signal.SIGINT
        with pytest.raises(KeyboardInterrupt), atomic_path(out) as tmp:
            tmp.write_text("x")
        with pytest.raises(KeyboardInterrupt):
            check_interrupt()
    # the command that returned past the interrupt still ends interrupted, 128 + SIGINT
    assert ended.value.code == 130 and INTERRUPTED[0] == 0
    assert list(tmp_path.iterdir()) == []
    assert signal.getsignal(signal.SIGINT) is not on_interrupt  # restored


def _run_interrupted_at(args, after_s, cwd, sig=signal.SIGINT):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", _CLI, *args], cwd=cwd, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(after_s)
    t0 = time.monotonic()
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError(f"still running 30 s after the signal ({after_s:.2f} s in)") from None
    return proc.returncode, err, time.monotonic() - t0


# --- one interrupt mechanism: the package's flag, read by the solver's iteration callback ---

def _signal_during_solve(when, sig=signal.SIGINT):
    """A thread that sends ``sig`` to this process once ``when()`` holds (the solve runs)."""
    sent = []

    def run():
        t_end = time.monotonic() + 120
        while not when():
            if time.monotonic() > t_end:
                return
            time.sleep(0.005)
        sent.append(time.monotonic())
        os.kill(os.getpid(), sig)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th, sent


def test_ctrl_c_in_a_library_fit_under_pythons_handler_raises_and_leaves_no_note():
    """In a script or notebook (Python's default SIGINT handler) a Ctrl-C during IPOPT stops
    the fit with KeyboardInterrupt, never a result; the handler and the flag are as before."""
    import qcar_id
    from qcar_id import _io

    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    recs = qcar_id.read_record(DATA / "rig_random.h5")
    # inside a solve the package's handler stands in for Python's (deferred_interrupts)
    th, sent = _signal_during_solve(lambda: signal.getsignal(signal.SIGINT) is _io.on_interrupt)
    with pytest.raises(KeyboardInterrupt):
        qcar_id.fit(recs, wide=True, starts=40)
    stopped = time.monotonic()
    th.join(5)
    assert sent, "the solve never started"
    assert stopped - sent[0] < 5.0, f"took {stopped - sent[0]:.1f} s to stop"
    assert _io.INTERRUPTED[0] == 0 and _io._DEFERRED[0] == 0
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_ctrl_c_in_a_fit_under_the_command_lines_handler_is_one_flag():
    """Under the CLI's handler the signal is only noted while IPOPT runs; the iteration
    callback reads the note, IPOPT stops, and the solve raises it (no second handler)."""
    import qcar_id
    from qcar_id import _io
    from qcar_id.cli import _interrupts

    recs = qcar_id.read_record(DATA / "rig_random.h5")
    seen = []

    def in_solve():
        if _io._DEFERRED[0] > 0:
            seen.append(signal.getsignal(signal.SIGINT))
            return True
        return False

    th, sent = _signal_during_solve(in_solve)
    with pytest.raises(KeyboardInterrupt), _interrupts():
        qcar_id.fit(recs, wide=True, starts=40)
    th.join(5)
    assert sent and seen[0] is _io.on_interrupt  # the CLI's own handler, not replaced
    assert _io.INTERRUPTED[0] == 0 and _io._DEFERRED[0] == 0
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


@pytest.mark.slow
@pytest.mark.parametrize("cmd", ["report", "simulate", "fit"])
def test_interrupts_at_random_times_all_stop_and_leave_nothing(tmp_path, cmd):
    """Statistical, bounded: 20 interrupts at seeded random times in a long command (SIGINT,
    the last one SIGTERM); each stops it with 130 (143) within 2 s (5 s for the slowest, a
    loaded CI worker), leaves no file and no temporary."""
    import random

    rng = random.Random(24)
    args = {"report": ["report", "--quick", "--mc-seeds", "0", "--out", "rep", "--data",
                       str(DATA / "rig_random.h5"), "--sweep", str(DATA / "sweep.h5")],
            "simulate": ["simulate", "random", "long.h5", "--duration", "20000"],
            # a multistart fit: most signals land in an IPOPT solve (the solver's callback)
            "fit": ["fit", str(DATA / "rig_random.h5"), "--wide", "--detrend", "--starts", "200",
                    "--out", "fit.json"]}[cmd]
    waits = []
    for k in range(20):
        sig = signal.SIGTERM if k == 19 else signal.SIGINT
        work = tmp_path / f"try{k}"
        work.mkdir()
        at = rng.uniform(0.6, 4.0)  # after the handler is in place (0.3-0.5 s in)
        rc, err, waited = _run_interrupted_at(args, at, work, sig)
        if rc == 0:  # over before the signal (a fast machine): nothing to judge
            continue
        assert rc == 128 + sig, (at, rc, err)
        assert err.strip().splitlines()[-1] == "qcar-id: interrupted", (at, err)
        assert "Traceback" not in err, (at, err)
        assert waited < 5.0, f"{at:.2f} s in: took {waited:.1f} s to stop"
        assert list(work.iterdir()) == [], (at, list(work.iterdir()))
        waits.append(waited)
    print(cmd, "stopped after", " ".join(f"{w:.2f}" for w in waits), "s")
    # the bound, for all but the slowest (one try may meet a busy worker)
    assert len(waits) >= 10, f"only {len(waits)} of 20 tries were still running at the signal"
    assert sorted(waits)[-2] < 2.0, waits
