"""Automatic structure search: forward selection over the extension library, ranked on
held-out records.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from .._result import Result

# --- the search ------------------------------------------------------------------------------

#: The candidates of ``--model auto``, in the order tried (a candidate whose prerequisite is not
#: in the structure yet, or whose input the records lack, is skipped that step).
LIBRARY = ("friction=sprung", "friction=unsprung", "friction=suspension", "stribeck=sprung",
           "stribeck=unsprung", "stribeck=suspension", "actuator=lag", "inerter=on",
           "freeplay=tire", "freeplay=suspension", "hysteresis=sprung", "hysteresis=unsprung",
           "hysteresis=suspension", "delay=a_s", "delay=a_u")
#: A step is taken when its best candidate lowers the held-out error by at least this fraction.
MARGIN = 0.02
#: Channels that must agree between training and held-out records.
_MODEL_CHANNELS = ("w", "F_d", "F_c", "a_s", "a_u", "x_s", "x_u", "F_t")


def parse_auto(spec: str) -> tuple[str, ...]:
    """The candidates of ``auto`` (:data:`LIBRARY`) or ``auto:EXT1,EXT2,...``.

    Raises
    ------
    UsageError
        Not ``auto``, or an unknown extension in the list (naming the closest).
    """
    from ..errors import UsageError
    from ..structure import parse_extensions

    s = str(spec).strip()
    if s == "auto":
        return LIBRARY
    if not s.startswith("auto:"):
        raise UsageError(f"--model {s!r}: not a structure search; use auto or auto:EXT1,EXT2,...")
    out: list[str] = []
    for item in s[5:].split(","):
        item = item.strip()
        if not item:
            continue
        kind = item.split("=", 1)[0]
        pre = ("friction=" + item.split("=", 1)[1],) if kind == "stribeck" and "=" in item else ()
        got = [e for e in parse_extensions((*pre, item)) if e not in pre]
        if got and got[0] not in out:
            out.append(got[0])
    if not out:
        raise UsageError(f"--model {s!r}: no extension after auto:")
    return tuple(out)


def _applicable(cand: str, current: tuple[str, ...], train, channels) -> bool:
    from ..errors import UsageError
    from ..structure import parse_extensions

    if cand in current:
        return False
    kind, value = cand.split("=", 1)
    if kind == "stribeck" and f"friction={value}" not in current:
        return False
    if cand == "actuator=lag" and not all("F_c" in r for r in train):
        return False
    if kind == "delay" and value not in channels and not all(value in r for r in train):
        return False
    try:
        parse_extensions((*current, cand))
    except UsageError:
        return False
    return True


def check_heldout(train, heldout) -> None:
    """Refuse held-out records whose model channels differ from the training records'.

    Raises
    ------
    RecordError
        Naming the held-out record and the channels missing or extra (exit 3).
    """
    from ..errors import RecordError

    ref = {c for c in _MODEL_CHANNELS if all(c in r for r in train)}
    for r in heldout:
        have = {c for c in _MODEL_CHANNELS if c in r}
        if have != ref:
            miss, extra = sorted(ref - have), sorted(have - ref)
            raise RecordError(f"{r.label}: held-out channels differ from the training records' "
                              f"({'missing ' + ', '.join(miss) if miss else ''}"
                              f"{'; ' if miss and extra else ''}"
                              f"{'extra ' + ', '.join(extra) if extra else ''}); "
                              f"training: {', '.join(sorted(ref))}")


def _run_candidate(train, heldout, exts, options, linear):
    """Fit one structure (warm start in ``options.initial``) and score it on ``heldout``:
    a picklable row (worker processes run it)."""
    from .compare import compare_fits
    from .nonlinear import fit_extended

    t0 = time.perf_counter()
    res = fit_extended(train, ",".join(exts), options, linear=linear)
    doc = res.to_dict()
    row = compare_fits([doc], heldout, names=["+".join(exts)]).rows[0]
    return {"extensions": list(exts), "success": bool(res.success), "doc": doc,
            "heldout": row["heldout"], "heldout_mean": row["heldout_mean"], "aic": row["aic"],
            "bic": row["bic"], "k": row["k"], "time_s": time.perf_counter() - t0}


def _worker_start() -> None:
    """A local candidate worker: Ctrl-C (which a terminal sends to the whole process group)
    is the parent's to answer, and SIGTERM (``Pool.terminate``) ends it at once."""
    import signal

    from .._io import INTERRUPTED

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    INTERRUPTED[0] = 0  # a note the parent held when it forked is not the worker's


