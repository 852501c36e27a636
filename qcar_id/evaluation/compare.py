"""Several estimators scored side by side on one record, and the Kalman one on the scoring path.

:func:`evaluate_kalman` scores the Kalman estimator through the same path as
the open-loop one (:func:`~.scoring.evaluate_record`: the same references, AC
coupling of ``F_t``, skip and metrics), so the two results are the same
:class:`~.scoring.EstimateResult` objects.  :func:`compare_record` runs both on
one record, with the tire lift-off flags of each (:class:`CompareResult`;
its text is :func:`~.text.compare_report`).  :func:`ft_floor` says how much of
an ``F_t`` error is the ``F_d`` error.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..estimator.kalman import KalmanEstimator, KalmanSettings, SmoothedKalman, kalman_for_record
from ..liftoff import LiftoffResult, detect_liftoff, static_load
from ..params import QuarterCarParams
from ..records import Record
from .scoring import EstimateResult, evaluate_record

__all__ = ["CompareResult", "compare_record", "evaluate_kalman", "ft_floor", "liftoff_for"]


def evaluate_kalman(record: Record, params: QuarterCarParams,
                    settings: KalmanSettings | None = None, *, skip_s: float | None = None,
                    smooth: bool = False, steady_state: bool | None = None,
                    road_fit: dict[str, Any] | None = None, structure=None):
    """Run the Kalman estimator on ``record`` and score it like the open-loop one.

    Parameters
    ----------
    record : Record
        Needs ``a_s``, ``a_u`` (m/s^2).
    params : QuarterCarParams
        The estimator's model of the car (SI units).
    settings : KalmanSettings, optional
        ``None`` levels are derived from the record's accelerations; its
        ``static_load_n`` (N) sets the lift-off flags' static wheel load.
    skip_s : float, optional
        Start-up transient excluded from the scores, s (as
        :func:`~.scoring.evaluate_record`).
    smooth : bool
        Score the offline smoothed estimates (:meth:`KalmanEstimator.smooth`)
        instead of the real-time filter's.
    steady_state : bool, optional
        As :func:`~.scoring.evaluate_record`.
    road_fit : dict, optional
        The road fit of :func:`settings_from_options` (``settings`` holds its
        filter): noted in the result and its document (``road_fit``).
    structure : ModelStructure, optional
        The fitted structure: the filter runs on the linear part; with
        ``contact=unilateral`` its estimates are held while the tire is off the road
        (:class:`qcar_id.estimator.extended.ContactHold`).

    Returns
    -------
    qcar_id.evaluation.EstimateResult
    """
    est = kalman_for_record(record, params, settings)
    obj = _contact(SmoothedKalman(est) if smooth else _kalman(est, structure), structure)
    res = evaluate_record(record, params, None, skip_s=skip_s, estimator=obj,
                          steady_state=steady_state, static_load_n=est.settings.static_load_n)
    if road_fit:
        note = (f"road filter fitted to {road_fit['from']}: order {road_fit['order']}, "
                f"{road_fit['band_hz'][0]:.3g}-{road_fit['band_hz'][1]:.3g} Hz")
        res = replace(res, notes=res.notes + (note,), extra={**res.extra, "road_fit": dict(road_fit)})
    return res


def _kalman(est, structure):
    """The filter ``est``, extended with ``structure``'s forces when it has any (not for a
    fixed lag: that form stays linear)."""
    if (structure is None or set(structure.extensions) <= {"contact=unilateral"}
            or est.settings.lag_s > 0):
        return est
    from ..estimator.extended import ExtendedKalman

    return ExtendedKalman(est, structure)


def _contact(est, structure):
    """``est`` with the lost-contact rule when ``structure`` has ``contact=unilateral``."""
    if structure is None or not structure.has("contact=unilateral"):
        return est
    from ..estimator.extended import ContactHold

    return ContactHold(est, structure.values["F_static"])


def open_loop_for(record: Record, params: QuarterCarParams, structure=None, settings=None):
    """The open-loop estimator for ``record``: ``"open-loop"`` (the registered, linear one), or
    with the extensions of ``structure`` when it has any
    (:class:`qcar_id.estimator.extended.ExtendedOpenLoop`)."""
    if structure is None or structure.is_linear:
        return "open-loop"
    from ..estimator.extended import ExtendedOpenLoop

    fc = {record.channel_attrs.get(c, {}).get("lowpass_hz") for c in ("a_s", "a_u")}
    lowpass_hz = fc.pop() if len(fc) == 1 else None  # one import low-pass on both
    return ExtendedOpenLoop(params, structure, fs=record.sample_rate_hz, settings=settings,
                            lowpass_hz=lowpass_hz)


def liftoff_for(result, params: QuarterCarParams, static_load_n: float | None = None
                ) -> LiftoffResult:
    """Lift-off flags of an evaluate result's ``F_t`` estimate.

    Parameters
    ----------
    result : qcar_id.evaluation.EstimateResult
        Its ``estimates["F_t"]`` (N) and ``fs`` (Hz).
    params : QuarterCarParams
        For the default static load ``(m_s + m_u) g``.
    static_load_n : float, optional
        Static wheel load, N.

    Returns
    -------
    LiftoffResult
    """
    load = static_load(params) if static_load_n is None else float(static_load_n)
    return detect_liftoff(result.estimates["F_t"], static_load_n=load, fs=result.fs)


@dataclass(frozen=True)
class CompareResult:
    """Several estimators scored on one record (same references, skip, metrics)."""

    record: str
    """``file:group`` of the record."""
    results: dict[str, Any]
    """Per estimator name, its :class:`~qcar_id.evaluation.EstimateResult`."""
    liftoff: dict[str, LiftoffResult] = field(default_factory=dict)
    """Per estimator name, its tire lift-off flags."""

    @property
    def names(self) -> list[str]:
        return list(self.results)

    def metrics_frame(self):
        """``db`` of each scored estimate (rows) per estimator (columns), as a DataFrame."""
        import pandas as pd

        return pd.DataFrame({n: {k: m["db"] for k, m in r.metrics.items()}
                             for n, r in self.results.items()})

    def to_pandas(self):
        """Time series: ``t``, each measured estimate, then ``<name>_hat_<estimator>``
        (as compared) per estimator, and ``liftoff_<estimator>`` (0/1)."""
        import pandas as pd

        first = next(iter(self.results.values()))
        cols: dict[str, np.ndarray] = {"t": first.t}
        for k in ("w", "w_dot", "F_t", "F_d"):
            if k in first.measured:
                cols[k] = first.measured[k]
            for n, r in self.results.items():
                if k in r.compared or k in r.estimates:
                    cols[f"{k}_hat_{n}"] = r.compared.get(k, r.estimates[k])
        for n, lo in self.liftoff.items():
            cols[f"liftoff_{n}"] = lo.flags.astype(np.int8)
        return pd.DataFrame(cols)

    def differences_db(self, base: str | None = None) -> dict[str, dict[str, float]]:
        """Per other estimator and estimate: its dB minus ``base``'s (negative: better).

        Parameters
        ----------
        base : str, optional
            The estimator subtracted (default the first, ``"open-loop"``).

        Returns
        -------
        dict of str to dict of str to float
            Estimator name to estimate to difference, dB.
        """
        names = self.names
        base = names[0] if base is None else base
        ref = self.results[base].metrics
        return {n: {k: r.metrics[k]["db"] - ref[k]["db"] for k in r.metrics if k in ref}
                for n, r in self.results.items() if n != base}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: each estimator's evaluate document, the differences, lift-off."""
        return {"schema": "qcar-id.compare/1", "record": self.record,
                "estimators": {n: r.to_dict() for n, r in self.results.items()},
                "difference_db": self.differences_db(),
                "liftoff": {n: lo.to_dict() for n, lo in self.liftoff.items()}}

    def to_json(self) -> str:
        from .._io import dumps

        return dumps(self.to_dict())

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> CompareResult:
        """The inverse of :meth:`to_dict` (each estimator by :meth:`EstimateResult.from_dict`;
        ``difference_db`` is computed from them again)."""
        from ..errors import InputError

        if doc.get("schema") != "qcar-id.compare/1":
            raise InputError(f"not a compare document (schema {doc.get('schema')!r})")
        results = {n: EstimateResult.from_dict(d) for n, d in doc["estimators"].items()}
        lo = {n: LiftoffResult.from_dict(d, fs=results[n].fs, samples=results[n].n)
              for n, d in (doc.get("liftoff") or {}).items()}
        return cls(record=doc["record"], results=results, liftoff=lo)

    def report(self) -> str:
        """The side-by-side table: :func:`~.text.compare_report`."""
        from .text import compare_report

        return compare_report(self)

    def plot(self, ax=None, *, path=None, force: bool = True):
        """dB per estimate and estimator (:func:`~.plot.plot_compare`); returns the figure."""
        from .plot import plot_compare

        return plot_compare(self, ax=ax, path=path, force=force)


