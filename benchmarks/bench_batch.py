"""Batch engine benchmark: a serial loop against the Dask run, in one run.

Makes N records of D seconds (default 16 x 60 s, 1 kHz, 1 % accelerometer
noise, seeds 1..N), then runs the same per-record job (one BLAS thread
everywhere, as Dask's workers have)

1. in a serial loop in this process (``run_job`` on each spec: read, hash,
   job), after one warm-up record so imports and solver builds are not counted,
   against ``run_batch`` (Dask LocalCluster of ``--workers`` processes);
2. as whole processes: ``python -c <serial loop>`` against ``qcar-id batch``
   (start-up included), interleaved and repeated ``--repeat`` times, best kept;
3. as ``--workers`` plain processes started together, each with its share of
   the records and no engine: what the machine gives at this moment (on a
   shared machine other load shows here, and the engine cannot beat it);

and prints wall times, the speed-ups, the engine's efficiency against the
plain processes, and its overhead per record (cluster wall time x workers -
the time the jobs themselves took, per record).

    python benchmarks/bench_batch.py                # fit when qcar_id.fit exists, else score
    python benchmarks/bench_batch.py --job score --n 16 --duration 60
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# Dask's nanny gives each worker one BLAS thread; give the serial baseline the same (with two
# BLAS threads on this 2-core machine the small matrix products of a simulation run slower)
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")


def _cpu_with_children() -> float:
    """CPU seconds of this process and of its reaped children (user + system)."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def make_records(folder: Path, n: int, duration: float) -> list[Path]:
    from qcar_id.params import QuarterCarParams
    from qcar_id.records import write_records
    from qcar_id.simulate import RandomSettings, SensorSettings, random_record

    p = QuarterCarParams.preset("thesis")
    files = []
    for i in range(1, n + 1):
        f = folder / f"run{i:02d}.h5"
        if not f.exists():
            write_records(f, random_record(p, RandomSettings(duration_s=duration, seed=i),
                                           SensorSettings(noise=0.01)))
        files.append(f)
    return files


def job_args(job: str) -> tuple[str, dict, list[str]]:
    """Kind, options dict and the matching ``qcar-id batch`` arguments."""
    from qcar_id.params import QuarterCarParams

    if job == "score":
        return "score", {"params": QuarterCarParams.preset("thesis").to_dict(),
                         "channels": ["a_s", "a_u"], "method": "hermite", "skip_s": 0.0}, ["score"]
    if job == "fit":
        from qcar_id.commands.batch import default_fit_options

        return "fit", default_fit_options(), ["fit"]
    raise SystemExit(f"unknown --job {job!r}")