class _LocalPool:
    """A step's candidate fits in ``workers`` processes (:class:`multiprocessing.pool.Pool`).

    The workers ignore SIGINT; on an interrupt the parent ends them with the pool's public
    :meth:`~multiprocessing.pool.Pool.terminate` and waits for them, so none outlives the
    search."""

    def __init__(self, workers: int):
        import multiprocessing

        self.pool = multiprocessing.Pool(workers, initializer=_worker_start)

    def run(self, train, heldout, jobs):
        """``(index, row)`` of each job (the other arguments of :func:`_run_candidate`) as it
        finishes."""
        import queue

        done: queue.SimpleQueue = queue.SimpleQueue()
        for i, job in enumerate(jobs):
            self.pool.apply_async(_run_candidate, (train, heldout, *job),
                                  callback=lambda row, i=i: done.put((i, row, None)),
                                  error_callback=lambda exc, i=i: done.put((i, None, exc)))
        for _ in jobs:
            while True:  # a short wait at a time: the parent answers Ctrl-C within it
                try:
                    i, row, exc = done.get(timeout=0.2)
                    break
                except queue.Empty:
                    continue
            if exc is not None:
                raise exc
            yield i, row

    def close(self, interrupted: bool) -> None:
        if interrupted:
            self.pool.terminate()
        else:
            self.pool.close()
        self.pool.join()


class _DaskPool:
    """A step's candidate fits on the Dask cluster at ``scheduler``, reached as ``qcar-id
    batch`` reaches it (:func:`qcar_id._dask.client_for`); the records go to the workers
    once per search (scattered), not with every fit."""

    def __init__(self, scheduler: str):
        from .._dask import client_for

        self.client, self.cluster = client_for(None, scheduler)
        self.data = None
        self.futures: list = []

    def run(self, train, heldout, jobs):
        from distributed import as_completed

        if self.data is None:
            self.data = (self.client.scatter(list(train), broadcast=True),
                         self.client.scatter(list(heldout), broadcast=True))
        index = {}
        for i, job in enumerate(jobs):
            fut = self.client.submit(_run_candidate, *self.data, *job, pure=False)
            index[fut.key] = i
            self.futures.append(fut)
        for fut in as_completed(list(self.futures[-len(jobs):]) if jobs else []):
            yield index[fut.key], fut.result()

    def close(self, interrupted: bool) -> None:
        try:
            if interrupted and self.futures:
                self.client.cancel(self.futures)
        finally:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()


def _new_params(doc, added: str) -> dict[str, dict[str, float | None]]:
    from ..structure import ModelStructure

    vals = (doc.get("model") or {}).get("parameters") or {}
    se = doc.get("std_errors") or {}
    out = {}
    for n in ModelStructure((added,), {}).param_names():
        if n in vals:
            s = se.get(n)
            out[n] = {"value": vals[n], "ci95": None if s is None else 1.959963984540054 * s}
    return out


