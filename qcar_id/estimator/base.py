"""What every disturbance estimator shares: the protocol, the estimate names, labels, units.

An estimator runs whole records (``estimate``) and says what it is
(``name``, ``settings_dict``, ``describe``); :mod:`qcar_id.evaluation`
scores any object that does, whatever its kind.  Nothing here imports an
estimator or the scoring layer.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..errors import UsageError

__all__ = ["LABELS", "SCORED", "UNITS", "Estimator", "check_inputs"]

#: The estimates of the disturbance inputs and tire force (scored by ``evaluate``).
SCORED: tuple[str, ...] = ("w", "w_dot", "F_t", "F_d")
#: Thesis names of the scored estimates, for tables.
LABELS: dict[str, str] = {"w": "w", "w_dot": "w'", "F_t": "F_t", "F_d": "F_d"}
#: SI units of the scored estimates.
UNITS: dict[str, str] = {"w": "m", "w_dot": "m/s", "F_t": "N", "F_d": "N"}


@runtime_checkable
class Estimator(Protocol):
    """The batch interface the scoring layer needs of an estimator.

    ``estimate(a_s, a_u, F_c)`` takes the accelerations (m/s^2) and the
    control force (N, or ``None``) as 1-D arrays of one length and returns at
    least ``w`` (m), ``w_dot`` (m/s), ``F_t`` and ``F_d`` (N) as arrays of
    that length.  A class may also offer ``for_record(record, params,
    settings)`` (a classmethod) to derive what it needs from the record it
    will run on (:func:`qcar_id.estimator.make_estimator` uses it).
    """

    name: str

    def estimate(self, a_s, a_u, F_c=None) -> dict[str, np.ndarray]:
        """Whole records: estimates by name, SI units."""
        ...

    def settings_dict(self) -> dict[str, Any]:
        """The settings as a plain, JSON-ready dict (for result documents)."""
        ...

    def describe(self) -> str:
        """One line for reports."""
        ...


def check_inputs(a_s, a_u, F_c=None):
    """The measured inputs of an estimator as float arrays, checked.

    Shared by the open-loop and the Kalman estimator.

    Parameters
    ----------
    a_s, a_u : array_like
        Sprung and unsprung mass accelerations, m/s^2, 1-D of one length.
    F_c : array_like, optional
        Control force, N, of the same length.

    Returns
    -------
    a_s, a_u : ndarray
    F_c : ndarray or None
        None when not given.

    Raises
    ------
    UsageError
        The shapes do not match.
    """
    a_s = np.asarray(a_s, dtype=float)
    a_u = np.asarray(a_u, dtype=float)
    if a_s.ndim != 1 or a_s.shape != a_u.shape:
        raise UsageError(f"a_s and a_u must be 1-D of one length, got {a_s.shape} and {a_u.shape}")
    if F_c is not None:
        F_c = np.asarray(F_c, dtype=float)
        if F_c.shape != a_s.shape:
            raise UsageError(f"F_c must match a_s in length, got {F_c.shape} and {a_s.shape}")
    return a_s, a_u, F_c
