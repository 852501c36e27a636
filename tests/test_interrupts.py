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

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets"

# a runner started in the background ignores SIGINT and its children inherit that: restore
# Python's handler, as in a terminal
_CLI = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "from qcar_id.cli import main; sys.argv[0] = 'qcar-id'; main()")


def _interrupt(args: list[str], ready: str, cwd: Path, timeout_s: float = 120.0):
    """Run ``qcar-id ARGS``, SIGINT once ``ready`` shows on stderr; (rc, stderr, seconds)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", _CLI, *args], cwd=cwd, env=env,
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


def _check(rc, err, waited, out_files):
    assert rc == 130, err
    last = [ln for ln in err.splitlines() if ln.strip()][-1]
    assert last == "qcar-id: interrupted", err
    assert "Traceback" not in err and "NonIpopt" not in err, err
    assert waited < 5.0, f"took {waited:.1f} s to stop"
    for f in out_files:
        assert not f.exists(), f"{f} left behind"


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
