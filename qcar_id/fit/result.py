"""The result of a fit of every structure: :class:`FitResult`, its JSON and table forms,
:func:`fit_report`.

One class holds the linear car's fit (:func:`~qcar_id.fit.fit_records`) and the fit of an
extended structure (:func:`~qcar_id.fit.nonlinear.fit_extended`): the structure is data on it
(:attr:`FitResult.structure`, no extensions for the linear car), and its document is the one
each fit has always written (``"model"`` and ``"linear_fit"`` for an extended structure).
"""

from __future__ import annotations

import datetime as _dt
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._result import Result, array_from
from ..params import PARAM_NAMES, PARAM_UNITS, QuarterCarParams
from ..structure import ModelStructure

__all__ = ["FitResult", "LinearFitSummary", "fit_report", "residual_whiteness"]

_NP = 7
_Z95 = 1.959963984540054
_Z99 = 2.5758293035489004
_WHITE_LAGS = 25


#: The verdict of a fit document written before fits had one.
NOT_JUDGED = {"verdict": "not judged", "reasons": ["written before the verdict"], "causes": []}


def _linear() -> ModelStructure:
    return ModelStructure((), {})


def interval95(values: dict[str, float], std_errors: dict[str, float | None]):
    """``v +- 1.96 se`` of every parameter with a finite standard error (SI), else ``None``."""
    out: dict[str, tuple[float, float] | None] = {}
    for n, v in values.items():
        se = std_errors.get(n)
        out[n] = (None if se is None or not np.isfinite(se) else
                  (float(v - _Z95 * se), float(v + _Z95 * se)))
    return out


