"""Section 2, identification (Table 5-1 analogue): three fits, intervals, residuals."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ...document import Document
from ...params import QuarterCarParams, load_params
from ...records import Record
from ._fmt import fmt

__all__ = ["FitSection", "compute_fit", "render_fit"]

#: Two-sided 95 % point of the normal law (intervals = +- this many standard errors).
_Z95 = 1.959964


@dataclass(frozen=True)
class FitSection:
    """The numbers of section 2: the thesis's bounds, wide bounds in both domains."""

    initial_label: str
    """How the start was given (preset name or file)."""
    initial: QuarterCarParams
    """Start of the fits, SI units."""
    thesis: QuarterCarParams
    """Table 4-2, SI units."""
    narrow: Any
    """:class:`~qcar_id.fit.FitResult` with the thesis's bounds (+-20 %, ``m_s`` +-2 %)."""
    wide: Any
    """Wide bounds, time domain."""
    freq: Any
    """Wide bounds, frequency domain."""
    truth: QuarterCarParams | None
    """Truth of a synthetic record, SI units (None: unknown)."""
    record: Record = field(repr=False, compare=False)
    """The record fitted (for the figure)."""

    @property
    def params(self) -> QuarterCarParams:
        """The parameters the later sections use (wide, time domain)."""
        return self.wide.params

    def errors_pct(self, result) -> dict[str, float]:
        """Error of each parameter against the truth, %."""
        from ...params import PARAM_NAMES

        return {n: 100 * (getattr(result.params, n) / getattr(self.truth, n) - 1) for n in PARAM_NAMES}

    @property
    def covered(self) -> dict[str, bool]:
        """Whether the truth lies inside each 95 % interval (wide, time domain)."""
        from ...params import PARAM_NAMES

        ci = self.wide.ci95
        return {n: (ci[n] is not None and ci[n][0] <= getattr(self.truth, n) <= ci[n][1])
                for n in PARAM_NAMES}

    def to_dict(self) -> dict:
        wide, freq = self.wide, self.freq
        out: dict = {"narrow": self.narrow.params.to_dict(), "narrow_at_bound": self.narrow.at_bound,
                     "wide_time": wide.params.to_dict(), "wide_frequency": freq.params.to_dict(),
                     "std_errors_time": wide.std_errors,
                     # status only: timings differ run to run, the numbers of the report must not
                     "solver_time": {k: wide.solver.get(k) for k in ("success", "status", "iterations")},
                     "solver_frequency": {k: freq.solver.get(k)
                                          for k in ("success", "status", "iterations")}}
        if self.truth:
            out.update(error_pct_time=self.errors_pct(wide), error_pct_frequency=self.errors_pct(freq),
                       covered=self.covered)
        return out


def compute_fit(rec: Record, truth: QuarterCarParams | None, initial: str) -> FitSection:
    """The three fits of section 2, started from ``initial``.

    Raises
    ------
    SolverError
        A wide-bound fit did not converge.
    """
    from ...errors import SolverError
    from ...fit import FitOptions, fit_records

    p0 = load_params(initial)
    # the thesis's way: +-20 % bounds (m_s +-2 %) around the initial column
    narrow = fit_records([rec], FitOptions(initial=p0, detrend=True))
    wide = fit_records([rec], FitOptions(initial=p0, wide=True, detrend=True))
    freq = fit_records([rec], FitOptions(initial=p0, wide=True, detrend=True, domain="frequency"))
    for r in (wide, freq):
        if not r.success:
            raise SolverError(f"{rec.label}: the report's {r.domain}-domain fit did not converge "
                              f"({r.status})")
    return FitSection(initial, p0, QuarterCarParams.preset("thesis"), narrow, wide, freq, truth, rec)


