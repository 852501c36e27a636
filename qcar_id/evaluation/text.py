"""The evaluation results as text: pure functions of a result, nothing computed or written.

:func:`evaluate_report` (one estimator, in the shape of Table 5-3),
:func:`tune_report`, :func:`compare_report` (estimators side by side) and
:func:`evaluate_run_report` (a ``qcar-id evaluate`` run: its table, then the
outputs written).  The results' ``report()`` methods call these.
"""

from __future__ import annotations

from ..errors import UsageError
from ..estimator.base import LABELS, SCORED, UNITS
from ..estimator.openloop import EstimatorSettings
from ..liftoff import liftoff_report

__all__ = ["compare_report", "estimates_summary", "evaluate_report", "evaluate_run_report",
           "tune_report", "unscored_text"]


def unscored_text(unscored: dict[str, str]) -> str:
    """Why estimates were not scored, grouped by reason: ``"w, w' measured but zero after
    the skip; F_d not measured"``.

    Parameters
    ----------
    unscored : dict of str to str
        Estimate name to reason (:attr:`qcar_id.evaluation.EstimateResult.unscored`).

    Returns
    -------
    str
    """
    words = {"zero after the skip": "measured but zero after the skip"}
    groups: dict[str, list[str]] = {}
    for k, why in unscored.items():
        groups.setdefault(why, []).append(LABELS.get(k, k))
    return "; ".join(f"{', '.join(ks)} {words.get(why, why)}" for why, ks in groups.items())


def evaluate_report(result) -> str:
    """The scores as text in the shape of Table 5-3 (pure).

    Parameters
    ----------
    result : qcar_id.evaluation.EstimateResult

    Returns
    -------
    str
        Header, one row per scored estimate (dB, Eq. 5.2 %, fit %), the
        notes and, when flagged, the tire lift-off line.
    """
    lines = [
        f"record     {result.record}",
        f"estimator  {result.estimator}: {result.description}",
        f"{'scored' if result.metrics else 'span':<11}{result.n / result.fs - result.skip_s:g} s "
        f"after skipping {result.skip_s:g} s ({result.fs:g} Hz)",
        "",
        f"{'Estimate':<10}{'RMS error':>12}{'RMS %':>10}{'fit %':>10}",
    ]
    for k, m in result.metrics.items():
        lines.append(f"{LABELS.get(k, k):<10}{m['db']:>9.1f} dB{m['percent']:>8.1f} %{m['fit_percent']:>8.1f} %")
    if not result.metrics:
        lines.append(f"(nothing to score: {unscored_text(result.unscored) or 'no reference'})")
        lines += estimates_summary(result)
    lines += ["", "RMS error = Eq. 5.1, 10 log10(mean(e^2)/mean(p^2)); RMS % = Eq. 5.2 "
              "(= 100*10^(dB/20)); Table 5-3's % column does not follow from its dB column."]
    lines += [f"note: {n}" for n in result.notes]
    if result.liftoff is not None:
        lines.append(liftoff_report(result.liftoff))
    lines += [f"warning: {w}" for w in getattr(result, "warnings", ())]
    return "\n".join(lines)


def estimates_summary(result) -> list[str]:
    """The estimates themselves after the skip, for a record with nothing to score (pure).

    Parameters
    ----------
    result : qcar_id.evaluation.EstimateResult

    Returns
    -------
    list of str
        A table of each estimate's RMS and peak (largest magnitude) in its SI unit.
    """
    import numpy as np

    k0 = int(round(result.skip_s * result.fs))
    rows = []
    for k in SCORED:
        x = result.estimates.get(k)
        if x is None:
            continue
        x = np.asarray(x, dtype=float)[k0:]
        if x.size == 0:
            continue
        rms, peak = float(np.sqrt(np.mean(x**2))), float(np.max(np.abs(x)))
        rows.append(f"{LABELS.get(k, k):<10}{rms:>12.4g} {UNITS[k]:<5}{peak:>12.4g} {UNITS[k]}")
    if not rows:
        return []
    out = ["", "the estimates themselves (no measurement to score them against):",
           f"{'Estimate':<10}{'RMS':>12}{'':6}{'peak':>12}", *rows]
    return out  # the lift-off count and share follow in the report's "tire lift-off" line


def _short(st: EstimatorSettings) -> tuple[str, str]:
    integ = {"ideal": "ideal", "single": f"single {st.break_hz:g} Hz",
             "complex": f"complex {st.break_hz:g} Hz z {st.zeta:g}"}[st.integrator]
    hp = {"none": "none", "single": f"single {st.hp_hz:g} Hz",
          "complex": f"complex {st.hp_hz:g} Hz z {st.hp_zeta:g}"}[st.highpass]
    return integ, hp


def tune_report(result, top: int = 10) -> str:
    """The best candidates and the best settings' scores as text (pure).

    Parameters
    ----------
    result : qcar_id.evaluation.TuneResult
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


def compare_report(result) -> str:
    """The side-by-side table (pure): Eq. 5.1 dB per estimate and estimator.

    Parameters
    ----------
    result : qcar_id.evaluation.CompareResult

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
        row = f"{LABELS[k]:<10}"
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
    lines += [f"warning: {n}: {w}" for n, r in result.results.items()
              for w in getattr(r, "warnings", ())]
    return "\n".join(lines)


def evaluate_run_report(run) -> str:
    """A ``qcar-id evaluate`` run as text (pure): the table of its kind, then the outputs written.

    Parameters
    ----------
    run : qcar_id.evaluation.run.EvaluateRun

    Returns
    -------
    str
    """
    if run.kind == "compare":
        text = compare_report(run.result)
    elif run.kind == "tune":
        text = tune_report(run.result)
    else:
        text = evaluate_report(run.result)
    # one spelling of a file written in every command (docs/cli/outputs.md)
    return "\n".join([text] + [f"wrote {p}" for _, p in run.written])
