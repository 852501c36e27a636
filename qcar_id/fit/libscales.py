"""Decision-variable scales of the extensions the structure search added (stribeck, inerter,
freeplay, actuator, hysteresis): what :func:`qcar_id.fit.nonlinear.ext_scales` reads for them."""

from __future__ import annotations

from ..params import QuarterCarParams
from ..structure import G, ModelStructure

#: Reference of the actuator time constant (its unit in the decision variables), s.
TAU_ACT_REF = 1e-3
#: Upper bound of the actuator time constant, s.
TAU_ACT_MAX = 0.05
#: Bounds of the Dahl pre-sliding displacement ``xh_*``, m.  The lower one keeps the bristle
#: state's RK4 step stable: its rate is ``|v| / xh``, and RK4 needs ``h |v| / xh < 2.78``
#: (``h`` the sub-step, 0.5 ms at 500 Hz with 4 sub-steps: ``|v|`` up to 0.5 m/s).
XH_RANGE = (1e-4, 1e-2)
#: A freed actuator gain within these values.
G_ACT_RANGE = (0.5, 2.0)


def search_scales(name: str, structure: ModelStructure, p: QuarterCarParams, w_rms: float,
                  free=()):
    """Reference and scaled bounds ``(ref, lo, hi)`` of a parameter of the extensions added for
    the search (:mod:`qcar_id.structure`), or None for a held one.

    ``Fst_*`` in units of 1 % of the static weight (0 .. 100), ``vst_*`` in units of
    :data:`~qcar_id.structure.VST_DEFAULT` (0.1 .. 100), ``b_in`` in units of ``m_u``
    (0 .. 10), ``gap_*`` in units of the road's RMS (0 .. 10), ``tau_act`` in ms
    (0 .. :data:`TAU_ACT_MAX`), ``g_act`` (held unless freed) within :data:`G_ACT_RANGE`,
    ``Fh_*`` as ``Fst_*``, ``xh_*`` in units of :data:`~qcar_id.structure.XH_DEFAULT` within
    :data:`XH_RANGE`.
    """
    from ..structure import VST_DEFAULT, XH_DEFAULT

    weight = (p.m_s + p.m_u) * G
    if name.startswith(("Fst_", "Fh_")):
        return (0.01 * weight, 0.0, 100.0)
    if name.startswith("xh_"):
        return (XH_DEFAULT, XH_RANGE[0] / XH_DEFAULT, XH_RANGE[1] / XH_DEFAULT)
    if name.startswith("vst_"):
        return (VST_DEFAULT, 0.1, 100.0)
    if name == "b_in":
        return (p.m_u, 0.0, 10.0)
    if name.startswith("gap_"):
        return (max(w_rms, 1e-6), 0.0, 10.0)
    if name == "tau_act":
        return (TAU_ACT_REF, 0.0, TAU_ACT_MAX / TAU_ACT_REF)
    if name == "g_act" and "g_act" in free:
        return (1.0, *G_ACT_RANGE)
    return None
