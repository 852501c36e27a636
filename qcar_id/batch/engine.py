"""The batch engine: plan jobs, run them on Dask, keep every result.

Layout of an output folder ``OUT``::

    OUT/items/KEY.json     one item per job, written atomically as it arrives
    OUT/<table>.parquet    the table, one row per job (rebuilt from the items)
    OUT/<table>.csv        the same table as CSV, each column "name [unit]"
    OUT/batch.json         what was run: kind, options, counts, versions

``KEY`` is :attr:`JobSpec.key` (content SHA-256, group, options hash), so a
resumed batch (``resume=True``) skips every job whose item is already there
with a final status (``ok``, ``failed``, ``input-error``) made by this qcar-id
version, and runs the rest.
"""

from __future__ import annotations

import glob
import json
import os
import time
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from .jobs import FINAL_STATUSES, JobSpec, base_item

__all__ = [
    "BASE_COLUMNS",
    "BatchResult",
    "expand_inputs",
    "plan_jobs",
    "run_batch",
]

#: Leading columns of every batch table.
BASE_COLUMNS = ("file", "group", "sha256", "status", "message", "wall_s", "cpu_s", "worker",
                "key", "options_hash")

_GLOB_CHARS = set("*?[")
_RECORD_SUFFIXES = (".h5", ".hdf5", ".he5")


def expand_inputs(inputs: Iterable[str | os.PathLike]) -> list[Path]:
    """Files, folders (``*.h5``/``*.hdf5`` below them) and globs to a file list.

    The order is the order given, folders and globs sorted; duplicates (the
    same resolved path) are dropped.

    Raises
    ------
    UsageError
        A path that does not exist, or a glob or folder that matches no file.
    """
    from ..errors import InputError, UsageError

    out: list[Path] = []
    seen: set[Path] = set()

    def add(p: Path) -> None:
        r = p.resolve()
        if r not in seen:
            seen.add(r)
            out.append(p)

    for item in inputs:
        s = os.fspath(item)
        p = Path(s)
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if f.is_file()
                           and f.suffix.lower() in _RECORD_SUFFIXES)
            if not found:
                raise UsageError(f"{p}: folder holds no record files (*.h5, *.hdf5)")
            for f in found:
                add(f)
        elif p.exists():
            add(p)
        elif _GLOB_CHARS & set(s):
            found = sorted(Path(f) for f in glob.glob(s, recursive=True) if Path(f).is_file())
            if not found:
                raise InputError(f"{s}: pattern matches no file")  # exit 3, as fit's
            for f in found:
                add(f)
        else:
            raise InputError(f"{s}: no such file or folder")  # exit 3, as `qcar-id fit`'s
    if not out:
        raise UsageError("no record files given")
    return out


def plan_jobs(
    files: Sequence[str | os.PathLike],
    kind: str,
    options: dict[str, Any],
    *,
    group: str | None = None,
) -> list[JobSpec]:
    """One :class:`JobSpec` per record of each file.

    The client hashes each file and lists its groups (HDF5 structure only);
    a file whose groups cannot be listed (truncated, not HDF5) still gets one
    job, which fails on the worker with the reading error and so becomes a
    row.  With ``group`` every file contributes that one group.
    """
    from .._io import sha256_file
    from ..errors import QcarIdError
    from ..records import list_records

    specs: list[JobSpec] = []
    for f in files:
        path = str(Path(f).resolve())
        label = os.fspath(f)
        try:
            sha = sha256_file(path)
        except OSError:
            sha = None
        if group is not None:
            groups: list[str | None] = [group]
        else:
            try:
                groups = list(list_records(path)) or [None]
            except QcarIdError:
                groups = [None]
        for g in groups:
            specs.append(JobSpec(kind=kind, path=path, group=g, options=dict(options),
                                 sha256=sha, label=label))
    return specs


#: The table each job kind's batch writes, ``OUT/<table>.parquet`` (as ``qcar-id batch``).
TABLES = {"summary": "summary", "score": "scores", "fit": "fits", "evaluate": "evaluations"}


def _check_evaluate_options(options: dict[str, Any]) -> None:
    """The checks of ``qcar-id evaluate`` on an evaluate batch's options, once before the
    jobs rather than on every record."""
    from ..evaluation import check_evaluate_options

    kalman = dict(options.get("kalman") or {})
    road_from = kalman.pop("road_from", None)
    kalman.pop("road_from_sha256", None)
    check_evaluate_options(estimator=options.get("estimator", "open-loop"),
                           smooth=bool(options.get("smooth")),
                           static_load_n=options.get("static_load_n"),
                           kalman_options=kalman if options.get("kalman") is not None else None,
                           road_from=road_from)


