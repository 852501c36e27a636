"""Scoring an estimator on a record, as thesis sec. 5.4 / Table 5-3 does.

Each estimate the record can score is compared with its measurement after a
start-up transient of ``skip_s`` seconds:

* ``w`` against the measured ``w``;
* ``w_dot`` against the measured ``w_dot``, or, when the record has ``w`` but
  no ``w_dot``, against the derivative of the interpolating cubic spline of
  ``w`` (:func:`qcar_id.excitation.derivative`);
* ``F_t`` against the measured ``F_t``; when the load cells are AC-coupled
  (dataset attribute ``ac_coupling_hz`` on ``F_t``) the estimate is first
  high-passed the same way (first-order Butterworth at that corner,
  ``scipy.signal.butter(1, fc, "highpass", fs=fs)``, the filter qcar-id's
  sensor model applies), so both see the same missing low band;
* ``F_d`` against the measured ``F_d`` when the channel is present and not
  identically zero.

A measured channel with zero power after the skip cannot be scored (Eq. 5.1
divides by its power) and is listed in the notes.  Scores are Eq. 5.1 (dB),
Eq. 5.2 (percent, ``100 * 10**(dB/20)``) and MATLAB-style fit percent
(:mod:`qcar_id.metrics`).  Table 5-3's percent column (61.3/46.3/33.6 %)
does not follow from its dB column (-9.8/-15.4/-21.8 dB give 32.4/17.0/8.1 %
through Eq. 5.2); qcar-id implements the equations.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import RecordError, UsageError
from ..liftoff import LiftoffResult, detect_liftoff, liftoff_report, static_load
from ..metrics import score, skip_samples
from ..params import QuarterCarParams
from ..records import Record
from .openloop import SCORED, EstimatorSettings, OpenLoopEstimator

__all__ = [
    "DEFAULT_SKIP_S",
    "ESTIMATORS",
    "default_skip_s",
    "EstimateResult",
    "TuneResult",
    "check_steady_state",
    "evaluate_record",
    "evaluate_report",
    "check_estimator",
    "make_estimator",
    "plot_estimates",
    "register_estimator",
    "tune_record",
    "tune_report",
    "unscored_text",
]

#: Default start-up transient excluded from the scores, s.  A record that
#: starts at rest with an accelerometer bias switches the bias on at t = 0;
#: the default integrator (0.3 Hz, zeta 0.7) settles that step in about 5 s.
#: Records shorter than twice this (sine dwells) skip their first half instead.
DEFAULT_SKIP_S = 5.0


def default_skip_s(duration_s: float) -> float:
    """The automatic skip: :data:`DEFAULT_SKIP_S`, or half a record shorter than twice that.

    Parameters
    ----------
    duration_s : float
        Record length, s.

    Returns
    -------
    float
        Skip, s.
    """
    return DEFAULT_SKIP_S if duration_s >= 2 * DEFAULT_SKIP_S else duration_s / 2

#: Thesis names of the scored estimates, for tables.
LABELS = {"w": "w", "w_dot": "w'", "F_t": "F_t", "F_d": "F_d"}
UNITS = {"w": "m", "w_dot": "m/s", "F_t": "N", "F_d": "N"}

#: Estimator factories by name: ``factory(params, fs=..., settings=...) -> estimator``.
ESTIMATORS: dict[str, Callable[..., Any]] = {}


def register_estimator(name: str, factory: Callable[..., Any]) -> None:
    """Make an estimator available to :func:`evaluate_record` and ``--estimator NAME``.

    ``factory(params, fs=fs, settings=settings)`` must return an object with
    ``estimate(a_s, a_u, F_c) -> dict`` (at least ``w``, ``w_dot``, ``F_t``,
    ``F_d`` as arrays), ``name`` (str), ``settings_dict() -> dict`` and
    ``describe() -> str``; ``settings=None`` means its defaults.

    Parameters
    ----------
    name : str
        The name for ``--estimator`` and :func:`make_estimator`.
    factory : callable
        ``factory(params, fs=fs, settings=settings)``: ``params`` a
        :class:`~qcar_id.params.QuarterCarParams` (SI), ``fs`` in Hz.
    """
    ESTIMATORS[name] = factory


def _open_loop(params, *, fs, settings=None):
    return OpenLoopEstimator(params, fs=fs, settings=settings)


register_estimator("open-loop", _open_loop)


def check_estimator(name: str) -> None:
    """Raise :class:`UsageError` naming every estimator when ``name`` is not registered.

    The built-in Kalman estimator registers itself when :mod:`qcar_id.kalman.compare`
    is imported; it is imported here first, so the message lists it too.
    """
    if name not in ESTIMATORS:
        from ..kalman import compare as _kalman  # noqa: F401 - registers "kalman"
    if name not in ESTIMATORS:
        raise UsageError(f"unknown estimator {name!r}; known: {', '.join(sorted(ESTIMATORS))}")


def make_estimator(name: str, params: QuarterCarParams, *, fs: float, settings=None):
    """Build a registered estimator by name.

    Parameters
    ----------
    name : str
        A name of :data:`ESTIMATORS`.
    params : QuarterCarParams
        The estimator's model of the car, SI units.
    fs : float
        Sample rate, Hz.
    settings : object, optional
        The estimator's settings (its defaults when ``None``).

    Returns
    -------
    object
        The estimator (batch interface, see :func:`register_estimator`).

    Raises
    ------
    UsageError
        An unknown name.
    """
    check_estimator(name)
    return ESTIMATORS[name](params, fs=fs, settings=settings)


@dataclass(frozen=True)
class EstimateResult:
    """Estimates of one record, their measurements and their scores.

    Attributes
    ----------
    record : str
        ``file:group`` of the record.
    fs : float
        Sample rate, Hz.
    estimates : dict of str to ndarray
        Every series the estimator returned (SI units), full length.
    compared : dict of str to ndarray
        For each scored estimate, the estimate as compared (``F_t`` high-passed
        like AC-coupled load cells), full length.
    measured : dict of str to ndarray
        The measurement each scored estimate was compared with, full length.
    metrics : dict of str to dict
        Per scored estimate: ``db`` (Eq. 5.1), ``percent`` (Eq. 5.2),
        ``fit_percent`` (MATLAB-style), over samples ``skip:``.
    estimator : str
        Estimator name (``"open-loop"``).
    settings : dict
        The estimator's settings.
    description : str
        One-line description of the settings.
    skip_s : float
        Start-up transient excluded from the scores, s.
    params : dict
        The estimator's car parameters, SI units.
    notes : tuple of str
        How each reference was formed, what could not be scored.
    liftoff : LiftoffResult or None
        Tire lift-off flags of the ``F_t`` estimate (static wheel load plus
        ``F_t`` <= 0, N); ``None`` when the estimator gives no ``F_t``.
    unscored : dict of str to str
        Per estimate that was not scored, why: ``"not measured"``,
        ``"zero after the skip"`` or ``"not estimated"``.
    extra : dict
        Further JSON-ready facts of the run, merged into :meth:`to_dict`
        (e.g. ``road_fit``: the Kalman road filter fitted to a record's ``w``).
    """

    record: str
    fs: float
    estimates: dict[str, np.ndarray]
    compared: dict[str, np.ndarray]
    measured: dict[str, np.ndarray]
    metrics: dict[str, dict[str, float]]
    estimator: str
    settings: dict[str, Any]
    description: str
    skip_s: float
    params: dict[str, float]
    notes: tuple[str, ...] = field(default_factory=tuple)
    liftoff: LiftoffResult | None = None
    unscored: dict[str, str] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(next(iter(self.estimates.values())))

    @property
    def t(self) -> np.ndarray:
        """Sample times, s."""
        return np.arange(self.n) / self.fs

    @property
    def samples_scored(self) -> int:
        """Number of samples the scores cover (after the skip)."""
        return self.n - skip_samples(self.skip_s, fs=self.fs, n=self.n)

    def to_dict(self) -> dict[str, Any]:
        """The scores and settings as a plain dict (no time series).

        Returns
        -------
        dict
            ``schema``, ``record``, ``estimator``, ``settings``,
            ``description``, ``skip_s`` (s), ``samples_scored``, ``params``
            (SI), ``metrics`` (per estimate ``db``, ``percent``,
            ``fit_percent``), ``unscored``, ``notes``; ``liftoff`` when
            flagged; and the entries of :attr:`extra`.
        """
        d = {
            "schema": "qcar-id.evaluate/1",
            "record": self.record,
            "estimator": self.estimator,
            "settings": dict(self.settings),
            "description": self.description,
            "skip_s": self.skip_s,
            "samples_scored": self.samples_scored,
            "params": dict(self.params),
            "metrics": {k: dict(v) for k, v in self.metrics.items()},
            "unscored": dict(self.unscored),
            "notes": list(self.notes),
        }
        if self.liftoff is not None:
            d["liftoff"] = self.liftoff.to_dict()
        d.update(self.extra)
        return d

    def to_json(self) -> str:
        """Strict JSON document: ``metrics.<name>.db``, ``.percent``, ``.fit_percent``, ``settings``."""
        from .._io import dumps

        return dumps(self.to_dict())

    def to_pandas(self):
        """Time series as a DataFrame.

        Returns
        -------
        pandas.DataFrame
            ``t`` (s), then per estimate ``<name>`` (measured, when scored) and
            ``<name>_hat`` (the estimate as compared), SI units; with lift-off
            flags also ``F_total_hat`` (static wheel load + estimated ``F_t``,
            N) and ``liftoff`` (0/1).
        """
        import pandas as pd

        cols: dict[str, np.ndarray] = {"t": self.t}
        for k in SCORED:
            if k in self.measured:
                cols[k] = self.measured[k]
                cols[f"{k}_hat"] = self.compared[k]
            elif k in self.estimates:
                cols[f"{k}_hat"] = self.estimates[k]
        if self.liftoff is not None:
            cols["F_total_hat"] = self.liftoff.static_load_n + np.asarray(self.estimates["F_t"])
            cols["liftoff"] = self.liftoff.flags.astype(np.int8)
        return pd.DataFrame(cols)

    def metrics_frame(self):
        """The scores as a DataFrame indexed by estimate."""
        import pandas as pd

        return pd.DataFrame.from_dict(self.metrics, orient="index")


#: Warm-up of the steady-state evaluation of a dwell record, s.
WARMUP_S = 30.0


def _whole_cycles(record: Record) -> bool:
    f = record.frequency_hz
    if not f:
        return False
    cycles = f * record.duration_s
    return abs(cycles - round(cycles)) < 1e-6 * max(1.0, cycles) and round(cycles) >= 1


def check_steady_state(record: Record, steady_state: bool | None) -> bool:
    """Whether a record is scored in its periodic steady state (see :func:`evaluate_record`).

    Parameters
    ----------
    record : Record
        The record to score.
    steady_state : bool or None
        The request: ``None`` chooses (on for a dwell of whole cycles).

    Returns
    -------
    bool

    Raises
    ------
    UsageError
        ``steady_state=True`` on a record that is not a dwell of whole cycles.
    """
    whole = _whole_cycles(record)
    if steady_state is None:
        return whole
    if steady_state and not whole:
        raise UsageError(f"{record.label}: steady state needs a sine-dwell record of whole cycles "
                         f"(attribute frequency_hz; {record.duration_s:g} s at "
                         f"{record.frequency_hz} Hz)")
    return bool(steady_state)


def _references(record: Record, notes: list[str]) -> dict[str, np.ndarray]:
    fs = record.sample_rate_hz
    ref: dict[str, np.ndarray] = {}
    if "w" in record:
        ref["w"] = record["w"]
    if "w_dot" in record:
        ref["w_dot"] = record["w_dot"]
    elif "w" in record:
        from ..excitation import derivative

        ref["w_dot"] = derivative(record["w"], fs=fs)
        notes.append("w' measured: derivative of the cubic spline through w (no w_dot channel)")
    if "F_t" in record:
        ref["F_t"] = record["F_t"]
    if "F_d" in record:
        ref["F_d"] = record["F_d"]
    return ref


def evaluate_record(
    record: Record,
    params: QuarterCarParams,
    settings: Any = None,
    *,
    skip_s: float | None = None,
    estimator: str | Any = "open-loop",
    steady_state: bool | None = None,
    static_load_n: float | None = None,
) -> EstimateResult:
    """Run an estimator on a record and score every estimate the record can score.

    Parameters
    ----------
    record : Record
        Needs ``a_s`` and ``a_u`` (m/s^2); ``F_c`` is used when present.
    params : QuarterCarParams
        The estimator's model of the car.
    settings : EstimatorSettings or other, optional
        Settings of the estimator (its defaults when ``None``).
    skip_s : float, optional
        Start-up transient excluded from the scores, s.  ``None``: 5 s, or
        half the record when it is shorter than 10 s (:func:`default_skip_s`).
    estimator : str or object
        A registered estimator name (``"open-loop"``), or an estimator
        instance with the batch interface (then ``settings`` is ignored).
    steady_state : bool, optional
        Score the periodic steady state of a sine-dwell record: the record
        (whole cycles of its ``frequency_hz``) is fed to the estimator
        repeatedly, at least :data:`WARMUP_S` seconds, and the last pass is
        scored, as a running real-time estimator would see it (Figures
        5-3..5-10); the skip then defaults to 0.  ``None``: on for a dwell
        record that holds whole cycles; a dwell that does not is scored
        from rest, with a note saying so.
    static_load_n : float, optional
        Static wheel load for the tire lift-off flags, N (default
        ``(m_s + m_u) g``, :func:`qcar_id.liftoff.static_load`).

    Returns
    -------
    EstimateResult
        With notes on how each reference was formed, what was not scored
        and why, and when the scored span still holds the start-up
        transient (a record shorter than ``2 * DEFAULT_SKIP_S`` with the
        automatic skip).

    Raises
    ------
    RecordError
        The record lacks ``a_s`` or ``a_u`` (exit 3).
    UsageError
        A skip that leaves no samples, an unknown estimator.
    """
    a_s, a_u = record.require("a_s", "a_u", purpose="the estimator")
    fs = record.sample_rate_hz
    F_c = record.channels.get("F_c")
    auto_steady = steady_state is None
    steady_state = check_steady_state(record, steady_state)
    auto_skip = skip_s is None
    if skip_s is None:
        skip_s = 0.0 if steady_state else default_skip_s(record.duration_s)
    k0 = skip_samples(skip_s, fs=fs, n=record.n)
    if static_load_n is not None and not (np.isfinite(static_load_n) and static_load_n > 0):
        raise UsageError(f"static wheel load must be positive and finite, got {static_load_n!r} N")
    est = make_estimator(estimator, params, fs=fs, settings=settings) if isinstance(estimator, str) \
        else estimator
    notes: list[str] = []
    if steady_state:
        reps = max(2, int(np.ceil(WARMUP_S / record.duration_s)) + 1)
        tiled = [np.tile(x, reps) if x is not None else None for x in (a_s, a_u, F_c)]
        full = est.estimate(*tiled)
        out = {k: np.asarray(v)[-record.n:] for k, v in full.items()}
        notes.append(f"periodic steady state: the dwell fed {reps} times, the last pass scored")
    else:
        out = full = est.estimate(a_s, a_u, F_c)
        f = record.frequency_hz
        if auto_steady and f:
            # a dwell whose length is not whole cycles cannot be repeated seamlessly
            notes.append(f"dwell at {f:g} Hz: {record.n} samples hold {f * record.duration_s:.4g} "
                         "cycles, not whole cycles, so its periodic steady state cannot be formed: "
                         f"scored from rest after skipping {skip_s:g} s, start-up transient included "
                         "(a dwell of whole cycles is scored in steady state)")
        elif auto_skip and record.duration_s < 2 * DEFAULT_SKIP_S:
            notes.append(f"record of {record.duration_s:g} s, shorter than {2 * DEFAULT_SKIP_S:g} s: "
                         f"the automatic skip is half of it ({skip_s:g} s), so the {record.n - k0} "
                         f"samples scored ({(record.n - k0) / fs:g} s) still hold the estimator's "
                         f"start-up transient (the default skip is {DEFAULT_SKIP_S:g} s); "
                         "the scores are pessimistic: give --skip or a longer record")
    ref = _references(record, notes)
    compared: dict[str, np.ndarray] = {}
    measured: dict[str, np.ndarray] = {}
    metrics: dict[str, dict[str, float]] = {}
    unscored: dict[str, str] = {}
    for k in SCORED:
        if k not in ref:
            unscored[k] = "not measured"
            continue
        if k not in out:
            unscored[k] = "not estimated"
            continue
        m = ref[k]
        if not np.any(m[k0:]):
            notes.append(f"{k} not scored: the measured {k} is zero after the skip")
            unscored[k] = "zero after the skip"
            continue
        e = np.asarray(out[k], dtype=float)
        if k == "F_t" and record.ft_ac_coupling_hz:
            from scipy import signal

            fc = record.ft_ac_coupling_hz
            sos = signal.butter(1, fc, btype="highpass", fs=fs, output="sos")
            # filter the whole (warm-up included) series so the load-cell filter is settled too
            e = signal.sosfilt(sos, np.asarray(full[k], dtype=float))[-record.n:]
            notes.append(f"F_t estimate high-passed at {fc:g} Hz like the AC-coupled load cells")
        compared[k] = e
        measured[k] = m
        metrics[k] = score(e, m, fs=fs, skip_s=skip_s)
    missing = [k for k in SCORED if k not in ref]
    if missing:
        notes.append(f"not measured, not scored: {', '.join(missing)}")
    lo = None
    if "F_t" in out:
        load = static_load(params) if static_load_n is None else float(static_load_n)
        lo = detect_liftoff(np.asarray(out["F_t"], dtype=float), static_load_n=load, fs=fs)
    return EstimateResult(
        record=record.label, fs=fs, estimates={k: np.asarray(v) for k, v in out.items()},
        compared=compared, measured=measured, metrics=metrics,
        estimator=getattr(est, "name", type(est).__name__), settings=est.settings_dict(),
        description=est.describe(), skip_s=float(skip_s), params=params.to_dict(),
        notes=tuple(notes), liftoff=lo, unscored=unscored,
    )


def unscored_text(unscored: dict[str, str]) -> str:
    """Why estimates were not scored, grouped by reason: ``"w, w' measured but zero after
    the skip; F_d not measured"``.

    Parameters
    ----------
    unscored : dict of str to str
        Estimate name to reason (:attr:`EstimateResult.unscored`).

    Returns
    -------
    str
    """
    words = {"zero after the skip": "measured but zero after the skip"}
    groups: dict[str, list[str]] = {}
    for k, why in unscored.items():
        groups.setdefault(why, []).append(LABELS.get(k, k))
    return "; ".join(f"{', '.join(ks)} {words.get(why, why)}" for why, ks in groups.items())


def evaluate_report(result: EstimateResult) -> str:
    """The scores as text in the shape of Table 5-3 (pure).

    Parameters
    ----------
    result : EstimateResult

    Returns
    -------
    str
        Header, one row per scored estimate (dB, Eq. 5.2 %, fit %), the
        notes and, when flagged, the tire lift-off line.
    """
    lines = [
        f"record     {result.record}",
        f"estimator  {result.estimator}: {result.description}",
        f"scored     {result.n / result.fs - result.skip_s:g} s after skipping {result.skip_s:g} s "
        f"({result.fs:g} Hz)",
        "",
        f"{'Estimate':<10}{'RMS error':>12}{'RMS %':>10}{'fit %':>10}",
    ]
    for k, m in result.metrics.items():
        lines.append(f"{LABELS.get(k, k):<10}{m['db']:>9.1f} dB{m['percent']:>8.1f} %{m['fit_percent']:>8.1f} %")
    if not result.metrics:
        lines.append(f"(nothing to score: {unscored_text(result.unscored) or 'no reference'})")
    lines += ["", "RMS error = Eq. 5.1, 10 log10(mean(e^2)/mean(p^2)); RMS % = Eq. 5.2 "
              "(= 100*10^(dB/20)); Table 5-3's % column does not follow from its dB column."]
    lines += [f"note: {n}" for n in result.notes]
    if result.liftoff is not None:
        lines.append(liftoff_report(result.liftoff))
    return "\n".join(lines)


def plot_estimates(result: EstimateResult, path: str | Path, *, force: bool = True,
                   zoom_s: float = 2.0, liftoff=None) -> Path:
    """Actual vs estimated ``w``, ``w'``, ``F_t``, ``F_d`` (like Figures 4-4..4-19, 5-12..5-15).

    One row per estimate; left the whole scored span, right a ``zoom_s`` s
    window in its middle; the error ``measured - estimate`` in grey.  An
    estimate without a measurement is drawn alone.  Only consumes ``result``
    (and ``liftoff``, a :class:`qcar_id.liftoff.LiftoffResult`: its flagged
    spans are shaded on every row, where the linear estimates are invalid).

    Parameters
    ----------
    result : EstimateResult
        What to draw (``w`` in mm, ``w'`` in m/s, forces in N, time in s).
    path : str or Path
        Output file (PNG).
    force : bool
        Replace an existing file.
    zoom_s : float
        Width of the zoomed window, s.
    liftoff : LiftoffResult, optional
        Lift-off flags to shade (none when ``None``).

    Returns
    -------
    Path
        The written path (PNG, written atomically).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .._io import save_figure

    names = [k for k in SCORED if k in result.measured or k in result.estimates]
    t = result.t
    k0 = skip_samples(result.skip_s, fs=result.fs, n=result.n)
    mid = 0.5 * (t[k0] + t[-1])
    half = min(zoom_s, t[-1] - t[k0]) / 2
    lo, hi = mid - half, mid + half
    zsel = (t >= lo) & (t <= hi)
    scale = {"w": 1e3, "w_dot": 1.0, "F_t": 1.0, "F_d": 1.0}
    ylab = {"w": "w (mm)", "w_dot": "w' (m/s)", "F_t": "F_t (N)", "F_d": "F_d (N)"}
    fig, axes = plt.subplots(len(names), 2, figsize=(12, 2.4 * len(names) + 0.8), squeeze=False,
                             gridspec_kw={"width_ratios": [2, 1]})
    for row, k in zip(axes, names, strict=True):
        g = scale[k]
        est = result.compared.get(k, result.estimates[k]) * g
        meas = result.measured.get(k)
        for ax, sel in ((row[0], slice(k0, None)), (row[1], zsel)):
            if meas is not None:
                ax.plot(t[sel], meas[sel] * g, color="k", lw=0.8, label=LABELS[k])
                ax.plot(t[sel], (meas[sel] * g - est[sel]), color="0.6", lw=0.6, label="error")
            ax.plot(t[sel], est[sel], color="tab:red", lw=0.8, ls="--", label=LABELS[k] + " hat")
            ax.grid(True, lw=0.3)
            if liftoff is not None and liftoff.count:
                start, stop = (t[k0], t[-1]) if sel is not zsel else (lo, hi)
                spans = [(max(a0, start), min(a1, stop)) for a0, a1 in liftoff.intervals_s
                         if a1 > start and a0 < stop]
                for a0, a1 in spans[:500]:
                    ax.axvspan(a0, a1, color="tab:orange", alpha=0.3, lw=0)
        row[0].set_ylabel(ylab[k])
        m = result.metrics.get(k)
        title = f"{LABELS[k]}: {m['db']:.1f} dB, {m['percent']:.1f} %" if m else f"{LABELS[k]}: not scored"
        row[0].set_title(title, fontsize=9, loc="left")
        row[1].set_title(f"zoom {lo:.1f}-{hi:.1f} s", fontsize=9, loc="left")
        row[0].legend(fontsize=7, loc="upper right", ncol=3)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    sup = f"{result.record}: {result.estimator}, {result.description}"
    if liftoff is not None:
        sup += (f"\ntire lift-off (shaded): {liftoff.count} samples, static load "
                f"{liftoff.static_load_n:.0f} N" if liftoff.count else
                f"\nno tire lift-off (static load {liftoff.static_load_n:.0f} N)")
    fig.suptitle(sup, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, force=force)


# --- tuning -----------------------------------------------------------------

#: Estimates whose mean dB the tuner minimises (``F_d`` is left out: the rig
#: has no measured disturbance force and open loop does not recover it).
TUNE_TARGETS: tuple[str, ...] = ("w", "w_dot", "F_t")
_BREAKS = (0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0)
_ZETAS = (0.3, 0.5, 0.7, 1.0)
_HP_HZ = (0.05, 0.1, 0.2, 0.5)
_HP_ZETAS = (0.5, 0.7, 1.0)


@dataclass(frozen=True)
class TuneResult:
    """Outcome of :func:`tune_record`.

    Attributes
    ----------
    best : EstimateResult
        The evaluation with the best settings.
    candidates : list of (dict, dict, float)
        Every setting tried: settings, scores in dB per target, objective
        (mean dB over the scored targets, lower is better), in search order.
    targets : tuple of str
        The estimates the objective averages.
    """

    best: EstimateResult
    candidates: list[tuple[dict[str, Any], dict[str, float], float]]
    targets: tuple[str, ...]

    @property
    def settings(self) -> EstimatorSettings:
        """The best settings."""
        return EstimatorSettings.from_dict(self.best.settings)

    def to_dict(self) -> dict[str, Any]:
        d = self.best.to_dict()
        d["tune"] = {
            "targets": list(self.targets),
            "objective": "mean dB (Eq. 5.1) over the scored targets",
            "evaluated": len(self.candidates),
            "candidates": [{"settings": s, "db": m, "objective": o} for s, m, o in self.candidates],
        }
        return d

    def to_json(self) -> str:
        from .._io import dumps

        return dumps(self.to_dict())

    def to_pandas(self):
        """One row per candidate: settings columns, ``db_<target>`` and ``objective``."""
        import pandas as pd

        rows = [{**s, **{f"db_{k}": v for k, v in m.items()}, "objective": o}
                for s, m, o in self.candidates]
        return pd.DataFrame(rows)


def tune_record(
    record: Record,
    params: QuarterCarParams,
    base: EstimatorSettings | None = None,
    *,
    skip_s: float | None = None,
    breaks_hz=_BREAKS,
    zetas=_ZETAS,
    hp_hz=_HP_HZ,
    hp_zetas=_HP_ZETAS,
    steady_state: bool | None = None,
    max_rounds: int = 8,
    static_load_n: float | None = None,
) -> TuneResult:
    """Search break frequency, zeta and acceleration high-pass on a record.

    The integrator type, pre-warp and far poles stay as in ``base``.  Three
    stages, each scored by the mean dB of ``w``, ``w'``, ``F_t`` (those the
    record measures): (1) the grid ``breaks_hz x zetas`` without high-pass;
    (2) for the three best of (1), every high-pass (none; single at
    ``hp_hz``; complex at ``hp_hz x hp_zetas``); (3) a pattern search from
    the best: break and high-pass frequencies x0.8 / x1.25, zetas -0.1 / +0.1,
    one coordinate at a time, while the objective improves by 1e-3 dB (at
    most ``max_rounds`` rounds).
    Scores are in-sample: check tuned settings on a second record.

    Parameters
    ----------
    record : Record
        Needs ``a_s``, ``a_u`` (m/s^2) and a measured ``w`` or ``F_t``.
    params : QuarterCarParams
        The estimator's model of the car, SI units.
    base : EstimatorSettings, optional
        Start, and the integrator type, pre-warp and far poles kept.
    skip_s : float, optional
        Start-up transient excluded from the scores, s (as :func:`evaluate_record`).
    breaks_hz : sequence of float
        Integrator break frequencies of stage 1, Hz.
    zetas : sequence of float
        Integrator damping ratios of stage 1 (complex integrator).
    hp_hz : sequence of float
        High-pass break frequencies of stage 2, Hz.
    hp_zetas : sequence of float
        High-pass damping ratios of stage 2 (complex high-pass).
    steady_state : bool, optional
        As :func:`evaluate_record`.
    max_rounds : int
        Most rounds of the pattern search.
    static_load_n : float, optional
        Static wheel load for the lift-off flags, N.

    Returns
    -------
    TuneResult
        The best evaluation and every candidate (settings, dB per target,
        mean dB objective).

    Raises
    ------
    RecordError
        The record measures none of ``w``, ``w_dot``, ``F_t``, or every one it
        measures is zero after the skip (nothing to score).
    """
    base = base or EstimatorSettings()
    targets = tuple(k for k in TUNE_TARGETS if k in record or (k == "w_dot" and "w" in record))
    if not targets:
        raise RecordError(f"{record.label}: --tune needs a measured w or F_t to score against; "
                          f"the record has {', '.join(record.channels)}")
    seen: dict[tuple, tuple[EstimateResult, float]] = {}
    order: list[tuple] = []

    def run(s: EstimatorSettings) -> float:
        key = tuple(sorted(s.to_dict().items()))
        if key not in seen:
            r = evaluate_record(record, params, s, skip_s=skip_s, steady_state=steady_state,
                                static_load_n=static_load_n)
            dbs = [r.metrics[k]["db"] for k in targets if k in r.metrics]
            if not dbs and not seen:
                # what is scored depends on the measurements only: the same for every setting
                why = unscored_text({k: v for k, v in r.unscored.items() if k in targets})
                raise RecordError(f"{record.label}: --tune has nothing to score against: {why}")
            obj = float(np.mean(dbs)) if dbs else float("inf")
            seen[key] = (r, obj if not np.isnan(obj) else float("inf"))
            order.append(key)
        return seen[key][1]

    zetas_used = zetas if base.integrator == "complex" else (base.zeta,)
    breaks_used = breaks_hz if base.integrator != "ideal" else (base.break_hz,)
    stage1 = []
    for b, z in itertools.product(breaks_used, zetas_used):
        s = replace(base, break_hz=b, zeta=z, highpass="none")
        stage1.append((run(s), s))
    stage1.sort(key=lambda x: x[0])
    hps = [("none", base.hp_hz, base.hp_zeta)] + [("single", h, base.hp_zeta) for h in hp_hz] + \
        [("complex", h, z) for h in hp_hz for z in hp_zetas]
    stage2 = []
    for _, s0 in stage1[:3]:
        for kind, h, z in hps:
            s = replace(s0, highpass=kind, hp_hz=h, hp_zeta=z)
            stage2.append((run(s), s))
    best_obj, best = min(stage2, key=lambda x: x[0])
    # (3) pattern search: one coordinate at a time, best improving move, until none
    for _ in range(max_rounds):
        moves = []
        if best.integrator != "ideal":
            moves += [replace(best, break_hz=_r3(best.break_hz * f)) for f in (0.8, 1.25)]
        if best.integrator == "complex":
            moves += [replace(best, zeta=round(best.zeta + d, 6)) for d in (-0.1, 0.1)
                      if best.zeta + d > 0]
        if best.highpass != "none":
            moves += [replace(best, hp_hz=_r3(best.hp_hz * f)) for f in (0.8, 1.25)]
        if best.highpass == "complex":
            moves += [replace(best, hp_zeta=round(best.hp_zeta + d, 6)) for d in (-0.1, 0.1)
                      if best.hp_zeta + d > 0]
        scored = [(run(m), m) for m in moves]
        if not scored:
            break
        o, m = min(scored, key=lambda x: x[0])
        if o >= best_obj - 1e-3:
            break
        best_obj, best = o, m
    best_key = tuple(sorted(best.to_dict().items()))
    cands = []
    for key in order:
        r, o = seen[key]
        cands.append((dict(key), {k: r.metrics[k]["db"] for k in targets if k in r.metrics}, o))
    return TuneResult(best=seen[best_key][0], candidates=cands, targets=targets)


def _r3(x: float) -> float:
    return float(f"{x:.3g}")


def _short(st: EstimatorSettings) -> tuple[str, str]:
    integ = {"ideal": "ideal", "single": f"single {st.break_hz:g} Hz",
             "complex": f"complex {st.break_hz:g} Hz z {st.zeta:g}"}[st.integrator]
    hp = {"none": "none", "single": f"single {st.hp_hz:g} Hz",
          "complex": f"complex {st.hp_hz:g} Hz z {st.hp_zeta:g}"}[st.highpass]
    return integ, hp


def tune_report(result: TuneResult, top: int = 10) -> str:
    """The best candidates and the best settings' scores as text (pure).

    Parameters
    ----------
    result : TuneResult
    top : int
        Candidates listed, best first.

    Returns
    -------
    str
    """
    cands = sorted(result.candidates, key=lambda c: c[2])
    lines = [f"tuned on   {result.best.record} ({len(cands)} settings tried; objective: mean dB "
             f"of {', '.join(LABELS[k] for k in result.targets)})", ""]
    head = f"{'rank':>4}  {'integrator':<24}{'high-pass':<24}" + "".join(
        f"{LABELS[k] + ' dB':>9}" for k in result.targets) + f"{'mean':>8}"
    lines.append(head)
    for i, (s, m, o) in enumerate(cands[:top], 1):
        integ, hp = _short(EstimatorSettings.from_dict(s))
        lines.append(f"{i:>4}  {integ:<24}{hp:<24}"
                     + "".join(f"{m.get(k, float('nan')):>9.1f}" for k in result.targets)
                     + f"{o:>8.1f}")
    b = result.settings
    lines += ["", f"best: --integrator {b.integrator} --break-hz {b.break_hz:g} --zeta {b.zeta:g} "
              f"--highpass {b.highpass} --hp-hz {b.hp_hz:g} --hp-zeta {b.hp_zeta:g}", "",
              evaluate_report(result.best)]
    return "\n".join(lines)
