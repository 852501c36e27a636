"""An evaluation of a record file as one library call (:func:`run_evaluate`).

Checks every value and output path first, then reads the record, runs the
estimator(s) (one, the tuner, or open loop beside Kalman), flags tire
lift-off, and writes the CSV and plot(s).  ``qcar-id evaluate`` only parses,
calls :func:`run_evaluate` and prints :func:`~.text.evaluate_run_report` or the
JSON.  Errors name this function's parameters (``skip_s``, ``csv``); the
command spells them as its flags (:meth:`qcar_id.errors.QcarIdError.respelled`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .._io import check_output
from .._result import Result
from ..errors import QcarIdError, UsageError
from ..estimator.openloop import EstimatorSettings
from ..estimator.registry import check_estimator
from ..params import QuarterCarParams
from .plot import plot_estimates
from .scoring import (
    EstimateResult,
    check_steady_state,
    estimate_chain,
    evaluate_record,
    series_units,
)
from .tune import TuneResult, tune_record

__all__ = ["EvaluateRun", "check_evaluate_options", "evaluate_outputs", "evaluate_records",
           "run_evaluate"]


@dataclass(frozen=True)
class EvaluateRun(Result):
    """Outcome of :func:`run_evaluate` (:class:`qcar_id.EvaluationResult`): the result
    protocol, ``from_json(to_json(r))`` gives ``r`` back without its time series."""

    kind: str
    """``"evaluate"`` (one estimator), ``"tune"`` or ``"compare"``."""
    result: Any
    """:class:`~.scoring.EstimateResult`, :class:`~.tune.TuneResult` or
    :class:`~.compare.CompareResult`, by :attr:`kind`."""
    written: tuple[tuple[str, Path], ...] = ()
    """Outputs written: ``("time series" | "plot", path)``."""
    model: dict[str, Any] | None = None
    """With a parameter file that has extensions: ``extensions`` and ``notes`` (what each
    estimator did with them, :func:`qcar_id.estimator.extended.structure_notes`)."""

    @property
    def notes(self) -> tuple[str, ...]:
        """The model notes (``qcar-id evaluate`` prints each on stderr)."""
        return tuple((self.model or {}).get("notes") or ())
    checks: tuple = ()
    """Data-check findings on the record (:func:`qcar_id.checks.check_records`)."""

    @property
    def estimates(self) -> EstimateResult | Any:
        """The result holding the time series: the evaluation, the tuner's best, or the comparison."""
        return self.result.best if isinstance(self.result, TuneResult) else self.result

    def to_dict(self) -> dict[str, Any]:
        """The result's document (``qcar-id.evaluate/1``, with ``tune`` when tuned, or
        ``qcar-id.compare/1``), with ``model`` when the parameters had extensions and
        ``checks`` (the data-check findings, each :meth:`qcar_id.checks.Finding.to_dict`)
        when there are any."""
        d = self.result.to_dict()
        if self.model is not None:
            d["model"] = dict(self.model)
        if self.checks:
            d["checks"] = [f.to_dict() for f in self.checks]
        return d

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> EvaluateRun:
        """The run a :meth:`to_dict` document describes (the inverse; :attr:`written` empty,
        the time series not kept: see :meth:`EstimateResult.from_dict`).

        Raises
        ------
        InputError
            Not an evaluate or compare document, or one of an earlier version.
        """
        from ..checks import Finding
        from .compare import CompareResult

        d = {k: v for k, v in doc.items() if k not in ("model", "checks")}
        if doc.get("schema") == "qcar-id.compare/1":
            kind, result = "compare", CompareResult.from_dict(d)
        elif "tune" in doc:
            kind, result = "tune", TuneResult.from_dict(d)
        else:
            kind, result = "evaluate", EstimateResult.from_dict(d)
        model = doc.get("model")
        return cls(kind, result, (), None if model is None else dict(model),
                   tuple(Finding(**f) for f in doc.get("checks") or ()))

    def to_pandas(self):
        """Time series (the CSV): see :meth:`EstimateResult.to_pandas` and
        :meth:`~.compare.CompareResult.to_pandas`."""
        return self.estimates.to_pandas()

    def plot(self, ax=None, *, path=None, force: bool = True, **kwargs):
        """The plot of :attr:`result`: actual against estimated (an evaluation), the objective
        of every candidate (a tuning), dB per estimate and estimator (a comparison).

        Parameters
        ----------
        ax : matplotlib Axes or array of Axes, optional
            As the result's plot wants them; ``None``: a new figure.
        path : str or Path, optional
            Also write the figure there, atomically.
        force : bool
            Replace an existing ``path``.
        **kwargs
            Keywords of the result's plot (``zoom_s``, s, of an evaluation).

        Returns
        -------
        matplotlib.figure.Figure
        """
        return self.result.plot(ax, path=path, force=force, **kwargs)

    def report(self) -> str:
        """The run as text: :func:`~.text.evaluate_run_report`."""
        from .text import evaluate_run_report

        return evaluate_run_report(self)