@dataclass(frozen=True)
class FitResult(Result):
    """Outcome of a fit of any structure (:func:`qcar_id.fit`, :func:`~qcar_id.fit.fit_records`,
    :func:`~qcar_id.fit.nonlinear.fit_extended`).

    Parameter-indexed members are dicts keyed by :data:`~qcar_id.params.PARAM_NAMES` and, for
    an extended structure, its parameters (:meth:`~qcar_id.structure.ModelStructure.param_names`);
    values in SI units.  An extended fit computes what its document holds: the members it does
    not (``bounds``, ``ratio_std_errors``, ``correlation``, ``offsets``, ``channel_sigma2``,
    ``rank``) are empty, ``condition_number`` is NaN and ``scale_identified`` ``None``.
    """

    params: QuarterCarParams
    """Fitted parameters (best start)."""
    initial: QuarterCarParams
    """Start of the fit."""
    bounds: dict[str, tuple[float, float]]
    """Absolute bounds used, SI."""
    fixed: tuple[str, ...]
    """Parameters held at their initial value."""
    at_bound: dict[str, str | None]
    """``"lower"``/``"upper"`` when a parameter ends on a bound, else ``None``."""
    std_errors: dict[str, float | None]
    """Gauss-Newton standard errors, SI (``None``: fixed): the square roots of the diagonal of
    ``(J'J)^-1 (J' D J) (J'J)^-1`` with ``D`` each record's and channel's residual variance
    (:attr:`channel_sigma2`); ``sigma^2 (J'J)^-1`` when the channels' variances agree."""
    ci95: dict[str, tuple[float, float] | None]
    """95 % intervals ``p +- 1.96 se``, SI."""
    ratios: dict[str, float]
    """Scale-free ratios ``p / m_s``."""
    ratio_std_errors: dict[str, float | None]
    """Standard errors of the ratios (determined even when the scale is not)."""
    correlation: np.ndarray
    """7 x 7 correlation matrix of the parameter estimates (NaN rows for fixed ones); an
    extended fit's: 0 x 0 (not computed)."""
    condition_number: float
    """Condition number of ``J'J`` over the free parameters (log scaling); ``inf`` when
    ``J'J`` is singular (see :attr:`undetermined`); NaN for an extended fit (not computed)."""
    scale_identified: bool | None
    """False when the data leave the common scale of all seven parameters free (``None``: an
    extended fit, which does not test it)."""
    sigma2: float
    """Residual variance of the scaled residuals pooled over all channels, ``cost / (n_obs - n_free)``
    (the covariance uses :attr:`channel_sigma2`)."""
    quality: list[dict[str, Any]]
    """Per record and channel: ``db`` (Eq. 5.1), ``percent`` (Eq. 5.2), ``fit_percent``; in the
    frequency domain also ``band_percent``, the Eq. 5.2 figure of the cost's own residual (the
    DFT bins in ``band_hz``, by Parseval)."""
    whiteness: list[dict[str, Any]]
    """Per record and channel: residual autocorrelation at lags 1..25 against the 99 % band."""
    offsets: list[dict[str, float]]
    """Per record, with ``detrend``: estimated offsets of the motion channels removed
    (accelerometers m/s^2, positions m)."""
    solver: dict[str, Any]
    """``success``, ``status``, ``iterations``, timings, multi-start summary."""
    provenance: dict[str, Any]
    """Input files with SHA-256, versions, options, date."""
    warnings: tuple[str, ...] = ()
    """Things the user must know (scale not identified, parameters on bounds, ...)."""
    notes: tuple[str, ...] = ()
    """Informational remarks (derived w_dot, AC coupling, ...)."""
    domain: str = "time"
    """``"time"`` or ``"frequency"``: where the cost was formed."""
    channel_sigma2: list[dict[str, Any]] = field(default_factory=list)
    """Per record and channel: ``sigma2``, the variance of the scaled residuals (dimensionless;
    the noise RMS as a fraction of the channel's RMS, squared), and ``n_obs``."""
    outputs: list[dict[str, np.ndarray]] = field(default_factory=list, repr=False)
    """Model outputs per record (time signals, SI) at the fitted parameters, for plots."""
    checks: tuple[dict[str, Any], ...] = ()
    """Data-check findings on the records before the fit (:mod:`qcar_id.checks`), as dicts:
    ``check``, ``record``, ``channel``, ``value``, ``unit``, ``message``."""
    verdict: dict[str, Any] = field(default_factory=lambda: {"verdict": "good", "reasons": [],
                                                             "causes": []})
    """``verdict`` (``good``, ``doubtful``, ``poor``), ``reasons`` and likely ``causes``
    (:func:`qcar_id.fit.verdict.judge`)."""
    rank: int | None = None
    """Numerical rank of ``J'J`` over the parameters not fixed (:func:`conditioning`)."""
    undetermined: tuple[str, ...] = ()
    """The parameter combinations the data do not determine (the null directions of ``J'J``),
    in words: ``"the common scale of all seven"`` or ``"a combination of k_s, b_s"``."""
    structure: ModelStructure = field(default_factory=_linear)
    """The fitted structure: its extensions with their fitted values, SI (no extensions: the
    linear car)."""
    initial_model: ModelStructure = field(default_factory=_linear)
    """The extensions' start values, SI (the linear car: none)."""
    linear: Any = None
    """An extended fit's linear fit run first (a :class:`FitResult`; read from a document, a
    :class:`LinearFitSummary`), when the start had no model; else ``None``."""
    records: Any = field(default=None, repr=False, compare=False)
    """The records fitted (a list of :class:`~qcar_id.records.Record`), kept by the fit for
    :meth:`plot`; not in the document (``None`` when read from one)."""

    @property
    def is_extended(self) -> bool:
        """True for a structure with extensions (its document has ``"model"``)."""
        return not self.structure.is_linear

    @property
    def values(self) -> dict[str, float]:
        """Every fitted parameter by name, the seven linear ones then the extensions', SI."""
        return {**self.params.to_dict(), **self.structure.values}

    @property
    def units(self) -> dict[str, str]:
        """The SI unit of every parameter of :attr:`values`."""
        return {**PARAM_UNITS, **self.structure.units()}

    @property
    def success(self) -> bool:
        """True when IPOPT reported success for the best start."""
        return bool(self.solver.get("success"))

    @property
    def status(self) -> str:
        """IPOPT's return status of the best start."""
        return str(self.solver.get("status"))

    @property
    def options(self):
        """The :class:`~qcar_id.fit.FitOptions` the fit recorded (``provenance.options``).

        Read back with :meth:`~qcar_id.fit.FitOptions.from_provenance` (defaults for what a
        document before a field existed does not hold; ``extra`` is not recorded).
        """
        from .options import FitOptions

        return FitOptions.from_provenance((self.provenance or {}).get("options") or {})

    def report(self) -> str:
        """Plain-text summary: :func:`fit_report` of this result (the structure named in its
        first line for an extended fit)."""
        return fit_report(self)

    def plot(self, ax=None, *, records=None, path=None,
             window_s: tuple[float, float] | None = None, force: bool = True):
        """Measured against fitted and the residual: :func:`qcar_id.fit.plot_fit` of this result.

        Parameters
        ----------
        ax : array of matplotlib Axes, optional
            One row of two Axes per fitted channel; ``None``: a new figure.
        records : Record or list of Record, optional
            The records fitted; default: those the fit kept (:attr:`records`).
        path : str or Path, optional
            Also write the figure there, atomically (nothing written without it).
        window_s : (float, float), optional
            Time window shown, s (default: 2 s in the middle of the first record).
        force : bool
            Replace an existing ``path``.

        Returns
        -------
        matplotlib.figure.Figure

        Raises
        ------
        UsageError
            No records (neither kept nor given); a result read from a document, which
            holds no model outputs: ``qcar_id.validate(result, records).plot()`` simulates
            the model on the records again.
        """
        from ..errors import UsageError
        from .plot import plot_fit

        recs = self.records if records is None else records
        if recs is None and self.outputs:
            raise UsageError("plot: this fit result keeps no records: pass the records fitted, "
                             "result.plot(records=...)")
        return plot_fit(self, recs, path, ax=ax, window_s=window_s, force=force)

    def to_dict(self) -> dict[str, Any]:
        """The result document (a valid parameter file).

        Returns
        -------
        dict
            ``schema`` ``"qcar-id.fit/1"``, ``parameters`` (SI), ``units``,
            uncertainties, ``quality`` (``verdict``, ``reasons``, ``causes`` and
            ``channels``: per record and channel dB, %, fit %), ``checks`` (data-check
            findings), ``solver`` and ``provenance``.  An extended structure's document
            (as :func:`~qcar_id.fit.nonlinear.fit_extended` has always written it) has
            ``model`` (:func:`qcar_id.structure.load_model` reads it), the extensions' start
            values in ``initial``, ``linear_fit`` when a linear fit ran first, and none of the
            members the extended fit does not compute (``bounds``, ``ci95``, ...).
        """
        if self.is_extended:
            return self._extended_dict()
        return {
            "schema": "qcar-id.fit/1",
            "parameters": self.params.to_dict(),
            "units": PARAM_UNITS,
            "initial": self.initial.to_dict(),
            "bounds": {k: list(v) for k, v in self.bounds.items()},
            "fixed": list(self.fixed),
            "at_bound": {k: v for k, v in self.at_bound.items() if v},
            "std_errors": self.std_errors,
            "ci95": {k: (list(v) if v else None) for k, v in self.ci95.items()},
            "ratios": self.ratios,
            "ratio_std_errors": self.ratio_std_errors,
            "correlation": self.correlation.tolist(),
            "condition_number": self.condition_number,
            "rank": self.rank,
            "undetermined": list(self.undetermined),
            "scale_identified": self.scale_identified,
            "sigma2": self.sigma2,
            "channel_sigma2": self.channel_sigma2,
            "quality": {**self.verdict, "channels": self.quality},
            "checks": list(self.checks),
            "whiteness": self.whiteness,
            "offsets": self.offsets,
            "solver": self.solver,
            "warnings": list(self.warnings),
            "notes": list(self.notes),
            "domain": self.domain,
            "provenance": self.provenance,
        }

    def _extended_dict(self) -> dict[str, Any]:
        doc = {
            "schema": "qcar-id.fit/1",
            "parameters": self.params.to_dict(),
            "units": PARAM_UNITS,
            "model": self.structure.to_dict(),
            "initial": {**self.initial.to_dict(), **self.initial_model.values},
            "std_errors": self.std_errors,
            "ratios": self.ratios,
            "at_bound": self.at_bound,
            "quality": {**self.verdict, "channels": self.quality},
            "checks": list(self.checks),
            "whiteness": self.whiteness,
            "solver": self.solver,
            "warnings": list(self.warnings),
            "notes": list(self.notes),
            "domain": "time",
            "provenance": self.provenance,
        }
        if self.linear is not None:
            doc["linear_fit"] = {"parameters": self.linear.params.to_dict(),
                                 "quality": self.linear.quality, "solver": self.linear.solver}
        return doc

    def to_json(self) -> str:
        """Strict JSON text of :meth:`to_dict`.

        Returns
        -------
        str
            JSON with non-finite numbers as ``null``.
        """
        from .._io import dumps

        return dumps(self.to_dict())

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> FitResult:
        """The result a fit document describes: the inverse of :meth:`to_dict`.

        Reads every ``qcar-id.fit/1`` document qcar-id wrote: the linear car's in the time
        and frequency domain, full DFT and Welch; documents before the verdict (``quality`` a
        list of channels), before ``channel_sigma2``, ``checks``, ``rank`` and
        ``undetermined`` (absent: empty, ``None``); an extended structure's (it has
        ``"model"``), also the first ones (no verdict, ``at_bound``, ``whiteness``, ``checks``
        or ``warnings``).  The model outputs and the records are not in the document
        (:attr:`outputs` empty, :attr:`records` ``None``: :meth:`plot` needs a fit of this
        process, or :func:`qcar_id.validate` to simulate the model on records).

        Parameters
        ----------
        doc : dict
            The document (:meth:`to_dict`, or ``json.load`` of a ``qcar-id fit --out`` file).

        Returns
        -------
        FitResult
            Numbers as the document holds them (to the bit); ``null`` in the correlation
            matrix is NaN, a ``null`` condition number is ``inf`` (singular ``J'J``).

        Raises
        ------
        ParameterError
            Not a fit document (another schema, a missing or malformed member).
        """
        from ..errors import ParameterError

        if not isinstance(doc, dict) or doc.get("schema") != "qcar-id.fit/1":
            raise ParameterError("not a fit document (schema qcar-id.fit/1): "
                                 f"schema {doc.get('schema') if isinstance(doc, dict) else None!r}")
        if doc.get("model") is not None:
            return cls._from_extended_dict(doc)
        try:
            quality = doc["quality"]
            if isinstance(quality, list):  # before the verdict: the channels alone
                verdict = dict(NOT_JUDGED)
            else:
                verdict = {k: v for k, v in quality.items() if k != "channels"}
                quality = quality["channels"]
            at_bound = doc.get("at_bound") or {}
            cond = doc["condition_number"]
            return cls(
                params=QuarterCarParams.from_mapping(doc["parameters"], source="fit document"),
                initial=QuarterCarParams.from_mapping(doc["initial"], source="fit document initial"),
                bounds={k: (float(v[0]), float(v[1])) for k, v in doc["bounds"].items()},
                fixed=tuple(doc["fixed"]),
                at_bound={n: at_bound.get(n) for n in PARAM_NAMES},
                std_errors=dict(doc["std_errors"]),
                ci95={k: (tuple(v) if v else None) for k, v in doc["ci95"].items()},
                ratios=dict(doc["ratios"]),
                ratio_std_errors=dict(doc["ratio_std_errors"]),
                correlation=array_from(doc["correlation"]),
                condition_number=float("inf") if cond is None else float(cond),
                scale_identified=bool(doc["scale_identified"]),
                sigma2=float("nan") if doc["sigma2"] is None else float(doc["sigma2"]),
                quality=list(quality),
                whiteness=list(doc["whiteness"]),
                offsets=list(doc.get("offsets") or []),
                solver=dict(doc["solver"]),
                provenance=dict(doc.get("provenance") or {}),
                warnings=tuple(doc.get("warnings") or ()),
                notes=tuple(doc.get("notes") or ()),
                domain=str(doc.get("domain") or "time"),
                channel_sigma2=list(doc.get("channel_sigma2") or []),
                checks=tuple(doc.get("checks") or ()),
                verdict=verdict,
                rank=doc.get("rank"),
                undetermined=tuple(doc.get("undetermined") or ()),
            )
        except (KeyError, TypeError, IndexError, AttributeError) as exc:
            raise ParameterError(f"fit document: missing or malformed member {exc}") from None

    @classmethod
    def _from_extended_dict(cls, doc: dict[str, Any]) -> FitResult:
        """An extended structure's document (``"model"``); ``linear`` a :class:`LinearFitSummary`."""
        from ..errors import ParameterError

        try:
            m, init, q = doc["model"], doc["initial"], doc["quality"]
            exts = tuple(m["extensions"])
            lin = doc.get("linear_fit")
            params = QuarterCarParams.from_mapping(doc["parameters"], source="fit document")
            structure = ModelStructure(exts, dict(m["parameters"]))
            std_errors = dict(doc["std_errors"])
            solver = dict(doc["solver"])
            sigma2 = solver.get("sigma2")
            return cls(
                params=params, initial=QuarterCarParams.from_mapping(init, source="fit document initial"),
                bounds={}, fixed=tuple(solver.get("fixed") or ()),
                at_bound=dict(doc.get("at_bound") or {}), std_errors=std_errors,
                ci95=interval95({**params.to_dict(), **structure.values}, std_errors),
                ratios=dict(doc["ratios"]), ratio_std_errors={}, correlation=np.empty((0, 0)),
                condition_number=float("nan"), scale_identified=None,
                sigma2=float("nan") if sigma2 is None else float(sigma2),
                quality=list(q["channels"]), whiteness=list(doc.get("whiteness") or []),
                offsets=[], solver=solver, provenance=dict(doc.get("provenance") or {}),
                warnings=tuple(doc.get("warnings") or ()), notes=tuple(doc.get("notes") or ()),
                domain="time", checks=tuple(doc.get("checks") or ()),
                verdict={k: v for k, v in q.items() if k != "channels"} or dict(NOT_JUDGED),
                structure=structure,
                initial_model=ModelStructure(exts, {k: v for k, v in init.items()
                                                    if k not in PARAM_NAMES}),
                linear=LinearFitSummary.from_dict(lin) if lin is not None else None)
        except (KeyError, TypeError, AttributeError) as exc:
            raise ParameterError(f"extended fit document: missing or malformed member {exc}") from None

    def to_pandas(self):
        """One row per parameter, the seven linear ones then an extended structure's: initial,
        fitted, std error, 95 % interval, unit, bounds, flag.

        Returns
        -------
        pandas.DataFrame
            Indexed by parameter name; values in the SI unit of column ``unit`` (bounds
            ``None`` where the fit did not record them: an extended fit's).
        """
        import pandas as pd

        init = {**self.initial.to_dict(), **self.initial_model.values}
        units = self.units
        rows = []
        for n, v in self.values.items():
            ci = self.ci95.get(n)
            lo, hi = self.bounds.get(n, (None, None))
            rows.append({
                "parameter": n, "initial": init.get(n), "fitted": v,
                "std_error": self.std_errors.get(n), "ci95_lo": ci[0] if ci else None,
                "ci95_hi": ci[1] if ci else None, "unit": units[n],
                "lower_bound": lo, "upper_bound": hi,
                "flag": "fixed" if n in self.fixed else (f"at {self.at_bound[n]} bound"
                                                         if self.at_bound.get(n) else ""),
            })
        return pd.DataFrame(rows).set_index("parameter")


