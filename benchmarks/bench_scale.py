"""How `simulate`, `fit` (both domains) and `evaluate` scale with the record length.

Run from the repository root::

    python benchmarks/bench_scale.py [--quick] [--keep DIR] [--cases ...] [--big [--cache DIR]]

For records of 60 s, 600 s and 3600 s at 1 kHz (``--quick``: 60 and 600 s
only) each case runs as its own ``qcar-id`` process; the table gives the wall
time, the CPU time (user + system) and the peak resident memory of that
process (``os.wait4`` rusage of the child: its own ``ru_maxrss``, not the
maximum over all children), the bytes of peak memory per sample, and the peak
and the CPU time (whole and per sample) as a ratio to the 60 s case.  On a
loaded machine the CPU time is the figure to compare: the wall time then
measures the other processes too.  Then
the whole-process time of ``qcar-id fit --domain frequency`` on the 60 s
record beside the bare import floor ``python -c "import numpy, h5py, casadi"``
(best of five of each, same run), of ``--domain time``, and of both with ``--wide``
(with the preset bounds this record's parameters end on their bounds).  The machine's load average is printed with
the table: on a shared 2-core machine compare ratios within one run.

Cases: ``simulate``, ``fit-time``, ``fit-frequency``, ``evaluate``, ``info`` and
``frf-random`` (``--cases`` picks a subset).  ``--big`` adds a row for a
5 kHz, 3600 s record (18 M samples, 0.7 GB of gzip'd HDF5) for ``info``, ``frf random``,
``evaluate`` and ``fit --domain frequency`` (issue 15: they must complete on
this 2-core machine); simulating that record takes about 10 minutes, so it is
made once into ``--cache`` (default ``$TMPDIR/qcar-scale-cache``) and reused.
Its ratios are to the 60 s record at 1 kHz.

Goals (issue 15): 3600 s time-domain fit under 60 s and 1.5 GB, frequency
domain under 20 s, cost per sample within 1.3x of the 60 s record's; the 60 s
frequency-domain process under 0.5 s and at most 3x the import floor.

Where it went (measured 2026-12-16, load average 4-12 on 2 cores, VmHWM of
the process after each stage of ``fit_records``, 600 s at 1 kHz, time domain):
before branch ``long`` the record's problem (``TimeDomainRecord``) took 34-62 s
and raised the peak from 0.21 to 1.15 GB, all of it the construction of the
third ``Function.fold`` over the whole record (31 s, 0.8 GB alone); an hour
peaked at 9.0 GB.  Driving the fixed-size chunk from numpy instead: 1.4 s and
0.28 GB peak at that stage, 0.67 GB for the whole fit, 3.3 GB for an hour.

Branch ``longmem`` (same 600 s record, a 5 ms RSS sampler around each stage):
the samples no longer pass through IPOPT's parameter ``p`` (``nlpsol``
construction had added 0.18 GB and the solve 0.24 GB at 600 s, CasADi's copies
of ``p``; ``_Joint.packed`` 0.06 GB more), the result's simulation runs in
blocks of 65 536 samples (one pass held ~290 B per sample of complex modal
arrays), ``channel_jtj`` scales the weights chunk by chunk instead of copying
the packed samples, the whiteness test takes its 26 lags directly instead of
an FFT of twice the record (~60 B per sample), ``TimeDomainRecord`` keeps
``u``/``y`` as views of its packed samples, and the sign check's Welch
estimate works through segments in batches without ``scipy.signal``.  Peak of
the 600 s fit 0.67 -> 0.23 GB (solve +4 MB instead of +0.41 GB); an hour
3.4 -> 0.87 GB (figures in the README beside this file).  What is left per sample: the record's channels
(8 B each, 7 here), the packed samples (96 B with two channels) and the
model outputs of the result (16 B).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FS = 1000.0


_PYCACHE = Path(tempfile.gettempdir()) / "qcar-bench-pycache"


def run(cmd: list[str]) -> tuple[float, int, int, float]:
    """Wall time (s), peak RSS (bytes), exit code and CPU time (user + system, s) of one child.

    The children may cache bytecode (in a folder of their own, not in the checkout): with
    ``PYTHONDONTWRITEBYTECODE`` set every process compiled qcar_id's sources again, which
    an installed package never does (0.9 of 23 s of a profiled 60 s fit on a loaded machine).
    """
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONPYCACHEPREFIX": str(_PYCACHE)}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    t = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, cwd=ROOT)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    p.returncode = os.waitstatus_to_exitcode(status)
    err = p.stderr.read().decode(errors="replace") if p.stderr else ""
    p.stderr.close()
    if p.returncode not in (0, 4):
        print(f"  FAILED ({p.returncode}): {' '.join(cmd)}\n{err[-2000:]}", file=sys.stderr)
    return wall, ru.ru_maxrss * 1024, p.returncode, ru.ru_utime + ru.ru_stime  # Linux: kilobytes


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "qcar_id", *args]


#: The long record of ``--big``: duration (s) and sample rate (Hz), and the cases run on it.
BIG = (3600, 5000.0)
BIG_CASES = ("info", "evaluate", "fit-frequency", "frf-random")


def command(case: str, f: Path) -> list[str]:
    """The ``qcar-id`` command line of a case on record file ``f``."""
    if case == "fit-time":
        return cli("fit", str(f), "--domain", "time")
    if case == "fit-frequency":
        return cli("fit", str(f), "--domain", "frequency")
    if case == "evaluate":
        return cli("evaluate", str(f))
    if case == "info":
        return cli("info", str(f))
    if case == "frf-random":
        return cli("frf", "random", str(f))
    raise SystemExit(f"unknown case {case}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="60 s and 600 s only")
    ap.add_argument("--keep", type=Path, help="keep the simulated records in this folder")
    ap.add_argument("--cases", default="simulate,fit-time,fit-frequency,evaluate,info,frf-random",
                    help="comma-separated subset of the cases")
    ap.add_argument("--big", action="store_true",
                    help="add the 5 kHz x 3600 s record (info, evaluate, fit --domain frequency)")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "qcar-scale-cache",
                    help="folder of the 5 kHz record, made once and reused (--big)")
    ap.add_argument("--no-floor", action="store_true",
                    help="skip the whole-process rows (fit --domain frequency/time on 60 s)")
    a = ap.parse_args(argv)
    durations = [60, 600] if a.quick else [60, 600, 3600]
    cases = a.cases.split(",")
    tmp = Path(tempfile.mkdtemp(prefix="qcar-scale-")) if a.keep is None else a.keep
    tmp.mkdir(parents=True, exist_ok=True)
    rows = []
    try:
        recs = {}
        for d in durations:
            f = tmp / f"random_{d}s.h5"
            if f.exists() and a.keep is not None and "simulate" not in cases:
                recs[d] = f  # made by an earlier run with --keep
                continue
            cmd = cli("simulate", "random", str(f), "--duration", str(d), "--fd-rms", "50",
                      "--noise", "0.01", "--force")
            got = run(cmd)
            recs[d] = f
            if "simulate" in cases:
                rows.append(("simulate", d, FS, *got))
        big = None
        if a.big:
            a.cache.mkdir(parents=True, exist_ok=True)
            big = a.cache / f"random_{BIG[0]}s_{BIG[1]:g}hz.h5"
            if not big.exists():
                print(f"simulating {big} once (about 10 minutes)", file=sys.stderr)
                run(cli("simulate", "random", str(big), "--duration", str(BIG[0]), "--fs",
                        f"{BIG[1]:g}", "--fd-rms", "50", "--noise", "0.01"))
        for case in cases:
            if case == "simulate":
                continue
            todo = [(d, FS, recs[d]) for d in durations]
            if big is not None and case in BIG_CASES:
                todo.append((BIG[0], BIG[1], big))
            for d, fs, f in todo:
                rows.append((case, d, fs, *run(command(case, f))))
        # the whole process against the import floor, same run, best of five
        def best(cmd, k):
            got = [run(cmd) for _ in range(k)]
            return min(g[0] for g in got), min(g[3] for g in got)

        if not a.no_floor:
            floor = best([sys.executable, "-c", "import numpy, h5py, casadi"], 5)
            proc = best(cli("fit", str(recs[60]), "--domain", "frequency"), 5)
            proc_t = best(cli("fit", str(recs[60]), "--domain", "time"), 3)
            # the same record with --wide: the fit converges inside its bounds (with the preset
            # bounds this car's parameters end on them, and the verdict is poor)
            proc_w = best(cli("fit", str(recs[60]), "--domain", "frequency", "--wide"), 5)
            proc_tw = best(cli("fit", str(recs[60]), "--domain", "time", "--wide"), 3)
    finally:
        if a.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores; "
          f"fs {FS:g} Hz; each case its own process")
    print(f"{'case':<14} {'T s':>6} {'fs Hz':>6} {'wall s':>8} {'cpu s':>7} {'peak MB':>8} "
          f"{'B/sample':>9} {'peak/60s':>9} {'cpu/60s':>8} {'cpu per sample/60s':>19} {'rc':>3}")
    base = {}
    for case, d, fs, wall, rss, rc, cpu in rows:
        n = d * fs
        if d == durations[0] and fs == FS:
            base[case] = (cpu, rss, d * fs)
        c0, r0, n0 = base[case]
        print(f"{case:<14} {d:>6} {fs:>6.0f} {wall:>8.2f} {cpu:>7.2f} {rss / 1e6:>8.0f} "
              f"{rss / n:>9.0f} {rss / r0:>9.2f} {cpu / c0:>8.2f} {cpu / c0 * n0 / n:>19.2f} {rc:>3}")
    if a.no_floor:
        return 0
    print(f"import floor (python -c 'import numpy, h5py, casadi'): {floor[0]:.2f} s wall, "
          f"{floor[1]:.2f} s cpu (best of 5)")
    print(f"qcar-id fit --domain frequency, 60 s, whole process: {proc[0]:.2f} s wall "
          f"({proc[0] / floor[0]:.1f}x the floor), {proc[1]:.2f} s cpu ({proc[1] / floor[1]:.1f}x) "
          "(best of 5)")
    print(f"qcar-id fit --domain time, 60 s, whole process: {proc_t[0]:.2f} s wall "
          f"({proc_t[0] / floor[0]:.1f}x), {proc_t[1]:.2f} s cpu ({proc_t[1] / floor[1]:.1f}x) "
          "(best of 3)")
    print(f"  the same with --wide (a good fit): frequency {proc_w[0]:.2f} s wall "
          f"({proc_w[0] / floor[0]:.1f}x), {proc_w[1]:.2f} s cpu ({proc_w[1] / floor[1]:.1f}x); "
          f"time {proc_tw[0]:.2f} s wall ({proc_tw[0] / floor[0]:.1f}x), {proc_tw[1]:.2f} s cpu "
          f"({proc_tw[1] / floor[1]:.1f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
