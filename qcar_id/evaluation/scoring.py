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

A measured channel that ``qcar-id import`` low-passed or derived (channel attributes
``lowpass_hz``, ``derived_from``, ``derivative_order``) is compared with the estimate put
through the same operations (:func:`estimate_chain`, applied by
:meth:`qcar_id.chain.MeasurementChain.apply`, the import's own filter and stencil): a
``w_dot`` derived from the encoder's ``w`` and low-passed at 12 Hz is compared with the
estimated ``w`` low-passed at 12 Hz and differentiated, so Eq. 5.1 scores the estimator and
not the import.  A ``w_dot`` reference formed from a low-passed ``w`` (no ``w_dot`` channel)
is compared with the ``w_dot`` estimate low-passed the same way.  The estimators' inputs
``a_s``, ``a_u`` stay as measured.  Each such operation is a note and the result's ``chain``
entry.

A measured channel with zero power after the skip cannot be scored (Eq. 5.1
divides by its power) and is listed in the notes.  Scores are Eq. 5.1 (dB),
Eq. 5.2 (percent, ``100 * 10**(dB/20)``) and MATLAB-style fit percent
(:mod:`qcar_id.metrics`).  Table 5-3's percent column (61.3/46.3/33.6 %)
does not follow from its dB column (-9.8/-15.4/-21.8 dB give 32.4/17.0/8.1 %
through Eq. 5.2); qcar-id implements the equations.

The estimator is a registered name (:mod:`qcar_id.estimator.registry`) or any
object of the :class:`~qcar_id.estimator.base.Estimator` protocol.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import UsageError
from ..estimator.base import SCORED
from ..estimator.registry import make_estimator
from ..liftoff import LiftoffResult, detect_liftoff, static_load
from ..metrics import score, skip_samples
from ..params import QuarterCarParams
from ..records import Record

__all__ = [
    "DEFAULT_SKIP_S",
    "WARMUP_S",
    "EstimateResult",
    "check_steady_state",
    "default_skip_s",
    "divergence_warnings",
    "estimate_chain",
    "evaluate_record",
    "series_units",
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


#: The keys :meth:`EstimateResult.to_dict` writes itself (the others are its ``extra``).
_DOC_KEYS = ("schema", "record", "estimator", "settings", "description", "skip_s",
             "samples_scored", "params", "metrics", "unscored", "notes", "warnings",
             "sample_rate_hz", "samples", "liftoff")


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
        like AC-coupled load cells; through the import's low-pass and derivative of its
        measured channel, :func:`estimate_chain`), full length.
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
        (e.g. ``road_fit``: the Kalman road filter fitted to a record's ``w``; ``chain``:
        per estimate put through its measured channel's import operations, ``source``,
        ``lowpass_hz`` (Hz or None), ``derivative_order`` and ``operations`` in words).
    samples : int or None
        Record length, samples, when the time series were not kept (a record
        evaluated in chunks, :func:`~.streamed.evaluate_stream`: ``estimates``,
        ``compared`` and ``measured`` are then empty).
    warnings : tuple of str
        Estimates that diverged, each with its cause (:func:`divergence_warnings`): an error
        above the signal, an error that grows over the record, values that are not finite,
        lift-off chattering.  Their scores are not a figure of merit.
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
    samples: int | None = None
    warnings: tuple[str, ...] = field(default_factory=tuple)

    @property
    def n(self) -> int:
        """Number of samples."""
        if self.samples is not None:
            return int(self.samples)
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
            flagged; and the entries of :attr:`extra` (``chain`` when an estimate went
            through its channel's import operations).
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
            "warnings": list(self.warnings),
            "sample_rate_hz": self.fs,
            "samples": self.n,
        }
        if self.liftoff is not None:
            d["liftoff"] = self.liftoff.to_dict()
        d.update(self.extra)
        return d

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> EstimateResult:
        """The result an evaluate document describes: the inverse of :meth:`to_dict`.

        The time series are not in the document: ``estimates``, ``compared`` and
        ``measured`` come back empty, ``samples`` holds the record length (from
        ``samples``), the lift-off flags come back from their episodes.  Keys that are
        not the document's own come back in :attr:`extra`.

        Raises
        ------
        InputError
            A document without ``sample_rate_hz`` and ``samples`` (written before they were
            recorded: it does not say the record's length).
        """
        from ..errors import InputError

        if doc.get("schema") != "qcar-id.evaluate/1":
            raise InputError(f"not an evaluate document (schema {doc.get('schema')!r})")
        if "sample_rate_hz" not in doc or "samples" not in doc:
            raise InputError("an evaluate document without sample_rate_hz and samples (an "
                             "earlier version's) cannot be read back; evaluate again")
        fs, n = float(doc["sample_rate_hz"]), int(doc["samples"])
        lo = doc.get("liftoff")
        metrics = {k: {m: (np.nan if v is None else v) for m, v in d.items()}
                   for k, d in (doc.get("metrics") or {}).items()}
        return cls(record=doc["record"], fs=fs, estimates={}, compared={}, measured={},
                   metrics=metrics, estimator=doc["estimator"], settings=dict(doc["settings"]),
                   description=doc["description"], skip_s=doc["skip_s"],
                   params=dict(doc["params"]), notes=tuple(doc.get("notes") or ()),
                   liftoff=None if lo is None else LiftoffResult.from_dict(lo, fs=fs, samples=n),
                   unscored=dict(doc.get("unscored") or {}),
                   extra={k: v for k, v in doc.items() if k not in _DOC_KEYS},
                   samples=n, warnings=tuple(doc.get("warnings") or ()))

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

        if self.samples is not None and not self.estimates:
            raise UsageError(f"{self.record}: evaluated in chunks, the time series were not "
                             "kept (write them with csv=... while evaluating)")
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

    def report(self) -> str:
        """The scores as text: :func:`qcar_id.evaluation.text.evaluate_report`."""
        from .text import evaluate_report

        return evaluate_report(self)

    def plot(self, ax=None, *, path=None, force: bool = True, zoom_s: float = 2.0):
        """Actual vs estimated ``w``, ``w'``, ``F_t``, ``F_d``, lift-off shaded
        (:func:`qcar_id.evaluation.plot.plot_estimates`).

        Parameters
        ----------
        ax : array of matplotlib Axes, optional
            One row of two axes per estimate drawn (a new figure when ``None``).
        path : str or Path, optional
            Also write the figure here (PNG, atomically).
        force : bool
            Replace an existing ``path``.
        zoom_s : float
            Width of the zoomed window, s.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from .plot import plot_estimates

        return plot_estimates(self, ax=ax, path=path, force=force, zoom_s=zoom_s,
                              liftoff=self.liftoff)


WARMUP_S = 30.0


def series_units(columns) -> dict[str, str]:
    """SI unit of each column of an evaluate time series (``t``, ``w``, ``w_hat``,
    ``w_hat_<estimator>``, ``F_total_hat``, ``liftoff``...): for the CSV header."""
    from ..estimator.base import UNITS

    out = {}
    for c in columns:
        if c == "t":
            out[c] = "s"
        elif c.startswith("liftoff"):
            out[c] = "1"
        elif c.startswith("F_total"):
            out[c] = "N"
        else:
            for k in sorted(UNITS, key=len, reverse=True):  # w_dot before w
                if c == k or c.startswith(k + "_hat"):
                    out[c] = UNITS[k]
                    break
    return out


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


#: Estimates a measured channel may be derived from on import (``w_dot`` from ``w``).
_DERIVABLE = {"w_dot": ("w",)}


def estimate_chain(record, names=SCORED) -> dict:
    """Per estimate in ``names``, the operations its measured reference went through on import.

    Parameters
    ----------
    record : Record or LazyRecord
        Reads ``channel_attrs`` (``lowpass_hz``, ``lowpass_method``, ``lowpass_order``,
        ``derived_from``, ``derivative_order``, as ``qcar-id import`` writes them).
    names : sequence of str
        The estimates scored (default :data:`~qcar_id.estimator.base.SCORED`).

    Returns
    -------
    dict of str to qcar_id.chain.ChannelChain
        Only the estimates whose reference was low-passed or derived: ``source`` is the
        estimate the operations start from (``"w"`` for a ``w_dot`` derived from ``w``).  A
        ``w_dot`` reference formed from a low-passed ``w`` (no ``w_dot`` channel) carries
        ``w``'s low-pass.

    Raises
    ------
    RecordError
        A low-pass the record does not describe (an unknown ``lowpass_method`` or
        ``lowpass_order``), a derivative of a channel that is not estimated or of an order
        other than 1 (exit 3).
    """
    from ..chain import ChannelChain, declared_lowpass
    from ..errors import RecordError

    def attrs(c):
        return dict(record.channel_attrs.get(c, {})) if c in record else {}

    def lowpass_of(c, a):
        return declared_lowpass(record.label, c, a, "the evaluation cannot put the estimate")

    out = {}
    for k in names:
        if k in record:
            a = attrs(k)
            src, order = k, 0
            if "derived_from" in a:
                src, order = a["derived_from"], a.get("derivative_order")
                if src not in _DERIVABLE.get(k, ()) or order != 1:
                    raise RecordError(
                        f"{record.label}: channel {k} was derived on import from {src!r} "
                        f"(derivative_order {order!r}); the evaluation can repeat a first "
                        f"derivative of {' or '.join(_DERIVABLE.get(k, ())) or 'no estimate'} "
                        f"only for {k}")
            hz = lowpass_of(k, a)
        elif k == "w_dot" and "w" in record:  # the spline slope of a (filtered) w
            src, order, hz = k, 0, lowpass_of("w", attrs("w"))
        else:
            continue
        cc = ChannelChain(k, src, hz, int(order or 0))
        if not cc.is_identity:
            out[k] = cc
    return out


def _through_chain(cc, x: np.ndarray, fs: float, label: str) -> np.ndarray:
    """``x`` (the estimate ``cc.source``) through the operations of ``cc``."""
    from ..chain import MeasurementChain

    y, _, _ = MeasurementChain(float(fs), (cc,), label=label).apply(np.asarray(x, float)[:, None])
    return y[:, 0]


def _chain_note(cc) -> str:
    did = " and ".join(w for w, on in (("derived", cc.derivative_order),
                                       ("low-passed", cc.lowpass_hz is not None)) if on)
    return f"{cc.channel}: the estimate {did} as the record's {cc.channel} was ({cc.describe()})"


#: Estimates whose error above their signal is called a divergence (an ``F_d`` estimate often
#: is, by its nature: the force balance leaves it the residual of every model error).
DIVERGES_ABOVE = ("w", "w_dot", "F_t")
#: An error that grows by more than this from the first to the last third of the scored span
#: is called growing, dB.
GROWTH_DB = 10.0


def divergence_warnings(compared: dict[str, np.ndarray], measured: dict[str, np.ndarray],
                        metrics: dict[str, dict[str, float]], k0: int,
                        liftoff: LiftoffResult | None = None, transient: bool = False
                        ) -> list[str]:
    """Why an estimate cannot be trusted, one line each (empty when none diverged).

    Parameters
    ----------
    compared, measured : dict of str to ndarray
        Each scored estimate (as compared) and its reference, SI.
    metrics : dict
        Their scores (``db``: Eq. 5.1).
    k0 : int
        First scored sample.
    liftoff : LiftoffResult, optional
        The lift-off flags of the ``F_t`` estimate.
    transient : bool
        The scored span still holds the start-up transient (a note says so): an error above
        the signal or falling off is then the transient's, not a divergence.

    Returns
    -------
    list of str
        An error above the measured signal (Eq. 5.1 > 0 dB) of ``w``, ``w'`` or ``F_t``
        (:data:`DIVERGES_ABOVE`), an error growing by more than
        :data:`GROWTH_DB` from the first to the last third of the scored span, estimates
        that are not finite, and lift-off chattering (more short dips below zero tire force
        than lift-off episodes).
    """
    out = []
    for k, e in compared.items():
        e = np.asarray(e, dtype=float)
        bad = ~np.isfinite(e)
        if bad.any():
            out.append(f"{k} estimate not finite from sample {int(np.argmax(bad))}: "
                       "the estimator diverged")
    if transient:
        return out + _chatter(liftoff)
    for k in DIVERGES_ABOVE:
        db = metrics.get(k, {}).get("db")
        if db is not None and db > 0:
            out.append(f"{k} estimate diverges: its error is {db:.1f} dB above the measured "
                       f"{k} (Eq. 5.1 > 0 dB): not a score")
    for k, e in compared.items():
        e = np.asarray(e, dtype=float)
        if not np.isfinite(e).all():
            continue
        err = (e - measured[k])[k0:]
        third = err.size // 3
        if third >= 10:
            a, b = np.mean(err[:third] ** 2), np.mean(err[-third:] ** 2)
            p = np.mean(np.asarray(measured[k])[k0:] ** 2)
            if b > a * 10 ** (GROWTH_DB / 10) and b > 0.1 * p:
                out.append(f"{k} estimate error grows {10 * np.log10(b / a):.0f} dB from the first "
                           "to the last third of the scored span: the estimate drifts or diverges")
    return out + _chatter(liftoff)


def _chatter(liftoff) -> list[str]:
    out = []
    if liftoff is not None and liftoff.chattering:
        out.append(f"lift-off chattering: the estimated total tire force dips below zero in "
                   f"{liftoff.short_episodes} episodes shorter than "
                   f"{1e3 * liftoff.min_duration_s:g} ms ({liftoff.short_samples} samples): the "
                   "F_t estimate oscillates about zero tire force, it is not a lift-off")
    return out


def evaluate_record(
    record: Record,
    params: QuarterCarParams,
    settings: Any = None,
    *,
    skip_s: float | None = None,
    estimator: str | Any = "open-loop",
    steady_state: bool | None = None,
    static_load_n: float | None = None,
    chain: bool = True,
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
    chain : bool
        Put each estimate through the operations its measured reference went through on
        import (:func:`estimate_chain`) before it is scored; ``False``: compare the raw
        estimate (a study of what the chain changes).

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
    est = make_estimator(estimator, params, settings=settings, record=record) \
        if isinstance(estimator, str) else estimator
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
    chains = estimate_chain(record) if chain else {}
    applied: dict[str, dict[str, Any]] = {}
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
        cc = chains.get(k)
        if cc is not None and cc.source != k and cc.source not in out:
            # the source is not estimated: its derivative is this estimate, filter that
            from dataclasses import replace

            notes.append(f"{k}: derived from {cc.source} on import, which the estimator does not "
                         f"estimate; the {k} estimate itself is compared")
            cc = replace(cc, source=k, derivative_order=0)
            cc = None if cc.is_identity else cc
        if cc is not None:
            # after the sensor (the AC coupling above), the import's own operations
            x = e if cc.source == k else np.asarray(out[cc.source], dtype=float)
            e = _through_chain(cc, x, fs, record.label)
            notes.append(_chain_note(cc))
            applied[k] = {"source": cc.source, "lowpass_hz": cc.lowpass_hz,
                          "derivative_order": cc.derivative_order, "operations": cc.describe()}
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
        if getattr(est, "liftoff_handling", None):  # e.g. estimates held while off the road
            from dataclasses import replace

            lo = replace(lo, handling=est.liftoff_handling)
    transient = any("start-up transient" in n for n in notes)
    warnings = divergence_warnings(compared, measured, metrics, k0, lo, transient)
    return EstimateResult(
        record=record.label, fs=fs, estimates={k: np.asarray(v) for k, v in out.items()},
        compared=compared, measured=measured, metrics=metrics,
        estimator=getattr(est, "name", type(est).__name__), settings=est.settings_dict(),
        description=est.describe(), skip_s=float(skip_s), params=params.to_dict(),
        notes=tuple(notes), liftoff=lo, unscored=unscored, warnings=tuple(warnings),
        extra={"chain": applied} if applied else {},
    )