@dataclass(frozen=True)
class LinearFitSummary:
    """The linear fit an extended fit ran first, as its document keeps it (``"linear_fit"``):
    what :meth:`FitResult.report` and :meth:`FitResult.to_dict` of an extended fit use of
    its :attr:`FitResult.linear`."""

    params: QuarterCarParams
    """The linear fit's parameters, SI."""
    quality: list[dict[str, Any]]
    """Per record and channel, as :attr:`FitResult.quality`."""
    solver: dict[str, Any]
    """As :attr:`FitResult.solver`."""

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> LinearFitSummary:
        """From the ``"linear_fit"`` member (``parameters``, ``quality``, ``solver``)."""
        return cls(QuarterCarParams.from_mapping(doc["parameters"], source="linear_fit"),
                   list(doc["quality"]), dict(doc["solver"]))


def _fmt(x):
    if x is None or not np.isfinite(x):
        return "-"
    return f"{x:.6g}"


def fit_report(result: FitResult) -> str:
    """A plain-text report of a fit (pure: no I/O).

    Parameters
    ----------
    result : FitResult

    Returns
    -------
    str
        Parameter table (SI units), fit quality (dB, %), whiteness, offsets
        (m/s^2), condition number, warnings and notes.  An extended structure's: its
        extensions in the first line, their parameters in the table, the quality against
        the linear fit run first.
    """
    if result.is_extended:
        return _extended_report(result)
    r = result
    s = r.solver
    lines = [
        f"qcar-id fit ({r.domain} domain{', hold ' + s['hold'] if r.domain == 'time' else ''}, "
        f"channels {','.join(s['channels'])}): {'converged' if r.success else 'NOT CONVERGED'} "
        f"({r.status}, {s['iterations']} iterations, {s['solve_s']:.3f} s)",
        "",
        f"{'parameter':<10}{'initial':>12}{'fitted':>13}{'+-95 %':>12}  {'unit':<7}flag",
    ]
    for n in PARAM_NAMES:
        se = r.std_errors[n]
        pm = _Z95 * se if se is not None and np.isfinite(se) else None
        flag = "fixed" if n in r.fixed else (f"at {r.at_bound[n]} bound" if r.at_bound[n] else "")
        lines.append(f"{n:<10}{_fmt(getattr(r.initial, n)):>12}{_fmt(getattr(r.params, n)):>13}"
                     f"{_fmt(pm):>12}  {PARAM_UNITS[n]:<7}{flag}")
    lines += ["", "fit quality per channel: RMS error = RMS(measured - model) / RMS(measured) "
              "(Eq. 5.2; in dB, Eq. 5.1); fit = 100 (1 - |measured - model| / |measured - its "
              "mean|); whiteness of the residual: its autocorrelation at lags 1-25 against the "
              "99 % band"]
    if r.domain == "frequency":
        lines.append("  (of the model simulated over the whole record in the time domain, its "
                     "initial state and offsets fitted; 'in band': the residual in the DFT bins "
                     "the fit used, by Parseval, over RMS(measured))")
    white = {(w["record"], w["channel"]): w for w in r.whiteness}
    for q in r.quality:
        line = (f"  {q['record']}: {q['channel']:<4} RMS error {q['percent']:8.3g} % "
                f"({q['db']:6.1f} dB)  fit {q['fit_percent']:7.2f} %")
        if q.get("band_percent") is not None:
            lo, hi = q["band_hz"]
            line += f"  in band {lo:.3g}-{hi:.3g} Hz: RMS error {q['band_percent']:.3g} %"
        wq = white.get((q["record"], q["channel"]))
        if wq:
            line += (f"  residual {'white' if wq['white'] else 'NOT white'} ({wq['n_outside']} of "
                     f"{wq['lags']} lags outside)")
        lines.append(line)
    for o in r.offsets:
        lines.append("  offsets removed (" + o["record"] + "): " +
                     ", ".join(f"{k} {v:+.4g} {'m' if k.startswith('x_') else 'm/s^2'}"
                               for k, v in o.items() if k != "record"))
    cond = f"condition number of J'J (free parameters, log scale): {r.condition_number:.3g}"
    n_free = len(PARAM_NAMES) - len(r.fixed)
    if r.undetermined:
        cond += (f" (rank {r.rank} of {n_free}: the data do not determine "
                 f"{'; '.join(r.undetermined)})")
    elif not np.isfinite(r.condition_number):
        cond += " (J'J singular in floating point)"
    lines.append(cond)
    lines.append(f"verdict: {r.verdict['verdict']}")
    if s.get("starts", 1) > 1:
        lines.append(f"multi-start: {s['starts']} starts, {s['starts_converged']} converged, "
                     f"{s['starts_at_best']} reached the best cost {s['cost']:.6g}")
    for w in dict.fromkeys(r.warnings):
        lines.append(f"warning: {w}")
    for nt in dict.fromkeys(r.notes):
        lines.append(f"note: {nt}")
    return "\n".join(lines)


