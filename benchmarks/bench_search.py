"""Benchmark of the structure search (``qcar-id fit --model auto``): wall time and fits run.

Run from the repository root::

    python benchmarks/bench_search.py [--candidates friction=unsprung,friction=suspension,actuator=lag,inerter] [--workers 1,2,dask2]

Searches the shipped rig of ``datasets/search_rig/`` (two 8 s training runs and one 8 s
held-out run at 500 Hz, hiding ``friction=unsprung`` and ``actuator=lag``) once per
``--workers`` value, and prints for each the wall time, the fits run, the extensions found,
the wall time per fit and the ratio of the wall time to that of the first ``--workers`` value
(same run).  A first run compiles the structures' kernels (cached on disk); the first search
here warms that cache, so compare the later lines.  ``daskN`` runs the candidate fits on a
Dask ``LocalCluster`` of N one-thread worker processes (``--scheduler``, its start-up not
timed: a cluster is usually running already).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from qcar_id.fit import FitOptions  # noqa: E402
from qcar_id.fit.search import search_structure  # noqa: E402
from qcar_id.records import read_record  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--candidates", default="friction=unsprung,friction=suspension,actuator=lag,inerter=on")
    ap.add_argument("--workers", default="1,2")
    a = ap.parse_args()
    rig = ROOT / "datasets" / "search_rig"
    train = [read_record(rig / "train1.h5"), read_record(rig / "train2.h5")]
    held = [read_record(rig / "heldout.h5")]
    cands = tuple(a.candidates.split(","))
    # warm the compile cache (not timed)
    t = time.perf_counter()
    search_structure(train, held, FitOptions(wide=True), candidates=cands)
    print(f"warm-up search (compiles what the cache lacks): {time.perf_counter() - t:.1f} s",
          flush=True)
    base = None
    for w in a.workers.split(","):
        cluster = None
        if not w.startswith("dask"):
            kw = {"workers": int(w)}
        else:
            from distributed import LocalCluster

            cluster = LocalCluster(n_workers=int(w[4:]), threads_per_worker=1,
                                   dashboard_address=None)
            kw = {"scheduler": cluster.scheduler_address}
        t, c = time.perf_counter(), time.process_time()
        res = search_structure(train, held, FitOptions(wide=True), candidates=cands, **kw)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        if cluster is not None:
            cluster.close()
        base = base or wall
        print(f"workers {w}: {wall:7.1f} s wall ({cpu:.1f} s CPU in this process), "
              f"{res.fits_run} fits ({wall / res.fits_run:.2f} s per fit), found "
              f"{'+'.join(res.extensions) or 'linear'}, ratio to the first {wall / base:.2f}",
              flush=True)


if __name__ == "__main__":
    main()