@dataclass(frozen=True)
class SearchResult(Result):
    """The path of :func:`search_structure`: one step per accepted extension.

    ``steps[i]``: ``step``, ``added`` (None for the linear start), ``extensions``,
    ``heldout`` (channel to the mean Eq. 5.2 % over the held-out records), ``heldout_mean``,
    ``aic``, ``bic``, ``score`` (the score test of the added extension before its fit, or
    None), ``new_params`` (name to ``value`` and ``ci95``, SI), ``time_s`` (the
    step's wall time) and ``candidates`` (every fit of the step, as the steps, without the
    fit documents).
    """

    steps: tuple[dict, ...]
    best: dict = field(repr=False)
    """The winner's fit document (a parameter file)."""
    margin: float = MARGIN
    library: tuple[str, ...] = LIBRARY
    fits_run: int = 0
    total_s: float = 0.0
    stopped: str = ""

    @property
    def extensions(self) -> tuple[str, ...]:
        return tuple(self.steps[-1]["extensions"])

    def to_dict(self) -> dict[str, Any]:
        """The ``qcar-id.search/1`` document: the path (``steps``), not the winner's fit
        (:meth:`fit_document` holds both)."""
        return {"schema": "qcar-id.search/1", "extensions": list(self.extensions),
                "margin": self.margin, "library": list(self.library),
                "fits_run": self.fits_run, "total_s": self.total_s, "stopped": self.stopped,
                "steps": [dict(s) for s in self.steps]}

    def to_json(self) -> str:
        """Strict JSON text of :meth:`to_dict` (non-finite numbers as ``null``)."""
        from .._io import dumps

        return dumps(self.to_dict())

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> SearchResult:
        """The inverse of :meth:`to_dict`: a ``qcar-id.search/1`` document, or a winner's fit
        document with the search under ``"search"`` (:meth:`fit_document`, what ``qcar-id fit
        --model auto --out`` writes), which also gives back :attr:`best`.

        Raises
        ------
        InputError
            Neither document.
        """
        from ..errors import InputError

        best: dict[str, Any] = {}
        if isinstance(doc, dict) and doc.get("schema") == "qcar-id.fit/1" and "search" in doc:
            best = {k: v for k, v in doc.items() if k != "search"}
            doc = doc["search"]
        if not isinstance(doc, dict) or doc.get("schema") != "qcar-id.search/1":
            raise InputError("not a structure search document (schema qcar-id.search/1, or a "
                             "fit document with \"search\")")
        try:
            return cls(steps=tuple(dict(st) for st in doc["steps"]), best=best,
                       margin=float(doc["margin"]), library=tuple(doc["library"]),
                       fits_run=int(doc["fits_run"]), total_s=float(doc["total_s"]),
                       stopped=str(doc["stopped"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"structure search document: missing or malformed member {exc}") from None

    def fit_document(self) -> dict[str, Any]:
        """The winner's fit document with the whole search under ``"search"``."""
        return {**self.best, "search": self.to_dict()}

    def to_pandas(self):
        """One row per step and held-out channel: step, added, model, channel, percent, AIC, BIC."""
        import pandas as pd

        rows = []
        for s in self.steps:
            for c, v in s["heldout"].items():
                rows.append({"step": s["step"], "added": s["added"] or "linear",
                             "model": "+".join(s["extensions"]) or "linear", "channel": c,
                             "heldout_percent": v, "aic": s["aic"], "bic": s["bic"],
                             "time_s": s["time_s"]})
        return pd.DataFrame(rows)

    def report(self) -> str:
        """The path as a table (step, extension added, held-out error per channel, new
        parameters with 95 % intervals, time)."""
        chans = list(self.steps[0]["heldout"])
        head = "".join(f"{c + ' %':>9}" for c in chans)
        lines = [f"structure search: {self.fits_run} fits, {self.total_s:.1f} s; margin "
                 f"{100 * self.margin:g} % of the held-out error", "",
                 f"{'step':<5}{'added':<22}{head}{'AIC':>12}{'BIC':>12}{'score':>9}{'time s':>8}"
                 "  new parameters"]
        for s in self.steps:
            held = "".join(f"{s['heldout'].get(c, float('nan')):>9.3f}" for c in chans)
            par = ", ".join(f"{n}={v['value']:.4g}" + (f"+-{v['ci95']:.2g}" if v["ci95"] is not None
                                                       else "")
                            for n, v in s["new_params"].items())
            aic = f"{s['aic']:.1f}" if s["aic"] is not None else "-"
            bic = f"{s['bic']:.1f}" if s["bic"] is not None else "-"
            sc = f"{s['score']:.3g}" if s.get("score") is not None else "-"
            lines.append(f"{s['step']:<5}{s['added'] or 'linear':<22}{held}{aic:>12}{bic:>12}"
                         f"{sc:>9}{s['time_s']:>8.1f}  {par}")
        lines += ["", f"best: {'+'.join(self.extensions) or 'linear'} ({self.stopped})"]
        return "\n".join(lines)

    def plot(self, ax=None, *, path=None, force: bool = True):
        """Held-out error per channel along the path.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Draw into it; ``None``: a new figure.
        path : str or Path, optional
            Also save the figure there, atomically (PNG/PDF/SVG by suffix).
        force : bool
            Replace an existing file.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from .._plot import figure_grid, finish_figure

        fig, axes, own = figure_grid(ax, 1, 1, what="the search plot draws 1 axes",
                                     figsize=(6.4, 3.6))
        ax = axes[0, 0]
        xs = [s["step"] for s in self.steps]
        for c in self.steps[0]["heldout"]:
            ax.plot(xs, [s["heldout"].get(c) for s in self.steps], "o-", label=c)
        ax.set_xticks(xs, [s["added"] or "linear" for s in self.steps], rotation=20, ha="right",
                      fontsize=8)
        ax.set_ylabel("held-out error (Eq. 5.2), %")
        ax.set_title("structure search")
        ax.grid(True, alpha=0.3)
        ax.legend()
        return finish_figure(fig, path, own=own, force=force)


def search_structure(train, heldout, options=None, *, candidates=LIBRARY, margin: float = MARGIN,
                     workers: int = 1, scheduler: str | None = None, progress=None,
                     max_steps: int | None = None, order: str = "score") -> SearchResult:
    """Forward selection of extensions, ranked on held-out records.

    From the linear fit, each step fits every applicable candidate added to the best
    structure so far (warm start: the best fit's values, the new parameters at their
    documented defaults), scores each on ``heldout`` through the records' measurement chains
    (:func:`~qcar_id.fit.compare.compare_fits`: the mean Eq. 5.2 % over records and channels),
    with AIC and BIC beside it, and keeps the best; it stops when no candidate lowers the
    held-out error by ``margin`` (relative).

    Parameters
    ----------
    train, heldout : sequence of Record
        Training and held-out records (same channels).
    options : FitOptions, optional
        Options of every fit (time domain); ``initial`` the linear fit's start.
    candidates : sequence of str
        Extensions to try (:data:`LIBRARY`, or :func:`parse_auto`'s).
    margin : float
        Relative decrease of the held-out error a step must bring.
    workers : int
        Candidate fits of a step run in this many processes (1: in this process).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask scheduler: the candidate fits of a step run on its
        workers (the cluster ``qcar-id batch --scheduler`` uses; the records are sent to
        them, so they need not see the files).  Not with ``workers`` > 1.
    progress : callable, optional
        Called with one line per candidate fit done.
    max_steps : int, optional
        At most this many extensions.
    order : {"score", "library"}
        ``"score"``: each step's candidates are ranked first by the score test at the best
        fit so far (:func:`~qcar_id.fit.score.score_candidates`, one sensitivity pass each),
        fitted in that order, their scores kept in the path; ``"library"``: in the order given.

    Raises
    ------
    UsageError
        No held-out record, ``workers < 1``, a margin outside ``[0, 1)``.
    RecordError
        A held-out record with other channels than the training ones.
    """
    import dataclasses

    from ..errors import UsageError
    from ..records import Record
    from .compare import compare_fits
    from .core import fit_records
    from .options import FitOptions

    options = options if options is not None else FitOptions()
    train = [train] if isinstance(train, Record) else list(train)
    heldout = [heldout] if isinstance(heldout, Record) else list(heldout)
    if not heldout:
        raise UsageError("the structure search needs held-out records (--validate)")
    if not (isinstance(workers, int) and workers >= 1):
        raise UsageError(f"--workers must be an integer >= 1, got {workers!r}")
    if scheduler is not None and workers > 1:
        raise UsageError("--workers runs the candidate fits in local processes; the cluster at "
                         "--scheduler has its own workers (drop one of the two)")
    if options.domain != "time":
        raise UsageError("--model auto fits the time domain only; drop --domain frequency")
    if order not in ("score", "library"):
        raise UsageError(f"search order must be 'score' or 'library', got {order!r}")
    if not (0 <= margin < 1):
        raise UsageError(f"the search margin must lie in [0, 1), got {margin!r}")
    check_heldout(train, heldout)
    say = progress or (lambda line: None)
    t0 = time.perf_counter()
    opts = dataclasses.replace(options, starts=1, progress=False)
    lin = fit_records(train, opts)
    if not lin.success:
        raise UsageError(f"the linear fit the search starts from did not succeed ({lin.status})")
    lin_doc = lin.to_dict()
    row = compare_fits([lin_doc], heldout, names=["linear"]).rows[0]
    step0 = {"step": 0, "added": None, "extensions": [], "heldout": row["heldout"],
             "heldout_mean": row["heldout_mean"], "aic": row["aic"], "bic": row["bic"],
             "new_params": {}, "time_s": time.perf_counter() - t0, "candidates": []}
    say(f"step 0: linear  held-out {_fmt(row['heldout'])}  ({step0['time_s']:.1f} s)")
    steps, best_doc, current, fits_run = [step0], lin_doc, (), 1
    stopped = "no candidate left"
    pool = None
    interrupted = True  # until the search ends normally
    try:
        if scheduler is not None:
            pool = _DaskPool(scheduler)
        elif workers > 1:
            pool = _LocalPool(workers)
        while max_steps is None or len(current) < max_steps:
            cands = [c for c in candidates if _applicable(c, current, train, options.channels)]
            if not cands:
                stopped = "no candidate left"
                break
            ts = time.perf_counter()
            scores = {}
            if order == "score":
                from .score import score_candidates

                ranked = score_candidates(train, best_doc, cands, opts)
                scores = {r["extension"]: r for r in ranked}
                cands = [r["extension"] for r in ranked]
                say(f"step {len(steps)}: score test: " + ", ".join(
                    f"{r['extension']} {r['score']:.3g}" for r in ranked))
            step_opts = dataclasses.replace(opts, initial=best_doc)
            linear = lin if not current else None
            jobs = [(train, heldout, (*current, c), step_opts, linear) for c in cands]
            rows = []
            if pool is None:
                for c, job in zip(cands, jobs, strict=True):
                    rows.append(_done(_run_candidate(*job), c, len(steps), say))
            else:  # a line per fit as it finishes; the rows in the candidates' order
                got = {i: _done(row, cands[i], len(steps), say)
                       for i, row in pool.run(train, heldout, [job[2:] for job in jobs])}
                rows = [got[i] for i in range(len(cands))]
            fits_run += len(rows)
            for r in rows:
                r["score"] = scores.get(r["added"], {}).get("score")
            ok = [r for r in rows if r["success"] and r["heldout_mean"] is not None]
            cand_rows = [{k: v for k, v in r.items() if k != "doc"} for r in rows]
            if not ok:
                stopped = "no candidate fit converged"
                steps[-1]["candidates"] = cand_rows
                break
            top = min(ok, key=lambda r: r["heldout_mean"])
            prev = steps[-1]["heldout_mean"]
            if not top["heldout_mean"] < prev * (1 - margin):
                stopped = (f"no candidate lowered the held-out error by {100 * margin:g} % "
                           f"(best {top['added']}: {top['heldout_mean']:.3f} % against {prev:.3f} %)")
                steps[-1]["rejected"] = cand_rows
                break
            current = tuple(top["extensions"])
            best_doc = top["doc"]
            steps.append({"step": len(steps), "added": top["added"], "extensions": list(current),
                          "heldout": top["heldout"], "heldout_mean": top["heldout_mean"],
                          "aic": top["aic"], "bic": top["bic"],
                          "new_params": _new_params(best_doc, top["added"]),
                          "score": top.get("score"),
                          "time_s": time.perf_counter() - ts, "candidates": cand_rows})
        else:
            stopped = f"at most {max_steps} extensions"
        interrupted = False
    finally:  # after Ctrl-C or a failed fit the other fits are stopped at once
        if pool is not None:
            pool.close(interrupted)
    return SearchResult(tuple(steps), best_doc, margin, tuple(candidates), fits_run,
                        time.perf_counter() - t0, stopped)


def _fmt(heldout: dict) -> str:
    return " ".join(f"{c} {v:.3f} %" for c, v in heldout.items())


def _done(row, cand, step, say):
    row["added"] = cand
    say(f"step {step}: + {cand:<20} held-out {_fmt(row['heldout'])}"
        f"{'' if row['success'] else '  (not converged)'}  ({row['time_s']:.1f} s)")
    return row


def suggest_extensions(fit, records, *, top: int = 2, candidates=None) -> list[dict]:
    """The ``top`` candidate extensions of the search library with the largest score at the
    fit ``fit`` (a fit file, or its document) on ``records`` (``validate --suggest``).

    Candidates are :data:`qcar_id.fit.search.LIBRARY` (or ``candidates``) that apply to the
    fit's structure and the records; the fit's channels, offsets and bounds are its own.
    Returns the rows of :func:`score_candidates`, largest score first.
    """
    import json
    from pathlib import Path

    from .options import FitOptions
    from .score import score_candidates

    doc = fit if isinstance(fit, dict) else json.loads(Path(str(fit)).read_text(encoding="utf-8"))
    prov = (doc.get("provenance") or {}).get("options") or {}
    # the recorded options decide the channels and offsets; candidates are scored from one start
    rec_opts = FitOptions.from_provenance(prov)
    opts = FitOptions(channels=rec_opts.channels, detrend=rec_opts.detrend, wide=rec_opts.wide)
    current = tuple((doc.get("model") or {}).get("extensions") or ())
    recs = list(records)
    lib = parse_auto("auto:" + ",".join(candidates)) if candidates else LIBRARY
    cands = [c for c in lib if _applicable(c, current, recs, opts.channels)]
    return score_candidates(recs, {k: v for k, v in doc.items() if k != "search"}, cands, opts)[:top]