def _extended_report(r: FitResult) -> str:
    """:func:`fit_report` of an extended structure (parameters, quality against the linear
    fit, verdict)."""
    s = r.solver
    lines = [f"qcar-id fit (time domain, model {','.join(r.structure.extensions)}, RK4 "
             f"x{s['substeps']}, channels {','.join(s['channels'])}): "
             f"{'converged' if r.success else 'NOT CONVERGED'} ({r.status}, "
             f"{s['iterations']} iterations, {s['solve_s']:.3f} s)", "",
             f"{'parameter':<10}{'initial':>12}{'fitted':>13}{'+-95 %':>12}  {'unit':<7}flag"]
    units = r.units
    init = {**r.initial.to_dict(), **r.initial_model.values}
    for n, v in r.values.items():
        se = r.std_errors.get(n)
        pm = f"{_Z95 * se:.6g}" if se is not None and np.isfinite(se) else "-"
        flag = (f"at {r.at_bound[n]} bound" if r.at_bound.get(n) else
                "held" if n not in r.std_errors or se is None else "")
        lines.append(f"{n:<10}{init.get(n, float('nan')):>12.6g}{v:>13.6g}{pm:>12}  "
                     f"{units[n]:<7}{flag}")
    lines += ["", "fit quality (Eq. 5.2 %):"]
    lin = {(q["record"], q["channel"]): q for q in (r.linear.quality if r.linear else [])}
    for q in r.quality:
        lq = lin.get((q["record"], q["channel"]))
        extra = f"   (linear fit: {lq['percent']:.4f} %)" if lq else ""
        lines.append(f"  {q['record']}: {q['channel']:<4} {q['percent']:9.4f} %{extra}")
    for wq in r.whiteness:
        lines.append(f"  residual {wq['record']}: {wq['channel']:<4} autocorrelation: "
                     f"{wq['n_outside']} of {wq['lags']} lags outside the 99 % band "
                     f"({'white' if wq['white'] else 'NOT white'})")
    lines.append(f"verdict: {r.verdict['verdict']}")
    if s.get("starts", 1) > 1:
        lines.append(f"multi-start: {s['starts']} starts, {s['starts_converged']} converged")
    lines += [f"warning: {w}" for w in r.warnings]
    lines += [f"note: {n}" for n in r.notes]
    return "\n".join(lines)


