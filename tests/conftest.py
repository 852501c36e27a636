"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest

LOOPBACK = "127.0.0.1"


@pytest.fixture(scope="module")
def cluster():
    """Address of a Dask LocalCluster of two one-thread worker processes on 127.0.0.1.

    Module-scoped: each module that asks for it gets its own cluster (start-up
    costs seconds) and closes it at its end.
    """
    import logging

    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host=LOOPBACK,
                         dashboard_address=None, silence_logs=logging.ERROR,
                         scheduler_kwargs={"dashboard_address": f"{LOOPBACK}:0"})
    yield c.scheduler_address
    c.close()
