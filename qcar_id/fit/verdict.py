"""The verdict on a fit (or a validation): good, doubtful or poor, with the likely causes.

``poor``
    a channel's output error is worse than -10 dB (Eq. 5.1) or its fit below
    70 % (the two agree for a zero-mean signal: -10 dB is a 32 % RMS error);
``poor`` also
    parameters no quarter car has (:func:`implausible`): a mass ratio
    ``m_u / m_s`` outside 0.02-1.5 (a car 0.1-0.2, a tabletop rig's heavy wheel plate
    up to about 1), a mode outside 0.1 Hz to the Nyquist frequency of the record (or
    no oscillating mode at all): the signature of a channel in the wrong unit (``a_s``
    in g, ``w`` in mm), which a wide fit absorbs into the parameters while its output
    error stays small.  Rigs of every scale, tabletop to full vehicle, pass;
``doubtful``
    a parameter about 9.81, 25.4 or 1000 times its start (:func:`unit_factors`, a
    hint: a start can be that far off); or residuals far from white (more than
    half the lags outside the 99 % band) while parameters sit on their bounds:
    the optimum may lie outside them, or the model lacks something;
``good``
    otherwise.

The causes of a poor or doubtful fit are named in a fixed order, the order in
which they are worth ruling out: a corrupt sample (the ``outlier`` data check),
sign, units, offsets, an unmeasured input, a model that does not fit the rig.  Each cause says what to do, never an
option the user already gave.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["DB_POOR", "FIT_POOR", "MASS_RATIO", "MODE_HZ", "implausible", "judge", "unit_factors", "verdict_line"]

#: A channel's output error worse than this (dB, Eq. 5.1) makes the fit poor ...
DB_POOR = -10.0
#: ... and so does a fit below this (percent, MATLAB compare's NRMSE fit).
FIT_POOR = 70.0
_FAR_FROM_WHITE = 0.5  # share of lags outside the band
_MOTION = ("a_s", "a_u", "x_s", "x_u")


#: Mass ratio ``m_u / m_s`` of a quarter car of any scale: cars 0.1-0.2, a rig's heavy wheel
#: up to ~0.4, a tabletop rig's wheel plate (1.2 kg under 1.9 kg) 0.5-1.
MASS_RATIO = (0.02, 1.5)
#: Undamped natural frequencies, Hz: body bounce and wheel hop (cars about 1-2 and 10-15 Hz,
#: the thesis car 4.2 and 22.6 Hz, tabletop rigs 5-20 Hz).  The upper end is the record's
#: Nyquist frequency where it is known (a mode above it cannot be seen in the data), else
#: this one.
MODE_HZ = {"sprung": (0.1, 1000.0), "unsprung": (0.1, 1000.0)}
#: Unit factors a channel left in the wrong unit leaves in the parameters (g, milli/kilo,
#: inch and mm).
_UNIT_FACTORS = {9.80665: "g written as m/s^2?", 1000.0: "mm as m or kN as N?",
                 25.4: "inch as mm?"}


def implausible(params, fs_hz: float | None = None) -> list[str]:
    """Why a set of fitted parameters is no quarter car's (empty when it is plausible).

    Parameters
    ----------
    params : QuarterCarParams
        Fitted parameters, SI.
    fs_hz : float, optional
        Sample rate of the records, Hz: a mode must lie below its Nyquist frequency
        (default: the upper ends of :data:`MODE_HZ`).

    Returns
    -------
    list of str
        One phrase per finding, with the figure and the plausible range.
    """
    from ..model import modes

    out = []
    mr = params.m_u / params.m_s
    if not MASS_RATIO[0] <= mr <= MASS_RATIO[1]:
        out.append(f"mass ratio m_u/m_s {mr:.3g} (a quarter car: {MASS_RATIO[0]:g}-{MASS_RATIO[1]:g})")
    try:
        md = [m for m in modes(params) if m.zeta < 1.0]
    except (np.linalg.LinAlgError, ValueError):
        md = []
    if not md:
        out.append("no oscillating mode (all four poles real: a quarter car has a body and a "
                   "wheel-hop mode)")
    for m in md:
        lo, hi = MODE_HZ[m.name]
        if fs_hz is not None:
            hi = fs_hz / 2
        if not lo <= m.frequency_hz <= hi:
            what = "body" if m.name == "sprung" else "wheel-hop"
            band = "the sampled band" if fs_hz is not None else "a quarter car"
            out.append(f"{what} mode {m.frequency_hz:.3g} Hz ({band}: {lo:g}-{hi:g} Hz)")
    return out


def unit_factors(params, initial) -> list[str]:
    """Parameters about 9.81, 25.4 or 1000 times (or 1/9.81, ...) their start, within 5 %.

    A hint, not a proof (a start can be that far off): :func:`judge` makes such a fit
    ``doubtful`` and names it among the units cause.  Only the masses and stiffnesses:
    they are what a unit slip (g for kg, N/mm for N/m) lands on, while a damping the data
    barely determine (``b_u``, ``b_sf``) can wander decades from its start by itself (a
    fitted road delay left ``b_u`` at 968 times its start on a simulated record).
    """
    out = []
    for n in ("m_s", "m_u", "k_s", "k_u"):
        r = getattr(params, n) / getattr(initial, n)
        for f, why in _UNIT_FACTORS.items():
            if abs(abs(np.log(r)) - np.log(f)) < np.log(1.05):
                out.append(f"{n} {r:.3g} times its start (about {'' if r > 1 else '1/'}{f:g}: {why})")
    return out


def _gain(y: np.ndarray, ym: np.ndarray) -> float:
    """Least-squares gain of the measurement on the model output (means removed)."""
    a, b = y - y.mean(), ym - ym.mean()
    d = float(b @ b)
    return float(a @ b) / d if d > 0 else float("nan")


def judge(quality, whiteness, *, at_bound=None, checks=(), channel_data=None,
          given=None, doubts=(), params=None, initial=None,
          fs_hz: float | None = None) -> dict[str, Any]:
    """The verdict and its reasons and likely causes.

    Parameters
    ----------
    quality : list of dict
        Per record and channel: ``record``, ``channel``, ``db``, ``fit_percent``.
    whiteness : list of dict
        Per record and channel: ``record``, ``channel``, ``n_outside``, ``lags``, ``white``.
    at_bound : dict, optional
        ``{name: "lower" | "upper" | None}`` of a fit.
    checks : sequence of dict or Finding
        Data-check findings (:func:`qcar_id.checks.check_records`).
    channel_data : dict, optional
        ``{(record, channel): (measured, model)}`` arrays (SI) for the gain and offset
        diagnostics, and ``{(record, "inputs"): set of names}`` of recorded nonzero inputs.
    given : dict, optional
        Options the user gave: ``detrend``, ``wide`` (bool) and ``channels``.
    doubts : sequence of ((record, channel), str)
        Further reasons for ``doubtful`` (a validation's input-correlated residual).
    params, initial : QuarterCarParams, optional
        The fitted parameters and the fit's start: parameters no quarter car has
        (:func:`implausible`) make the fit poor, whatever its figures.
    fs_hz : float, optional
        The records' (lowest) sample rate, Hz: the band a mode must lie in.

    Returns
    -------
    dict
        ``verdict`` (``"good"``, ``"doubtful"``, ``"poor"``), ``reasons`` (list of str)
        and ``causes`` (list of str, most likely first; empty for a good fit).
    """
    given = dict(given or {})
    at_bound = dict(at_bound or {})
    data = channel_data or {}
    checks = [c if isinstance(c, dict) else c.to_dict() for c in checks]
    reasons: list[str] = []
    bad: list[tuple[str, str]] = []
    for q in quality:
        db, fp = q["db"], q["fit_percent"]
        if not (np.isfinite(db) and db <= DB_POOR and np.isfinite(fp) and fp >= FIT_POOR):
            bad.append((q["record"], q["channel"]))
            reasons.append(f"{q['record']}: {q['channel']}: output error {db:.1f} dB, fit "
                           f"{fp:.1f} % (poor: worse than {DB_POOR:g} dB or below {FIT_POOR:g} %)")
    odd = implausible(params, fs_hz) if params is not None else []
    if odd:
        reasons.append("parameters no quarter car has: " + "; ".join(odd))
    factors = unit_factors(params, initial) if params is not None and initial is not None else []
    on_bounds = [n for n, s in at_bound.items() if s]
    coloured = [w for w in whiteness if w["n_outside"] > _FAR_FROM_WHITE * w["lags"]]
    verdict = "poor" if bad or odd else "good"
    if verdict == "good" and factors:
        verdict = "doubtful"
        reasons.append("parameters at a unit's factor from their start: " + "; ".join(factors))
        coloured = []
    if verdict == "good" and coloured and on_bounds:
        verdict = "doubtful"
        reasons.append("residuals far from white (" + ", ".join(
            f"{w['channel']} {w['n_outside']} of {w['lags']} lags" for w in coloured)
            + f") while {', '.join(on_bounds)} sit on their bounds")
    if not bad and doubts and verdict == "good":
        verdict = "doubtful"
        reasons += [why for _, why in doubts]
        coloured = []
    if verdict == "good":
        return {"verdict": verdict, "reasons": reasons, "causes": []}
    suspects = bad or [(w["record"], w["channel"]) for w in coloured] or [k for k, _ in doubts]
    names = list(dict.fromkeys(c for _, c in suspects))
    causes: list[str] = []
    gains: dict = {}

    def gain(key):  # once per channel: the sign and the units causes both ask
        if key not in gains:
            gains[key] = _gain(*data[key])
        return gains[key]

    # 0) a corrupt sample (the "outlier" data check): it swamps every figure below
    spikes = [f["message"].split(": ", 1)[1] for f in checks if f["check"] == "outlier"]
    if spikes:
        causes.append("a corrupt sample: " + "; ".join(spikes))
    # 1) sign
    flipped = [f["channel"] for f in checks if f["check"] == "sign"]
    for key in suspects:
        if key in data and key[1] not in flipped and gain(key) < 0:
            flipped.append(key[1])
    flipped = list(dict.fromkeys(flipped))
    if flipped:
        causes.append(f"sign: {', '.join(flipped)} opposite to the model's (positive is up, F_t "
                      f"positive in compression): flip it (--scale {flipped[0]}=-1 in qcar-id import)")
    # 2) units
    scaled = []
    for key in suspects:
        if key in data and key[1] not in flipped:
            g = abs(gain(key))
            if np.isfinite(g) and not 1 / 3 <= g <= 3:
                unit = next((why for f, why in _UNIT_FACTORS.items()
                             if abs(abs(np.log(g)) - np.log(f)) < np.log(1.1)), None)
                scaled.append(f"{key[1]} is {g:.3g} times the model's output"
                              + (f" (about a unit's factor: {unit})" if unit else ""))
    if scaled or odd:
        causes.append("units: " + ", ".join(scaled + (["the parameters are no quarter car's (a "
                                                       "wide fit rescales them to absorb a wrong "
                                                       "unit)"] if odd else []) + factors)
                      + " (g written as m/s^2, mm as m, kN as N?): "
                      "check the channel's units attribute or --unit in qcar-id import")
    # 3) offsets
    off_ch = [f["channel"] for f in checks if f["check"] in ("gravity", "static_load")]
    for key in suspects:
        if key in data and key[1] not in off_ch:
            y, ym = data[key]
            if key[1] in _MOTION and given.get("detrend"):
                continue  # offsets of motion channels are estimated already
            if abs(float(np.mean(y - ym))) > 0.3 * float(np.std(y)):
                off_ch.append(key[1])
    off_ch = list(dict.fromkeys(off_ch))
    if off_ch:
        fixes = []
        if any(c in _MOTION for c in off_ch) and not given.get("detrend"):
            fixes.append("--detrend (accelerometer bias, gravity, encoder zero)")
        if "F_t" in off_ch:
            fixes.append("subtract the static load from F_t (remove_static in the import map)")
        causes.append(f"offsets: {', '.join(off_ch)} {'carries' if len(off_ch) == 1 else 'carry'} "
                      "a constant the model lacks"
                      + (": " + "; ".join(fixes) if fixes else ""))
    # 4) an unmeasured input
    recorded = set()
    for key, v in data.items():
        if key[1] == "inputs":
            recorded |= set(v)
    causes.append("an unmeasured input: a force on the car the record does not hold"
                  + ("" if "F_d" in recorded else " (no F_d recorded)")
                  + ", or w not the wheel's true input")
    # 5) the model
    tail = ""
    if on_bounds:
        tail = (f"; {', '.join(on_bounds)} on {'its bound' if len(on_bounds) == 1 else 'their bounds'}: "
                "widen with --bound"
                + ("" if given.get("wide") else " or --wide"))
    causes.append("a model that does not fit the rig (parameters that do not hold for these data, "
                  f"a nonlinear damper, friction, a mode the quarter car lacks, lift-off){tail}")
    if names and verdict == "poor":
        reasons.append(f"worst channel(s): {', '.join(names)}")
    return {"verdict": verdict, "reasons": reasons, "causes": causes}


def verdict_line(v: dict[str, Any], what: str = "fit") -> str | None:
    """The one warning (without ``warning:``) of a poor or doubtful verdict, else ``None``."""
    if v["verdict"] == "good":
        return None
    why = "; ".join(v["reasons"][:2])
    causes = " ".join(f"({i}) {c};" for i, c in enumerate(v["causes"], 1)).rstrip(";")
    return f"the {what} is {v['verdict']} ({why}); likely causes, in order: {causes}"