def residual_whiteness(e: np.ndarray, lags: int = _WHITE_LAGS) -> dict[str, Any]:
    """The residual's autocorrelation test (MATLAB ``resid``'s first): lags 1..``lags``
    against the 99 % band ``2.576 / sqrt(N)``.

    Parameters
    ----------
    e : ndarray
        The residual, any unit (its mean is removed).
    lags : int
        Largest lag, samples.

    Returns
    -------
    dict
        ``lags``, ``band``, ``max_abs`` (largest |autocorrelation|), ``n_outside`` and
        ``white`` (at most 1 % of the lags, rounded up, outside the band).
    """
    e = e - e.mean()
    n = e.size
    L = min(lags, n - 1)
    # the L + 1 lags directly: an FFT of twice the record held ~60 bytes per sample (0.23 GB
    # for an hour at 1 kHz) for 26 numbers; einsum, not BLAS: the first BLAS dot of a process
    # starts OpenBLAS's threads (0.2 s, more on a loaded machine)
    ac = np.array([np.einsum("i,i->", e[:n - k], e[k:]) for k in range(L + 1)])
    # a residual of exactly zero (a fit to noiseless data) has nothing left to correlate: white
    rho = ac[1:] / ac[0] if ac[0] > 0 else np.zeros(L)
    band = _Z99 / np.sqrt(n)
    out = int(np.sum(np.abs(rho) > band))
    # white (MATLAB resid-style): at most 1 % of lags (rounded up) beyond the 99 % band
    return {"lags": L, "band": float(band), "max_abs": float(np.max(np.abs(rho))), "n_outside": out,
            "white": out <= int(np.ceil(0.01 * L))}


def dist_version(name: str) -> str:
    """The installed version of package ``name`` without importing it.

    Its ``__version__`` when it is imported already; else the ``Version:`` line of the
    ``NAME-VERSION.dist-info/METADATA`` beside the package (a fit does not use scipy,
    and importing it, or :mod:`importlib.metadata`, for its version cost 0.05-0.1 s of a
    process); :func:`importlib.metadata.version` when there is none.
    """
    import sys

    mod = sys.modules.get(name)
    if getattr(mod, "__version__", None):
        return str(mod.__version__)
    from importlib.util import find_spec

    spec = find_spec(name)
    if spec is not None and spec.origin:
        site = Path(spec.origin).parent.parent
        for meta in sorted(site.glob(f"{name}-*.dist-info/METADATA")):
            with open(meta, encoding="utf-8") as fh:
                for line in fh:
                    if line.startswith("Name:") and line[5:].strip().lower() != name.lower():
                        break
                    if line.startswith("Version:"):
                        return line[8:].strip()
                    if not line.strip():  # the end of the headers
                        break
    from importlib.metadata import version

    return version(name)


