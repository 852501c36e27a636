"""Choosing a model structure: several fits scored side by side on the same held-out records.

:func:`compare_fits` validates each fit (:func:`~qcar_id.fit.validate.validate_records`,
the extended car simulated with its extensions) on the same records and
channels and puts, beside the held-out error, the information criteria of
each fit's *training* cost::

    AIC = n ln(2 f) + 2 k            BIC = n ln(2 f) + k ln(n)

with ``f`` the fit's cost (``0.5 mean(e^2)`` of the residuals scaled by the
channel RMS, ``solver.cost`` in the fit file), ``n`` its number of scaled
residuals (``solver.n_obs``: samples times channels) and ``k`` its number of
fitted model parameters (the seven linear ones and the extensions' that were
not fixed; the initial states and offsets, the same for every structure on the
same records, are left out, which shifts every criterion by the same amount).
This is the Gaussian likelihood with one unknown variance maximised out, so
only differences between fits on the same training records mean something
(``delta_aic``, ``delta_bic``: against the smallest).  Fits are ranked by their
held-out error (Eq. 5.2 %, the mean over records and channels).

:func:`compare_structures` fits a list of structures on the training records
and ranks them on held-out records.  A list of structures is written with
``,`` between structures and ``+`` between the extensions of one
(:func:`parse_model_list`): ``linear,friction=unsprung,friction=unsprung+friction=suspension``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._result import Result
from ..errors import ParameterError, UsageError

__all__ = ["SCHEMA", "ModelComparison", "compare_fits", "compare_structures", "comparison_report",
           "fit_criteria", "parse_model_list"]

SCHEMA = "qcar-id.compare-models/1"


def parse_model_list(spec) -> list[tuple[str, ...]]:
    """Structures from ``S1,S2,...`` with ``S = linear`` or ``EXT[+EXT...]``.

    Parameters
    ----------
    spec : str or sequence of str
        One string, or several (a repeated option): each is split at ``,``.

    Returns
    -------
    list of tuple of str
        The extensions of each structure, canonical (:func:`qcar_id.structure.parse_extensions`);
        ``()`` is the linear car.

    Raises
    ------
    UsageError
        An empty list, a bad extension, a structure given twice.

    Examples
    --------
    >>> parse_model_list("linear,friction=unsprung+friction=suspension")
    [(), ('friction=unsprung', 'friction=suspension')]
    """
    from ..structure import parse_extensions

    items = [spec] if isinstance(spec, str) else list(spec or [])
    out: list[tuple[str, ...]] = []
    for raw in (s for chunk in items for s in str(chunk).split(",")):
        item = raw.strip()
        if not item:
            continue
        exts = parse_extensions([e for e in item.split("+")])
        if exts in out:
            raise UsageError(f"--compare-models: structure {model_name(exts)!r} given twice")
        out.append(exts)
    if not out:
        raise UsageError("--compare-models: give structures, e.g. linear,friction=unsprung "
                         "(',' between structures, '+' between the extensions of one)")
    return out


def model_name(exts) -> str:
    """``linear`` or the extensions joined by ``+``."""
    return "+".join(exts) if exts else "linear"


def fit_criteria(doc: dict[str, Any], source: str = "fit") -> dict[str, Any]:
    """Training cost, sample count, parameter count and AIC/BIC of a fit document.

    Parameters
    ----------
    doc : dict
        A ``qcar-id.fit/1`` document (linear or extended).
    source : str
        For messages.

    Returns
    -------
    dict
        ``cost`` (``0.5 mean(e^2)``, dimensionless), ``n_obs``, ``k``, ``aic``, ``bic``,
        ``domain``; the criteria are ``None`` when the document lacks the cost or ``n_obs``.
    """
    solver = doc.get("solver") or {}
    se = doc.get("std_errors") or {}
    fixed = doc.get("fixed") or solver.get("fixed") or []
    k = (len(se) - len([n for n in fixed if n in se])) if se else None
    cost, n = solver.get("cost"), solver.get("n_obs")
    out = {"cost": cost, "n_obs": n, "k": k, "aic": None, "bic": None,
           "domain": doc.get("domain", "time")}
    if cost is not None and n and k is not None and cost > 0:
        ll = n * math.log(2.0 * cost)
        out["aic"] = ll + 2 * k
        out["bic"] = ll + k * math.log(n)
    return out


@dataclass(frozen=True)
class ModelComparison(Result):
    """Several fits scored on the same held-out records (:func:`compare_fits`).

    ``rows`` holds one dict per fit, best first: ``name``, ``source``, ``model``
    (extensions), ``success``, ``k``, ``n_obs``, ``cost``, ``aic``, ``bic``,
    ``delta_aic``, ``delta_bic``, ``heldout`` (channel to the mean Eq. 5.2 % over the
    records), ``heldout_db`` (channel to the mean Eq. 5.1 dB), ``heldout_mean`` (%),
    ``rank`` (1 = lowest held-out error) and ``training`` (channel to the mean training %).
    """

    rows: list[dict[str, Any]]
    channels: tuple[str, ...]
    records: list[str]
    """Labels of the held-out records."""
    validations: dict[str, Any] = field(default_factory=dict, repr=False)
    """Per fit name, its :class:`~qcar_id.fit.validate.ValidateResult` (``None`` for a failed fit)."""
    fits: dict[str, Any] = field(default_factory=dict, repr=False)
    """Per fit name, the fit result, when :func:`compare_structures` made it."""
    notes: tuple[str, ...] = ()

    @property
    def best(self) -> dict[str, Any]:
        """The row ranked first."""
        return self.rows[0]

    def to_dict(self) -> dict[str, Any]:
        """The ``qcar-id.compare-models/1`` document (each validation in full under ``validations``)."""
        return {"schema": SCHEMA, "channels": list(self.channels), "records": list(self.records),
                "rows": self.rows, "notes": list(self.notes),
                "validations": {k: (v.to_dict() if v is not None else None)
                                for k, v in self.validations.items()}}

    def to_json(self) -> str:
        from .._io import dumps

        return dumps(self.to_dict())

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> ModelComparison:
        """The inverse of :meth:`to_dict` (the fit objects are not in the document: ``fits``
        empty; each validation by :meth:`ValidateResult.from_dict`)."""
        from .validate import ValidateResult

        if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
            raise ParameterError(f"not a model comparison document (schema {SCHEMA})")
        try:
            return cls(rows=list(doc["rows"]), channels=tuple(doc["channels"]),
                       records=list(doc["records"]), notes=tuple(doc.get("notes") or ()),
                       validations={k: (ValidateResult.from_dict(v) if v is not None else None)
                                    for k, v in (doc.get("validations") or {}).items()})
        except (KeyError, TypeError, AttributeError) as exc:
            raise ParameterError(f"model comparison document: missing or malformed member {exc}") from None

    def to_pandas(self):
        """One row per fit and channel: rank, name, model, k, n_obs, AIC, BIC, held-out % and dB."""
        import pandas as pd

        out = []
        for r in self.rows:
            for c in self.channels:
                out.append({"rank": r["rank"], "name": r["name"], "model": model_name(r["model"]),
                            "k": r["k"], "n_obs": r["n_obs"], "aic": r["aic"], "bic": r["bic"],
                            "delta_aic": r["delta_aic"], "delta_bic": r["delta_bic"], "channel": c,
                            "training_percent": r["training"].get(c),
                            "heldout_percent": r["heldout"].get(c),
                            "heldout_db": r["heldout_db"].get(c)})
        return pd.DataFrame(out)

    def report(self) -> str:
        return comparison_report(self)

    def plot(self, ax=None, *, path=None, force: bool = True, window_s: float = 1.0):
        """One figure: measured against each fit's simulation on the first held-out record (a
        window of the channel the fits differ most on), the held-out error per channel and
        fit, and the error per octave band.

        Parameters
        ----------
        ax : sequence of 3 matplotlib Axes, optional
            The three panels, in that order; ``None``: a new figure.
        path : str or Path, optional
            Also save it there (PNG/PDF/SVG by suffix, atomically).
        force : bool
            Replace an existing file.
        window_s : float
            Length of the time window shown, s (in the middle of the record).

        Returns
        -------
        matplotlib.figure.Figure

        Raises
        ------
        UsageError
            ``ax`` is not three Axes.
        """
        from .._plot import figure_grid, finish_figure

        fig, axes, own = figure_grid(ax, 1, 3, what="the comparison plot draws 3 panels",
                                     figsize=(15, 4.2),
                                     gridspec_kw={"width_ratios": [1.4, 1, 1.2]})
        at, a0, a1 = axes[0]
        done = [r for r in self.rows if self.validations.get(r["name"]) is not None]
        if done and self.channels:
            spread = {c: np.ptp([r["heldout"][c] for r in done]) for c in self.channels}
            ch = max(spread, key=spread.get)
            sig = self.validations[done[0]["name"]].signals[0]
            y, fs = sig["measured"][ch], sig["fs"]
            k = min(y.size, int(window_s * fs))
            a = (y.size - k) // 2
            t = np.arange(a, a + k) / fs
            at.plot(t, y[a:a + k], color="0.75", lw=1.0, label="measured")
            for i, r in enumerate(done):  # the residual shows what a fit misses
                ym = self.validations[r["name"]].signals[0]["simulated"][ch]
                at.plot(t, (y - ym)[a:a + k], lw=0.9, color=f"C{i}",
                        label=f"residual, {r['name']} ({r['heldout'][ch]:.2f} %)")
            at.set_xlabel("time (s)")
            at.set_ylabel(f"{ch} ({ {'a_s': 'm/s^2', 'a_u': 'm/s^2', 'F_t': 'N'}.get(ch, 'm') })")
            at.set_title(f"held-out {ch} and each fit's residual: {self.records[0]}", fontsize=9)
            at.legend(fontsize=7)
        names = [r["name"] for r in self.rows]
        width = 0.8 / max(len(self.channels), 1)
        x = np.arange(len(names))
        for j, c in enumerate(self.channels):
            vals = [r["heldout"].get(c) if r["heldout"].get(c) is not None else np.nan for r in self.rows]
            a0.bar(x + (j - (len(self.channels) - 1) / 2) * width, vals, width, label=c)
        a0.set_xticks(x, [f"{r['rank']}. {r['name']}" for r in self.rows], rotation=15, ha="right",
                      fontsize=8)
        a0.set_ylabel("held-out error, Eq. 5.2 (%)")
        a0.set_title("held-out error (mean over records)", fontsize=9)
        a0.legend(fontsize=8)
        styles = ["-", "--", ":", "-."]
        for i, r in enumerate(self.rows):
            v = self.validations.get(r["name"])
            if v is None:
                continue
            rec = v.records[0]
            for j, c in enumerate(self.channels):
                b = rec["channels"].get(c, {}).get("bands") or []
                if not b:
                    continue
                fc = [math.sqrt(q["lo_hz"] * q["hi_hz"]) for q in b]
                a1.semilogx(fc, [q["db"] for q in b], styles[j % 4], marker="o", ms=3, color=f"C{i}",
                            label=f"{r['name']}: {c}")
        from matplotlib.ticker import NullFormatter

        xs = [x for ln in a1.get_lines() for x in ln.get_xdata()]
        if xs:  # the octave centres 2^k Hz
            ks = range(math.floor(math.log2(min(xs))), math.ceil(math.log2(max(xs))) + 1)
            a1.set_xticks([2.0**k for k in ks], [f"{2.0**k:g}" for k in ks], fontsize=8)
        a1.xaxis.set_minor_formatter(NullFormatter())
        a1.set_xlabel("octave band centre (Hz)")
        a1.set_ylabel("error per octave (dB)")
        a1.set_title(f"where the error is: {self.records[0] if self.records else ''}", fontsize=9)
        a1.legend(fontsize=7)
        a1.grid(True, which="both", alpha=0.3)
        return finish_figure(fig, path, own=own, force=force, dpi=100)


def _doc_of(fit) -> tuple[dict[str, Any], str]:
    """A fit's document and a name for it."""
    import json

    if hasattr(fit, "to_dict") and not isinstance(fit, dict):
        doc = fit.to_dict()
        return doc, model_name((doc.get("model") or {}).get("extensions") or ())
    if isinstance(fit, dict):
        return fit, model_name((fit.get("model") or {}).get("extensions") or ())
    path = Path(str(fit))
    if not path.is_file():
        raise ParameterError(f"{fit}: not a fit file (no such file); compare needs fit results "
                             "(qcar-id fit --out)")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ParameterError(f"{fit}: cannot read a fit result: {exc}") from None
    if not isinstance(doc, dict):
        raise ParameterError(f"{fit}: not a fit result (a JSON object)")
    return doc, path.stem