def compare_record(record: Record, params: QuarterCarParams, open_loop_settings=None,
                   kalman_settings: KalmanSettings | None = None, *,
                   skip_s: float | None = None, smooth: bool = False,
                   static_load_n: float | None = None,
                   steady_state: bool | None = None, lags_s: tuple[float, ...] = (),
                   structure=None) -> CompareResult:
    """Score the open-loop and the Kalman estimator (and its smoothed form) on one record.

    Parameters
    ----------
    record : Record
    params : QuarterCarParams
        The model both estimators use.
    open_loop_settings : qcar_id.estimator.EstimatorSettings, optional
        Defaults when ``None``.
    kalman_settings : KalmanSettings, optional
        Derived from the record when ``None``.
    skip_s, steady_state
        As :func:`~.scoring.evaluate_record` (the same for both).
    smooth : bool
        Add the offline smoothed Kalman estimates as a column.
    lags_s : tuple of float
        Add a fixed-lag Kalman column per lag (s), named ``kalman-lag-<L>s``.
    static_load_n : float, optional
        Static wheel load for the lift-off flags, N (``(m_s + m_u) g``).
    structure : ModelStructure, optional
        The fitted structure: the open-loop estimator uses its extensions
        (:class:`qcar_id.estimator.extended.ExtendedOpenLoop`), the Kalman one its linear part
        (with ``contact=unilateral`` both hold their estimates while the tire is off the road).

    Returns
    -------
    CompareResult
    """
    if static_load_n is None and kalman_settings is not None:
        static_load_n = kalman_settings.static_load_n
    ol_est = open_loop_for(record, params, structure, open_loop_settings)
    ol = evaluate_record(record, params, open_loop_settings, skip_s=skip_s,
                         estimator=ol_est, steady_state=steady_state,
                         static_load_n=static_load_n)
    skip = ol.skip_s
    est = kalman_for_record(record, params, kalman_settings)
    kw = dict(skip_s=skip, steady_state=steady_state, static_load_n=static_load_n)
    res = {"open-loop": ol, "kalman": evaluate_record(
        record, params, None, estimator=_contact(_kalman(est, structure), structure), **kw)}
    for lag in lags_s:
        lk = KalmanEstimator(params, fs=record.sample_rate_hz,
                             settings=replace(est.settings, lag_s=float(lag)))
        res[f"kalman-lag-{lag:g}s"] = evaluate_record(record, params, None,
                                                      estimator=_contact(lk, structure), **kw)
    if smooth:
        res["kalman-smoother"] = evaluate_record(
            record, params, None, estimator=_contact(SmoothedKalman(est), structure), **kw)
    lo = {n: r.liftoff for n, r in res.items()}
    return CompareResult(record.label, res, lo)