def _versions():
    import casadi

    from .. import __version__

    return {"qcar_id": __version__, "casadi": casadi.__version__, "numpy": np.__version__,
            "scipy": dist_version("scipy"), "python": platform.python_version()}


def _channel_noise(prob, x, channels, labels, n_free, sims, residuals=None):
    """Residual variance of each record's channels and ``J' diag(sigma2) J`` over all records.

    The residuals are scaled by each channel's RMS, so channels whose noise
    is a different fraction of their RMS have different residual variances:
    one pooled ``sigma2`` would make the intervals too narrow for the
    parameters the noisier channels inform and too wide for the others.  Each
    record and channel gets ``rss / dof`` with the ``n_free`` degrees of
    freedom shared in proportion to its observations.  ``sims`` are the model
    outputs of each record at ``x`` (``part.simulate``), computed once for the result;
    ``residuals`` what the solver's last evaluation at ``x`` kept per record (the
    frequency domain's weighted bin residuals), so they are not evaluated again.

    Returns
    -------
    list of dict
        ``record``, ``channel``, ``sigma2`` (dimensionless) and ``n_obs``.
    M : ndarray, shape (nv, nv)
        ``sum_k J_k' D_k J_k`` with ``D_k`` the channel variances of record ``k``.
    """
    M = np.zeros((prob.nv, prob.nv))
    rows = []
    for k, part in enumerate(prob.parts):
        V = prob.local(x, k)
        kept = residuals[k] if residuals is not None else None
        rss, n = (part.channel_rss(V, prob.pref, sims[k]) if kept is None else
                  part.channel_rss(V, prob.pref, residuals=kept))
        s2 = rss / np.maximum(n - n_free * n / prob.n_obs, 1.0)
        s2 = np.maximum(s2, 1e-300)
        o, m = prob.offsets[k], part.nv - _NP
        ii = np.r_[0:_NP, o:o + m]
        M[np.ix_(ii, ii)] += part.channel_jtj(V, prob.pref, np.sqrt(s2))
        rows += [{"record": labels[k], "channel": c, "sigma2": float(v), "n_obs": int(nc),
                  "rss": float(ss)} for c, v, nc, ss in zip(channels, s2, n, rss, strict=True)]
    return rows, M


#: IPOPT pushes a start point ``min(k1 max(1, |x_L|), k2 (x_U - x_L))`` inside its bounds
#: (bound_push, bound_frac, both 1e-2); a parameter whose scaled variable ``z = log(p / p_ref)``
#: ends within the same form with 1e-4 is "at" its bound.  The barrier keeps an active bound's
#: iterate about mu / z_L inside, a weakly active one farther: a --wide time-domain fit on a
#: measured record ended b_u 2.1e-4 inside (0.000600128 against 0.0006), which the old
#: tolerance (1e-6 of the range) missed while the frequency domain (8e-6 inside) was flagged.
#: The form keeps a narrow range (m_s +-2 %, where accelerations leave the scale flat) from
#: counting a free parameter as bound.
AT_BOUND_K = 1e-4


def bound_side(z: float, lo: float, hi: float) -> str | None:
    """``"lower"``/``"upper"`` when the scaled variable ``z`` lies within IPOPT's bound-push
    distance (with :data:`AT_BOUND_K`) of that bound (``lo``, ``hi`` in the same scale)."""
    span = hi - lo
    if not span > 0:
        return None
    tol_lo = AT_BOUND_K * min(max(1.0, abs(lo)), span)
    tol_hi = AT_BOUND_K * min(max(1.0, abs(hi)), span)
    if z - lo < tol_lo:
        return "lower"
    if hi - z < tol_hi:
        return "upper"
    return None


#: An eigenvalue of the diagonally scaled ``J'J`` (a correlation-like matrix, largest eigenvalue
#: order 1) below this share of the largest is a direction the data do not determine: a single
#: sine dwell left three at 3e-16, 3e-10 and 4e-9 beside 0.2-1 for the other four; the common
#: scale with accelerations alone sits at 1e-16; well-posed fits of the shipped random records
#: keep every other eigenvalue above 1e-5.
RANK_TOL = 1e-7


def conditioning(Hp: np.ndarray, names: list[str]) -> tuple[float, int, tuple[str, ...]]:
    """Condition number, numerical rank and the undetermined combinations of ``J'J``.

    Parameters
    ----------
    Hp : ndarray, shape (n, n)
        Gauss-Newton matrix over the log-scaled parameters not fixed (dimensionless).
    names : list of str
        Their names.

    Returns
    -------
    condition : float
        ``max(eig) / min(eig)`` of ``Hp`` (``inf`` when singular in floating point).
    rank : int
        Eigenvalues of ``D^-1 Hp D^-1`` (``D`` the square roots of the diagonal) above
        :data:`RANK_TOL` of the largest.
    undetermined : tuple of str
        The null directions in words: the common scale when all seven are free and scaling
        them together is one of them, then the parameters the other directions involve.
    """
    n = len(names)
    if n == 0:
        return 1.0, 0, ()
    ev = np.linalg.eigvalsh(Hp)
    condition = float(ev.max() / ev.min()) if ev.min() > 0 else float("inf")
    d = np.sqrt(np.clip(np.diag(Hp), 0.0, None))
    d[d <= 1e-300] = 1.0  # a parameter with no information at all: its own null direction
    evn, V = np.linalg.eigh(Hp / np.outer(d, d))
    null = V[:, evn < RANK_TOL * max(float(evn.max()), 1e-300)]
    rank = n - null.shape[1]
    out: list[str] = []
    if null.shape[1] and n == _NP:
        y = d / np.linalg.norm(d)  # z = (1, ..., 1) in the scaled variables
        if np.linalg.norm(null.T @ y) > 0.99:
            out.append("the common scale of all seven (scaling them by one factor leaves the "
                       "outputs unchanged)")
            null = null - np.outer(y, y @ null)  # the rest of the null space
            u, sv, _ = np.linalg.svd(null, full_matrices=False)
            null = u[:, sv > 0.5]
    if null.shape[1]:
        weight = np.sum(null**2, axis=1) / null.shape[1]
        who = [nm for nm, w in zip(names, weight, strict=True) if w > 0.1 / n] or list(names)
        k = null.shape[1]
        out.append(f"{'a combination' if k == 1 else f'{k} combinations'} of {', '.join(who)}")
    return condition, rank, tuple(out)