def _mean(xs):
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.mean(xs)) if xs else None


def compare_fits(fits, records, *, channels=None, names=None, offsets=None) -> ModelComparison:
    """Score several fits on the same held-out records, with AIC/BIC of their training.

    Parameters
    ----------
    fits : sequence
        Fit results (files written by ``qcar-id fit --out``, documents, or result objects),
        linear or with extensions.
    records : Record or list of Record
        The held-out records (each needs ``w`` and the channels).
    channels : sequence of str, optional
        Channels scored for every fit (default: the first fit's that the records hold).
    names : sequence of str, optional
        A name per fit (default: the file stem, or the structure for a document).
    offsets : bool, optional
        Estimate offsets on validation (default: as each fit did).

    Returns
    -------
    ModelComparison

    Raises
    ------
    UsageError
        No fits, names that repeat or do not match the fits.
    ParameterError
        A file that is not a fit result (or a fit that did not converge).
    RecordError
        A record that cannot be scored.
    """
    from ..records import Record
    from .validate import validate_records

    fits = list(fits)
    if not fits:
        raise UsageError("compare needs at least one fit")
    recs = [records] if isinstance(records, Record) else list(records)
    docs = [_doc_of(f) for f in fits]
    labels = list(names) if names is not None else [d[1] for d in docs]
    if len(labels) != len(docs):
        raise UsageError(f"compare: {len(labels)} names for {len(docs)} fits")
    seen: dict[str, int] = {}
    for i, lb in enumerate(labels):  # a name per fit, unique
        if lb in seen:
            seen[lb] += 1
            labels[i] = f"{lb}#{seen[lb]}"
        else:
            seen[lb] = 1
    chans = tuple(channels) if channels is not None else None
    rows, vals, notes = [], {}, []
    for (doc, _), name, fit in zip(docs, labels, fits, strict=True):
        crit = fit_criteria(doc, name)
        exts = tuple((doc.get("model") or {}).get("extensions") or ())
        success = (doc.get("solver") or {}).get("success") is not False
        row = {"name": name, "source": str(fit) if isinstance(fit, (str, Path)) else None,
               "model": list(exts), "success": success, **crit,
               "training": {}, "heldout": {}, "heldout_db": {}, "heldout_mean": None}
        for q in (doc.get("quality") or {}).get("channels") or []:
            row["training"].setdefault(q["channel"], []).append(q.get("percent"))
        row["training"] = {c: _mean(v) for c, v in row["training"].items()}
        if not success:
            notes.append(f"{name}: the fit did not converge; not validated")
            vals[name] = None
            rows.append(row)
            continue
        v = validate_records(doc, recs, channels=chans, offsets=offsets)
        chans = chans or tuple(v.settings["channels"])
        vals[name] = v
        for c in chans:
            row["heldout"][c] = _mean([r["channels"][c]["percent"] for r in v.records])
            row["heldout_db"][c] = _mean([r["channels"][c]["db"] for r in v.records])
        row["heldout_mean"] = _mean(list(row["heldout"].values()))
        rows.append(row)
    for key in ("aic", "bic"):
        have = [r[key] for r in rows if r[key] is not None]
        same = len({(r["n_obs"], r["domain"]) for r in rows if r[key] is not None}) <= 1
        low = min(have) if have and same else None
        for r in rows:
            r[f"delta_{key}"] = (r[key] - low) if (low is not None and r[key] is not None) else None
    if len({(r["n_obs"], r["domain"]) for r in rows if r["aic"] is not None}) > 1:
        notes.append("the fits were trained on different data (samples or domain): their AIC and "
                     "BIC are not comparable, no differences given")
    missing = [r["name"] for r in rows if r["aic"] is None and r["success"]]
    if missing:
        notes.append(f"no training cost or sample count in {', '.join(missing)}: AIC/BIC not given")
    rows.sort(key=lambda r: (r["heldout_mean"] is None, r["heldout_mean"] or 0.0))
    for i, r in enumerate(rows):
        r["rank"] = i + 1
    return ModelComparison(rows=rows, channels=tuple(chans or ()), records=[r.label for r in recs],
                           validations=vals, notes=tuple(notes))


