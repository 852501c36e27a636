"""Start-up cost of ``import qcar_id`` (the front door) and of ``qcar-id --help``.

Run from the repository root::

    python benchmarks/bench_startup.py [--repeat 30]

Each command runs as a fresh process ``--repeat`` times, interleaved with the baseline
``python -c pass`` of the same interpreter, and the medians are compared: the line
``import qcar_id`` prints the difference in ms (the issue's limit: 20 ms).  ``qcar-id
--help`` is measured the same way, against the same baseline, for the CLI's start-up.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def wall(cmd: list[str], env: dict[str, str]) -> float:
    """Wall time of one process, s."""
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=30, help="processes per command")
    a = ap.parse_args()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    py = sys.executable
    cmds = {"bare python (python -c pass)": [py, "-c", "pass"],
            "import qcar_id": [py, "-c", "import qcar_id"],
            "qcar-id --help": [py, "-m", "qcar_id", "--help"]}
    times: dict[str, list[float]] = {k: [] for k in cmds}
    for cmd in cmds.values():  # warm the file cache and the bytecode
        wall(cmd, env)
    for _ in range(a.repeat):  # interleaved: a load change hits every command alike
        for name, cmd in cmds.items():
            times[name].append(wall(cmd, env))
    bare = "bare python (python -c pass)"
    base = statistics.median(times[bare])
    print(f"{a.repeat} processes each, medians; load average {os.getloadavg()[0]:.2f}")
    for name, ts in times.items():
        med = statistics.median(ts)
        extra = "" if name == bare else f"   {1e3 * (med - base):+7.1f} ms against bare python"
        print(f"{name:<30} {1e3 * med:8.1f} ms{extra}")


if __name__ == "__main__":
    main()
