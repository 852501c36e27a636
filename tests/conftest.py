"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest

LOOPBACK = "127.0.0.1"


@pytest.fixture(scope="session", autouse=True)
def compile_cache(tmp_path_factory):
    """A session's own ``QCAR_ID_CACHE`` (compiled CasADi objects), not ``~/.cache/qcar-id``.

    Set in ``os.environ`` before any cluster or subprocess starts, so Dask workers and
    ``python -m qcar_id`` subprocesses inherit it (the ``cluster`` fixture asks for it to
    make that order explicit).  Costs one compile per problem structure per session.
    """
    path = tmp_path_factory.mktemp("qcar-id-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("QCAR_ID_CACHE", str(path))
        yield path


@pytest.fixture(scope="module")
def cluster(compile_cache):
    """Address of a Dask LocalCluster of two one-thread worker processes on 127.0.0.1.

    Module-scoped: each module that asks for it gets its own cluster (start-up
    costs seconds) and closes it at its end.  Its workers inherit the session's
    ``QCAR_ID_CACHE`` (:func:`compile_cache`).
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