def run_records(
    inputs: Iterable[str | os.PathLike],
    kind: str,
    options: Any,
    out_dir: str | os.PathLike,
    *,
    group: str | None = None,
    table: str | None = None,
    manifest: dict[str, Any] | None = None,
    **run: Any,
) -> BatchResult:
    """One job of ``kind`` per record of the inputs, run on Dask: what ``qcar-id batch`` does.

    :func:`expand_inputs`, the kind's option checks, :func:`plan_jobs` and :func:`run_batch`
    in one call.

    Parameters
    ----------
    inputs : iterable of path
        Record files, folders (``*.h5`` below them) and globs.
    kind : str
        ``"summary"``, ``"score"``, ``"fit"`` or ``"evaluate"`` (:data:`JOB_KINDS`).
    options : dict or FitOptions
        The job's options, JSON-ready; for ``"fit"`` a :class:`qcar_id.fit.FitOptions` too
        (:func:`qcar_id.batch.jobs.fit_options_to_dict` makes the dict).  ``"evaluate"``
        options are checked as ``qcar-id evaluate`` checks them, before any job.
    out_dir : path
        Output folder (:func:`run_batch`).
    group : str, optional
        Only this group of each file (default: every record).
    table : str, optional
        Table name (default :data:`TABLES` of the kind).
    manifest : dict, optional
        Extra facts for ``OUT/batch.json``; the options are added under ``"options"``.
    **run
        The other keywords of :func:`run_batch` (``workers``, ``scheduler``, ``resume``,
        ``force``, ``progress``, ...).

    Returns
    -------
    BatchResult

    Raises
    ------
    UsageError
        No input, a bad option (before any job).
    InputError
        A path that does not exist (exit 3).
    """
    from collections.abc import Mapping

    if not isinstance(options, Mapping):
        from .jobs import fit_options_to_dict

        options = fit_options_to_dict(options)
    options = dict(options)
    if kind == "evaluate":
        _check_evaluate_options(options)
    specs = plan_jobs(expand_inputs(inputs), kind, options, group=group)
    return run_batch(specs, out_dir, table=table or TABLES.get(kind, "results"),
                     manifest={**(manifest or {}), "options": options}, **run)


# --- results ------------------------------------------------------------------

@dataclass
class BatchResult:
    """What a batch produced.

    Attributes
    ----------
    items : list of dict
        One item per job, in plan order (see :func:`qcar_id.batch.jobs.run_job`).
    out_dir : Path
        Output folder.
    table_paths : tuple of Path
        The ``.parquet`` and ``.csv`` tables.
    resumed : int
        Jobs whose item was reused from an earlier run.
    ran : int
        Jobs run in this call.
    wall_s : float
        Wall time of the whole call, s (cluster start included).
    workers : int
        Worker threads the cluster had.
    startup_s : float
        Time to start (or connect to) the cluster, s.
    counts : dict
        Jobs per status.
    """

    items: list[dict[str, Any]]
    out_dir: Path
    table_paths: tuple[Path, ...] = ()
    resumed: int = 0
    ran: int = 0
    wall_s: float = 0.0
    workers: int = 0
    startup_s: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def n_ok(self) -> int:
        return sum(1 for it in self.items if it["status"] == "ok")

    @property
    def n_failed(self) -> int:
        return len(self.items) - self.n_ok

    @property
    def ok(self) -> bool:
        """True when every job succeeded."""
        return self.n_failed == 0

    def report(self) -> str:
        """Plain text: :func:`batch_report` of this result."""
        return batch_report(self)

    def to_pandas(self):
        """The batch table as a :class:`pandas.DataFrame`."""
        return items_table(self.items)

    def to_json(self) -> str:
        """The summary of :meth:`to_dict` as a strict JSON string."""
        from .._io import dumps

        return dumps(self.to_dict())

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (counts, paths, the failed jobs)."""
        return {
            "out_dir": str(self.out_dir),
            "tables": [str(p) for p in self.table_paths],
            "jobs": len(self.items),
            "counts": dict(self.counts),
            "resumed": self.resumed,
            "ran": self.ran,
            "workers": self.workers,
            "wall_s": self.wall_s,
            "startup_s": self.startup_s,
            "failed": [{"file": it["file"], "group": it["group"], "status": it["status"],
                        "message": it["message"]} for it in self.items if it["status"] != "ok"],
        }


def batch_report(result: BatchResult) -> str:
    """Plain text: counts, tables, and one line per job that did not succeed."""
    c = result.counts
    parts = ", ".join(f"{n} {s}" for s, n in c.items() if n)
    lines = [f"{len(result.items)} job(s): {parts or 'none'}"
             f" ({result.resumed} reused from an earlier run, {result.ran} run now, "
             f"{result.workers} worker(s), {result.wall_s:.1f} s)"]
    for p in result.table_paths:
        lines.append(f"table: {p}")
    lines.append(f"items: {result.out_dir / 'items'}")
    for it in result.items:
        if it["status"] != "ok":
            where = it["file"] if it["group"] in (None, "/") else f"{it['file']}:{it['group']}"
            msg = str(it["message"])
            # record errors name their file already
            head = "" if msg.startswith(str(it["file"])) else f"{where}: "
            lines.append(f"  {it['status']}: {head}{msg}")
    return "\n".join(lines)


def items_table(items: Sequence[dict[str, Any]]):
    """A DataFrame with one row per item: :data:`BASE_COLUMNS`, then the job's."""
    import pandas as pd

    rows = []
    extra: dict[str, None] = {}
    for it in items:
        row = {c: it.get(c) for c in BASE_COLUMNS}
        for k, v in (it.get("row") or {}).items():
            if k in row:
                k = f"job_{k}"
            extra.setdefault(k, None)
            row[k] = v
        rows.append(row)
    return pd.DataFrame(rows, columns=[*BASE_COLUMNS, *extra])


