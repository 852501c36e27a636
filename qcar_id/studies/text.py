"""The studies as text (pure): :func:`integrators_report`, :func:`sensitivity_report`."""

from __future__ import annotations

from ..estimator import EstimatorSettings
from .common import CHANNEL_LABEL, ESTIMATES, TESTS
from .integrators import IntegratorStudyResult
from .sensitivity import VARIED_PARAMS, SensitivityResult

__all__ = ["integrators_report", "sensitivity_report"]


def _fmt_db(v: float) -> str:
    return "   -inf" if v == float("-inf") else f"{v:7.1f}"


def integrators_report(result: IntegratorStudyResult) -> str:
    """Sec. 4.4 as text: per test, per integrator, the dB error of each estimate (pure).

    Parameters
    ----------
    result : IntegratorStudyResult

    Returns
    -------
    str
    """
    s = result.settings
    lines = [f"Integrator study (thesis sec. 4.4): {s.plant} plant, {s.duration_s:g} s at {s.fs:g} Hz, "
             f"w {s.w_rms * 1e3:g} mm RMS, F_d {s.fd_rms:g} N RMS, seed {s.seed}",
             "error of each estimate, Eq. 5.1 (dB; * = relative to the power it has in test 3)", ""]
    head = f"{'':<44}" + "".join(f"{CHANNEL_LABEL[k]:>9}" for k in ESTIMATES)
    for test in (1, 2, 3):
        lines.append(f"Test {test}: {TESTS[test]}")
        lines.append(head)
        for r in (r for r in result.rows if r["test"] == test):
            d = EstimatorSettings.from_dict(r["settings"]).describe().replace(", no high-pass", "")
            cells = "".join(f"{_fmt_db(r['db'][k])}{'*' if k in r['ref_from_test3'] else ' '} "
                            for k in ESTIMATES)
            lines.append(f"  {d:<44}{cells}")
        lines.append("")
    lines.append("ideal integrator on an exact plant: the trapezoid rule's small error integrates "
                 "into x_s, x_u (drift), the reason the thesis moved to pseudo-integrators"
                 if s.plant == "exact" else
                 "tustin plant: the ideal integrator is the plant's exact inverse (round-off)")
    return "\n".join(lines)


_SHORT = {"negligible": "negl", "small": "small", "significant": "SIGN"}


def sensitivity_report(result: SensitivityResult) -> str:
    """Table 4-4 as text, numbers beside the thesis's words, disagreements named (pure).

    Parameters
    ----------
    result : SensitivityResult

    Returns
    -------
    str
    """
    s = result.settings
    lo, hi = result.thresholds_db
    es = EstimatorSettings.from_dict(result.estimator)
    lines = [f"Parameter sensitivity (thesis sec. 4.5, Table 4-4): each estimator parameter "
             f"{result.step * 100:+g} % in turn; {es.describe()}; {s.plant} plant, {s.duration_s:g} s, "
             f"seed {s.seed}",
             f"cell: dB change of the estimate against the unperturbed estimator (Eq. 5.1; "
             f"* = relative to its power in test 3); class negligible < {lo:g} dB <= small < {hi:g} dB "
             f"<= significant; [thesis word]; '!' where they disagree", ""]
    for test in (1, 2, 3):
        b = result.baseline[test]
        lines.append(f"Test {test}: {TESTS[test]}  (unperturbed error: "
                     + ", ".join(f"{CHANNEL_LABEL[k]} {_fmt_db(b[k]).strip()} dB" for k in ESTIMATES) + ")")
        lines.append(f"{'param':<6}" + "".join(f"{CHANNEL_LABEL[k]:<29}" for k in ESTIMATES))
        for name in VARIED_PARAMS:
            row = f"{name:<6}"
            for k in ESTIMATES:
                c = result.cell(test, name, k)
                word = c["thesis"] if c["thesis"] is not None else "n/a"
                mark = "!" if c["agrees"] is False else " "
                star = "*" if c["ref_from_test3"] else " "
                row += f"{_fmt_db(c['db'])}{star}{_SHORT[c['class']]:<6}{mark}[{word}]".ljust(29)
            lines.append(row.rstrip())
        lines.append("")
    lines.append("main findings of sec. 4.5:")
    for f in result.findings:
        lines.append(f"  {'holds ' if f['holds'] else 'FAILS '} {f['finding']}: {f['detail']}")
    dis = result.disagreements
    n_cmp = sum(c["agrees"] is not None for c in result.cells)
    lines.append(f"agreement with Table 4-4: {n_cmp - len(dis)} of {n_cmp} cells")
    for c in dis:
        lines.append(f"  differs: test {c['test']}, {c['param']} -> {CHANNEL_LABEL[c['estimate']]}: "
                     f"{_fmt_db(c['db']).strip()} dB ({c['class']}); thesis: {c['thesis']}")
    return "\n".join(lines)