def ft_floor(result) -> dict[str, float] | None:
    """How much of an ``F_t`` estimate's error is its ``F_d`` error (force balance).

    Summing the equations of motion gives ``F_t = m_s a_s + m_u a_u + b_sf
    x_s' - F_d``, so from measured accelerations an ``F_t`` error is an
    ``F_d`` error of the opposite sign.

    Parameters
    ----------
    result : qcar_id.evaluation.EstimateResult
        A run that estimated ``F_t`` and ``F_d`` on a record that measures both.

    Returns
    -------
    dict or None
        ``correlation`` of the ``F_t`` error with minus the ``F_d`` error (-1..1)
        and ``fd_error_on_F_t_db``: Eq. 5.1 of the ``F_d`` error against the
        measured ``F_t``, dB; ``None`` when either is missing or unscored.
    """
    from ..metrics import rms_error_db, skip_samples

    need = ("F_t", "F_d")
    if not all(k in result.compared and k in result.metrics for k in need):
        return None
    i0 = skip_samples(result.skip_s, fs=result.fs, n=result.n)
    e_ft = (result.compared["F_t"] - result.measured["F_t"])[i0:]
    e_fd = (result.compared["F_d"] - result.measured["F_d"])[i0:]
    ft = result.measured["F_t"][i0:]
    if not (np.any(e_ft) and np.any(e_fd)):
        return None
    return {"correlation": float(np.corrcoef(e_ft, -e_fd)[0, 1]),
            "fd_error_on_F_t_db": float(rms_error_db(ft - e_fd, ft))}