def build_result(recs, options, prob, p0, bounds, best, runs, reached, notes, *, build_s, total_s,
                 prepared, checks=(), extra_warnings=(), chains=None):
    from .._io import sha256_file
    from ..metrics import fit_percent, rms_error_db, rms_error_percent

    pref = prob.pref
    x = best["x"]
    params = QuarterCarParams.from_array(pref * np.exp(x[:_NP]))
    last = best.get("evaluated")  # the solver's own last evaluation, when it was at x
    cost, g, H = last if last is not None else prob.evaluate(x)
    lbz = np.log(np.array([bounds[n][0] for n in PARAM_NAMES]) / pref)
    ubz = np.log(np.array([bounds[n][1] for n in PARAM_NAMES]) / pref)
    fixed = tuple(n for i, n in enumerate(PARAM_NAMES) if ubz[i] - lbz[i] <= 0)
    at_bound = {n: None if n in fixed else bound_side(x[i], lbz[i], ubz[i])
                for i, n in enumerate(PARAM_NAMES)}
    warnings: list[str] = list(extra_warnings)
    # the common-scale direction: all seven log-parameters together
    d = np.zeros(prob.nv)
    d[:_NP] = 1.0
    diagp = np.diag(H)[:_NP]
    scale_info = float(d @ H @ d) / max(float(np.sum(diagp)), 1e-300)
    scale_identified = scale_info > 1e-9
    free = [i for i in range(_NP) if PARAM_NAMES[i] not in fixed and not at_bound[PARAM_NAMES[i]]]
    cond_on_ms = False
    ms_free = 0 in free
    if not scale_identified and ms_free and len(free) == _NP:
        free.remove(0)  # covariance conditional on m_s: the data cannot place it
        cond_on_ms = True
    idx = free + list(range(_NP, prob.nv))
    n_free = len(idx)
    dof = max(prob.n_obs - n_free, 1)
    sigma2 = float(cost / dof)
    # the model outputs at the answer, once: the residual variances and the outputs both use them
    sims = [part.simulate(prob.local(x, k), pref) for k, part in enumerate(prob.parts)]
    channel_sigma2, M = _channel_noise(prob, x, options.channels, [r.label for r in recs], n_free,
                                       sims, best.get("residuals") if last is not None else None)
    Hf = H[np.ix_(idx, idx)]
    cov = np.full((prob.nv, prob.nv), np.nan)
    try:
        Hi = np.linalg.inv(Hf)
    except np.linalg.LinAlgError:
        Hi = np.linalg.pinv(Hf)
    # per-channel noise variances: H^-1 (J' diag(sigma2_c) J) H^-1; sigma2 H^-1 when they agree
    cov_f = Hi @ M[np.ix_(idx, idx)] @ Hi
    cov[np.ix_(idx, idx)] = 0.5 * (cov_f + cov_f.T)
    pfree = [i for i in range(_NP) if PARAM_NAMES[i] not in fixed]
    condition, rank, undetermined = conditioning(H[np.ix_(pfree, pfree)],
                                                 [PARAM_NAMES[i] for i in pfree])
    pv = params.as_array()
    std_errors: dict[str, float | None] = {}
    ci95: dict[str, tuple[float, float] | None] = {}
    for i, n in enumerate(PARAM_NAMES):
        if n in fixed:
            std_errors[n], ci95[n] = None, None
            continue
        if i == 0 and cond_on_ms:
            # not determined by the data: only the bound holds it
            std_errors[n] = None
            ci95[n] = bounds[n]
            continue
        vz = cov[i, i]
        if not np.isfinite(vz):  # at a bound: no local information in the interior sense
            std_errors[n], ci95[n] = None, None
            continue
        se = float(pv[i] * np.sqrt(max(vz, 0.0)))
        std_errors[n] = se
        ci95[n] = (float(pv[i] - _Z95 * se), float(pv[i] + _Z95 * se))
    cz = cov[:_NP, :_NP]
    sd = np.sqrt(np.abs(np.diag(cz)))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cz / np.outer(sd, sd)
    ratios = params.ratios()
    ratio_se: dict[str, float | None] = {}
    for i, n in enumerate(PARAM_NAMES[1:], start=1):
        key = f"{n}/m_s"
        c0 = 0.0 if not np.isfinite(cov[0, 0]) else cov[0, 0]
        c0i = 0.0 if not np.isfinite(cov[0, i]) else cov[0, i]
        vi = cov[i, i]
        if not np.isfinite(vi):
            ratio_se[key] = None
            continue
        v = vi + c0 - 2 * c0i
        ratio_se[key] = float(ratios[key] * np.sqrt(max(v, 0.0)))
    # --- identifiability in words
    has_force = "F_t" in options.channels or any(np.any(pr[0][:, 2:] != 0) for pr in prepared)
    ms_lo, ms_hi = bounds["m_s"]
    ms_tight = "m_s" in fixed or (ms_hi - ms_lo) / (0.5 * (ms_hi + ms_lo)) <= 0.05
    motion = [c for c in options.channels if c != "F_t"]
    what = ("accelerations" if all(c.startswith("a_") for c in motion) else
            "positions" if all(c.startswith("x_") for c in motion) else "accelerations and positions")
    if not has_force and not ms_tight:
        warnings.append(
            f"the common scale of the seven parameters is not identifiable from {what} "
            "alone (F_d = F_c = 0 and no F_t channel): scaling all seven by one factor leaves "
            f"{' and '.join(motion)} unchanged, and only the m_s bound "
            f"[{ms_lo:g}, {ms_hi:g}] kg holds it. Trust the ratios p/m_s; fix or tightly bound "
            "m_s, or add --channels a_s,a_u,F_t")
    elif not has_force:
        notes = list(notes) + [
            f"{what} alone do not fix the common scale of the parameters: m_s is set by "
            f"its bound [{ms_lo:g}, {ms_hi:g}] kg (fitted {params.m_s:g} kg) and the other six "
            "follow it; their intervals are conditional on m_s"]
    beyond_scale = [u for u in undetermined if not u.startswith("the common scale")]
    if beyond_scale and not any(f.check == "excitation" for f in checks):
        warnings.append(
            f"the data determine only {rank} of the {len(pfree)} free parameters (J'J has rank "
            f"{rank}; not determined: {'; '.join(undetermined)}): the records do not excite the "
            "model enough (too few frequencies, or a mode outside the excited band); fix some "
            "parameters (--fix) or add records that excite more frequencies")
    for n, side in at_bound.items():
        if side:
            warnings.append(f"{n} ended on its {side} bound ({getattr(params, n):g} {PARAM_UNITS[n]}); "
                            "the optimum may lie outside the bounds (widen with --bound"
                            + (")" if options.wide else " or --wide)"))
    # --- outputs, quality, whiteness
    quality, whiteness, outputs, offsets = [], [], [], []
    for k, (rec, part) in enumerate(zip(recs, prob.parts, strict=True)):
        V = prob.local(x, k)
        ym = sims[k]
        y = prepared[k][1]
        outputs.append({c: ym[:, j] for j, c in enumerate(options.channels)})
        for j, c in enumerate(options.channels):
            mask = part.quality_mask if hasattr(part, "quality_mask") else slice(None)
            est, meas = ym[mask, j], y[mask, j]
            q = {"record": rec.label, "channel": c, "db": rms_error_db(est, meas),
                 "percent": rms_error_percent(est, meas), "fit_percent": fit_percent(est, meas)}
            if options.domain == "frequency":
                # the cost's own residual: weighted sqrt(2/N)/s_c, so by Parseval its sum of
                # squares is the in-band residual energy over s_c^2
                rss = channel_sigma2[k * len(options.channels) + j]["rss"]
                q["band_percent"] = float(100 * part.scale[j] * np.sqrt(rss / y.shape[0])
                                          / np.sqrt(np.mean(y[:, j] ** 2)))
                q["band_hz"] = list(part.band)
            quality.append(q)
            wq = residual_whiteness(meas - est)
            whiteness.append({"record": rec.label, "channel": c, **wq})
        if getattr(part, "offset_channels", ()):
            o = {"record": rec.label}
            for i, c in enumerate(part.offset_channels):
                j = options.channels.index(c)
                o[c] = float(V[_NP + part.n + i] * part.scale[j])
            offsets.append(o)
    # --- the verdict: figures, whiteness, bounds and the data checks
    from .verdict import judge, verdict_line

    data = {}
    for k, rec in enumerate(recs):
        for j, c in enumerate(options.channels):
            data[(rec.label, c)] = (prepared[k][1][:, j], sims[k][:, j])
        data[(rec.label, "inputs")] = {n for i, n in ((2, "F_d"), (3, "F_c"))
                                       if np.any(prepared[k][0][:, i])}
    verdict = judge(quality, whiteness, at_bound=at_bound, checks=[f.to_dict() for f in checks],
                    channel_data=data, given={"detrend": options.detrend, "wide": options.wide,
                                              "channels": options.channels},
                    params=params, initial=p0, fs_hz=min(r.sample_rate_hz for r in recs))
    line = verdict_line(verdict)
    if line:
        warnings.append(line)
    st = best["stats"]
    solver = {
        "success": bool(st.get("success")),
        "status": str(st.get("return_status")),
        "iterations": int(st.get("iter_count", -1)),
        "cost": float(best["f"]),
        "n_evals": int(best["n_evals"]),
        "eval_s": float(best["eval_s"]),
        "solve_s": float(best["wall_s"]),
        "build_s": float(build_s),
        "total_s": float(total_s),
        "ipopt_wall_s": float(st.get("t_wall_total", np.nan)),
        "starts": len(runs),
        "starts_converged": sum(1 for r in runs if r["stats"].get("success")),
        "starts_at_best": int(reached),
        "n_obs": int(prob.n_obs),
        "n_variables": int(prob.nv),
        "hessian": "gauss-newton",
        "hold": options.hold if options.domain == "time" else None,
        "channels": list(options.channels),
        "compiled": sorted({getattr(p, "compile_status", "interpreted") for p in prob.parts}),
    }
    if not solver["success"]:
        warnings.append(f"IPOPT did not succeed: {solver['status']} after {solver['iterations']} iterations")
    files = []
    for rec in recs:
        entry = {"file": rec.source, "group": rec.name, "samples": rec.n,
                 "sample_rate_hz": rec.sample_rate_hz}
        if rec.source and Path(rec.source).exists():
            entry["sha256"] = sha256_file(rec.source)
        files.append(entry)
    opts = options.to_document()
    extra = dict(options.extra)
    if chains:  # per record, the operations the model outputs went through (qcar_id.chain)
        extra = {**extra, "chain": list(chains)}
    provenance = {"inputs": files, "versions": _versions(), "options": opts,
                  "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), **extra}
    return FitResult(params=params, initial=p0, bounds=bounds, fixed=fixed, at_bound=at_bound,
                     std_errors=std_errors, ci95=ci95, ratios=ratios, ratio_std_errors=ratio_se,
                     correlation=corr, condition_number=condition, scale_identified=scale_identified,
                     sigma2=sigma2, quality=quality, whiteness=whiteness, offsets=offsets, solver=solver,
                     provenance=provenance, warnings=tuple(dict.fromkeys(warnings)),
                     notes=tuple(dict.fromkeys(notes)),
                     domain=options.domain, channel_sigma2=channel_sigma2, outputs=outputs,
                     checks=tuple(f.to_dict() for f in checks), verdict=verdict, rank=rank,
                     undetermined=undetermined, records=list(recs))
