"""Many records on Dask: batch jobs that resume and lose nothing.

``plan_jobs`` turns record files into picklable :class:`JobSpec` objects (path,
group, kind, options, content SHA-256); ``run_batch`` runs them on a Dask
``LocalCluster`` of processes (one thread each) or on an existing scheduler,
writes each item atomically to ``OUT/items/KEY.json`` as it arrives and
rebuilds the table ``OUT/<table>.parquet`` / ``.csv`` from them.  A record
that fails (bad file, failed solve, a dying worker) becomes a row with its
status and message; ``resume=True`` reruns only what is missing.

Examples
--------
>>> from qcar_id.batch import expand_inputs, plan_jobs, run_batch  # doctest: +SKIP
>>> specs = plan_jobs(expand_inputs(["runs/"]), "summary", {})    # doctest: +SKIP
>>> res = run_batch(specs, "out", table="summary", workers=2)     # doctest: +SKIP
>>> res.to_pandas()                                              # doctest: +SKIP
"""

from .engine import (
    BASE_COLUMNS,
    BatchResult,
    batch_report,
    expand_inputs,
    items_table,
    plan_jobs,
    run_batch,
)
from .jobs import (
    FINAL_STATUSES,
    ITEM_SCHEMA,
    JOB_KINDS,
    STATUSES,
    JobOutput,
    JobSpec,
    options_hash,
    process_cache,
    run_job,
)

__all__ = [
    "BASE_COLUMNS",
    "BatchResult",
    "FINAL_STATUSES",
    "ITEM_SCHEMA",
    "JOB_KINDS",
    "JobOutput",
    "JobSpec",
    "STATUSES",
    "batch_report",
    "expand_inputs",
    "items_table",
    "options_hash",
    "plan_jobs",
    "process_cache",
    "run_batch",
    "run_job",
]