def evaluate_outputs(csv: str | Path | None = None, plot: str | Path | None = None, *,
                     compare: bool = False, smooth: bool = False, force: bool = False
                     ) -> tuple[Path | None, dict[str, Path]]:
    """The CSV path and the figure path per estimator, each checked by
    :func:`qcar_id._io.check_output`.

    Parameters
    ----------
    csv, plot : str or Path, optional
        The time-series file and the figure file (errors name them ``csv``, ``plot``).
    compare : bool
        One figure per estimator, ``<stem>_<estimator><suffix>`` beside ``plot``.
    smooth : bool
        With ``compare``: a figure of the smoothed Kalman estimates too.
    force : bool
        Whether existing files may be replaced.

    Returns
    -------
    csv : Path or None
    plots : dict of str to Path
        Per estimator name (``"open-loop"``, ``"kalman"``, ``"kalman-smoother"``,
        or ``""`` for the single estimator), its figure.
    """
    plots: dict[str, Path] = {}
    if plot is not None:
        plot = Path(plot)
        if compare:
            names = ["open-loop", "kalman"] + (["kalman-smoother"] if smooth else [])
            plots = {n: plot.with_name(f"{plot.stem}_{n}{plot.suffix or '.png'}") for n in names}
        else:
            plots = {"": plot}
    csv_path = _check_output(csv, force, "csv") if csv is not None else None
    for p in plots.values():
        _check_output(p, force, "plot")
    return csv_path, plots


def _check_output(path, force: bool, name: str) -> Path:
    """:func:`qcar_id._io.check_output`, its errors naming the parameter ``name``."""
    try:
        return check_output(path, force=force, option="{" + name + "}")
    except QcarIdError as exc:
        raise type(exc).naming(str(exc), name) from None


def check_evaluate_options(*, estimator: str = "open-loop", tune: bool = False,
                           compare: bool = False, smooth: bool = False,
                           static_load_n: float | None = None,
                           kalman_options: dict[str, Any] | None = None,
                           road_from: str | Path | None = None) -> None:
    """Refuse option values :func:`run_evaluate` cannot use, before any record is read.

    The one check of these options, for :func:`run_evaluate` and a batch that
    runs it on many records (parameters as :func:`run_evaluate` takes them).

    Raises
    ------
    UsageError
        Options that do not combine or a bad value (exit 2); messages name the parameters.
    """
    kalman = compare or estimator == "kalman"
    if estimator != "open-loop" and tune:
        raise UsageError.naming("{tune} searches the open-loop estimator's settings; drop "
                                "{estimator}", "tune", "estimator")
    if compare and tune:
        raise UsageError.naming("{compare} and {tune} do not combine; tune first, then compare "
                                "with the settings found", "compare", "tune")
    if smooth and not kalman:
        raise UsageError.naming("{smooth} applies to the Kalman estimator: add {estimator} kalman "
                                "or {compare}", "smooth", "estimator", "compare")
    if not compare:
        check_estimator(estimator)
    if static_load_n is not None and not static_load_n > 0:
        raise UsageError.naming(f"{{static_load_n}} must be > 0 N, got {static_load_n:g}",
                                "static_load_n")
    kopts = dict(kalman_options or {})
    if "road_record" in kopts:
        raise UsageError("kalman_options: give the road record as road_from")
    road_fit = kalman and kopts.get("road") == "fit"
    if road_from is not None and not road_fit:
        raise UsageError.naming("{road_from} applies to {road} fit with the Kalman estimator",
                                "road_from", "road")
    if kalman:  # every Kalman value checked now (a stand-in road for "fit": nothing fitted)
        from ..estimator.kalman import settings_from_options

        settings_from_options(**{**kopts, "road": "bandpass" if road_fit
                                 else kopts.get("road", "bandpass")})


