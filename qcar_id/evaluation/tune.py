"""Tuning the open-loop estimator on a record (``qcar-id evaluate --tune``).

:func:`tune_record` searches the integrator's break frequency and damping and
the acceleration high-pass, scoring each candidate with
:func:`~.scoring.evaluate_record`; :class:`TuneResult` holds every candidate.
Scores are in-sample: check tuned settings on a second record.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .._progress import advance
from ..errors import RecordError
from ..estimator.openloop import EstimatorSettings
from ..params import QuarterCarParams
from ..records import Record
from .scoring import EstimateResult, evaluate_record
from .text import unscored_text

__all__ = ["TUNE_TARGETS", "TuneResult", "tune_record"]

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

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> TuneResult:
        """The inverse of :meth:`to_dict` (the best evaluation by :meth:`EstimateResult.from_dict`)."""
        t = doc["tune"]
        best = EstimateResult.from_dict({k: v for k, v in doc.items() if k != "tune"})
        cands = [(dict(c["settings"]), dict(c["db"]), c["objective"]) for c in t["candidates"]]
        return cls(best=best, candidates=cands, targets=tuple(t["targets"]))

    def to_pandas(self):
        """One row per candidate: settings columns, ``db_<target>`` and ``objective``."""
        import pandas as pd

        rows = [{**s, **{f"db_{k}": v for k, v in m.items()}, "objective": o}
                for s, m, o in self.candidates]
        return pd.DataFrame(rows)

    def report(self, top: int = 10) -> str:
        """The best candidates and the best settings' scores: :func:`~.text.tune_report`."""
        from .text import tune_report

        return tune_report(self, top)

    def plot(self, ax=None, *, path=None, force: bool = True):
        """The objective of every candidate (:func:`~.plot.plot_tune`); returns the figure."""
        from .plot import plot_tune

        return plot_tune(self, ax=ax, path=path, force=force)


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
    progress=None,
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
    progress : qcar_id._progress.Steps, optional
        Told of each finished stage (three); None: silent.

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
        raise RecordError.naming(f"{record.label}: {{tune}} needs a measured w or F_t to score "
                                 f"against; the record has {', '.join(record.channels)}",
                                 tune="tuning")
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
                raise RecordError.naming(f"{record.label}: {{tune}} has nothing to score "
                                         f"against: {why}", tune="tuning")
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
    advance(progress, "grid", f"{len(stage1)} candidates")
    hps = [("none", base.hp_hz, base.hp_zeta)] + [("single", h, base.hp_zeta) for h in hp_hz] + \
        [("complex", h, z) for h in hp_hz for z in hp_zetas]
    stage2 = []
    for _, s0 in stage1[:3]:
        for kind, h, z in hps:
            s = replace(s0, highpass=kind, hp_hz=h, hp_zeta=z)
            stage2.append((run(s), s))
    best_obj, best = min(stage2, key=lambda x: x[0])
    advance(progress, "high-pass", f"{len(stage2)} candidates")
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
    advance(progress, "pattern search", f"{len(order)} candidates in all")
    best_key = tuple(sorted(best.to_dict().items()))
    cands = []
    for key in order:
        r, o = seen[key]
        cands.append((dict(key), {k: r.metrics[k]["db"] for k in targets if k in r.metrics}, o))
    return TuneResult(best=seen[best_key][0], candidates=cands, targets=targets)


def _r3(x: float) -> float:
    return float(f"{x:.3g}")
