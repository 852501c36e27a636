"""The one way qcar-id reaches Dask: a client on an existing scheduler or a LocalCluster.

``qcar-id batch`` (:mod:`qcar_id.batch.engine`) and the structure search's candidate fits
(:func:`qcar_id.fit.search.search_structure` with ``scheduler``) both connect here, so
``--scheduler tcp://HOST:PORT`` means the same cluster, the same checks and the same
messages everywhere.  Dask is imported only when a client is made.
"""

from __future__ import annotations

__all__ = ["client_for"]


def client_for(workers: int | None, scheduler: str | None):
    """A Dask client and the cluster made for it: ``(client, None)`` on the existing
    scheduler at ``scheduler`` (``tcp://HOST:PORT``), else ``(client, cluster)`` on a new
    LocalCluster of ``workers`` processes (default: the core count), one thread each.

    The caller closes both (the cluster only when it was made here).

    Raises
    ------
    UsageError
        Both ``workers`` and ``scheduler``; a scheduler that cannot be reached or has no
        worker within 60 s; worker processes that did not start.
    """
    import logging
    import os

    import dask
    from distributed import Client, LocalCluster

    from .errors import UsageError

    if scheduler is not None:
        if workers is not None:
            raise UsageError("--workers sizes the local cluster; the cluster at --scheduler "
                             "has its own workers (drop one of the two)")
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise UsageError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        try:
            client.wait_for_workers(1, timeout=60)
        except TimeoutError:
            client.close()
            raise UsageError(f"--scheduler {scheduler}: no worker joined within 60 s") from None
        return client, None
    n = workers or os.cpu_count() or 1
    if n < 1:
        raise UsageError(f"--workers must be >= 1, got {n}")
    # a job that kills its worker is retried once on another, then becomes a row; the
    # workers get one BLAS thread each but not the nanny's MALLOC_TRIM_THRESHOLD_=65536,
    # which costs a 60 s time-domain fit 12-15 % (measured: benchmarks/bench_batch.py)
    environ = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()
               if k != "MALLOC_TRIM_THRESHOLD_"}
    # Dask's statistical profiler (a stack sample every 10 ms in each worker) and its 20-100 ms
    # monitors cost 1.2-1.5 s of CPU in a 16-fit batch, taken from the jobs on a 2-core machine
    # (getrusage of client + nannies + workers: 3.4-3.6 s -> 2.1-2.3 s above the jobs' own CPU,
    # benchmarks/bench_batch.py); nothing here reads the profiles
    quiet = {"distributed.worker.profile.enabled": False,
             "distributed.worker.memory.monitor-interval": "1s",
             "distributed.admin.system-monitor.interval": "2s",
             "distributed.admin.tick.interval": "200ms"}
    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.nanny.pre-spawn-environ": environ, **quiet}):
        try:
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=None,
                                   silence_logs=logging.ERROR,
                                   # the scheduler's metrics server: loopback, any free port
                                   scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
        except RuntimeError as exc:
            # the usual cause: a script that calls run_batch at import time; the workers are
            # started by multiprocessing's spawn, which imports the main module again
            raise UsageError(
                f"the Dask worker processes did not start ({exc}); a script that calls "
                "run_batch must do so under `if __name__ == \"__main__\":`") from None
    client = Client(cluster)
    # Ctrl-C reaches the workers too: only the client should answer it (a restarted worker
    # gets the plugin again)
    from ._worker_plugin import IgnoreSigint

    client.register_plugin(IgnoreSigint())
    return client, cluster