def _run_streamed(lrec, p, settings, *, skip_s, static_load_n, csv, force, on_checks
                  ) -> EvaluateRun:
    """:func:`run_evaluate` on a record read in chunks (:func:`~.streamed.evaluate_stream`)."""
    from ..checks import check_records
    from .streamed import evaluate_stream

    findings = check_records([lrec], p)
    if on_checks is not None:
        on_checks(findings)
    if skip_s is not None:
        from ..metrics import skip_samples

        skip_samples(skip_s, fs=lrec.sample_rate_hz, n=lrec.n)
    result = evaluate_stream(lrec, p, settings, skip_s=skip_s, static_load_n=static_load_n,
                             csv=csv, force=force)
    written = (("time series", csv),) if csv is not None else ()
    return EvaluateRun("evaluate", result, written, None, tuple(findings))


def _refuse_dahl_kalman(params, structure, kalman: bool) -> None:
    """The extended Kalman filter has no Dahl bristle state: refuse ``hysteresis=`` for it,
    naming the parameter file (exit 3)."""
    if not (kalman and structure.hystereses):
        return
    from ..errors import ParameterError

    where = f"{params}: " if isinstance(params, (str, Path)) else ""
    hy = ",".join(e for e in structure.extensions if e.startswith("hysteresis="))
    raise ParameterError(f"{where}model {hy}: the Kalman estimator has no Dahl bristle state; "
                         "evaluate this model with --estimator open-loop (it integrates the "
                         "bristle along its velocity estimate)")


def evaluate_records(
    record,
    params: str | Path | QuarterCarParams | Mapping[str, float] | tuple = "thesis",
    *,
    estimator: str = "open-loop",
    settings: EstimatorSettings | None = None,
    kalman_options: Mapping[str, Any] | None = None,
    road_record=None,
    tune: bool = False,
    compare: bool = False,
    smooth: bool = False,
    skip_s: float | None = None,
    steady_state: bool | None = None,
    static_load_n: float | None = None,
    progress=None,
    on_checks: Callable[[list], None] | None = None,
) -> EvaluateRun:
    """Evaluate an estimator on a record in memory: :func:`run_evaluate` without files.

    Reads and writes nothing (the record is given, the time series stay in the result:
    :meth:`EvaluateRun.to_pandas`, :func:`~.plot.plot_estimates`).

    Parameters
    ----------
    record : Record
        With ``a_s``, ``a_u`` (m/s^2) and what to score against.
    params : str, Path, QuarterCarParams, mapping or (QuarterCarParams, ModelStructure)
        The estimators' car (SI), as :func:`qcar_id.structure.load_model` reads it.
    road_record : Record, optional
        With ``kalman_options["road"] == "fit"``: fit the road filter to this record's
        ``w`` instead of ``record``'s.
    estimator, settings, kalman_options, tune, compare, smooth, skip_s, steady_state,
    static_load_n, progress, on_checks
        As :func:`run_evaluate`.

    Returns
    -------
    EvaluateRun
        ``written`` empty.

    Raises
    ------
    UsageError
        Options that do not combine or have bad values (exit 2).
    RecordError
        A record that cannot be scored as asked (exit 3).
    ParameterError
        A model with ``hysteresis=`` for the Kalman estimator (exit 3): it has no bristle state.
    """
    p, structure, settings = _checked_model(
        params, settings, estimator=estimator, tune=tune, compare=compare, smooth=smooth,
        static_load_n=static_load_n, kalman_options=kalman_options, road_from=road_record)
    return _evaluate(record, p, structure, estimator=estimator, settings=settings,
                     kalman_options=kalman_options, road_record=road_record, tune=tune,
                     compare=compare, smooth=smooth, skip_s=skip_s, steady_state=steady_state,
                     static_load_n=static_load_n, progress=progress, on_checks=on_checks)


