"""Start-up of each command against the import floor of its own dependencies (issue 24 item 17).

Run from the repository root::

    python benchmarks/bench_commands_startup.py [--repeat 10]

For fit, evaluate, validate, frf random, simulate random and info: the time from process
start to the start of the command's work, against the floor ``python -c "import typer,
numpy, h5py, ..."`` of the third-party packages that command's work needs (casadi for a fit,
scipy.signal for the estimators, Welch and the sensor filters).  The difference is what the
CLI and the library spend on their own before the work: the goal is at most 0.3 s.
Commands that import part of that floor only once the work runs (Welch, the estimators'
filters) start their work below it, so a second floor, ``early``, holds only the floor's
packages already loaded when the work starts, and the goal holds against both.

"Start of the work" is the first ``h5py.File`` the command opens (the input record), or for
``simulate random`` the call of the library's simulation (``ENTRY``).  A small driver runs the real CLI in a fresh
process with ``h5py.File.__init__`` (and ``ENTRY``) replaced by a marker that prints ``time.monotonic()``
(one clock for every process on Linux) and ends the process, so nothing of the work runs.
The floor process prints the same clock after its imports; both are timed from just before
the process is started.  Runs are interleaved (a load change hits every line alike) and the
medians compared.  The last column lists the heavy packages already loaded at the marker.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECORD = str(ROOT / "datasets" / "rig_random.h5")
HEAVY = ("casadi", "scipy.linalg", "scipy.signal", "scipy.stats", "scipy.optimize", "scipy.interpolate",
         "pandas", "matplotlib", "dask", "rich")

# h5py is imported first: it is in every command's floor, and its File class must be
# replaced before the CLI runs.
DRIVER = """
import json, os, sys, time
import h5py

HEAVY = json.loads(sys.argv[1])

def _mark(*args, **kwargs):
    heavy = [m for m in HEAVY if m in sys.modules]
    os.write(2, ("\\nBENCH_WORK_START %r %s\\n" % (time.monotonic(), json.dumps(heavy))).encode())
    os._exit(0)

h5py.File.__init__ = _mark
for spec in json.loads(sys.argv[2]):  # library entry points that start the work
    module, name = spec.split(":")
    setattr(__import__(module, fromlist=[name]), name, _mark)
sys.argv = ["qcar-id", *sys.argv[3:]]
from qcar_id.cli import main
main()
"""

FLOOR = "import time, {mods}; print('BENCH_WORK_START %r []' % time.monotonic())"


# Commands whose work starts before they open a record: the library functions that start it
# (the command imports them when it runs, so replacing the module attribute is enough).
ENTRY = {"simulate random": ["qcar_id.simulate:random_record",
                             "qcar_id.simulate:write_random_record"]}


def commands(tmp: Path) -> dict[str, tuple[list[str], list[str]]]:
    """Command line and the floor's packages (beyond typer, numpy, h5py), per command."""
    return {
        "fit": (["fit", RECORD, "--out", str(tmp / "fit_b.json")], ["casadi", "scipy.linalg"]),
        "evaluate": (["evaluate", RECORD, "--params", "thesis"], ["scipy.linalg", "scipy.signal"]),
        "validate": (["validate", str(tmp / "fit.json"), RECORD],
                     ["scipy.linalg", "scipy.signal"]),
        "frf random": (["frf", "random", RECORD], ["scipy.signal"]),
        "simulate random": (["simulate", "random", str(tmp / "sim.h5"), "--force"],
                            ["scipy.linalg", "scipy.signal"]),
        "info": (["info", RECORD], []),
    }


def to_work(cmd: list[str], env: dict[str, str]) -> tuple[float, list[str]]:
    """Seconds from just before the process starts to its marker; heavy modules then loaded."""
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    for line in (r.stderr + r.stdout).splitlines():
        if line.startswith("BENCH_WORK_START "):
            _, t, heavy = line.split(" ", 2)
            return float(t) - t0, json.loads(heavy)
    raise RuntimeError(f"no work marker from {cmd[2:]} (exit {r.returncode}): {r.stderr[-500:]}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=10, help="processes per line")
    a = ap.parse_args()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    py = sys.executable
    base = ["typer", "numpy", "h5py"]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        subprocess.run([py, "-m", "qcar_id", "fit", RECORD, "--out", str(tmp / "fit.json")],
                       check=True, capture_output=True, env=env)
        table = commands(tmp)
        runs: dict[str, list[str]] = {}
        early: dict[str, list[str]] = {}
        for name, (argv, deps) in table.items():
            runs[name] = [py, "-c", DRIVER, json.dumps(HEAVY), json.dumps(ENTRY.get(name, [])),
                          *argv]
            _, heavy = to_work(runs[name], env)  # also warms the file cache and the bytecode
            early[name] = [m for m in deps if m in heavy]
            runs[f"floor {name}"] = [py, "-c", FLOOR.format(mods=", ".join(base + deps))]
            runs[f"early {name}"] = [py, "-c", FLOOR.format(mods=", ".join(base + early[name]))]
        for cmd in runs.values():
            to_work(cmd, env)
        times: dict[str, list[float]] = {k: [] for k in runs}
        loaded: dict[str, list[str]] = {}
        for _ in range(a.repeat):  # interleaved: a load change hits every line alike
            for name, cmd in runs.items():
                t, loaded[name] = to_work(cmd, env)
                times[name].append(t)
    print(f"{a.repeat} processes each, medians; load average {os.getloadavg()[0]:.2f}; "
          "every floor imports typer, numpy, h5py")
    print(f"{'command':<16} {'to work':>8} {'floor':>8} {'above':>8} {'early':>8} {'above':>8}"
          "  floor's further imports / early's; heavy packages loaded at work start")
    worst = -1.0
    for name, (_, deps) in table.items():
        t = statistics.median(times[name])
        f = statistics.median(times[f"floor {name}"])
        e = statistics.median(times[f"early {name}"])
        worst = max(worst, t - f, t - e)
        print(f"{name:<16} {t:7.3f}s {f:7.3f}s {t - f:+7.3f}s {e:7.3f}s {t - e:+7.3f}s  "
              f"{' '.join(deps) or '-'} / {' '.join(early[name]) or '-'}; "
              f"{' '.join(loaded[name]) or '-'}")
    print(f"worst: {worst:+.3f} s above a floor (goal: at most +0.300 s)")


if __name__ == "__main__":
    main()
