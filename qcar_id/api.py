"""The front door's functions besides fitting (``qcar_id.validate``, ``qcar_id.evaluate``, ...).

``import qcar_id`` loads none of this; the package's ``__getattr__`` imports this module on
first use of one of its names, and this module imports the heavy parts (CasADi, h5py,
scipy) inside each function.  The command line calls the same functions, so a result
here is the document ``qcar-id ... --json`` prints.  Fitting is :mod:`qcar_id.fit.front`
(``qcar_id.fit(...)``, ``qcar_id.load_fit``), re-exported here.
"""

from __future__ import annotations

from .fit.front import fit, fit_structure, load_fit, records_of, split_parameters

__all__ = ["evaluate", "fit", "fit_structure", "load_fit", "simulate_random", "simulate_sweep",
           "split_parameters", "validate", "validate_fits"]


def validate(fit, records, *, channels=None, offsets: bool | None = None, hold: str | None = None):
    """Validate a fitted model on records it did not see (:func:`qcar_id.fit.validate.validate_records`).

    Parameters
    ----------
    fit : FitResult, path, mapping, preset or QuarterCarParams
        The model; a fit result (or its file) also gives the channels, hold and offsets.
    records : Record, path, or sequence of them
    channels, offsets, hold
        Override the fit's settings.

    Returns
    -------
    ValidateResult
    """
    from .fit.validate import validate_records

    spec = fit.to_dict() if hasattr(fit, "to_dict") and hasattr(fit, "solver") else fit
    return validate_records(spec, records_of(records), channels=channels, offsets=offsets, hold=hold)


def validate_fits(fits, records, *, channels=None, offsets: bool | None = None,
                  suggest: bool = False):
    """What ``qcar-id validate`` computes: one fit validated, or several side by side, and
    the extensions most likely missing.

    Parameters
    ----------
    fits : sequence of (path, mapping, preset or QuarterCarParams)
        One fit (:func:`qcar_id.fit.validate.validate_records`), or several scored on the
        same records (:func:`qcar_id.fit.compare.compare_fits`).
    records : Record, path, or sequence of them
    channels : sequence of str, optional
        Channels scored (default: the first fit's).
    offsets : bool, optional
        Estimate constant offsets (default: as each fit did).
    suggest : bool
        Also rank the search library's extensions by the score test at the first fit on
        these records (:func:`qcar_id.fit.search.suggest_extensions`: the two largest).

    Returns
    -------
    result : ValidateResult or ModelComparison
    suggestions : list of dict or None
        The score test's rows with ``suggest`` (``extension``, ``score``, ``p_value``), else
        ``None``.
    """
    from .fit.validate import validate_records

    fits, recs = list(fits), records_of(records)
    if len(fits) > 1:
        from .fit.compare import compare_fits

        result = compare_fits(fits, recs, channels=channels, offsets=offsets)
    else:
        result = validate_records(fits[0], recs, channels=channels, offsets=offsets)
    suggestions = None
    if suggest:
        from .fit.search import suggest_extensions

        suggestions = suggest_extensions(fits[0], recs)
    return result, suggestions


def evaluate(records, params="thesis", *, estimator: str = "open-loop", **options):
    """Estimate road input and tire force from a record and score them (no files written).

    Parameters
    ----------
    records : Record or path
        One record (a path is read) with ``a_s``, ``a_u`` (m/s^2).
    params : FitResult, path, mapping, preset or QuarterCarParams
        The estimators' car, SI.
    estimator : str
        A registered estimator: ``"open-loop"``, ``"kalman"``, ...
    **options
        As :func:`qcar_id.evaluation.run.evaluate_records` (``compare``, ``tune``,
        ``skip_s``, ``kalman_options``, ...).

    Returns
    -------
    EvaluateRun
        ``to_dict()`` is the document ``qcar-id evaluate --json`` prints; ``to_pandas()``
        the time series.
    """
    from .errors import UsageError
    from .evaluation.run import evaluate_records

    recs = records_of(records)
    if len(recs) != 1:
        raise UsageError(f"evaluate() takes one record, got {len(recs)}")
    spec = params.to_dict() if hasattr(params, "to_dict") and hasattr(params, "solver") else params
    return evaluate_records(recs[0], spec, estimator=estimator, **options)


def simulate_random(params="thesis", *, sensors=None, positions: bool = False, model=None,
                    **settings):
    """A random-input record of the car (thesis tests 1-3), simulated exactly from rest.

    Parameters
    ----------
    params : preset, path, mapping or QuarterCarParams
    sensors : SensorSettings, optional
        Sensor effects (default none).
    positions : bool
        Also record ``x_s``, ``x_u`` (m).
    model : ModelStructure, optional
        Extensions of the car.
    **settings
        Fields of :class:`qcar_id.simulate.RandomSettings`: ``duration_s`` (s), ``fs`` (Hz),
        ``w_rms`` (m), ``seed``, ...

    Returns
    -------
    Record
    """
    from .params import load_params
    from .simulate import RandomSettings, SensorSettings, random_record

    return random_record(load_params(params), RandomSettings(**settings),
                         sensors if sensors is not None else SensorSettings(),
                         positions=positions, structure=model)


def simulate_sweep(params="thesis", **options):
    """Sine-dwell records of the car (:func:`qcar_id.simulate.sweep_records`; default +-2 mm,
    3 to 19 Hz in 1 Hz steps).

    Returns
    -------
    list of Record
    """
    from .params import load_params
    from .simulate import sweep_records

    return sweep_records(load_params(params), **options)