def _write_table(items, out_dir: Path, name: str) -> tuple[Path, Path]:
    from .._io import atomic_path, with_units
    from .units import table_units

    df = items_table(items)
    pq, csv = out_dir / f"{name}.parquet", out_dir / f"{name}.csv"
    with atomic_path(pq, force=True) as tmp:
        df.to_parquet(tmp, engine="pyarrow", index=False)
    with atomic_path(csv, force=True) as tmp:
        # the CSV names each column with its unit (docs/formats.md); Parquet keeps bare names
        with_units(df, table_units(df.columns)).to_csv(tmp, index=False)
    return pq, csv


def _item_path(out_dir: Path, key: str) -> Path:
    return out_dir / "items" / f"{key}.json"


def _load_item(path: Path) -> dict[str, Any] | None:
    try:
        item = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # a torn or foreign file: the job is simply redone
    return item if isinstance(item, dict) and "status" in item and "key" in item else None


def _for_spec(item: dict[str, Any], spec: JobSpec) -> dict[str, Any]:
    # an item found by key may come from another file with the same bytes
    it = dict(item)
    it["file"] = spec.label or spec.path
    it["path"] = spec.path
    if spec.group is not None:
        it["group"] = spec.group
    return it


# --- progress -------------------------------------------------------------------

class _Progress:
    """One status line on stderr: completed / failed / running / queued."""

    def __init__(self, total: int, done: int, failed: int, stream: TextIO | None, kind: str,
                 label: str | None = None):
        self.total, self.done, self.failed = total, done, failed
        self.stream = stream
        self.kind = kind
        self.label = label if label is not None else f"batch {kind}"
        self.t0 = time.perf_counter()
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self._last = 0.0
        self._width = 0

    def line(self, running: int) -> str:
        queued = max(self.total - self.done - running, 0)
        el = time.perf_counter() - self.t0
        text = (f"{self.label}: {self.done}/{self.total} completed ({self.failed} failed), "
                f"{running} running, {queued} queued, {el:.1f} s")
        if self.tty:
            n = 24
            full = n * self.done // max(self.total, 1)
            text = f"[{'#' * full}{'.' * (n - full)}] " + text
        return text

    def update(self, running: int, *, final: bool = False) -> None:
        if self.stream is None:
            return
        now = time.perf_counter()
        if not final and not self.tty and now - self._last < 2.0:
            return
        self._last = now
        text = self.line(running)
        if self.tty:  # overwrite the line, padding over a longer previous one
            self.stream.write("\r" + text.ljust(self._width) + ("\n" if final else ""))
            self._width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


# --- the run ----------------------------------------------------------------------

