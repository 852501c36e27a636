"""The Kalman estimator in ``qcar-id evaluate``, and both estimators side by side.

:func:`evaluate_kalman` scores the Kalman estimator through the same path as
the open-loop one (:func:`qcar_id.estimator.evaluate_record`: the same
references, AC coupling of ``F_t``, skip and metrics), so the two results are
the same :class:`~qcar_id.estimator.EstimateResult` objects.
:func:`compare_record` runs both on one record, with the tire lift-off flags
of each, and :func:`compare_report` prints the side-by-side table.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..errors import RecordError, UsageError
from ..estimator import ESTIMATORS, evaluate_record, register_estimator
from ..estimator.evaluate import unscored_text
from ..liftoff import LiftoffResult, detect_liftoff, liftoff_report, static_load
from ..params import QuarterCarParams
from ..records import Record
from .filter import KalmanEstimator, KalmanSettings

__all__ = [
    "CompareResult",
    "SmoothedKalman",
    "compare_record",
    "compare_report",
    "evaluate_kalman",
    "kalman_for_record",
    "liftoff_for",
    "liftoff_report",
    "report_section",
    "settings_from_options",
]

_LABELS = {"w": "w", "w_dot": "w'", "F_t": "F_t", "F_d": "F_d"}


_DERIVED = {"noise_a_s": "--noise-a-s", "noise_a_u": "--noise-a-u", "road_scale": "--road-rms",
            "fd_scale": "--fd-rms"}


def kalman_for_record(record: Record, params: QuarterCarParams,
                      settings: KalmanSettings | None = None) -> KalmanEstimator:
    """A Kalman estimator whose ``None`` levels are derived from ``record``'s accelerations.

    Parameters
    ----------
    record : Record
        Needs ``a_s`` and ``a_u``, m/s^2; their spectra give every level of
        ``settings`` left ``None`` (:func:`~.filter.design`).
    params : QuarterCarParams
        The estimator's model of the car (SI units).
    settings : KalmanSettings, optional
        Defaults when ``None``.

    Returns
    -------
    KalmanEstimator

    Raises
    ------
    RecordError
        The record lacks ``a_s`` or ``a_u``, or a level must be derived from
        an acceleration that is constant (no spectrum to derive it from).
    """
    a_s, a_u = record.require("a_s", "a_u", purpose="the Kalman estimator")
    s = settings if settings is not None else KalmanSettings()
    need = [k for k in _DERIVED if getattr(s, k) is None]
    if need:
        for name, a in (("a_s", a_s), ("a_u", a_u)):
            a = np.asarray(a, dtype=float)
            if a.size and np.ptp(a) == 0:
                raise RecordError(
                    f"{record.label}: {name} is constant ({float(a[0]):g} m/s^2 in all {a.size} "
                    f"samples): the Kalman estimator derives its levels ({', '.join(need)}) from "
                    "the acceleration spectra; give them explicitly "
                    f"({' '.join(_DERIVED[k] for k in need)})")
    return KalmanEstimator(params, fs=record.sample_rate_hz, settings=s, a_s=a_s, a_u=a_u)


class SmoothedKalman:
    """The offline (fixed-interval smoothed) form of a :class:`KalmanEstimator`, batch only."""

    name = "kalman-smoother"

    def __init__(self, est: KalmanEstimator) -> None:
        self.kalman = est

    def estimate(self, a_s, a_u, F_c=None) -> dict[str, np.ndarray]:
        """:meth:`KalmanEstimator.smooth` (uses the whole record: not real time).

        Parameters
        ----------
        a_s, a_u : array_like
            Accelerations, m/s^2.
        F_c : array_like, optional
            Control force, N.

        Returns
        -------
        dict of str to ndarray
            ``w`` (m), ``w_dot`` (m/s), ``F_t``, ``F_d`` (N) and the bias
            estimates (m/s^2).
        """
        return self.kalman.smooth(a_s, a_u, F_c)

    def settings_dict(self) -> dict[str, Any]:
        d = self.kalman.settings_dict()
        d["smoothed"] = True
        return d

    def describe(self) -> str:
        return self.kalman.describe() + ", smoothed offline (RTS)"


def _factory(params, *, fs, settings=None):
    # for make_estimator("kalman"): every level must be given (no record here)
    return KalmanEstimator(params, fs=fs, settings=settings)


if "kalman" not in ESTIMATORS:
    register_estimator("kalman", _factory)


def evaluate_kalman(record: Record, params: QuarterCarParams,
                    settings: KalmanSettings | None = None, *, skip_s: float | None = None,
                    smooth: bool = False, steady_state: bool | None = None,
                    road_fit: dict[str, Any] | None = None):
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
        :func:`qcar_id.estimator.evaluate_record`).
    smooth : bool
        Score the offline smoothed estimates (:meth:`KalmanEstimator.smooth`)
        instead of the real-time filter's.
    steady_state : bool, optional
        As :func:`qcar_id.estimator.evaluate_record`.
    road_fit : dict, optional
        The road fit of :func:`settings_from_options` (``settings`` holds its
        filter): noted in the result and its document (``road_fit``).

    Returns
    -------
    qcar_id.estimator.EstimateResult
    """
    est = kalman_for_record(record, params, settings)
    obj = SmoothedKalman(est) if smooth else est
    res = evaluate_record(record, params, None, skip_s=skip_s, estimator=obj,
                          steady_state=steady_state, static_load_n=est.settings.static_load_n)
    if road_fit:
        note = (f"road filter fitted to {road_fit['from']}: order {road_fit['order']}, "
                f"{road_fit['band_hz'][0]:.3g}-{road_fit['band_hz'][1]:.3g} Hz")
        res = replace(res, notes=res.notes + (note,), extra={**res.extra, "road_fit": dict(road_fit)})
    return res


