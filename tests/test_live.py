"""qcar-id live and replay on loopback: the live estimates equal the library's evaluation, the
faults a replay injects are the faults the summary counts, the log survives a kill.

Every run is bounded: a few seconds of record replayed faster than real time, ``--idle-exit``
ends the live side, and every wait has a timeout."""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from qcar_id.cli import app
from qcar_id.evaluation import run_evaluate
from qcar_id.live import WireFormat, replay_record
from qcar_id.params import QuarterCarParams
from qcar_id.records import read_record, write_records

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "datasets" / "reference" / "thesis_random_rig.h5"
FITTED = QuarterCarParams(m_s=262.5, m_u=31.7, k_s=301234.0, k_u=401987.0, b_s=4987.0,
                          b_u=803.0, b_sf=2999.0)
CHANNELS = ("a_s", "a_u", "F_c")
FULL_SCALE = 9.0  # m/s^2: 54 samples of the 8 s of rig record reach it
START_TIMEOUT = 120  # s: a cold process imports numpy, scipy, h5py on a busy machine


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """8 s of the rig reference record and a fit file at its rate."""
    d = tmp_path_factory.mktemp("live")
    rec = d / "rig8.h5"
    write_records(rec, read_record(RIG).slice(0, 8000))
    fit = d / "fit.json"
    fit.write_text(json.dumps({
        "schema": "qcar-id.fit/1", "parameters": FITTED.to_dict(),
        "solver": {"success": True, "status": "Solve_Succeeded"},
        "provenance": {"inputs": [{"file": str(rec), "sample_rate_hz": 1000.0}]}}))
    return rec, fit


