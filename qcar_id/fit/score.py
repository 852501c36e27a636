"""Score (Lagrange multiplier) test of candidate extensions at the current fit, no refit.

For a candidate extension with parameters ``phi`` whose null value (friction, Stribeck
excess, lag, delay, inerter, gap, Dahl level ``Fh`` 0) is the current model, one sensitivity pass of the
extended structure at ``phi = 0`` and the current values (:func:`~qcar_id.fit.nonlinear.fit_extended`
with ``evaluate_start``) gives the residual ``e``, its Jacobian ``J`` and ``g = J'e``.  The
Gauss-Newton decrease of the cost ``sum e^2`` it predicts with every variable free,
``g' (J'J)^-1 g``, less the decrease without ``phi``, divided by the residual variance
``sigma^2``, is the score statistic: ``chi^2`` with ``dim phi`` degrees of freedom under the
null, large when the data pull ``phi`` away from zero.  A candidate whose step would take a
parameter bounded at zero below it (friction of the wrong sign) scores 0.  The local
variables (initial states, offsets) start at zero, not at their fitted values: the difference
of the two decreases takes their mismatch out to first order.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["null_values", "score_candidates"]


def null_values(ext: str, p) -> dict[str, float]:
    """The candidate's parameters at the value where it is the model without it (SI)."""
    from ..structure import ModelStructure

    out = {}
    vals = ModelStructure.defaults((ext,), p)
    for n, v in vals.items():
        if n.startswith(("Ff_", "Fst_", "tau_", "gap_", "k3_", "Fh_")) or n == "b_in":
            out[n] = 0.0
        else:  # v_eps, vst_*, g_act, xh_*: their defaults
            out[n] = v
    return out


def score_candidates(records, fit_doc: dict, candidates, options) -> list[dict]:
    """Score test of each candidate at the fit ``fit_doc`` on ``records``, largest first.

    Parameters
    ----------
    records : sequence of Record
        The records the fit was made on.
    fit_doc : dict
        The current fit document (linear or extended).
    candidates : sequence of str
        Extensions to test (each added to the fit's structure).
    options : FitOptions
        The fit's options (channels, detrend, bounds).

    Returns
    -------
    list of dict
        ``extension``, ``score`` (chi^2), ``dof``, ``p_value``, ``direction`` (``"+"``: the
        data pull the parameters up from zero; ``None`` when they push it into its bound).
    """
    from ..params import load_params
    from ..structure import parse_extensions
    from .nonlinear import fit_extended

    p = load_params(fit_doc)
    model = fit_doc.get("model") or {}
    current = tuple(model.get("extensions") or ())
    cur_vals = dict(model.get("parameters") or {})
    out = []
    for c in candidates:
        exts = parse_extensions((*current, c))
        new = {k: v for k, v in null_values(c, p).items() if k not in cur_vals}
        start = {k: v for k, v in fit_doc.items() if k in ("parameters", "units")}
        start["model"] = {"extensions": list(exts), "parameters": {**cur_vals, **new}}
        ev = fit_extended(records, ",".join(exts), dataclasses.replace(options, initial=start,
                                                                       starts=1),
                          evaluate_start=True)
        g, H, lb, ub = ev["g"], ev["H"], ev["lb"], ev["ub"]
        free = np.flatnonzero(ub > lb)
        phi = [i for i, n in enumerate(ev["names"]) if n in new and ub[i] > lb[i]]
        red = np.array([i for i in free if i not in phi], dtype=int)
        Hf = np.linalg.pinv(H[np.ix_(free, free)])
        step = -Hf @ g[free]
        dec_full = float(g[free] @ Hf @ g[free])
        dec_red = float(g[red] @ np.linalg.pinv(H[np.ix_(red, red)]) @ g[red]) if red.size else 0.0
        sigma2 = ev["cost"] / max(ev["n_obs"] - free.size, 1)
        pos = {int(i): k for k, i in enumerate(free)}
        into_bound = all(step[pos[i]] < 0 and ev["x"][i] <= lb[i] + 1e-12 for i in phi) if phi else True
        score = 0.0 if into_bound else max(dec_full - dec_red, 0.0) / sigma2
        dof = max(len(phi), 1)
        out.append({"extension": c, "score": score, "dof": dof,
                    "p_value": _chi2_sf(score, dof), "direction": None if into_bound else "+"})
    return sorted(out, key=lambda r: -r["score"])


def _chi2_sf(x: float, k: int) -> float:
    """Upper tail of the chi^2 distribution with ``k`` degrees of freedom."""
    from scipy.stats import chi2

    v = float(chi2.sf(x, k))
    return v if math.isfinite(v) else 0.0


def suggestion_line(rows) -> str:
    """``try actuator=lag (score 312, p 1e-70), then friction=unsprung (...)``."""
    if not rows or rows[0]["score"] <= 0:
        return "no extension of the library scores above zero at this fit"
    parts = [f"{r['extension']} (score {r['score']:.3g}, p {r['p_value']:.2g})" for r in rows]
    return "try " + ", then ".join(parts)