def settings_from_options(*, road: str = "bandpass", road_band: str | None = None,
                          road_order: int = 6, road_f0_hz: float = 3.0, road_zeta: float = 0.7,
                          iso_class: str = "C", speed_m_s: float = 20.0,
                          road_record: Record | None = None, road_rms: float | None = None,
                          fd: str = "lowpass", fd_hz: float = 2.0, fd_rms: float | None = None,
                          noise_a_s: float | None = None, noise_a_u: float | None = None,
                          bias: bool = True, static_load_n: float | None = None,
                          lag_s: float = 0.0) -> tuple[KalmanSettings, dict[str, Any]]:
    """:class:`KalmanSettings` from command-line values (``qcar-id evaluate``).

    Every value is checked before the road filter is fitted (``road="fit"``).

    Parameters
    ----------
    road : str
        A road model of :data:`~.filter.ROAD_MODELS`, or ``"fit"``: a band-pass
        road filter fitted (:func:`~.filter.fit_road_filter`) to the spectrum
        of ``road_record``'s ``w``.
    road_band : str, optional
        Band-pass road edges ``"LO,HI"``, Hz (default 0.5,15).
    road_order : int
        Total order of the band-pass road (even, >= 4).
    road_f0_hz, road_zeta : float
        Natural frequency (Hz) and damping ratio of the second-order road.
    iso_class : str
        ISO 8608 road class A-H.
    speed_m_s : float
        Vehicle speed of the ISO 8608 road, m/s.
    road_record : Record, optional
        The record whose ``w`` ``road="fit"`` fits (needs >= 10 s).
    road_rms : float, optional
        Road level: RMS of ``w``, m (random walk: intensity of ``w''``,
        m/s^2/sqrt(Hz)); ``None``: fitted to the acceleration spectra.
    fd : str
        ``F_d`` model of :data:`~.filter.FD_MODELS`.
    fd_hz : float
        ``F_d`` model corner, Hz.
    fd_rms : float, optional
        ``F_d`` level, RMS N; ``None``: fitted to the acceleration spectra.
    noise_a_s, noise_a_u : float, optional
        Accelerometer noise standard deviations, m/s^2; ``None``: from the
        spectral floor.
    bias : bool
        Estimate accelerometer bias states.
    static_load_n : float, optional
        Static wheel load for the lift-off flags, N.
    lag_s : float
        Fixed-lag smoothing, s.

    Returns
    -------
    settings : KalmanSettings
    info : dict
        The road fit (``order``, ``band_hz`` in Hz, ``rms_m`` in m,
        ``residual_db``, ``from``: the record's label); empty without one.

    Raises
    ------
    UsageError
        A bad option value (exit 2).
    RecordError
        ``road="fit"`` on a record whose ``w`` is missing, too short or flat (exit 3).
    """
    from . import filter as _filter

    kw: dict[str, Any] = {}
    if road_band is not None:
        try:
            lo, hi = (float(x) for x in road_band.split(","))
        except ValueError:
            raise UsageError(f"--road-band must be LO,HI in Hz, got {road_band!r}") from None
        kw["band_hz"] = (lo, hi)
    # validate every value first (a placeholder road for "fit"), then fit
    s = KalmanSettings(road="bandpass" if road == "fit" else road, band_order=road_order,
                       road_f0_hz=road_f0_hz, road_zeta=road_zeta, iso_class=iso_class,
                       speed_m_s=speed_m_s, road_scale=road_rms, fd=fd, fd_corner_hz=fd_hz,
                       fd_scale=fd_rms, bias=bias, noise_a_s=noise_a_s, noise_a_u=noise_a_u,
                       static_load_n=static_load_n, lag_s=lag_s, **kw)
    info: dict[str, Any] = {}
    if road == "fit":
        if road_record is None:
            raise UsageError("--road fit needs a record that measures w (the evaluated one or --road-from)")
        (w,) = road_record.require("w", purpose="fitting the road filter (--road fit)")
        try:
            filt, info = _filter.fit_road_filter(w, fs=road_record.sample_rate_hz)
        except UsageError as exc:
            raise RecordError(f"{road_record.label}: --road fit: {exc}") from None
        info["from"] = road_record.label
        # the settings say what was used: the fitted band and order, not the placeholder's
        s = replace(s, road="fit", road_filter=filt, band_hz=tuple(info["band_hz"]),
                    band_order=int(info["order"]))
    return s, info


