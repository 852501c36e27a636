"""Settings, test records and scores shared by the simulation studies.

Errors are Eq. 5.1 in dB: ``10 log10(mean(e^2) / P_ref)`` with ``P_ref`` the
mean square of the true signal in that test.  Where a test does not excite
a quantity (``w``, ``w'`` in test 2; ``F_d`` in test 1) its power in test 3
is the reference instead (marked ``*`` in the tables).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import thesis
from .._settings import Settings
from ..errors import UsageError
from ..params import QuarterCarParams
from ..records import Record

__all__ = ["CLASS_THRESHOLDS_DB", "ESTIMATES", "TESTS", "StudySettings", "classify", "study_records"]

#: The three tests of Table 4-3.
TESTS: dict[int, str] = thesis.TABLE_4_3
#: Estimates scored in the studies.
ESTIMATES: tuple[str, ...] = ("w", "w_dot", "F_t", "F_d")
CHANNEL_LABEL = {"w": "w", "w_dot": "w'", "F_t": "F_t", "F_d": "F_d"}

#: change): -40 dB is 1 % RMS, -20 dB is 10 % RMS.
CLASS_THRESHOLDS_DB: tuple[float, float] = (-40.0, -20.0)


def classify(db: float, thresholds_db: tuple[float, float] = CLASS_THRESHOLDS_DB) -> str:
    """``negligible`` (< -40 dB), ``small`` (-40 to -20 dB) or ``significant`` (>= -20 dB).

    Parameters
    ----------
    db : float
        Eq. 5.1 change of an estimate, dB (``-inf``: no change).
    thresholds_db : (float, float)
        Upper limits of ``negligible`` and ``small``, dB.

    Returns
    -------
    str
        ``"negligible"``, ``"small"`` or ``"significant"``.
    """
    lo, hi = thresholds_db
    if not db >= lo:  # also -inf (no change at all)
        return "negligible"
    return "small" if db < hi else "significant"


@dataclass(frozen=True)
class StudySettings(Settings):
    """Inputs and plant of the simulation studies."""

    _what = "study setting"

    duration_s: float = 60.0
    """Length of each test record, s."""
    fs: float = 1000.0
    """Sample rate of records and estimator, Hz."""
    w_rms: float = 1e-3
    """RMS of the road input ``w`` in tests 1 and 3, m."""
    band_hz: tuple[float, float] = thesis.ROAD_BAND_HZ
    """Pass band of the 6-pole band-pass Butterworth on ``w``, Hz."""
    fd_rms: float = 50.0
    """RMS of the disturbance force ``F_d`` in tests 2 and 3, N."""
    fd_fc_hz: float = thesis.FD_CUTOFF_HZ
    """Cut-off of the 4-pole low-pass Butterworth on ``F_d``, Hz."""
    seed: int = 0
    """Seed of the excitation noise."""
    plant: str = "exact"
    """``"exact"`` (continuous car, simulated exactly) or ``"tustin"`` (the car
    discretised like the estimator, the thesis's discrete-time simulation)."""
    skip_s: float = 0.0
    """Start-up time excluded from the scores, s (records and estimator start at rest)."""

    def __post_init__(self) -> None:
        if self.plant not in ("exact", "tustin"):
            raise UsageError(f"plant must be 'exact' or 'tustin', got {self.plant!r}")
        if not (self.duration_s > 0 and self.fs > 0):
            raise UsageError(f"duration and fs must be positive, got {self.duration_s!r} s, {self.fs!r} Hz")
        if not (self.w_rms > 0 and self.fd_rms > 0):
            raise UsageError(f"w RMS and F_d RMS must be positive, got {self.w_rms!r} m, {self.fd_rms!r} N")
        if not self.skip_s >= 0 or self.skip_s >= self.duration_s:
            raise UsageError(f"skip must lie in [0, duration), got {self.skip_s!r} s")


def _tustin_channels(p: QuarterCarParams, fs: float, w_dot: np.ndarray, F_d: np.ndarray) -> dict:
    """The appendix plant (``w`` a state driven by ``w'``), Tustin-discretised, from rest."""
    from scipy import signal

    from ..model import OUTPUTS, appendix_matrices

    m = appendix_matrices(p)
    # inputs [F_d, w'] through F and E; F_c = 0
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((m.A, m.F, m.C, m.E), 1.0 / fs, method="bilinear")
    u = np.column_stack([F_d, w_dot])
    Bu = u @ Bd.T
    X = np.empty((u.shape[0], Ad.shape[0]))
    x = np.zeros(Ad.shape[0])
    for k in range(u.shape[0]):
        X[k] = x
        x = Ad @ x + Bu[k]
    y = X @ Cd.T + u @ Dd.T
    out = {name: y[:, i] for i, name in enumerate(OUTPUTS)}
    return {"a_s": out["a_s"], "a_u": out["a_u"], "w": out["w"], "w_dot": np.array(w_dot),
            "F_t": out["F_t"], "F_d": np.array(F_d), "F_c": np.zeros_like(w_dot)}


def study_records(p: QuarterCarParams, settings: StudySettings = StudySettings()) -> dict[int, Record]:
    """The records of tests 1-3 (Table 4-3) for a car and study settings.

    Parameters
    ----------
    p : QuarterCarParams
        The car (plant), SI units.
    settings : StudySettings
        Length (s), rate (Hz), input levels (m, N), seed and plant.

    Returns
    -------
    dict of int to Record
        Keys 1, 2, 3; channels ``a_s``, ``a_u`` (m/s^2), ``w`` (m), ``w_dot``
        (m/s), ``F_t``, ``F_d``, ``F_c`` (N), noise-free, from rest.
    """
    from ..simulate import RandomSettings, random_record

    s = settings
    recs: dict[int, Record] = {}
    for test, (w_rms, fd_rms) in {1: (s.w_rms, 0.0), 2: (0.0, s.fd_rms), 3: (s.w_rms, s.fd_rms)}.items():
        rs = RandomSettings(duration_s=s.duration_s, fs=s.fs, w_rms=w_rms, band_hz=tuple(s.band_hz),
                            fd_rms=fd_rms, fd_fc_hz=s.fd_fc_hz, seed=s.seed)
        rec = random_record(p, rs)
        ch = dict(rec.channels)
        if s.plant == "tustin":
            ch = _tustin_channels(p, s.fs, rec["w_dot"], rec["F_d"])
        recs[test] = Record(ch, s.fs, name=f"test{test}", source=f"{s.plant} plant",
                            attrs=dict(rec.attrs))
    return recs


def reference_powers(recs: dict[int, Record], k0: int) -> dict[int, dict[str, tuple[float, bool]]]:
    """Reference power per test and estimate, and whether test 3 supplied it."""
    out: dict[int, dict[str, tuple[float, bool]]] = {}
    for test, rec in recs.items():
        out[test] = {}
        for name in ESTIMATES:
            pw = float(np.mean(rec[name][k0:] ** 2))
            if pw > 0:
                out[test][name] = (pw, False)
            else:
                out[test][name] = (float(np.mean(recs[3][name][k0:] ** 2)), True)
    return out


def error_db(err: np.ndarray, power: float) -> float:
    ms = float(np.mean(err**2))
    return float(10 * np.log10(ms / power)) if ms > 0 else float("-inf")