def compare_structures(records, models, options=None, validate=(), *, substeps: int | None = None,
                       ext_bounds=(), ext_fixed=()):
    """Fit each structure on the training records and rank them on held-out ones.

    The linear problem is solved once: it is the linear structure's fit (single start) and
    the start of every extended fit whose ``options.initial`` has no model.

    Parameters
    ----------
    records : Record or list of Record
        Training records.
    models : str or sequence
        Structures (:func:`parse_model_list`), or a list of extension tuples.
    options : FitOptions, optional
        Options of every fit (time domain for a structure with extensions).
    validate : Record or list of Record
        Held-out records; empty: score on the training records themselves (with a note).
    substeps : int, optional
        RK4 steps per sample of the extended fits (default :data:`qcar_id.extended.SUBSTEPS`).
    ext_bounds, ext_fixed : sequence
        Bounds ``(name, spec)`` and fixed names of extension parameters, as for
        :func:`~qcar_id.fit.nonlinear.fit_extended`; each applies to the structures that have
        the parameter.

    Raises
    ------
    UsageError
        A bad structure list, or a bound or fix on a parameter no structure has.

    Returns
    -------
    ModelComparison
        With ``fits`` holding each fit result; a fit that did not converge is ranked last.
    """
    from ..extended import SUBSTEPS
    from ..records import Record
    from .core import fit_records
    from .nonlinear import fit_extended
    from .options import FitOptions

    options = options if options is not None else FitOptions()
    models = [models] if isinstance(models, str) else list(models)
    structures = (parse_model_list(models) if all(isinstance(m, str) for m in models)
                  else [tuple(m) for m in models])
    recs = [records] if isinstance(records, Record) else list(records)
    held = [validate] if isinstance(validate, Record) else list(validate or ())
    notes = []
    if not held:
        held = recs
        notes.append("no held-out records: scored on the training records (a structure with more "
                     "parameters always looks better there; use --validate)")
    from ..structure import ModelStructure

    have = {n for exts in structures for n in ModelStructure(exts, {}).param_names() if n != "v_eps"}
    for n in [b[0] for b in ext_bounds] + list(ext_fixed):
        if n not in have:
            raise UsageError(f"--bound/--fix {n}: no structure compared has the parameter {n!r}; "
                             f"extension parameters: {' '.join(sorted(have)) or '(none)'}")
    from ..structure import load_model

    # the linear problem an extended fit starts from (a start without a model) is the same for
    # every structure: solved once, and it is the linear structure's fit when single-start
    _, s_init = load_model(options.initial)
    lin_opts = dataclasses.replace(options, starts=1)
    lin_first = None
    results, names = [], []
    for exts in structures:
        name = model_name(exts)
        if exts:
            mine = set(ModelStructure(exts, {}).param_names())
            if s_init.is_linear and lin_first is None:
                lin_first = fit_records(recs, lin_opts)
            res = fit_extended(recs, ",".join(exts), options, substeps=substeps or SUBSTEPS,
                               ext_bounds=[b for b in ext_bounds if b[0] in mine],
                               ext_fixed=[n for n in ext_fixed if n in mine],
                               linear=lin_first if s_init.is_linear else None)
        elif options.starts == 1:
            lin_first = fit_records(recs, lin_opts) if lin_first is None else lin_first
            res = lin_first
        else:
            res = fit_records(recs, options)
        results.append(res)
        names.append(name)
    cmp = compare_fits(results, held, names=names)
    return ModelComparison(rows=cmp.rows, channels=cmp.channels, records=cmp.records,
                           validations=cmp.validations, fits=dict(zip(names, results, strict=True)),
                           notes=tuple(notes) + cmp.notes)