def liftoff_for(result, params: QuarterCarParams, static_load_n: float | None = None
                ) -> LiftoffResult:
    """Lift-off flags of an evaluate result's ``F_t`` estimate.

    Parameters
    ----------
    result : qcar_id.estimator.EstimateResult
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
    """Per estimator name, its :class:`~qcar_id.estimator.EstimateResult`."""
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


def compare_record(record: Record, params: QuarterCarParams, open_loop_settings=None,
                   kalman_settings: KalmanSettings | None = None, *,
                   skip_s: float | None = None, smooth: bool = False,
                   static_load_n: float | None = None,
                   steady_state: bool | None = None, lags_s: tuple[float, ...] = ()
                   ) -> CompareResult:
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
        As :func:`qcar_id.estimator.evaluate_record` (the same for both).
    smooth : bool
        Add the offline smoothed Kalman estimates as a column.
    lags_s : tuple of float
        Add a fixed-lag Kalman column per lag (s), named ``kalman-lag-<L>s``.
    static_load_n : float, optional
        Static wheel load for the lift-off flags, N (``(m_s + m_u) g``).

    Returns
    -------
    CompareResult
    """
    if static_load_n is None and kalman_settings is not None:
        static_load_n = kalman_settings.static_load_n
    ol = evaluate_record(record, params, open_loop_settings, skip_s=skip_s,
                         estimator="open-loop", steady_state=steady_state,
                         static_load_n=static_load_n)
    skip = ol.skip_s
    est = kalman_for_record(record, params, kalman_settings)
    kw = dict(skip_s=skip, steady_state=steady_state, static_load_n=static_load_n)
    res = {"open-loop": ol, "kalman": evaluate_record(record, params, None, estimator=est, **kw)}
    for lag in lags_s:
        lk = KalmanEstimator(params, fs=record.sample_rate_hz,
                             settings=replace(est.settings, lag_s=float(lag)))
        res[f"kalman-lag-{lag:g}s"] = evaluate_record(record, params, None, estimator=lk, **kw)
    if smooth:
        res["kalman-smoother"] = evaluate_record(record, params, None,
                                                 estimator=SmoothedKalman(est), **kw)
    lo = {n: r.liftoff for n, r in res.items()}
    return CompareResult(record.label, res, lo)


