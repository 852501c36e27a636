"""Batch engine benchmark: a serial loop against the Dask run, in one run.

Makes N records of D seconds (default 16 x 60 s, 1 kHz, 1 % accelerometer
noise, seeds 1..N), then runs the same per-record job (one BLAS thread
everywhere, as Dask's workers have)

1. in a serial loop in this process (``run_job`` on each spec: read, hash,
   job), after one warm-up record so imports and solver builds are not counted;
2. as whole processes: ``python -c <serial loop>`` against ``qcar-id batch``
   (Dask LocalCluster of ``--workers`` processes, start-up included);

and prints wall times, the speed-up, and the engine's overhead per record
(cluster wall time x workers - the time the jobs themselves took, per record).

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
        t = time.perf_counter()
        res = run_batch(specs, Path(tmp) / "out_inproc", table="bench", workers=a.workers)
        t_dask = time.perf_counter() - t
        if not res.ok:
            raise SystemExit(f"dask run failed: {res.to_json()['failed'][:1]}")
        job_sum = sum(i["wall_s"] for i in res.items)
        serial_job = sum(i["wall_s"] for i in serial_items) / len(specs)
        dask_job = job_sum / len(specs)
        overhead = ((t_dask - res.startup_s) * res.workers - job_sum) / len(specs)

        # 2. whole processes, as a user runs them
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        code = SERIAL.format(root=str(ROOT), files=[str(f) for f in files], kind=kind,
                             options=options)
        t = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             env=env, check=True)
        t_serial_proc = time.perf_counter() - t
        if json.loads(out.stdout)["bad"]:
            raise SystemExit(f"serial process failed: {out.stdout}")
        t = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "qcar_id", "batch", *cli, *map(str, files),
                               "-o", str(Path(tmp) / "out_proc"), "--workers", str(a.workers),
                               "-q", "--json"], capture_output=True, text=True, env=env)
        t_dask_proc = time.perf_counter() - t
        if proc.returncode != 0:
            raise SystemExit(f"qcar-id batch failed ({proc.returncode}): {proc.stderr}{proc.stdout}")

    print()
    print(f"{'':34}{'serial':>10}{'dask':>10}{'speed-up':>10}")
    print(f"{'in-process, warm serial loop':34}{t_serial:>9.2f}s{t_dask:>9.2f}s"
          f"{t_serial / t_dask:>9.2f}x")
    print(f"{'whole process (start-up incl.)':34}{t_serial_proc:>9.2f}s{t_dask_proc:>9.2f}s"
          f"{t_serial_proc / t_dask_proc:>9.2f}x")
    print()
    print(f"job wall time per record: serial {serial_job * 1e3:.0f} ms, on a Dask worker "
          f"{dask_job * 1e3:.0f} ms (first job per worker includes its imports/solver build)")
    print(f"cluster start-up (once): {res.startup_s:.2f} s")
    print(f"engine overhead per record ((dask wall - start-up) x {res.workers} workers - job time)"
          f" / {len(specs)}: {overhead * 1e3:.0f} ms = {overhead / serial_job:.3f} x the job itself")
    print(f"ideal speed-up on {res.workers} workers: {res.workers:.1f}x; goal: >= 1.7x on 2 cores")


if __name__ == "__main__":
    main()
