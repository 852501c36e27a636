"""Many records on Dask: batch jobs that resume and lose nothing.

``plan_jobs`` turns record files into picklable :class:`JobSpec` objects (path,
group, kind, options, content SHA-256); ``run_batch`` runs them on a Dask
``LocalCluster`` of processes (one thread each) or on an existing scheduler.
Workers receive only the spec, open the file themselves and keep heavy state
per process (the fit's compiled CasADi functions and IPOPT solver,
:func:`process_cache`).

Output folder ``OUT``::

    OUT/items/KEY.json      one item per job, written atomically as it arrives
    OUT/<table>.parquet     one row per job, rebuilt from the items (also .csv)
    OUT/batch.json          kind, options, counts, version, command, interrupted

Statuses (:data:`STATUSES`): ``ok``; ``failed`` (the job ran but did not
succeed, e.g. IPOPT did not converge; its full result is kept);
``input-error`` (bad, truncated or missing file, missing channel, bad option);
``error`` (an unexpected exception in the job); ``worker-died`` (the worker
process died; the job was retried by Dask, then once more alone, so a job
that kills its worker cannot take innocent neighbours down with it);
``pending`` (not run: the batch was interrupted).  Nothing aborts a batch.

Resume (``resume=True``, CLI ``--resume``): a job's ``KEY`` is the SHA-256 of
(file content SHA-256, group, SHA-256 of kind and options), so renaming or
copying a file does not redo it, and editing it or changing an option does.
Items with a final status (``ok``, ``failed``, ``input-error``) are kept;
missing, ``error`` and ``worker-died`` ones run again.  An item is written
atomically, so a killed client (SIGKILL, Ctrl-C, power) loses at most the
jobs that were running.

CLI: ``qcar-id batch info|score|fit|evaluate|montecarlo RECORDS... --out DIR
[--workers N | --scheduler tcp://HOST:PORT] [--resume | --force]
[--group G] [--quiet] [--json]``; exit 0 when every job succeeded, 5 when some
did not (docs/formats.md, "Exit codes"; docs/cli/batch.md), 2 for a usage error (e.g. ``DIR`` holds a
batch and neither ``--resume`` nor ``--force``).  Progress on stderr:
completed (failed) / running / queued.

With ``--scheduler`` the workers must import this qcar_id and see the record
files at the client's absolute paths (a shared file system).  Called from a
script, :func:`run_batch` with a LocalCluster needs the usual
``if __name__ == "__main__":`` guard (worker processes are spawned).

Examples
--------
>>> from qcar_id.batch import expand_inputs, plan_jobs, run_batch  # doctest: +SKIP
>>> specs = plan_jobs(expand_inputs(["runs/"]), "summary", {})    # doctest: +SKIP
>>> res = run_batch(specs, "out", table="summary", workers=2)     # doctest: +SKIP
>>> res.to_pandas()                                              # doctest: +SKIP

or, in one call as ``qcar-id batch`` makes it, :func:`run_records`:

>>> res = run_records(["runs/"], "summary", {}, "out", workers=2)  # doctest: +SKIP
"""

from .engine import (
    BASE_COLUMNS,
    TABLES,
    BatchResult,
    batch_report,
    expand_inputs,
    items_table,
    plan_jobs,
    run_batch,
    run_records,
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
    "TABLES",
    "run_batch",
    "run_job",
    "run_records",
]
