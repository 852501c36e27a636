"""Speed and memory of ``qcar-id live`` on loopback: packet rates, per-sample time, memory.

Run from the repository root::

    python benchmarks/bench_live.py [--quick] [--estimators open-loop,kalman]

Each case runs ``python -m qcar_id live`` in its own process and replays the rig
reference record to it from this one (:func:`qcar_id.live.replay_record`):

* per-sample processing time (receive to estimate sent, the live summary's
  p50/p99) at 1 kHz and at 10 kHz (the 1 kHz record at ``--speed 10``), with
  estimate packets sent back to a socket of this process; against the baseline
  measured in the same run: the estimator's bare ``step`` in a Python loop here;
* the live process's CPU time per packet (``/proc/PID/stat``: what a core
  spends on each packet, whatever the machine's load), the number that says
  which rate an idle core would sustain;
* the highest packet rate sustained without loss: ``--speed`` doubled from 10
  until a sample is lost (or the sender cannot keep up);
* memory: the live process's resident set (``/proc/PID/status`` ``VmRSS``)
  over a one-hour 1 kHz record replayed at ``--speed 20`` (three minutes), from
  the first status line to the end (``--quick``: ten minutes of record).

Goals (issue 26): 10 kHz sustained with p99 under 200 us; memory growth over
the hour under 10 MB.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from qcar_id.export import streaming_estimator  # noqa: E402
from qcar_id.live import WireFormat, replay_record  # noqa: E402
from qcar_id.params import QuarterCarParams  # noqa: E402
from qcar_id.records import Record, read_record  # noqa: E402

RIG = ROOT / "datasets" / "reference" / "thesis_random_rig.h5"
CH = ("a_s", "a_u", "F_c")
WIRE = WireFormat("binary", CH)


def cpu_s(pid: int) -> float:
    """User + system CPU time of a process, s (``/proc/PID/stat``)."""
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class Live:
    def __init__(self, estimator: str, rec_path: Path, log: Path | None = None):
        args = [sys.executable, "-m", "qcar_id", "live", "--params", "thesis", "--fs", "1000",
                "--listen", "udp://127.0.0.1:0", "--estimator", estimator, "--channels",
                ",".join(CH), "--idle-exit", "2", "--json"]
        if estimator == "kalman":
            args += ["--levels-from", str(rec_path)]
        if log is not None:
            args += ["--log", str(log), "--force"]
        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.bind(("127.0.0.1", 0))
        self.sink.settimeout(0.2)
        args += ["--send", f"udp://127.0.0.1:{self.sink.getsockname()[1]}"]
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=env)
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        self.received = 0
        threading.Thread(target=self._drain, daemon=True).start()
        while True:
            line = self.lines.get(timeout=120)
            if "listening on" in line:
                self.port = int(line.strip().rsplit(":", 1)[1])
                return

    def _read(self):
        for line in self.proc.stderr:
            self.lines.put(line)

    def _drain(self):
        while self.proc.poll() is None:
            try:
                self.sink.recv(256)
                self.received += 1
            except (TimeoutError, OSError):
                pass

    def finish(self) -> dict:
        out, _ = self.proc.communicate(timeout=120)
        self.sink.close()
        return json.loads(out)


def bare_step_us(estimator: str, rec: Record, n: int = 20000) -> float:
    est = streaming_estimator(QuarterCarParams.preset("thesis"), estimator, fs=1000.0,
                              levels_from=rec)
    a_s, a_u, F_c = (rec[c][:n].tolist() for c in CH)
    step = est.step
    best = np.inf
    for _ in range(3):
        est.reset()
        t = time.perf_counter()
        for x, y, z in zip(a_s, a_u, F_c, strict=True):
            step(x, y, z)
        best = min(best, time.perf_counter() - t)
    return best / n * 1e6


def run_case(estimator: str, rec: Record, rec_path: Path, speed: float, log=None) -> dict:
    live = Live(estimator, rec_path, log)
    c0 = cpu_s(live.proc.pid)
    sent = replay_record(rec, ("127.0.0.1", live.port), wire=WIRE, speed=speed)
    time.sleep(0.3)  # the queue drained
    c1 = cpu_s(live.proc.pid)
    s = live.finish()
    s["cpu_us"] = (c1 - c0) / max(1, s["received"]) * 1e6
    s["sent"] = sent.sent
    s["send_s"] = sent.duration_s
    s["packets_back"] = live.received
    s["rate_pkts"] = sent.sent / sent.duration_s
    return s


def memory_case(estimator: str, rec: Record, rec_path: Path, speed: float, log: Path) -> dict:
    live = Live(estimator, rec_path, log)
    samples: list[tuple[float, float]] = []
    stop = threading.Event()

    def watch():
        t0 = time.monotonic()
        while not stop.is_set() and live.proc.poll() is None:
            samples.append((time.monotonic() - t0, rss_mb(live.proc.pid)))
            stop.wait(1.0)

    threading.Thread(target=watch, daemon=True).start()
    sent = replay_record(rec, ("127.0.0.1", live.port), wire=WIRE, speed=speed)
    time.sleep(0.5)
    stop.set()
    s = live.finish()
    rss = np.array([r for _, r in samples if np.isfinite(r)])
    # from the first second of packets (the import and the design are done by then)
    return {"summary": s, "sent": sent.sent, "rss_first": rss[1] if rss.size > 1 else np.nan,
            "rss_last": rss[-1], "rss_max": rss.max(), "log_mb": log.stat().st_size / 1e6}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="ten minutes of record for memory")
    ap.add_argument("--estimators", default="open-loop,kalman")
    ap.add_argument("--max-speed", type=float, default=320.0)
    ap.add_argument("--cases", default="rates,memory", help="rates, memory or both")
    args = ap.parse_args()
    names = args.estimators.split(",")
    full = read_record(RIG)
    rec10 = full.slice(0, 10000)
    tmp = Path(tempfile.mkdtemp(prefix="bench_live."))
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores")
    print(f"{'estimator':<10} {'case':<14} {'pkt/s':>8} {'sent':>7} {'accepted':>8} {'lost':>5} "
          f"{'back':>7} {'p50 us':>7} {'p99 us':>7} {'max us':>7} {'bare step us':>12} "
          f"{'p50/bare':>8} {'cpu us/pkt':>10}")
    for est in names if "rates" in args.cases else ():
        bare = bare_step_us(est, full)
        best = None
        for label, rec, speed in (("1 kHz", rec10, 1.0), ("10 kHz", full, 10.0)):
            s = run_case(est, rec, RIG, speed)
            if s["lost"] == 0 and s["accepted"] == s["sent"]:
                best = max(best or 0.0, s["rate_pkts"])
            print(f"{est:<10} {label:<14} {s['rate_pkts']:8.0f} {s['sent']:7d} {s['accepted']:8d} "
                  f"{s['lost']:5d} {s['packets_back']:7d} {s['p50_us']:7.0f} {s['p99_us']:7.0f} "
                  f"{s['max_us']:7.0f} {bare:12.1f} {s['p50_us'] / bare:8.1f} {s['cpu_us']:10.1f}")
        speed = 20.0
        while speed <= args.max_speed:
            s = run_case(est, full, RIG, speed)
            ok = s["lost"] == 0 and s["accepted"] == s["sent"]
            print(f"{est:<10} {'speed ' + format(speed, 'g'):<14} {s['rate_pkts']:8.0f} "
                  f"{s['sent']:7d} {s['accepted']:8d} {s['lost']:5d} {s['packets_back']:7d} "
                  f"{s['p50_us']:7.0f} {s['p99_us']:7.0f} {s['max_us']:7.0f} {bare:12.1f} "
                  f"{s['p50_us'] / bare:8.1f} {s['cpu_us']:10.1f}" + ("" if ok else "  loss"))
            if not ok:
                break
            best = s["rate_pkts"]
            if s["rate_pkts"] < 0.8 * 1000 * speed:  # the sender is the limit now
                print(f"{'':<10} (the sender reached {s['rate_pkts']:.0f} pkt/s, not "
                      f"{1000 * speed:.0f}: its limit, not live's)")
                break
            speed *= 2
        print(f"{est:<10} highest rate without loss: {best or 0:.0f} packets/s")
    minutes = 10 if args.quick else 60
    hour = Record({c: np.tile(full[c], minutes) for c in CH}, 1000.0)
    for est in names if "memory" in args.cases else ():
        m = memory_case(est, hour, RIG, 20.0, tmp / f"{est}.h5")
        s = m["summary"]
        print(f"memory {est}: {minutes} min at 1 kHz, --speed 20: {s['accepted']} of {m['sent']} "
              f"accepted, {s['lost']} lost; RSS {m['rss_first']:.1f} MB after 1 s, "
              f"{m['rss_last']:.1f} MB at the end (growth {m['rss_last'] - m['rss_first']:+.1f} MB,"
              f" max {m['rss_max']:.1f} MB); log {m['log_mb']:.0f} MB; p50 {s['p50_us']:.0f} us,"
              f" p99 {s['p99_us']:.0f} us")


if __name__ == "__main__":
    main()