SERIAL = """
import sys, time, json
sys.path.insert(0, {root!r})
t0 = time.perf_counter()
from qcar_id.batch import plan_jobs, run_job
specs = plan_jobs({files!r}, {kind!r}, {options!r})
items = [run_job(s) for s in specs]
bad = [i["message"] for i in items if i["status"] != "ok"]
print(json.dumps({{"wall_s": time.perf_counter() - t0, "bad": bad}}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--job", default=None, help="fit (default when qcar_id.fit exists) or score")
    ap.add_argument("--n", type=int, default=16, help="records")
    ap.add_argument("--duration", type=float, default=60.0, help="record length, s")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--data", type=Path, default=None, help="folder for the records (kept)")
    ap.add_argument("--repeat", type=int, default=2, help="whole-process runs of each kind (best kept)")
    a = ap.parse_args()
    job = a.job or ("fit" if importlib.util.find_spec("qcar_id.fit") else "score")

    from qcar_id.batch import plan_jobs, run_batch, run_job

    with tempfile.TemporaryDirectory() as tmp:
        data = a.data or Path(tmp) / "records"
        data.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        files = make_records(data, a.n, a.duration)
        print(f"{a.n} records of {a.duration:g} s in {data} ({time.perf_counter() - t:.1f} s to make)")
        kind, options, cli = job_args(job)
        specs = plan_jobs(files, kind, options)
        print(f"job: {kind}; {a.workers} worker process(es), one thread each; "
              f"{os.cpu_count()} cores")

        # 1. in-process: serial loop (warm) vs run_batch (cluster start included)
        run_job(specs[0])  # warm-up: imports, solver builds
        t = time.perf_counter()
        serial_items = [run_job(s) for s in specs]
        t_serial = time.perf_counter() - t
        bad = [i for i in serial_items if i["status"] != "ok"]
        if bad:
            raise SystemExit(f"serial run failed: {bad[0]['message']}")
        t, c, tot = time.perf_counter(), time.process_time(), _cpu_with_children()
        res = run_batch(specs, Path(tmp) / "out_inproc", table="bench", workers=a.workers)
        t_dask, client_cpu = time.perf_counter() - t, time.process_time() - c
        # the nannies (and, through them, the workers) are reaped when the cluster closes
        engine_cpu = _cpu_with_children() - tot
        if not res.ok:
            raise SystemExit(f"dask run failed: {res.to_json()['failed'][:1]}")
        job_sum = sum(i["wall_s"] for i in res.items)
        serial_job = sum(i["wall_s"] for i in serial_items) / len(specs)
        serial_cpu = sum(i["cpu_s"] for i in serial_items) / len(specs)
        job_sum_cpu = sum(i["cpu_s"] for i in res.items)
        dask_cpu = job_sum_cpu / len(specs)
        dask_job = job_sum / len(specs)
        overhead = ((t_dask - res.startup_s) * res.workers - job_sum) / len(specs)

        # 2. whole processes, as a user runs them
        env = {**os.environ, "PYTHONPATH": str(ROOT)}

        def serial_process(part):
            code = SERIAL.format(root=str(ROOT), files=[str(f) for f in part], kind=kind,
                                 options=options)
            return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True, env=env)

        def finish(procs):
            for p in procs:
                out, err = p.communicate()
                if p.returncode != 0 or json.loads(out)["bad"]:
                    raise SystemExit(f"serial process failed: {out}{err}")

        def dask_process(i):
            proc = subprocess.run([sys.executable, "-m", "qcar_id", "batch", *cli,
                                   *map(str, files), "-o", str(Path(tmp) / f"out_proc{i}"),
                                   "--workers", str(a.workers), "-q", "--json"],
                                  capture_output=True, text=True, env=env)
            if proc.returncode != 0:
                raise SystemExit(f"qcar-id batch failed ({proc.returncode}): "
                                 f"{proc.stderr}{proc.stdout}")

        # interleaved and repeated: other load on a shared machine comes and goes; the best
        # of each is kept.  The plain processes (records split over --workers processes
        # started together, no engine) show what the machine gives at that moment.
        times: dict[str, list[float]] = {"serial": [], "dask": [], "split": []}
        for i in range(a.repeat):
            t = time.perf_counter()
            finish([serial_process(files)])
            times["serial"].append(time.perf_counter() - t)
            t = time.perf_counter()
            dask_process(i)
            times["dask"].append(time.perf_counter() - t)
            t = time.perf_counter()
            finish([serial_process(files[j::a.workers]) for j in range(a.workers)])
            times["split"].append(time.perf_counter() - t)
        t_serial_proc, t_dask_proc, t_split = (min(times[k]) for k in ("serial", "dask", "split"))

    w = res.workers
    print()
    print(f"{'':36}{'serial':>9}{'dask':>9}{'speed-up':>10}")
    print(f"{'in-process, warm serial loop':36}{t_serial:>8.2f}s{t_dask:>8.2f}s"
          f"{t_serial / t_dask:>9.2f}x")
    print(f"{'whole process (start-up included)':36}{t_serial_proc:>8.2f}s{t_dask_proc:>8.2f}s"
          f"{t_serial_proc / t_dask_proc:>9.2f}x")
    print(f"{f'{w} plain processes, no engine':36}{t_serial_proc:>8.2f}s{t_split:>8.2f}s"
          f"{t_serial_proc / t_split:>9.2f}x  (what this machine gives now)")
    print()
    print(f"engine efficiency against the plain processes: {t_split / t_dask_proc:.2f}")
    print(f"job wall time per record: serial {serial_job * 1e3:.0f} ms, on a Dask worker "
          f"{dask_job * 1e3:.0f} ms (a worker's first job includes its imports and solver build)")
    print(f"job CPU time per record: serial {serial_cpu * 1e3:.0f} ms, on a Dask worker "
          f"{dask_cpu * 1e3:.0f} ms; a worker's wall time above its CPU time is waiting for a core")
    print(f"client process CPU during the Dask run (planning, scheduler, results, table): "
          f"{client_cpu:.2f} s = {client_cpu / len(specs) * 1e3:.0f} ms per record")
    print(f"CPU of the whole engine (client, scheduler, nannies, workers): {engine_cpu:.2f} s "
          f"against {job_sum_cpu:.2f} s in the jobs: {engine_cpu - job_sum_cpu:.2f} s above them "
          f"(load-independent; serial jobs took {serial_cpu * len(specs):.2f} s)")
    print(f"cluster start-up (once): {res.startup_s:.2f} s")
    print(f"engine overhead per record ((dask wall - start-up) x {w} workers - job time) / "
          f"{len(specs)}: {overhead * 1e3:.0f} ms = {overhead / serial_job:.3f} x the job itself")
    print(f"ideal speed-up on {w} workers: {w:.1f}x; goal: >= 1.7x on 2 cores")
    print("whole-process runs (s): " + "; ".join(
        f"{k} {', '.join(f'{x:.1f}' for x in v)}" for k, v in times.items()))
    print(f"load average now: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