def _cluster(workers: int | None, scheduler: str | None):
    """A Dask client: on ``scheduler``, or on a new LocalCluster of processes
    (:func:`qcar_id._dask.client_for`, which the structure search shares)."""
    from .._dask import client_for

    return client_for(workers, scheduler)


def _running(client, keys: set, fallback: int) -> int:
    """Jobs of this batch a worker is processing now (scheduler's view)."""
    try:
        return sum(1 for ks in client.processing().values() for k in ks if k in keys)
    except Exception:  # noqa: BLE001 - only used for the progress line
        return fallback


def _worker_died(err: BaseException | None) -> bool:
    return err is not None and type(err).__name__ == "KilledWorker"


def _failed_item(spec: JobSpec, err: BaseException | None) -> dict[str, Any]:
    it = base_item(spec)
    if _worker_died(err):
        msg = (f"worker died while running the job (also when run again alone): {err}")
        status = "worker-died"
    else:
        msg, status = f"{type(err).__name__}: {err}", "error"
    it.update(status=status, message=msg, wall_s=None, cpu_s=None, worker=None, row={},
              result=None)
    return it


def _n_threads(client) -> int:
    try:
        return sum(client.nthreads().values())
    except Exception:  # noqa: BLE001 - only used for the progress line
        return 0


