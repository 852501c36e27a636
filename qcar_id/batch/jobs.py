"""Per-record jobs of a batch: a picklable spec in, a JSON-ready item out.

A :class:`JobSpec` holds only plain data (a file path, a group name, a kind
and a JSON-ready options dict), so it crosses the Dask wire as a few hundred
bytes; the worker opens the file itself.  :func:`run_job` is the function the
workers run: it never raises for a record's own problem (bad file, failed
solve, any exception of the job) but returns an item whose ``status`` says
what happened.  Heavy state (solvers, simulated reference records) is cached
per worker process with :func:`process_cache`.

Job kinds are named in :data:`JOB_KINDS` (``"module:function"`` strings,
imported lazily on the worker) or given directly as a ``"module:function"``
import path.  A job function takes ``(record, options)`` (``record`` is
``None`` for a spec without a file) and returns a :class:`JobOutput`.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "ITEM_SCHEMA",
    "JOB_KINDS",
    "JobOutput",
    "JobSpec",
    "STATUSES",
    "canonical_json",
    "options_hash",
    "process_cache",
    "run_job",
]

#: Schema tag of one item document (``OUT/items/KEY.json``).
ITEM_SCHEMA = "qcar-id.batch-item/1"

#: Item statuses.  ``ok``, ``failed`` and ``input-error`` are results of the
#: record and its options and are kept by ``--resume``; ``error``,
#: ``worker-died`` and ``pending`` are redone.
STATUSES = {
    "ok": "the job succeeded",
    "failed": "the job ran but its result is not a success (e.g. the solver did not converge)",
    "input-error": "the record or an option cannot be used (bad, truncated or missing file, "
                   "missing channel, bad option value)",
    "error": "an unexpected exception in the job (a bug: the message names it)",
    "worker-died": "the worker process running the job died (the job was retried first)",
    "pending": "not run yet (the batch was interrupted)",
}
#: Statuses a resumed batch keeps (anything else is run again).
FINAL_STATUSES = ("ok", "failed", "input-error")

#: Built-in job kinds, imported lazily on the workers.
JOB_KINDS: dict[str, str] = {
    "summary": "qcar_id.batch.jobs:summary_job",
    "score": "qcar_id.batch.jobs:score_job",
    "fit": "qcar_id.batch.jobs:fit_job",
    "evaluate": "qcar_id.batch.jobs:evaluate_job",
    "montecarlo": "qcar_id.montecarlo:montecarlo_job",
}


def canonical_json(obj: Any) -> str:
    """Sorted, compact, strict JSON: the form that is hashed."""
    from .._io import dumps

    return json.dumps(json.loads(dumps(obj, indent=None)), sort_keys=True,
                      separators=(",", ":"), allow_nan=False)


def options_hash(kind: str, options: dict[str, Any]) -> str:
    """SHA-256 (hex) of a job kind and its options in canonical JSON."""
    return hashlib.sha256(canonical_json({"kind": kind, "options": options}).encode()).hexdigest()


@dataclass(frozen=True)
class JobSpec:
    """One job of a batch: plain, picklable data only.

    Attributes
    ----------
    kind : str
        Job kind: a key of :data:`JOB_KINDS` or a ``"module:function"`` path.
    path : str or None
        Absolute path of the record file (``None`` for a job without a file,
        e.g. a Monte Carlo seed).
    group : str or None
        HDF5 group of the record (``None``: the file's only record).
    options : dict
        JSON-ready options of the job kind (part of the resume key).
    sha256 : str or None
        SHA-256 of the file's bytes when the batch was planned; the worker
        checks it against the bytes it reads.
    label : str
        Name of the job in tables and messages (the file as the user gave it).
    """

    kind: str
    path: str | None
    group: str | None = None
    options: dict[str, Any] = field(default_factory=dict)
    sha256: str | None = None
    label: str = ""

    @property
    def options_hash(self) -> str:
        """SHA-256 of kind and options."""
        return options_hash(self.kind, self.options)

    @property
    def key(self) -> str:
        """Resume key: content hash, group and options hash (24 hex digits).

        Two files with the same bytes, group and options are the same job.
        A job without a file is keyed by its options alone.
        """
        content = self.sha256 if self.path is not None else "-"
        if self.path is not None and self.sha256 is None:
            content = "path:" + self.path  # unreadable file: keyed by its path
        text = canonical_json({"content": content, "group": self.group,
                               "options": self.options_hash, "format": 1})
        return hashlib.sha256(text.encode()).hexdigest()[:24]


@dataclass
class JobOutput:
    """What a job function returns.

    Attributes
    ----------
    row : dict
        Flat scalar columns for the batch table (parameters, scores...).
    result : dict or None
        The job's full JSON-ready result document (e.g. a fit's ``to_json``).
    status : str
        ``"ok"`` or ``"failed"`` (the job ran but did not succeed).
    message : str
        Why it failed, or a note.
    """

    row: dict[str, Any] = field(default_factory=dict)
    result: dict[str, Any] | None = None
    status: str = "ok"
    message: str = ""


# --- per-process cache ------------------------------------------------------

_PROCESS_CACHE: dict[Any, Any] = {}


def process_cache(key: Any, factory: Callable[[], Any], *, max_items: int = 16) -> Any:
    """A value built once per worker process and reused by later jobs.

    Parameters
    ----------
    key : hashable
        What the value depends on (e.g. a canonical JSON of its settings).
    factory : callable
        Builds the value on a miss.
    max_items : int
        Oldest entries are dropped beyond this many.
    """
    try:
        return _PROCESS_CACHE[key]
    except KeyError:
        pass
    value = factory()
    while len(_PROCESS_CACHE) >= max_items:
        _PROCESS_CACHE.pop(next(iter(_PROCESS_CACHE)))
    _PROCESS_CACHE[key] = value
    return value


# --- the worker entry point -------------------------------------------------

def resolve_kind(kind: str) -> Callable:
    """The job function of a kind name or ``"module:function"`` path."""
    from ..errors import UsageError

    target = JOB_KINDS.get(kind, kind)
    if ":" not in target:
        raise UsageError(f"unknown job kind {kind!r}; known: {', '.join(JOB_KINDS)} "
                         "or a 'module:function' path")
    mod, _, name = target.partition(":")
    try:
        fn = getattr(importlib.import_module(mod), name)
    except (ImportError, AttributeError) as exc:
        raise UsageError(f"job kind {kind!r}: cannot import {target}: {exc}") from None
    return fn


def base_item(spec: JobSpec) -> dict[str, Any]:
    """The identifying part of an item (file, group, hashes, key)."""
    return {
        "schema": ITEM_SCHEMA,
        "key": spec.key,
        "kind": spec.kind,
        "file": spec.label or spec.path,
        "path": spec.path,
        "group": spec.group,
        "sha256": spec.sha256,
        "options_hash": spec.options_hash,
        "qcar_id_version": _version(),
    }


def _version() -> str:
    from .. import __version__

    return __version__


def run_job(spec: JobSpec) -> dict[str, Any]:
    """Run one job on this process; never raises for the record's own problems.

    Returns
    -------
    dict
        The item document: :func:`base_item` fields plus ``status``,
        ``message``, ``wall_s`` and ``cpu_s`` (the job's wall and CPU time, s),
        ``worker`` (host:pid), ``row`` and ``result``.
    """
    from .._io import sha256_file
    from ..errors import QcarIdError, SolverError

    t0, c0 = time.perf_counter(), time.thread_time()
    item = base_item(spec)
    item.update(status="ok", message="", row={}, result=None,
                worker=f"{socket.gethostname()}:{os.getpid()}")
    try:
        fn = resolve_kind(spec.kind)
        record = None
        if spec.path is not None:
            from ..errors import RecordError
            from ..records import read_record

            if not os.path.isfile(spec.path):
                # the client saw it: a worker without the shared file system; redone on resume
                raise FileNotFoundError(f"{spec.path}: no such file on worker {item['worker']} "
                                        "(workers must see the client's paths)")
            sha = sha256_file(spec.path)
            if spec.sha256 is not None and sha != spec.sha256:
                raise RecordError(f"{spec.path}: file changed since the batch was planned "
                                  f"(SHA-256 {sha[:12]}..., expected {spec.sha256[:12]}...)")
            item["sha256"] = sha
            record = read_record(spec.path, spec.group)
            if item["group"] is None:
                item["group"] = record.name
        out = fn(record, dict(spec.options))
        item.update(status=out.status, message=out.message, row=dict(out.row), result=out.result)
    except SolverError as exc:
        item.update(status="failed", message=str(exc))
    except QcarIdError as exc:
        item.update(status="input-error", message=str(exc))
    except FileNotFoundError as exc:
        item.update(status="error", message=str(exc))
    except Exception as exc:  # noqa: BLE001 - one record's bug must not abort the batch
        item.update(status="error", message=f"{type(exc).__name__}: {exc}")
    item["wall_s"] = time.perf_counter() - t0
    # CPU time of this thread: beside wall_s it shows a worker waiting for a busy core
    item["cpu_s"] = time.thread_time() - c0
    return item


# --- built-in job kinds -----------------------------------------------------

def summary_job(record, options: dict[str, Any]) -> JobOutput:
    """``summary``: what a record holds (as ``qcar-id info``): length, rate, RMS.

    Columns: ``samples``, ``sample_rate_hz``, ``duration_s``, ``frequency_hz``,
    ``channels`` (comma list) and ``rms_<channel>`` in SI units.
    """
    rms = record.rms()
    row: dict[str, Any] = {
        "samples": record.n,
        "sample_rate_hz": record.sample_rate_hz,
        "duration_s": record.duration_s,
        "frequency_hz": record.frequency_hz,
        "channels": ",".join(record.channels),
        "ft_ac_coupling_hz": record.ft_ac_coupling_hz,
    }
    row.update({f"rms_{k}": v for k, v in rms.items()})
    result = {"name": record.name, "samples": record.n, "sample_rate_hz": record.sample_rate_hz,
              "duration_s": record.duration_s, "frequency_hz": record.frequency_hz,
              "rms": rms, "ignored": list(record.ignored)}
    return JobOutput(row=row, result=result)


def score_job(record, options: dict[str, Any]) -> JobOutput:
    """``score``: how well a known parameter set explains a record.

    The model with ``options["params"]`` (the seven values) is simulated from
    rest through the record's ``w``, ``w_dot`` (derived when missing) and
    ``F_d``/``F_c`` when present, with ``options["method"]`` (default
    ``hermite``); the model's ``F_t`` is high-passed as the load cell is when
    the record says it is AC-coupled.  Each of ``options["channels"]``
    (default ``a_s,a_u``) is scored after ``options["skip_s"]`` seconds
    (default, as ``qcar-id evaluate``: 5 s, or half a record shorter than 10 s, the
    model's start-up from rest): columns ``<ch>_db`` (Eq. 5.1), ``<ch>_percent`` (Eq. 5.2)
    and ``<ch>_fit_percent``.
    """
    import numpy as np
    from scipy import signal

    from ..errors import UsageError
    from ..excitation import derivative
    from ..metrics import score
    from ..model import simulate
    from ..params import load_params

    p = load_params(dict(options["params"]))
    channels = list(options.get("channels") or ["a_s", "a_u"])
    method = options.get("method", "hermite")
    skip_s = options.get("skip_s")
    if skip_s is None:
        from ..evaluation.scoring import default_skip_s

        skip_s = default_skip_s(record.n / record.sample_rate_hz)
    skip_s = float(skip_s)
    unknown = [c for c in channels if c not in ("a_s", "a_u", "F_t")]
    if unknown:
        raise UsageError(f"score channels must be among a_s, a_u, F_t, got {', '.join(unknown)}")
    (w,) = record.require("w", purpose="scoring a parameter set")
    record.require(*channels, purpose="scoring a parameter set")
    fs = record.sample_rate_hz
    w_dot = record.channels["w_dot"] if "w_dot" in record else derivative(w, fs=fs)
    y = simulate(p, fs=fs, w=w, w_dot=w_dot, F_d=record.channels.get("F_d"),
                 F_c=record.channels.get("F_c"), method=method)
    row: dict[str, Any] = {"method": method}
    for ch in channels:
        est = y[ch]
        if ch == "F_t" and record.ft_ac_coupling_hz:
            sos = signal.butter(1, record.ft_ac_coupling_hz, btype="highpass", fs=fs, output="sos")
            est = signal.sosfilt(sos, est)
        s = score(np.asarray(est), record.channels[ch], fs=fs, skip_s=skip_s)
        row.update({f"{ch}_{k}": v for k, v in s.items()})
    result = {"params": p.to_dict(), "method": method, "skip_s": skip_s,
              "scores": {ch: {k: row[f"{ch}_{k}"] for k in ("db", "percent", "fit_percent")}
                         for ch in channels}}
    return JobOutput(row=row, result=result)


# --- fit ----------------------------------------------------------------------------

def fit_options_to_dict(options) -> dict[str, Any]:
    """JSON-ready, hashable-by-content form of a :class:`qcar_id.fit.FitOptions`.

    :meth:`~qcar_id.fit.FitOptions.to_dict` with the start resolved to its seven
    values (so the resume key follows the numbers, not a file name), and without
    ``verbose``/``progress`` (a worker prints nothing) or the free-form ``extra``.
    """
    from ..params import load_params

    d = options.replace(initial=load_params(options.initial)).to_dict()
    for k in ("verbose", "progress", "extra"):
        d.pop(k, None)
    return d


def fit_options_from_dict(data: dict[str, Any]):
    """The :class:`qcar_id.fit.FitOptions` of :func:`fit_options_to_dict` (:meth:`~qcar_id.fit.FitOptions.from_dict`)."""
    from ..fit import FitOptions

    return FitOptions.from_dict(data)


def fit_row(result) -> dict[str, Any]:
    """The table columns of one record's :class:`qcar_id.fit.FitResult`.

    ``<p>``, ``<p>_se``, ``<p>_lo``/``<p>_hi`` (95 % interval), ``<p>_at_bound``
    for the seven parameters; ``<p>_m_s`` and ``<p>_m_s_se`` for the
    scale-free ratios; per channel ``<ch>_db`` (Eq. 5.1), ``<ch>_percent``
    (Eq. 5.2), ``<ch>_fit_percent`` and ``<ch>_white``; then the solver's
    ``success``, ``solver_status``, ``iterations``, ``solve_s``, and
    ``scale_identified``, ``condition_number``, ``sigma2``, ``warnings``.
    """
    from ..params import PARAM_NAMES

    row: dict[str, Any] = {}
    for n in PARAM_NAMES:
        ci = result.ci95.get(n)
        row[n] = getattr(result.params, n)
        row[f"{n}_se"] = result.std_errors.get(n)
        row[f"{n}_lo"] = ci[0] if ci else None
        row[f"{n}_hi"] = ci[1] if ci else None
        row[f"{n}_at_bound"] = result.at_bound.get(n) or ""
    for key, v in result.ratios.items():
        name = key.replace("/", "_")
        row[name] = v
        row[f"{name}_se"] = result.ratio_std_errors.get(key)
    for q in result.quality:
        for k in ("db", "percent", "fit_percent"):
            row[f"{q['channel']}_{k}"] = q[k]
    for w in result.whiteness:
        row[f"{w['channel']}_white"] = bool(w["white"])
    s = result.solver
    row.update(success=bool(result.success), solver_status=result.status,
               iterations=s.get("iterations"), solve_s=s.get("solve_s"),
               scale_identified=bool(result.scale_identified),
               condition_number=result.condition_number, sigma2=result.sigma2,
               warnings=" | ".join(result.warnings))
    return row


def fit_job(record, options: dict[str, Any]) -> JobOutput:
    """``fit``: :func:`qcar_id.fit.fit_records` on one record.

    ``options`` is :func:`fit_options_to_dict` of the fit's options.  The
    fit's own per-process caches (compiled CasADi functions, IPOPT solver per
    problem shape) make every record after a worker's first one cheap.  A
    solve IPOPT does not report as a success is status ``failed``, with its
    full result kept.
    """
    import json

    from ..fit import fit_records

    res = fit_records([record], fit_options_from_dict(options))
    doc = json.loads(res.to_json())
    status, msg = "ok", ""
    if not res.success:
        status = "failed"
        msg = (f"IPOPT did not succeed: {res.status} after "
               f"{res.solver.get('iterations')} iterations")
    return JobOutput(row=fit_row(res), result=doc, status=status, message=msg)


# --- evaluate -------------------------------------------------------------------------

def evaluate_job(record, options: dict[str, Any]) -> JobOutput:
    """``evaluate``: a disturbance estimator on one record, scored, as ``qcar-id evaluate``.

    ``options``: ``params`` (the seven values of the estimator's car),
    ``estimator`` (``open-loop``, ``kalman`` or another registered name),
    ``settings`` (open loop: :class:`qcar_id.estimator.EstimatorSettings` as a
    dict), ``kalman`` (Kalman: the keyword arguments of
    :func:`qcar_id.estimator.kalman.settings_from_options`, with ``road_from``
    a record path for ``road="fit"``; the road filter is then fitted on the
    worker to that record's ``w``, or to the evaluated record's), ``smooth``
    (Kalman smoother), ``skip_s`` and ``steady_state`` (``None``: the
    estimator's defaults) and ``static_load_n`` (lift-off flags; ``None``:
    ``(m_s + m_u) g``).  Columns per scored estimate ``<name>_db`` (Eq. 5.1),
    ``<name>_percent`` (Eq. 5.2) and ``<name>_fit_percent``, then
    ``estimator``, ``settings`` (one line), the lift-off episodes and fraction,
    and ``notes``.
    """
    from ..estimator import EstimatorSettings
    from ..evaluation import evaluate_record
    from ..liftoff import detect_liftoff, static_load
    from ..params import load_params

    p = load_params(dict(options["params"]))
    name = options.get("estimator", "open-loop")
    skip = options.get("skip_s")
    skip = None if skip is None else float(skip)
    steady = options.get("steady_state")
    doc_extra: dict[str, Any] = {}
    if name == "kalman":
        from ..estimator.kalman import settings_from_options
        from ..evaluation.compare import evaluate_kalman
        from ..records import read_record

        kw = dict(options.get("kalman") or {})
        road_from = kw.pop("road_from", None)
        kw.pop("road_from_sha256", None)  # part of the resume key only
        if kw.get("road") == "fit":
            kw["road_record"] = read_record(road_from) if road_from else record
        ks, fit_info = settings_from_options(**kw)
        res = evaluate_kalman(record, p, ks, skip_s=skip, smooth=bool(options.get("smooth")),
                              steady_state=steady)
        if fit_info:
            doc_extra["road_fit"] = fit_info
    else:
        settings = (EstimatorSettings.from_dict(dict(options["settings"]))
                    if name == "open-loop" and options.get("settings") is not None else None)
        res = evaluate_record(record, p, settings, skip_s=skip, estimator=name,
                              steady_state=steady)
    load = options.get("static_load_n")
    lo = detect_liftoff(res.estimates["F_t"], fs=res.fs,
                        static_load_n=static_load(p) if load is None else float(load))
    row: dict[str, Any] = {"estimator": res.estimator, "settings": res.description,
                           "skip_s": res.skip_s}
    for est, m in res.metrics.items():
        for k in ("db", "percent", "fit_percent"):
            row[f"{est}_{k}"] = m[k]
    row.update(liftoff_episodes=len(lo.intervals_s), liftoff_fraction=lo.fraction,
               notes=" | ".join(res.notes))
    doc = res.to_dict()
    doc["liftoff"] = lo.to_dict()
    doc.update(doc_extra)
    return JobOutput(row=row, result=doc)
