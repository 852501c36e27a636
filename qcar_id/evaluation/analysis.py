"""The closed-loop (Kalman) against the open-loop estimator: the report's analysis section.

:func:`report_section` compares both on a record, explains the ``F_t`` floor
(:func:`~.compare.ft_floor`), tries model error, and writes its prose, table and
figure into a :class:`qcar_id.document.Document`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..estimator.base import LABELS
from ..estimator.kalman import KalmanSettings
from ..liftoff import liftoff_report
from ..params import QuarterCarParams
from ..records import Record
from .compare import compare_record, evaluate_kalman, ft_floor
from .scoring import evaluate_record

__all__ = ["report_section"]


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

    from .plot import save_estimates_plot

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
        row = [LABELS[k]] + [f"{res.results[n].metrics[k]['db']:.1f}" for n in names]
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
    save_estimates_plot(ka, path)
    figs.append(path)
    doc.figure(path, "Actual and Kalman-estimated w, w', F_t, F_d (real-time form)")
    return {"metrics_db": {n: {k: m["db"] for k, m in r.metrics.items()} for n, r in res.results.items()},
            "difference_db": diffs, "liftoff": {n: lo.to_dict() for n, lo in res.liftoff.items()},
            "kalman_settings": ka.settings,
            "m_s_minus_20pct_F_t_db": ft,
            "broadband_fd_F_t_db": good_bb.metrics.get("F_t", {}).get("db"),
            "F_t_floor": floor}