def run_batch(
    specs: Sequence[JobSpec],
    out_dir: str | os.PathLike,
    *,
    table: str = "results",
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    force: bool = False,
    progress: TextIO | None = None,
    manifest: dict[str, Any] | None = None,
    table_every_s: float = 5.0,
    progress_label: str | None = None,
) -> BatchResult:
    """Run jobs on Dask and keep every result in ``out_dir``.

    Parameters
    ----------
    specs : sequence of JobSpec
        The jobs (see :func:`plan_jobs`).
    out_dir : path
        Output folder (created).  Without ``resume`` or ``force`` it must not
        hold a batch already.
    table : str
        Table name: ``OUT/<table>.parquet`` and ``.csv``.
    workers : int, optional
        Worker processes of the LocalCluster, one thread each (default: the
        core count).  Ignored with ``scheduler``.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); its
        workers must import qcar_id and see the record files at the same paths.
    resume : bool
        Reuse items already in ``OUT/items`` (same key, final status).
    force : bool
        Run everything again and overwrite the items.
    progress : text stream, optional
        Where the progress line goes (``sys.stderr`` from the CLI).
    manifest : dict, optional
        Extra JSON-ready facts for ``OUT/batch.json`` (options, command).
    progress_label : str, optional
        What the progress line starts with (default ``"batch KIND"``; ``"study
        montecarlo"`` when the study runs on the engine).
    table_every_s : float
        The table is rebuilt at most this often while jobs arrive, s (and
        always at the end).

    Returns
    -------
    BatchResult

    Raises
    ------
    OutputExistsError
        ``out_dir`` holds a batch and neither ``resume`` nor ``force``.
    KeyboardInterrupt
        After writing the table of what was done (the rest is ``pending``).
    """
    from distributed import as_completed, wait

    from .. import __version__
    from .._io import dumps, write_text_atomic
    from ..errors import OutputExistsError, UsageError

    t0 = time.perf_counter()
    if not specs:
        raise UsageError("no jobs to run")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out}: exists and is not a folder")
    if resume and force:
        raise UsageError("--resume and --force exclude each other: --resume keeps what is done, "
                         "--force redoes everything")
    items_dir = out / "items"
    if items_dir.is_dir() and any(items_dir.glob("*.json")) and not (resume or force):
        raise OutputExistsError(f"{out}: holds a batch already; pass --resume to finish it "
                                "or --force to run everything again")

    keys = [s.key for s in specs]
    by_key: dict[str, dict[str, Any]] = {}
    if resume:
        for k in dict.fromkeys(keys):
            it = _load_item(_item_path(out, k))
            # an item another qcar-id version made is redone: its numbers may differ
            if (it is not None and it.get("key") == k and it["status"] in FINAL_STATUSES
                    and it.get("qcar_id_version") == __version__):
                by_key[k] = it
    resumed_keys = set(by_key)
    todo: dict[str, JobSpec] = {}
    for s in specs:
        if s.key not in by_key:
            todo.setdefault(s.key, s)

    def current_items() -> list[dict[str, Any]]:
        its = []
        for s in specs:
            it = by_key.get(s.key)
            if it is None:
                it = base_item(s)
                it.update(status="pending", message="not run yet", wall_s=None, cpu_s=None,
                          worker=None, row={}, result=None)
            its.append(_for_spec(it, s))
        return its

    def write_manifest(interrupted: bool) -> None:
        doc = {"schema": "qcar-id.batch/1", "qcar_id_version": __version__,
               "table": table, "jobs": len(specs), "interrupted": interrupted,
               "counts": dict(Counter(it["status"] for it in current_items())),
               "kinds": sorted({s.kind for s in specs}), **(manifest or {})}
        write_text_atomic(out / "batch.json", dumps(doc))

    n_final_failed = sum(1 for k in keys if k in by_key and by_key[k]["status"] != "ok")
    prog = _Progress(len(specs), sum(1 for k in keys if k in by_key), n_final_failed, progress,
                     specs[0].kind if len({s.kind for s in specs}) == 1 else "jobs",
                     progress_label)
    n_threads = 0
    startup_s = 0.0
    interrupted = True
    client = cluster = None
    if todo:  # connect first: a cluster that cannot start leaves no outputs behind
        t_up = time.perf_counter()
        client, cluster = _cluster(workers, scheduler)
        n_threads = _n_threads(client)
        startup_s = time.perf_counter() - t_up
    try:
        items_dir.mkdir(parents=True, exist_ok=True)
        if todo:
            from .jobs import run_job

            todo_keys = list(todo)
            futures = client.map(run_job, [todo[k] for k in todo_keys],
                                 key=[f"qcar-id-{todo[k].kind}-{k}" for k in todo_keys],
                                 pure=False)
            fkey = {f.key: k for f, k in zip(futures, todo_keys, strict=True)}
            per_key = Counter(keys)
            n_per_key = {k: per_key[k] for k in todo_keys}
            pending = len(futures)
            live = set(fkey)

            def running() -> int:
                if progress is None:
                    return 0
                # tasks a worker holds beyond its threads are waiting there, not running
                return min(_running(client, live, pending), n_threads or pending)

            prog.update(min(pending, n_threads))
            last_table = time.perf_counter()

            def arrived(fut) -> tuple[dict[str, Any] | None, BaseException | None]:
                live.discard(fut.key)
                try:
                    if fut.status == "finished":
                        return fut.result(), None
                    return None, fut.exception()
                except Exception as exc:  # noqa: BLE001 - the result failed to arrive
                    return None, exc
                finally:
                    fut.release()

            def keep(k: str, it: dict[str, Any]) -> None:
                nonlocal pending, last_table
                # by_key first: a Ctrl-C landing between the two (seen in CI) then leaves a
                # table and manifest that count the job with its row, and at worst no item
                # file (resume runs it again), never an item the table calls pending
                by_key[k] = it
                write_text_atomic(_item_path(out, k), dumps(it))
                pending -= 1
                prog.done += n_per_key[k]
                if it["status"] != "ok":
                    prog.failed += n_per_key[k]
                prog.update(running())
                if time.perf_counter() - last_table >= table_every_s:
                    _write_table(current_items(), out, table)
                    last_table = time.perf_counter()

            suspects: list[str] = []
            for fut in as_completed(futures):
                k = fkey[fut.key]
                it, err = arrived(fut)
                if it is None:
                    # run_job never raises, so this is the cluster's doing: a worker died
                    # with the job queued beside the one that killed it, or a finished
                    # result was lost with its worker before it could be gathered
                    suspects.append(k)
                    continue
                keep(k, it)
            # second pass: each job whose worker died runs again alone, so a job that kills
            # its worker can no longer take another job down with it
            for k in suspects:
                fut = client.submit(run_job, todo[k], key=f"qcar-id-{todo[k].kind}-{k}-alone",
                                    pure=False)
                live.add(fut.key)
                wait([fut])
                it, err = arrived(fut)
                keep(k, it if it is not None else _failed_item(todo[k], err))
        interrupted = False
    finally:
        items = current_items()
        paths = _write_table(items, out, table)
        write_manifest(interrupted)
        prog.update(0, final=True)
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()

    counts = Counter(it["status"] for it in items)
    return BatchResult(items=items, out_dir=out, table_paths=paths,
                       resumed=sum(1 for k in keys if k in resumed_keys),
                       ran=len(todo), wall_s=time.perf_counter() - t0, workers=n_threads,
                       startup_s=startup_s,
                       counts=dict(counts))