def compare_report(result: CompareResult) -> str:
    """The side-by-side table (pure): Eq. 5.1 dB per estimate and estimator.

    Parameters
    ----------
    result : CompareResult

    Returns
    -------
    str
        The table, the differences to the first estimator (dB), the lift-off
        line of each, and the notes.
    """
    names = result.names
    if not names:
        raise UsageError("nothing to compare")
    base = names[0]
    first = result.results[base]
    lines = [f"record     {result.record}",
             f"scored     {first.n / first.fs - first.skip_s:g} s after skipping "
             f"{first.skip_s:g} s ({first.fs:g} Hz)"]
    for n in names:
        lines.append(f"{n:<16}{result.results[n].description}")
    lines.append("")
    w = max(12, *(len(n) + 2 for n in names))
    head = f"{'Estimate':<10}" + "".join(f"{n:>{w}}" for n in names)
    head += "".join(f"{'d(' + n + ')':>{w + 4}}" for n in names[1:])
    lines.append(head)
    keys = [k for k in ("w", "w_dot", "F_t", "F_d") if k in first.metrics]
    diffs = result.differences_db(base)
    for k in keys:
        row = f"{_LABELS[k]:<10}"
        for n in names:
            m = result.results[n].metrics.get(k)
            row += f"{m['db']:>{w - 3}.1f} dB" if m else f"{'-':>{w}}"
        for n in names[1:]:
            d = diffs[n].get(k)
            row += f"{d:>+{w + 1}.1f} dB" if d is not None else f"{'-':>{w + 4}}"
        lines.append(row)
    if not keys:
        lines.append(f"(nothing to score: {unscored_text(first.unscored) or 'no reference'})")
    lines += ["", f"RMS error = Eq. 5.1, 10 log10(mean(e^2)/mean(p^2)); d(...) = that estimator's "
              f"dB minus {base}'s (negative: better)."]
    if "kalman-smoother" in names:
        lines.append("kalman-smoother uses the whole record (future samples too): offline only.")
    for n, lo in result.liftoff.items():
        lines.append(f"{n}: {liftoff_report(lo)}")
    notes = sorted({x for r in result.results.values() for x in r.notes})
    lines += [f"note: {x}" for x in notes]
    return "\n".join(lines)