class Live:
    """``python -m qcar_id live ...`` in a subprocess, its stderr read line by line."""

    def __init__(self, *args):
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        self.proc = subprocess.Popen([sys.executable, "-m", "qcar_id", "live", *map(str, args)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=env)
        self.lines: queue.Queue[str] = queue.Queue()
        self.err: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()
        self.port = int(self.wait_for("listening on").rsplit(":", 1)[1])

    def _read(self):
        for line in self.proc.stderr:
            self.err.append(line)
            self.lines.put(line)
        self.lines.put("")

    def wait_for(self, text, timeout=START_TIMEOUT):
        while True:
            try:
                line = self.lines.get(timeout=timeout)
            except queue.Empty:
                self.proc.kill()
                pytest.fail(f"live printed no {text!r} within {timeout} s: {''.join(self.err)}")
            if not line:
                pytest.fail(f"live ended before {text!r}: {''.join(self.err)}")
            if text in line:
                return line.strip()

    def finish(self, timeout=60):
        try:
            self.proc.wait(timeout=timeout)  # its stdout is a few lines: the pipe cannot fill
        except subprocess.TimeoutExpired:
            self.proc.kill()
            pytest.fail(f"live did not end: {''.join(self.err)}")
        out = self.proc.stdout.read()
        self.proc.stdout.close()
        self.reader.join(10)  # every stderr line read
        return self.proc.returncode, out


def _db(err, ref):
    return 10 * np.log10(np.mean(err ** 2) / np.mean(ref ** 2))


def test_wire_layout_is_the_documented_bytes():
    w = WireFormat("binary", CHANNELS)
    pkt = w.pack(7, 0.5, [1.25, -2.0, 3.0])
    assert pkt == (7).to_bytes(8, "little") + np.array([0.5, 1.25, -2.0, 3.0], "<f8").tobytes()
    assert w.packet_bytes == 16 + 8 * 3
    est = w.pack_estimate(7, 0.5, 1.0, 2.0, 3.0, 4.0, 12.5, 5)
    assert len(est) == 60
    assert struct.unpack("<Q6dI", est) == (7, 0.5, 1.0, 2.0, 3.0, 4.0, 12.5, 5)
    t = WireFormat("text", ("a_s", "a_u"))
    assert t.pack(3, 0.003, [0.1, 2.5]) == b"3,0.003,0.1,2.5\n"
    assert t.unpack(b"3,0.003,0.1,2.5\n") == (3, 0.003, (0.1, 2.5))


@pytest.mark.parametrize("estimator", ["open-loop", "kalman"])
def test_live_estimates_of_a_lossless_replay_equal_evaluate(estimator, files, tmp_path):
    rec_path, fit = files
    rec = read_record(rec_path)
    log = tmp_path / "run.h5"
    # the estimate packets come back to this socket
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(0.5)
    extra = ["--levels-from", rec_path] if estimator == "kalman" else []
    live = Live("--params", fit, "--listen", "udp://127.0.0.1:0", "--out", log, "--estimator",
                estimator, "--channels", ",".join(CHANNELS), "--idle-exit", 2, "--json",
                "--send", f"udp://127.0.0.1:{sink.getsockname()[1]}", "--full-scale", FULL_SCALE,
                *extra)
    got: list[bytes] = []

    def collect():
        while True:
            try:
                got.append(sink.recv(256))
            except TimeoutError:
                if live.proc.poll() is not None:
                    return

    th = threading.Thread(target=collect, daemon=True)
    th.start()
    sent = replay_record(rec, ("127.0.0.1", live.port), wire=WireFormat("binary", CHANNELS),
                         speed=4.0)
    code, out = live.finish()
    th.join(10)
    sink.close()
    assert code == 0, "".join(live.err)
    summary = json.loads(out)
    assert summary["accepted"] == rec.n == sent.sent
    for k in ("lost", "late", "repeated", "malformed", "nonfinite", "restarts", "send_errors"):
        assert summary[k] == 0, k
    at_scale = (np.abs(rec["a_s"]) >= FULL_SCALE) | (np.abs(rec["a_u"]) >= FULL_SCALE)
    assert 0 < summary["saturated"] == int(at_scale.sum())  # flagged, still estimated
    assert summary["rate_hz"] == pytest.approx(1000.0, rel=1e-9)  # from the time stamps
    ref = run_evaluate(rec_path, str(fit), estimator=estimator).estimates.estimates
    with h5py.File(log) as f:
        assert bool(f.attrs["complete"])
        np.testing.assert_array_equal(f["seq"][:], np.arange(rec.n))
        np.testing.assert_array_equal(f["a_s"][:], rec["a_s"])
        for name in ("w", "w_dot", "F_t", "F_d"):
            live_est = f[name + "_hat"][:]
            scale = np.abs(ref[name]).max()
            assert np.abs(live_est - ref[name]).max() <= 1e-9 * scale, name
        logged_F_t = f["F_t_hat"][:]
        np.testing.assert_array_equal((f["flags"][:] & 4) > 0, at_scale)
    # every estimate packet arrived, with the log's numbers
    assert len(got) == rec.n
    pk = np.array([struct.unpack("<Q6dI", g) for g in got])
    np.testing.assert_array_equal(pk[:, 0], np.arange(rec.n))
    np.testing.assert_array_equal(pk[:, 4], logged_F_t)
    # the log is a record the other commands read
    res = CliRunner().invoke(app, ["info", str(log)])
    assert res.exit_code == 0 and "8000 samples at 1000 Hz" in res.output


@pytest.mark.slow
def test_faults_counted_as_injected_and_the_kalman_filter_recovers(files, tmp_path):
    """1 % random loss, 2 ms jitter, 10 malformed datagrams, a 10 ms NaN burst, a 2 s pause.

    Recovery is checked on the record's own car (the preset it was simulated with): 1 s after
    the burst, the error of each estimate is back within 1 dB of the fault-free filter's.  (A
    longer burst takes longer: after 50 or 100 ms of prediction the road and F_t errors are
    still 10 dB up 1 s later, the filter's slowest closed-loop modes having a 1.2 s time
    constant; docs/cli/live.md says so.)"""
    rec_path, _ = files
    rec = read_record(rec_path)
    log = tmp_path / "faults.h5"
    live = Live("--params", "thesis", "--fs", 1000, "--listen", "udp://127.0.0.1:0", "--out",
                log, "--estimator", "kalman", "--levels-from", rec_path, "--channels",
                ",".join(CHANNELS), "--format", "text", "--idle-exit", 3, "--json",
                "--timeout", 1)
    sent = replay_record(rec, ("127.0.0.1", live.port), wire=WireFormat("text", CHANNELS),
                         speed=2.0, drop=0.01, jitter_ms=2.0, malformed=10,
                         nan_burst=(3.0, 0.01), pause=(5.0, 2.0), seed=3)
    code, out = live.finish()
    assert code == 0, "".join(live.err)
    s = json.loads(out)
    assert sent.dropped > 40 and sent.malformed == 10 and sent.nonfinite >= 9
    assert s["lost"] == sent.dropped
    assert s["malformed"] == sent.malformed
    assert s["nonfinite"] == sent.nonfinite
    assert s["timeouts"] == 2  # the 2 s pause and the end of the replay, with a 1 s timeout
    assert s["late"] == s["repeated"] == s["restarts"] == 0
    assert s["accepted"] == sent.sent - sent.nonfinite
    assert any("timeout: no packet for 1 s; still listening" in ln for ln in live.err)
    with h5py.File(log) as f:
        seq = f["seq"][:]
        est = {n: f[n + "_hat"][:] for n in ("w", "w_dot", "F_t")}
    # the log holds every accepted sample: the sent ones less the NaN burst, in order
    assert seq.size == s["accepted"] and np.all(np.diff(seq.astype(np.int64)) > 0)
    assert not np.isin(np.arange(3000, 3010), seq).any()
    free = run_evaluate(rec_path, "thesis", estimator="kalman").estimates.estimates
    for t0 in (3.01 + 1.0, 5.0 + 1.0):  # 1 s after the burst; 1 s after the pause
        k = (seq >= t0 * 1000) & (seq < (t0 + 1.0) * 1000)
        idx = seq[k].astype(int)
        assert idx.size > 900
        for name, e in est.items():
            truth = rec[name][idx]
            assert _db(e[k] - truth, truth) <= _db(free[name][idx] - truth, truth) + 1.0, \
                (t0, name)


@pytest.mark.slow
def test_log_is_readable_after_a_kill_and_sigterm_ends_cleanly(files, tmp_path):
    rec_path, fit = files
    rec = read_record(rec_path)
    killed, stopped = tmp_path / "killed.h5", tmp_path / "stopped.h5"
    for log, sig in ((killed, signal.SIGKILL), (stopped, signal.SIGTERM)):
        live = Live("--params", fit, "--listen", "udp://127.0.0.1:0", "--out", log,
                    "--channels", ",".join(CHANNELS))
        stop = threading.Event()
        th = threading.Thread(target=replay_record, args=(rec, ("127.0.0.1", live.port)),
                              kwargs=dict(wire=WireFormat("binary", CHANNELS), stop=stop),
                              daemon=True)
        th.start()
        # a status line comes just after a chunk is written: samples in the file by then
        while True:
            line = live.wait_for("samples,", timeout=60)
            n_status = int(line.split(" s, ")[1].split(" samples")[0])
            if n_status > 0:
                break
        live.proc.send_signal(sig)
        code, out = live.finish()
        stop.set()
        th.join(10)
        r = read_record(log)  # a record file whichever way the run ended
        assert r.n >= n_status
        np.testing.assert_array_equal(r["a_s"], rec["a_s"][:r.n])
        if sig == signal.SIGTERM:
            assert code == 130
            assert "live summary (signal" in out and "qcar-id: interrupted" in "".join(live.err)
            with h5py.File(log) as f:
                assert bool(f.attrs["complete"])
                assert json.loads(f.attrs["summary"])["accepted"] == r.n
        else:
            assert code == -signal.SIGKILL


def _one_line(res, code):
    assert res.exit_code == code, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("qcar-id: error:"), res.output
    return lines[0]


def test_bad_addresses_channels_and_fits_are_one_line(files, tmp_path):
    rec_path, fit = files
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    port = busy.getsockname()[1]
    try:
        line = _one_line(CliRunner().invoke(app, ["live", "--params", str(fit), "--listen",
                                                  f"udp://127.0.0.1:{port}"]), 2)
        assert f"port {port} is in use" in line
    finally:
        busy.close()
    line = _one_line(CliRunner().invoke(app, ["live", "--params", str(fit), "--listen",
                                              "udp://192.0.2.1:5005"]), 2)
    assert "192.0.2.1" in line and "not a loopback address" in line
    line = _one_line(CliRunner().invoke(app, ["live", "--params", str(fit), "--listen",
                                              "udp://127.0.0.1:0", "--channels", "a_s,x_s"]), 2)
    assert "'x_s'" in line and "a_s,a_u" in line
    line = _one_line(CliRunner().invoke(app, ["live", "--params", str(fit), "--listen",
                                              "tcp://127.0.0.1:5005"]), 2)
    assert "udp://HOST:PORT" in line
    nofit = tmp_path / "nofit.json"
    nofit.write_text('{"hello": 1}')
    line = _one_line(CliRunner().invoke(app, ["live", "--params", str(nofit), "--listen",
                                              "udp://127.0.0.1:0"]), 3)
    assert str(nofit) in line
    line = _one_line(CliRunner().invoke(app, ["live", "--params", "thesis", "--listen",
                                              "udp://127.0.0.1:0", "--estimator", "kalman",
                                              "--fs", "1000"]), 2)
    assert "--levels-from" in line
    line = _one_line(CliRunner().invoke(app, ["replay", str(rec_path), "--to",
                                              "udp://127.0.0.1:9", "--drop", "1.5"]), 2)
    assert "--drop" in line


def test_a_rate_other_than_fs_is_reported_and_a_nonlinear_fit_runs_its_linear_part(tmp_path):
    """The rig's time stamps say 500 Hz, the estimator runs at 1000 Hz: a warning."""
    rec = read_record(RIG).slice(0, 1000)
    slow = tmp_path / "slow.h5"
    write_records(slow, type(rec)(dict(rec.channels), 500.0))
    live = Live("--params", ROOT / "docs" / "examples" / "friction_car.json", "--fs", 1000,
                "--listen", "udp://127.0.0.1:0", "--idle-exit", 1.5)
    sent = replay_record(read_record(slow), ("127.0.0.1", live.port), speed=4.0)
    code, out = live.finish()
    assert code == 0 and sent.sent == 1000
    assert "rate       500 Hz (--fs 1000 Hz)" in out
    assert "warning: the rig's time stamps say 500 Hz" in "".join(live.err)
    assert any(ln.startswith("note:") and "friction=unsprung" in ln and "linear part" in ln
               for ln in live.err)


def _rss_mb(pid):
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
def test_a_packet_flood_keeps_memory_bounded_and_counts_the_drops(tmp_path):
    """100 000 packets as fast as this process can send them: what the socket drops shows as
    lost samples, the rest is accepted and logged, memory stays within a few MB."""
    log = tmp_path / "flood.h5"
    live = Live("--params", "thesis", "--fs", 1000, "--listen", "udp://127.0.0.1:0", "--out",
                log, "--idle-exit", 2, "--json")
    wire = WireFormat("binary", ("a_s", "a_u"))
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n = 100_000
    before = _rss_mb(live.proc.pid)
    for k in range(n):
        out.sendto(wire.pack(k, k / 1000.0, (0.01 * (k % 7), -0.02 * (k % 5))),
                   ("127.0.0.1", live.port))
    out.close()
    after = _rss_mb(live.proc.pid)
    code, res = live.finish()
    assert code == 0, "".join(live.err)
    s = json.loads(res)
    with h5py.File(log) as f:
        seq = f["seq"][:]
    assert seq.size == s["accepted"] > 0
    # every sample up to the last one received is either accepted or counted lost
    assert s["accepted"] + s["lost"] == int(seq[-1]) + 1 - int(seq[0])
    assert s["malformed"] == s["late"] == s["repeated"] == 0
    assert after - before < 20.0, (before, after)
