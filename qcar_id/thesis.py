"""Every number qcar-id quotes from the thesis, once.

The code reads them from here (presets, study settings, the report's
"thesis" columns); tests compare computed results with them.  Values are in
SI units unless the name says otherwise; table and section numbers are the
thesis's.  This module imports nothing from qcar-id (a leaf), so any layer
may read it.
"""

from __future__ import annotations

__all__ = [
    "INTEGRATOR_SETTINGS",
    "SENSITIVITY_STEP",
    "TABLE_4_2",
    "TABLE_4_3",
    "TABLE_4_4",
    "TABLE_4_4_PARAMS",
    "TABLE_5_1_INITIAL",
    "TABLE_5_1_MS_REL_BOUND",
    "TABLE_5_1_REL_BOUND",
    "TABLE_5_3",
    "FD_CUTOFF_HZ",
    "FD_ORDER",
    "ROAD_BAND_HZ",
    "ROAD_ORDER",
    "SWEEP_AMPLITUDE_M",
    "SWEEP_FREQS_HZ",
]

# --- the car ------------------------------------------------------------------

#: Table 4-2 (the "optimized" column of Table 5-1): the car used everywhere in
#: the thesis; kg, N/m, N s/m.
TABLE_4_2: dict[str, float] = {
    "m_s": 250.0, "m_u": 34.0, "k_s": 286716.0, "k_u": 423645.0,
    "b_s": 5220.0, "b_u": 726.0, "b_sf": 3173.0,
}

#: Table 5-1, "initial value" column: where the thesis's fit started; kg, N/m, N s/m.
TABLE_5_1_INITIAL: dict[str, float] = {
    "m_s": 246.0, "m_u": 45.0, "k_s": 33000.0, "k_u": 385000.0,
    "b_s": 1400.0, "b_u": 100.0, "b_sf": 10.0,
}

#: Table 5-1's bounds: +-20 % around the initial value ...
TABLE_5_1_REL_BOUND: float = 0.20
#: ... except ``m_s``, +-2 % (weighed on the rig).
TABLE_5_1_MS_REL_BOUND: float = 0.02

# --- the excitation (sec. 4.4, 5.4) --------------------------------------------

#: Pass band of the road input's band-pass Butterworth, Hz.
ROAD_BAND_HZ: tuple[float, float] = (0.5, 15.0)
#: Its total order (6 poles).
ROAD_ORDER: int = 6
#: Cut-off of the disturbance force's low-pass Butterworth, Hz.
FD_CUTOFF_HZ: float = 2.0
#: Its order (4 poles).
FD_ORDER: int = 4
#: Sine dwells of the rig's sweep (sec. 5.4): 3 to 19 Hz ...
SWEEP_FREQS_HZ: tuple[int, ...] = tuple(range(3, 20))
#: ... at +-2 mm of ``w``, m.
SWEEP_AMPLITUDE_M: float = 2e-3

# --- the simulation studies (sec. 4.4, 4.5) --------------------------------------

#: Table 4-3: the three tests.
TABLE_4_3: dict[int, str] = {1: "random w only", 2: "random F_d only", 3: "random w and F_d"}

#: Integrator settings of sec. 4.4.1-4.4.3 per test: (break Hz, zeta) by integrator.
INTEGRATOR_SETTINGS: dict[int, dict[str, tuple[float, float]]] = {
    1: {"single": (0.1, 0.3), "complex": (0.1, 0.3)},
    2: {"single": (0.05, 0.3), "complex": (0.03, 0.3)},
    3: {"single": (0.02, 0.3), "complex": (0.02, 0.3)},
}

#: Sec. 4.5: each estimator parameter changed by -20 % in turn.
SENSITIVITY_STEP: float = -0.2

#: Parameters varied in Table 4-4, in its order.
TABLE_4_4_PARAMS: tuple[str, ...] = ("m_s", "k_s", "b_s", "b_sf", "m_u", "k_u", "b_u")


def _cells(words: str) -> dict[str, str | None]:
    # "F_d=significant; w=good; ..." -> {"F_d": "significant", ...}; "?" -> None
    out: dict[str, str | None] = {}
    for item in words.split(";"):
        k, v = item.split("=")
        out[k.strip()] = None if v.strip() == "?" else v.strip()
    return out


#: Table 4-4, per varied parameter, per test, per estimate, in the thesis's
#: words.  ``less significant`` (k_s, b_s, test 1, F_d) lies between small and
#: significant; k_s test 2 ``w'`` is cut off in the text ("w' is") and left out
#: (None).
TABLE_4_4: dict[str, dict[int, dict[str, str | None]]] = {
    "m_s": {1: _cells("F_d=significant; w=good; w_dot=good; F_t=good"),
            2: _cells("F_d=negligible; w=good; w_dot=good; F_t=good"),
            3: _cells("F_d=significant; w=good; w_dot=good; F_t=good")},
    "k_s": {1: _cells("w=small; w_dot=small; F_t=small; F_d=less significant"),
            2: _cells("F_t=small; F_d=small; w=negligible; w_dot=?"),
            3: _cells("w=small; w_dot=small; F_t=small; F_d=significant")},
    "b_s": {1: _cells("w=small; w_dot=small; F_t=small; F_d=less significant"),
            2: _cells("F_d=negligible; w=good; w_dot=good; F_t=good"),
            3: _cells("w=small; w_dot=small; F_t=small; F_d=significant")},
    "b_sf": {1: _cells("F_d=negligible; w=good; w_dot=good; F_t=good"),
             2: _cells("F_d=negligible; w=good; w_dot=good; F_t=good"),
             3: _cells("F_d=small; w=good; w_dot=good; F_t=good")},
    "m_u": {1: _cells("w=negligible; w_dot=negligible; F_t=negligible; F_d=good"),
            2: _cells("w=good; w_dot=good; F_t=good; F_d=good"),
            3: _cells("w=negligible; w_dot=negligible; F_t=negligible; F_d=negligible")},
    "k_u": {1: _cells("w=significant; w_dot=significant; F_t=good; F_d=good"),
            2: _cells("w=negligible; w_dot=good; F_d=good; F_t=good"),
            3: _cells("w=small; w_dot=small; F_t=good; F_d=good")},
    "b_u": {1: _cells("w=negligible; w_dot=negligible; F_t=good; F_d=good"),
            2: _cells("w=good; w_dot=good; F_t=good; F_d=good"),
            3: _cells("w=good; w_dot=good; F_t=good; F_d=good")},
}

# --- the rig (sec. 5.4) -------------------------------------------------------------

#: Table 5-3 as printed: estimate -> (dB, percent).  The percent column does
#: not follow from the dB column through Eq. 5.1/5.2 (100 * 10**(dB/20)).
TABLE_5_3: dict[str, tuple[float, float]] = {
    "w": (-9.8, 61.3), "w_dot": (-15.4, 46.3), "F_t": (-21.8, 33.6),
}