def _checked_model(params, settings, *, outputs: Callable[[], Any] | None = None, **options):
    """The option checks (:func:`check_evaluate_options`, ``options`` as it takes them), then
    ``outputs()`` (the output paths, before the parameter file is read), the car and its
    structure (:func:`qcar_id.structure.load_model`) and the open-loop settings: the one
    preamble of :func:`evaluate_records` and :func:`run_evaluate`.

    Returns ``(p, structure, settings)``, with ``outputs``'s result after them if given."""
    from ..structure import load_model

    check_evaluate_options(**options)
    checked = () if outputs is None else (outputs(),)
    p, structure = load_model(params)
    kalman = options.get("compare") or options.get("estimator") == "kalman"
    _refuse_dahl_kalman(params, structure, bool(kalman) and not options.get("smooth")
                        and not (options.get("kalman_options") or {}).get("lag_s"))
    return (p, structure, settings if settings is not None else EstimatorSettings(), *checked)


def _evaluate(rec, p, structure, *, estimator, settings, kalman_options, road_record, tune,
              compare, smooth, skip_s, steady_state, static_load_n, progress, on_checks
              ) -> EvaluateRun:
    """:func:`evaluate_records` on options already checked by :func:`_checked_model`."""
    from ..estimator.extended import structure_notes

    kalman = compare or estimator == "kalman"
    kopts = dict(kalman_options or {})
    road_fit = kalman and kopts.get("road") == "fit"
    model = None
    if not structure.is_linear:  # never silently the linear part of a fitted structure
        lagged = bool((kalman_options or {}).get("lag_s"))
        kname = "kalman (fixed lag)" if lagged else "kalman"
        used = (["open-loop", kname] + (["kalman-smoother"] if smooth else []) if compare
                else ["open-loop (tuned)"] if tune
                else ["kalman-smoother" if smooth else kname] if estimator == "kalman" else [estimator])
        model = {"extensions": list(structure.extensions), "parameters": dict(structure.values),
                 "notes": [n for e in used for n in structure_notes(structure, e)]}
        if static_load_n is None and structure.has("contact=unilateral"):
            static_load_n = structure.values["F_static"]
    from ..checks import check_records

    # data checks on the record read once (a sample interval written as the rate stops here)
    findings = check_records([rec], p)
    if on_checks is not None:
        on_checks(findings)
    # the skip and steady state checked before anything is computed
    if skip_s is not None:
        from ..metrics import skip_samples

        skip_samples(skip_s, fs=rec.sample_rate_hz, n=rec.n)
    check_steady_state(rec, steady_state)
    ks = fit_info = None
    if kalman:
        from ..estimator.kalman import settings_from_options

        road_rec = (road_record if road_record is not None else rec) if road_fit else None
        ks, fit_info = settings_from_options(**kopts, road_record=road_rec)
        if static_load_n is None:
            static_load_n = ks.static_load_n
    if compare:
        from .compare import compare_record

        result: Any = compare_record(rec, p, settings, ks, skip_s=skip_s, smooth=smooth,
                                     static_load_n=static_load_n, steady_state=steady_state,
                                     structure=structure)
        kind = "compare"
    else:
        if tune:
            result = tune_record(rec, p, settings, skip_s=skip_s, steady_state=steady_state,
                                 static_load_n=static_load_n, progress=progress)
            kind = "tune"
        elif estimator == "kalman":
            from dataclasses import replace

            from .compare import evaluate_kalman

            result = evaluate_kalman(rec, p, replace(ks, static_load_n=static_load_n),
                                     skip_s=skip_s, smooth=smooth, steady_state=steady_state,
                                     road_fit=fit_info, structure=structure)
            kind = "evaluate"
        else:
            from .compare import open_loop_for

            chosen = open_loop_for(rec, p, structure, settings) if estimator == "open-loop" else estimator
            result = evaluate_record(rec, p, settings, skip_s=skip_s, estimator=chosen,
                                     steady_state=steady_state, static_load_n=static_load_n)
            kind = "evaluate"
    return EvaluateRun(kind, result, (), model, tuple(findings))


