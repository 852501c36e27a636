"""Estimators by name, resolved lazily (``--estimator NAME``, ``evaluate_record(estimator=NAME)``).

The built-in estimators are named by ``"module:Class"`` strings, imported only
when one is built (as :data:`qcar_id.batch.jobs.JOB_KINDS` names job kinds), so
no module registers itself at import time and every built-in name is known
before any estimator module is loaded.  :func:`register_estimator` adds more:
a factory, or another ``"module:Class"`` string.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from ..errors import UsageError

__all__ = ["ESTIMATORS", "check_estimator", "estimator_factory", "make_estimator",
           "register_estimator"]

#: Estimator factories by name: a ``"module:Class"`` path (imported on first use) or a
#: callable ``factory(params, fs=..., settings=...) -> estimator``.
ESTIMATORS: dict[str, str | Callable[..., Any]] = {
    "open-loop": "qcar_id.estimator.openloop:OpenLoopEstimator",
    "kalman": "qcar_id.estimator.kalman:KalmanEstimator",
}


def register_estimator(name: str, factory: str | Callable[..., Any]) -> None:
    """Make an estimator available to ``evaluate_record`` and ``--estimator NAME``.

    ``factory(params, fs=fs, settings=settings)`` must return an object of the
    :class:`~qcar_id.estimator.base.Estimator` protocol (``estimate``, ``name``,
    ``settings_dict``, ``describe``); ``settings=None`` means its defaults.

    Parameters
    ----------
    name : str
        The name for ``--estimator`` and :func:`make_estimator`.
    factory : callable or str
        ``factory(params, fs=fs, settings=settings)``: ``params`` a
        :class:`~qcar_id.params.QuarterCarParams` (SI), ``fs`` in Hz; or a
        ``"module:Class"`` path to such a class, imported when first built.
    """
    ESTIMATORS[name] = factory


def check_estimator(name: str) -> None:
    """Raise :class:`UsageError` naming every estimator when ``name`` is not registered."""
    if name not in ESTIMATORS:
        raise UsageError(f"unknown estimator {name!r}; known: {', '.join(sorted(ESTIMATORS))}")


def estimator_factory(name: str) -> Callable[..., Any]:
    """The factory (class or callable) registered as ``name``, imported when a path.

    Raises
    ------
    UsageError
        An unknown name, or a ``"module:Class"`` path that does not import.
    """
    check_estimator(name)
    target = ESTIMATORS[name]
    if not isinstance(target, str):
        return target
    mod, _, attr = target.partition(":")
    try:
        return getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError) as exc:
        raise UsageError(f"estimator {name!r}: cannot import {target}: {exc}") from None


def make_estimator(name: str, params, *, fs: float | None = None, settings=None, record=None):
    """Build a registered estimator by name.

    Parameters
    ----------
    name : str
        A name of :data:`ESTIMATORS`.
    params : QuarterCarParams
        The estimator's model of the car, SI units.
    fs : float, optional
        Sample rate, Hz (default: the record's).
    settings : object, optional
        The estimator's settings (its defaults when ``None``).
    record : Record, optional
        The record it will run on: a factory with a ``for_record(record,
        params, settings)`` classmethod derives what it needs from it (the
        Kalman estimator its noise and excitation levels).

    Returns
    -------
    object
        The estimator (:class:`~qcar_id.estimator.base.Estimator`).

    Raises
    ------
    UsageError
        An unknown name, or neither ``fs`` nor ``record``.
    """
    factory = estimator_factory(name)
    if record is not None and hasattr(factory, "for_record"):
        return factory.for_record(record, params, settings)
    if fs is None:
        if record is None:
            raise UsageError(f"estimator {name!r}: give the sample rate fs (Hz) or the record")
        fs = record.sample_rate_hz
    return factory(params, fs=fs, settings=settings)