def comparison_report(c: ModelComparison) -> str:
    """Plain-text table of a comparison, best first (pure: no I/O)."""
    def f(v, fmt):
        return format(v, fmt) if v is not None else "-"

    head = "".join(f"{'held ' + ch + ' %':>12}" for ch in c.channels)
    train = "".join(f"{'train ' + ch + ' %':>13}" for ch in c.channels)
    lines = [f"qcar-id compare: {len(c.rows)} fits on {len(c.records)} held-out record(s) "
             f"({', '.join(c.records)}), channels {','.join(c.channels)}", "",
             f"{'rank':<5}{'name':<40}{'k':>3}{'n_obs':>9}{'dAIC':>11}{'dBIC':>11}{head}{train}"]
    for r in c.rows:
        held = "".join(f"{f(r['heldout'].get(ch), '.4f'):>12}" for ch in c.channels)
        tr = "".join(f"{f(r['training'].get(ch), '.4f'):>13}" for ch in c.channels)
        name = r["name"] if len(r["name"]) < 39 else r["name"][:36] + "..."
        lines.append(f"{r['rank']:<5}{name:<40}{f(r['k'], 'd'):>3}{f(r['n_obs'], 'd'):>9}"
                     f"{f(r['delta_aic'], '.1f'):>11}{f(r['delta_bic'], '.1f'):>11}{held}{tr}"
                     + ("" if r["success"] else "  (fit failed)"))
    best = c.rows[0] if c.rows else None
    if best is not None and best["heldout_mean"] is not None:
        lines += ["", f"best on the held-out records: {best['name']} ({best['heldout_mean']:.4f} % mean)"]
        aic = [r for r in c.rows if r["delta_aic"] == 0]
        if aic and aic[0]["name"] != best["name"]:
            lines.append(f"lowest AIC on the training records: {aic[0]['name']}")
    lines += [f"note: {n}" for n in c.notes]
    return "\n".join(lines)