def render_fit(doc: Document, sec: FitSection, figdir: Path) -> list[Path]:
    """Section 2 into ``doc``; the fit figure into ``figdir``."""
    from ...fit import plot_fit
    from ...params import PARAM_NAMES, PARAM_UNITS

    rec, truth, initial, thesis = sec.record, sec.truth, sec.initial, sec.thesis
    narrow, wide, freq = sec.narrow, sec.wide, sec.freq
    doc.heading("2. Identification (Table 5-1)")
    doc.para(f"`qcar-id fit` on `{rec.label}` (channels `a_s`, `a_u`; measured `w`, `w'` and, where "
             "recorded, `F_d` as known inputs; accelerometer offsets estimated), started from the "
             f"`{sec.initial_label}` values, solved by IPOPT with exact derivatives. Three fits: the "
             "thesis's bounds (+-20 %, `m_s` +-2 %), and wide bounds (`--wide`) in the time domain "
             "(cubic-Hermite input hold) and in the frequency domain (exact continuous model).")
    head = ["parameter", "unit", "initial", "thesis bounds", "wide, time (+-95 %)",
            "wide, frequency (+-95 %)"]
    if truth:
        head.append("truth")
    head.append("thesis Table 4-2")
    rows = []
    for n in PARAM_NAMES:
        flag = narrow.at_bound[n]
        row = [f"`{n}`", PARAM_UNITS[n], fmt(getattr(initial, n)),
               fmt(getattr(narrow.params, n)) + (f" (at {flag} bound)" if flag else "")]
        for r in (wide, freq):
            se = r.std_errors[n]
            pm = f" +- {fmt(_Z95 * se, 3)}" if se is not None and np.isfinite(se) else ""
            row.append(fmt(getattr(r.params, n), 6) + pm)
        if truth:
            row.append(fmt(getattr(truth, n), 6))
        row.append(fmt(getattr(thesis, n), 6))
        rows.append(row)
    doc.table(head, rows, "Initial, fitted (95 % intervals) and reference parameters")
    n_bound = sum(1 for v in narrow.at_bound.values() if v)
    inside = [n for n in PARAM_NAMES
              if narrow.bounds[n][0] <= getattr(thesis, n) <= narrow.bounds[n][1]]
    doc.para(f"With the thesis's bounds {n_bound} of 7 parameters end on a bound. Of the thesis's "
             f"own Table 4-2 only {', '.join(f'`{n}`' for n in inside) or 'none'} lie inside those "
             f"bounds around the `{sec.initial_label}` values, so that procedure cannot reach the "
             "thesis's table. Wide bounds reach the optimum from the same start.")
    if truth:
        err_t, err_f, cover = sec.errors_pct(wide), sec.errors_pct(freq), sec.covered
        doc.table(["parameter", "error, time domain (%)", "error, frequency domain (%)",
                   "truth inside the 95 % interval (time)"],
                  [[f"`{n}`", f"{err_t[n]:+.3f}", f"{err_f[n]:+.3f}", "yes" if cover[n] else "no"]
                   for n in PARAM_NAMES], "Errors against the truth of the synthetic record")
    qrows = [[f"`{q['channel']}`", f"{q['db']:.1f}", f"{q['percent']:.2f}", f"{q['fit_percent']:.2f}"]
             for q in wide.quality]
    doc.table(["channel", "dB (Eq. 5.1)", "% (Eq. 5.2)", "fit %"], qrows,
              "Fit quality (wide, time domain): residual against measurement")
    white = [f"`{w['channel']}`: {w['n_outside']} of {w['lags']} lags outside the 99 % "
             f"band ({'white' if w['white'] else 'NOT white'})" for w in wide.whiteness]
    offs = [f"`{k}` {v:+.4g} m/s^2" for o in wide.offsets for k, v in o.items() if k in ("a_s", "a_u")]
    doc.bullets(["Residual whiteness (autocorrelation, as MATLAB's `resid`): " + "; ".join(white),
                 "Accelerometer offsets removed: " + (", ".join(offs) if offs else "none"),
                 f"Solver: {wide.solver.get('status')}, {wide.solver.get('iterations')} iterations "
                 f"(time domain); {freq.solver.get('status')}, {freq.solver.get('iterations')} "
                 "iterations (frequency domain)",
                 f"Condition number of J'J: {wide.condition_number:.3g}; scale identified: "
                 f"{'yes' if wide.scale_identified else 'no'}"])
    warns = list(dict.fromkeys(list(wide.warnings) + [w for w in narrow.warnings if "scale" in w]))
    if not wide.scale_identified or warns:
        doc.para("Identifiability: " + (" ".join(warns) if warns else
                 "accelerations alone fix the parameters only up to a common scale."))
    elif "F_d" in rec.channels and np.any(rec["F_d"]):
        doc.para("Identifiability: the measured `F_d` is a known force, which fixes the common scale "
                 "that accelerations alone leave free (with `F_d = F_c = 0` scaling all seven "
                 "parameters leaves `a_s`, `a_u` unchanged).")
    path = figdir / "fit_accelerations.png"
    plot_fit(wide, [rec], path, window_s=(30.0, 32.0) if rec.duration_s >= 32 else None)
    doc.figure(path, "Measured and fitted accelerations and the residual (Figs. 5-1, 5-2)")
    return [path]
