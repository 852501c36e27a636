"""The front door of fitting: :func:`fit` (what calling ``qcar_id.fit`` does), :func:`load_fit`.

:func:`fit` is one entry for every structure, the linear car and the extended one, with
bounds as ``{name: (lo, hi)}`` in SI units or lmfit-like objects; :func:`load_fit` turns any
fit file back into its result object.  ``qcar-id fit`` calls :func:`split_parameters` and
:func:`fit_structure`, so the CLI and the library give one document.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["fit", "fit_modes", "fit_structure", "load_fit", "records_of", "split_parameters"]


def records_of(records) -> list:
    """Records from a Record, a path, or a sequence of either (HDF5 paths are read)."""
    from ..records import Record, read_record

    items = [records] if isinstance(records, (Record, str, Path)) else list(records)
    return [r if isinstance(r, Record) else read_record(r) for r in items]


def _bound_pairs(bounds) -> tuple[list[tuple[str, tuple[float, float]]], list[str]]:
    """``(name, (lo, hi))`` pairs and the names held, from a dict or lmfit-like parameters.

    A value is a ``(lo, hi)`` pair, or an object with ``.min`` and ``.max`` (an
    :class:`lmfit.Parameter`); one with ``.vary`` false is held.
    """
    from ..errors import UsageError

    if bounds is None:
        return [], []
    if not isinstance(bounds, Mapping):
        raise UsageError(f"bounds must be a mapping of parameter name to (lo, hi) in SI units "
                         f"or to objects with .min and .max, got {type(bounds).__name__}")
    pairs, held = [], []
    for name, b in bounds.items():
        if getattr(b, "vary", True) is False:
            held.append(str(name))
            continue
        lo, hi = (b.min, b.max) if hasattr(b, "min") and hasattr(b, "max") else (None, None)
        if lo is None:
            if isinstance(b, (str, bytes)):  # the CLI's grammar stays in the CLI
                raise UsageError(f"bounds[{name!r}] = {b!r}: give (lo, hi) in SI units (texts "
                                 "such as 'LO:HI' or '20%' are qcar-id fit --bound's)")
            try:
                lo, hi = b
            except (TypeError, ValueError):
                raise UsageError(f"bounds[{name!r}]: give (lo, hi) in SI units, got {b!r}") from None
        pairs.append((str(name), (float(lo), float(hi))))
    return pairs, held


def split_parameters(model: str | None, bounds: Iterable[tuple[str, Any]] = (),
                     fixed: Iterable[str] = ()):
    """Bounds and held names split between the seven linear parameters and the extensions.

    Parameters
    ----------
    model : str or None
        ``EXT[,EXT...]`` (:func:`qcar_id.structure.parse_extensions`); ``None``, ``""`` or
        ``"linear"``: the linear car.
    bounds : iterable of (str, spec)
        ``spec`` a ``(lo, hi)`` pair (SI) or a bound text of ``qcar-id fit --bound``.
    fixed : iterable of str
        Parameters held at their start value.

    Returns
    -------
    linear_bounds, extension_bounds : tuple of (str, spec)
    linear_fixed, extension_fixed : tuple of str

    Raises
    ------
    UsageError
        A bad extension list, a name the model does not have (naming its parameters).
    """
    from ..errors import UsageError
    from ..params import PARAM_NAMES
    from ..structure import ModelStructure, parse_extensions

    linear = model is None or model.strip() in ("", "linear")
    known = PARAM_NAMES + (() if linear else ModelStructure(parse_extensions(model), {}).param_names())
    bounds, fixed = list(bounds), list(fixed)
    for name, _ in bounds:
        if name not in known:
            raise UsageError(f"--bound {name}=...: the model has no parameter {name!r}; its "
                             f"parameters: {' '.join(known)}")
    for n in fixed:
        if n not in known:
            raise UsageError(f"--fix {n}: the model has no parameter {n!r}; its parameters: "
                             f"{' '.join(known)}")
    return (tuple(b for b in bounds if b[0] in PARAM_NAMES),
            tuple(b for b in bounds if b[0] not in PARAM_NAMES),
            tuple(n for n in fixed if n in PARAM_NAMES), tuple(n for n in fixed if n not in PARAM_NAMES))


def fit_structure(records, options, *, model: str | None = None, ext_bounds=(), ext_fixed=(),
                  free=()):
    """One fit of any structure with :class:`~qcar_id.fit.FitOptions` (what the CLI calls).

    ``model`` ``None`` (or ``"linear"``): :func:`qcar_id.fit.fit_records`; else
    :func:`qcar_id.fit.nonlinear.fit_extended` with the extension parameters' bounds,
    held names and ``free`` (``v_eps``).

    Returns
    -------
    FitResult
        Its ``structure`` the extensions with their fitted values (none: the linear car).
    """
    from ..errors import UsageError

    recs = records_of(records)
    if model is None or model.strip() in ("", "linear"):
        if ext_bounds or ext_fixed:
            name = (list(ext_bounds)[0][0] if ext_bounds else list(ext_fixed)[0])
            raise UsageError(f"{name}: an extension parameter; the linear car has none")
        if free:
            raise UsageError(f"--free {free[0]}: only with --model (the linear fit holds nothing by default)")
        from .core import fit_records

        return fit_records(recs, options)
    from .nonlinear import fit_extended

    return fit_extended(recs, model, options, ext_fixed=tuple(ext_fixed), ext_free=tuple(free),
                        ext_bounds=list(ext_bounds))


def fit_modes(records, options, *, group: str | None = None, model: str | None = None,
              bounds: Iterable[tuple[str, Any]] = (), fixed: Iterable[str] = (),
              free: Iterable[str] = (), compare: Iterable[str] = (), heldout=(),
              workers: int = 1, scheduler: str | None = None, progress=None):
    """What ``qcar-id fit`` computes, in each of its modes.

    * one structure (``model`` ``None``, ``"linear"`` or ``EXT[,EXT...]``): bounds and held
      names split between the car and its extensions (:func:`split_parameters`), then
      :func:`fit_structure`;
    * ``compare``: several structures fitted and ranked on ``heldout``
      (:func:`qcar_id.fit.compare.compare_structures`; single start each);
    * ``model`` ``"auto"`` or ``"auto:EXT1,EXT2,..."``: the structure search
      (:func:`qcar_id.fit.search.search_structure`).

    A bad ``model`` or ``compare`` list fails before any record is read.

    Parameters
    ----------
    records, heldout : path, Record, or sequence of them
        Training and held-out records (paths are read: ``group`` of each file; without a
        group, a held-out file of a comparison gives all its records).
    options : FitOptions
        The fit's options; their bounds and held names are the linear car's (the others
        are ``bounds``/``fixed`` here).
    group : str, optional
        Record group inside each file given as a path.
    model : str, optional
        The structure, or ``auto[:...]``.
    bounds : iterable of (str, spec)
        Bounds of extension parameters (and, for one structure, of any parameter):
        ``(lo, hi)`` in SI units or a ``qcar-id fit --bound`` text.
    fixed : iterable of str
        Parameters held at their start value.
    free : iterable of str
        With an extended ``model``: parameters held by default that are fitted (``v_eps``).
    compare : iterable of str
        Structures to compare (``linear,friction=unsprung+friction=suspension``; repeatable).
    workers, scheduler, progress
        The search's (:func:`~qcar_id.fit.search.search_structure`).

    Returns
    -------
    FitResult, ExtendedFitResult, ModelComparison or SearchResult

    Raises
    ------
    UsageError
        ``model`` with ``compare``; a search without held-out records; a bad list or name.
    """
    import dataclasses

    from ..errors import UsageError
    from ..records import Record, read_record, read_records

    def read(items, every: bool = False):
        """Records of paths (``group``; ``every``: all records of a file when no group)."""
        items = [items] if isinstance(items, (Record, str, Path)) else list(items or ())
        out = []
        for r in items:
            if isinstance(r, Record):
                out.append(r)
            else:
                out += read_records(r) if every and group is None else [read_record(r, group)]
        return out

    compare, bounds, fixed = list(compare or ()), list(bounds), list(fixed)
    auto = model is not None and model.strip().split(":", 1)[0] == "auto"
    if compare:
        from ..params import PARAM_NAMES
        from .compare import compare_structures, parse_model_list

        if model is not None:
            raise UsageError("--model and --compare-models: give one (the structures to compare "
                             "go in --compare-models)")
        structures = parse_model_list(compare)  # a bad list fails before the records are read
        opts = dataclasses.replace(
            options, starts=1,
            bounds=tuple(options.bounds) + tuple(b for b in bounds if b[0] in PARAM_NAMES),
            fixed=tuple(options.fixed) + tuple(n for n in fixed if n in PARAM_NAMES))
        return compare_structures(read(records), structures, opts, read(heldout, every=True),
                                  ext_bounds=[b for b in bounds if b[0] not in PARAM_NAMES],
                                  ext_fixed=[n for n in fixed if n not in PARAM_NAMES])
    if auto:
        from .search import parse_auto, search_structure

        cands = parse_auto(model)  # an unknown extension fails before the records are read
        if not heldout:
            raise UsageError("--model auto needs held-out records: give --validate HELDOUT.h5 "
                             "(the search ranks the structures on runs the fits did not see)")
        return search_structure(read(records), read(heldout), options, candidates=cands,
                                workers=workers, scheduler=scheduler, progress=progress)
    lin_b, ext_b, lin_f, ext_f = split_parameters(model, bounds, fixed)
    opts = dataclasses.replace(options, bounds=tuple(options.bounds) + tuple(lin_b),
                               fixed=tuple(options.fixed) + tuple(lin_f))
    return fit_structure(read(records), opts, model=model, ext_bounds=ext_b, ext_fixed=ext_f,
                         free=tuple(free))


def fit(records, *, model: str | None = None, initial="thesis-initial", bounds=None,
        fixed: Iterable[str] = (), domain: str = "time", free: Iterable[str] = (), **options):
    """Fit the quarter car to records: the linear seven parameters or a structure with extensions.

    Parameters
    ----------
    records : Record, path, or sequence of them
        Each needs ``w`` (m) and the fitted channels (default ``a_s``, ``a_u``, m/s^2); a
        path is read with :func:`qcar_id.read_record`.  Several are fitted jointly.
    model : str, optional
        ``EXT[,EXT...]`` (docs/extensions.md), e.g. ``"friction=unsprung"``; ``None``: the
        linear car.
    initial : str, Path or QuarterCarParams
        Start: a preset, a parameter file (with ``"model"`` for an extended start) or values.
    bounds : mapping, optional
        ``{name: (lo, hi)}`` in SI units, or ``{name: p}`` with ``p.min`` and ``p.max`` (an
        ``lmfit.Parameters``; ``p.vary`` false holds the parameter).  Unnamed parameters keep
        the default bounds (+-20 %, m_s +-2 %; ``wide=True``: x1000).
    fixed : iterable of str
        Parameters held at their start value.
    domain : str
        ``"time"`` or ``"frequency"`` (the linear car only).
    free : iterable of str
        With ``model``: parameters held by default that are fitted (``v_eps``).
    **options
        The other fields of :class:`qcar_id.fit.FitOptions` (``channels``, ``wide``,
        ``detrend``, ``starts``, ``band``, ...).

    Returns
    -------
    FitResult
        One class for every structure (``result.structure``, ``result.is_extended``), with
        ``params``, ``report()``, ``to_dict()``, ``to_json()``, ``save()``, ``to_pandas()``
        and ``plot(ax=None)`` (the records fitted are kept on it for the plot).

    Raises
    ------
    UsageError
        An unknown option or parameter name, a bad bound.
    RecordError
        A record that cannot be fitted.
    """
    from dataclasses import fields

    from ..errors import UsageError
    from .options import FitOptions

    known = {f.name for f in fields(FitOptions)} - {"domain", "initial", "bounds", "fixed"}
    unknown = sorted(set(options) - known)
    if unknown:
        import difflib

        close = difflib.get_close_matches(unknown[0], sorted(known), n=1)
        raise UsageError(f"fit(): unknown option {unknown[0]!r}"
                         + (f" (did you mean {close[0]!r}?)" if close else "")
                         + f"; options: {', '.join(sorted(known))}")
    pairs, held = _bound_pairs(bounds)
    lin_b, ext_b, lin_f, ext_f = split_parameters(model, pairs, [*fixed, *held])
    if "channels" in options and isinstance(options["channels"], str):
        options["channels"] = tuple(c.strip() for c in options["channels"].split(","))
    opts = FitOptions(domain=domain, initial=initial, bounds=lin_b, fixed=lin_f, **options)
    return fit_structure(records, opts, model=model, ext_bounds=ext_b, ext_fixed=ext_f,
                         free=tuple(free))


def load_fit(path: str | Path | Mapping[str, Any]):
    """The result a fit file holds (``qcar-id fit --out``, :meth:`FitResult.save`).

    Parameters
    ----------
    path : str, Path or mapping
        A ``qcar-id.fit/1`` file (linear, extended, time or frequency domain, Welch), or
        its document.

    Returns
    -------
    FitResult
        An extended structure's when the file has ``"model"`` (``result.structure``).
        Neither the model outputs nor the records are in a file: its ``plot`` says so;
        ``qcar_id.validate(result, records).plot()`` simulates the model on records.

    Raises
    ------
    ParameterError
        An unreadable file, not JSON, not a fit document (a plain parameter file: read it
        with :func:`qcar_id.params.load_params`).
    """
    import json

    from ..errors import ParameterError

    if isinstance(path, Mapping):
        doc, where = dict(path), "mapping"
    else:
        where = str(path)
        try:
            doc = json.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ParameterError(f"{where}: no such fit file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ParameterError(f"{where}: cannot read: {exc}") from None
        except json.JSONDecodeError as exc:
            raise ParameterError(f"{where}: not valid JSON (line {exc.lineno}, column "
                                 f"{exc.colno}: {exc.msg})") from None
    if not isinstance(doc, dict) or doc.get("schema") != "qcar-id.fit/1":
        raise ParameterError(f"{where}: not a fit result (no \"schema\": \"qcar-id.fit/1\"); a "
                             "plain parameter file is read by qcar_id.params.load_params")
    try:
        from .result import FitResult

        return FitResult.from_dict(doc)
    except ParameterError as exc:
        raise ParameterError(f"{where}: {exc}") from None