def run_evaluate(
    data: str | Path,
    params: str | Path | QuarterCarParams | Mapping[str, float] = "thesis",
    *,
    group: str | None = None,
    estimator: str = "open-loop",
    settings: EstimatorSettings | None = None,
    kalman_options: Mapping[str, Any] | None = None,
    road_from: str | Path | None = None,
    tune: bool = False,
    compare: bool = False,
    smooth: bool = False,
    skip_s: float | None = None,
    steady_state: bool | None = None,
    static_load_n: float | None = None,
    csv: str | Path | None = None,
    plot: str | Path | None = None,
    force: bool = False,
    progress=None,
    on_checks: Callable[[list], None] | None = None,
    stream: bool | None = None,
) -> EvaluateRun:
    """Evaluate an estimator on a record file, as ``qcar-id evaluate`` does.

    Every option value and output path is checked before the record is
    read and anything is computed.

    Parameters
    ----------
    data : str or Path
        Record file (HDF5) with ``a_s``, ``a_u`` (m/s^2) and what to score against.
    params : str, Path, QuarterCarParams or mapping
        The estimators' car parameters (SI): preset, parameter file or values
        (:func:`qcar_id.params.load_params`).
    group : str, optional
        Record group, when the file holds several.
    estimator : str
        A registered estimator (``"open-loop"``, ``"kalman"``, ...); ignored with ``compare``.
    settings : EstimatorSettings, optional
        Open-loop settings (defaults when ``None``); the tuner's start.
    kalman_options : mapping, optional
        Keyword arguments of :func:`qcar_id.estimator.kalman.settings_from_options`
        (without ``road_record``), for ``estimator="kalman"`` and ``compare``.
    road_from : str or Path, optional
        With ``kalman_options["road"] == "fit"``: fit the road filter to this
        record file's ``w`` instead of ``data``'s.
    tune : bool
        Search the open-loop settings (:func:`~.tune.tune_record`).
    compare : bool
        Score open loop and Kalman side by side
        (:func:`~.compare.compare_record`).
    smooth : bool
        Kalman: score the offline smoother (with ``compare``: an extra column).
    skip_s : float, optional
        Start-up transient excluded from the scores, s (default: see
        :func:`~.scoring.evaluate_record`).
    steady_state : bool, optional
        Dwell records: score the periodic steady state (``None``: when whole cycles).
    static_load_n : float, optional
        Static wheel load for the lift-off flags, N (default ``(m_s + m_u) g``).
    csv : str or Path, optional
        Write the time series (estimates beside measurements, lift-off flags) here.
    plot : str or Path, optional
        Write actual vs estimated ``w``, ``w'``, ``F_t``, ``F_d`` (PNG) here; with
        ``compare`` one figure per estimator beside it (``<stem>_<estimator>.png``).
    force : bool
        Replace outputs that exist.
    progress : qcar_id._progress.Steps, optional
        Told of the tuner's finished stages (``tune``); None: silent.
    on_checks : callable, optional
        Called with the data-check findings (a list of
        :class:`~qcar_id.checks.Finding`) as soon as the record is read and
        checked, before the estimate (``qcar-id evaluate`` prints them on stderr).
    stream : bool, optional
        Read the record in chunks and keep no time series
        (:func:`~.streamed.evaluate_stream`: bounded memory, the same scores to
        round-off).  ``None``: for a record longer than
        :data:`~.streamed.STREAM_ABOVE_S` when the run allows it (the open-loop
        estimator of a linear model, no tuner, comparison, Kalman or plot, not
        a dwell scored in steady state); ``True`` there only.

    Returns
    -------
    EvaluateRun

    Raises
    ------
    UsageError
        Options that do not combine or have bad values, outputs that cannot
        be written (exit 2).
    InputError
        An unreadable record or parameter file (exit 3).
    RecordError
        A record that cannot be scored as asked (exit 3).
    """
    from ..records import read_record

    p, structure, settings, (csv_path, plots) = _checked_model(
        params, settings, estimator=estimator, tune=tune, compare=compare, smooth=smooth,
        static_load_n=static_load_n, kalman_options=kalman_options, road_from=road_from,
        outputs=lambda: evaluate_outputs(csv, plot, compare=compare, smooth=smooth, force=force))
    kalman = compare or estimator == "kalman"
    streamable = (estimator == "open-loop" and not (tune or compare or kalman or plots)
                  and structure.is_linear and steady_state is not True)
    if stream and not streamable:
        raise UsageError.naming("{stream} evaluates the open-loop estimator of a linear model "
                                "in chunks: it does not combine with a tuner, a comparison, "
                                "the Kalman estimator, a plot or a steady state", "stream")
    if stream is not False and streamable:
        from ..stream import open_record
        from .streamed import STREAM_ABOVE_S

        lrec = open_record(data, group)
        chained = estimate_chain(lrec)
        if stream and chained:
            raise UsageError.naming(
                f"{lrec.label}: {{stream}} cannot put the estimates through the import's "
                "zero-phase operations (" + "; ".join(f"{k}: {c.describe()}" for k, c in
                                                      chained.items())
                + ") in chunks; evaluate it whole", "stream")
        if ((stream or lrec.duration_s > STREAM_ABOVE_S) and not chained
                and not check_steady_state(lrec, None)):
            return _run_streamed(lrec, p, settings, skip_s=skip_s, static_load_n=static_load_n,
                                 csv=csv_path, force=force, on_checks=on_checks)
    rec = read_record(data, group)
    road_fit = kalman and dict(kalman_options or {}).get("road") == "fit"
    road_rec = (read_record(road_from) if road_from is not None else None) if road_fit else None
    run = _evaluate(rec, p, structure, estimator=estimator, settings=settings,
                    kalman_options=kalman_options, road_record=road_rec, tune=tune,
                    compare=compare, smooth=smooth, skip_s=skip_s, steady_state=steady_state,
                    static_load_n=static_load_n, progress=progress, on_checks=on_checks)
    kind, result, model, findings = run.kind, run.result, run.model, run.checks
    if compare:
        figures = {n: (result.results[n], result.liftoff[n], out) for n, out in plots.items()}
    else:
        est = run.estimates
        figures = {n: (est, est.liftoff, out) for n, out in plots.items()}
    written: list[tuple[str, Path]] = []
    from .._io import all_or_none, atomic_path, with_units

    # a Ctrl-C while the figures are drawn leaves no CSV without its figures
    with all_or_none(csv_path, *(f[2] for f in figures.values())):
        if csv_path is not None:
            with atomic_path(csv_path, force=force) as tmp:
                df = run.to_pandas()
                with_units(df, series_units(df.columns)).to_csv(tmp, index=False,
                                                                float_format="%.9g")
            written.append(("time series", csv_path))
        for res, lo, out in figures.values():
            plot_estimates(res, path=out, force=force, liftoff=lo)
            written.append(("plot", out))
    return EvaluateRun(kind, result, tuple(written), model, tuple(findings))