def ft_floor(result) -> dict[str, float] | None:
    """How much of an ``F_t`` estimate's error is its ``F_d`` error (force balance).

    Summing the equations of motion gives ``F_t = m_s a_s + m_u a_u + b_sf
    x_s' - F_d``, so from measured accelerations an ``F_t`` error is an
    ``F_d`` error of the opposite sign.

    Parameters
    ----------
    result : qcar_id.estimator.EstimateResult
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


def report_section(doc, record: Record, params: QuarterCarParams, figdir, figs: list,
                   *, heading: str = "Closed-loop (Kalman) against open-loop estimator",
                   params_label: str = "true") -> dict[str, Any]:
    """A report section comparing both estimators on ``record`` (for :mod:`qcar_id.report`).

    Writes a heading, the side-by-side table, the lift-off lines and the
    Kalman estimator's actual-vs-estimated figure into ``doc``
    (:class:`qcar_id.document.Document`); the figure is drawn in ``figdir``
    and appended to ``figs``.

    Parameters
    ----------
    doc : qcar_id.document.Document
        The report being written.
    record : Record
        The record both estimators run on (``a_s``, ``a_u`` in m/s^2).
    params : QuarterCarParams
        The model both use, SI units.
    figdir : str or Path
        Folder of the figure.
    figs : list of Path
        Figures of the report; the new one is appended.
    heading : str
        Section heading.
    params_label : str
        How the text names ``params`` (``"true"``, ``"fitted"``).

    Returns
    -------
    dict
        The numbers (JSON-ready): ``metrics_db``, ``difference_db`` (dB),
        ``liftoff``, ``kalman_settings``, ``m_s_minus_20pct_F_t_db``,
        ``broadband_fd_F_t_db``.
    """
    from pathlib import Path

    from ..estimator import plot_estimates

    res = compare_record(record, params, smooth=True, lags_s=(0.5,))
    doc.heading(heading)
    ol, ka = res.results["open-loop"], res.results["kalman"]
    doc.para(
        f"The thesis recommends a closed-loop, disturbance-accommodating observer (sec. 6.2). "
        f"qcar-id's estimator is a steady-state Kalman filter on the quarter car augmented with a road "
        f"shaping filter, a disturbance-force model and accelerometer bias states, its noise "
        f"and excitation levels derived from the record ({ka.description}). Both estimators "
        f"use the {params_label} parameters and are scored identically on `{record.label}` "
        f"(Eq. 5.1, {ka.skip_s:g} s skipped). The fixed-lag column also uses the next 0.5 s of "
        f"measurements (a real-time loop answers 0.5 s late); the smoothed column uses the "
        f"whole record (offline only).")
    names = res.names
    diffs = res.differences_db()
    rows = []
    for k in ("w", "w_dot", "F_t", "F_d"):
        if k not in ol.metrics:
            continue
        row = [_LABELS[k]] + [f"{res.results[n].metrics[k]['db']:.1f}" for n in names]
        row += [f"{diffs[n][k]:+.1f}" for n in names[1:]]
        rows.append(row)
    doc.table(["estimate"] + [f"{n} (dB)" for n in names] + [f"{n} - open-loop (dB)" for n in names[1:]],
              rows, "Eq. 5.1 error of each estimator, same record and scoring")
    doc.bullets([f"{n}: {liftoff_report(lo)}" for n, lo in res.liftoff.items()])
    floor = ft_floor(ka)
    if floor is not None:
        oracle = evaluate_kalman(record, params, KalmanSettings(
            road_scale=float(np.std(record.channels["w"])),
            fd_scale=float(np.std(record.channels["F_d"]))), skip_s=ka.skip_s)
        floor["oracle_F_t_db"] = oracle.metrics["F_t"]["db"]
        doc.para(
            "Why the real-time `F_t` stops here: adding the two equations of motion gives "
            "`F_t = m_s a_s + m_u a_u + b_sf x_s' - F_d` (Eq. 3.13 with Eq. 3.12), so with both "
            "accelerations measured, an error in `F_t` is an error in `F_d` with the sign "
            f"turned: here their correlation is {floor['correlation']:.3f}, and the `F_d` error "
            f"alone, on `F_t`'s scale, is {floor['fd_error_on_F_t_db']:.1f} dB against "
            f"{ka.metrics['F_t']['db']:.1f} dB for `F_t`. A force on the sprung mass and a tire "
            "force look alike below the sprung mode, so no estimator from `a_s`, `a_u` beats "
            "the `F_d` it can resolve. Given the excitation levels taken from the recorded "
            "`w` and `F_d` instead of fitted to the accelerations, the real-time filter scores "
            f"{floor['oracle_F_t_db']:.1f} dB on `F_t`: its shaping filters are of the kinds "
            "that made the record, so a steady-state Kalman filter is close to the best causal "
            "(minimum-variance) estimate here, and better tuning gains little; only estimates "
            "that wait for later samples (the lag and smoother columns) go further, to the "
            "thesis's rig figure of -21.8 dB and past it.")
    # model error: m_s 20 % low, matched and broadband F_d models, open loop alike
    p_bad = params.replace(m_s=0.8 * params.m_s)
    skip = ka.skip_s
    bad = {"open-loop": evaluate_record(record, p_bad, None, skip_s=skip, estimator="open-loop"),
           "kalman": evaluate_kalman(record, p_bad, skip_s=skip),
           "kalman, F_d markov 10 Hz": evaluate_kalman(
               record, p_bad, KalmanSettings(fd="markov", fd_corner_hz=10.0), skip_s=skip)}
    good_bb = evaluate_kalman(record, params, KalmanSettings(fd="markov", fd_corner_hz=10.0),
                              skip_s=skip)
    ft = {n: r.metrics["F_t"]["db"] for n, r in bad.items() if "F_t" in r.metrics}
    if len(ft) == 3:
        doc.para(
            f"Model error: with `m_s` 20 % below the {params_label} value in both estimators, "
            "`F_t` scores "
            f"{ft['open-loop']:.1f} dB open loop, {ft['kalman']:.1f} dB with the Kalman "
            f"estimator's matched 2 Hz `F_d` model, and {ft['kalman, F_d markov 10 Hz']:.1f} dB "
            "with a broadband `F_d` model (`--fd markov --fd-hz 10`), which lets `F_d` absorb the "
            "model error as the disturbance-accommodating idea of sec. 6.2 intends; with the "
            f"{params_label} parameters the broadband model gives "
            f"{good_bb.metrics['F_t']['db']:.1f} dB. The Kalman "
            "estimator leans on the model more than the open-loop one: use identified parameters, "
            "or the broadband `F_d` model when they are in doubt.")
    path = Path(figdir) / "estimates_kalman.png"
    plot_estimates(ka, path)
    figs.append(path)
    doc.figure(path, "Actual and Kalman-estimated w, w', F_t, F_d (real-time form)")
    return {"metrics_db": {n: {k: m["db"] for k, m in r.metrics.items()} for n, r in res.results.items()},
            "difference_db": diffs, "liftoff": {n: lo.to_dict() for n, lo in res.liftoff.items()},
            "kalman_settings": ka.settings,
            "m_s_minus_20pct_F_t_db": ft,
            "broadband_fd_F_t_db": good_bb.metrics.get("F_t", {}).get("db"),
            "F_t_floor": floor}
