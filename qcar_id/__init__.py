"""qcar-id: identify a quarter-car model from test-rig records, estimate the
road input and tire force from two accelerometers, and report the result.

The front door (docs/api.md)::

    import qcar_id
    rec = qcar_id.read_record("datasets/rig_random.h5")
    result = qcar_id.fit(rec, wide=True, detrend=True)
    print(result.report())

Every name is loaded on first use (PEP 562 ``__getattr__``): ``import qcar_id`` costs
nothing beyond this file, and ``qcar-id --help`` does not pay for the library.
"""

from __future__ import annotations

# typing.TYPE_CHECKING without importing typing (3 ms of every process)
TYPE_CHECKING = False

#: The one source of the version: pyproject.toml reads it (setuptools dynamic version).
__version__ = "0.1.0"

# name -> the module that defines it (imported on first use)
_WHERE = {
    "read_record": "qcar_id.records", "read_records": "qcar_id.records",
    "write_records": "qcar_id.records", "Record": "qcar_id.records",
    "QuarterCarParams": "qcar_id.params", "load_params": "qcar_id.params",
    "load_fit": "qcar_id.api", "validate": "qcar_id.api",
    "evaluate": "qcar_id.api", "simulate_random": "qcar_id.api", "simulate_sweep": "qcar_id.api",
    "FitOptions": "qcar_id.fit.options", "FitResult": "qcar_id.fit.result",
    "ValidateResult": "qcar_id.fit.validate", "EvaluateRun": "qcar_id.evaluation.run",
    "FrfResult": "qcar_id.frf.result",
    "QcarIdError": "qcar_id.errors",
}
# front-door names that differ from the library's
_ALIAS = {"frf_sweep": ("qcar_id.frf.sweep", "sweep_frf"),
          "frf_random": ("qcar_id.frf.random", "random_frf"),
          "EvaluationResult": ("qcar_id.evaluation.run", "EvaluateRun")}

# literal, so linters read it; tests/test_front_door.py checks it against the tables
__all__ = [
    "__version__",
    "EvaluateRun",
    "EvaluationResult",
    "FitOptions",
    "FitResult",
    "FrfResult",
    "QcarIdError",
    "QuarterCarParams",
    "Record",
    "ValidateResult",
    "evaluate",
    "fit",
    "frf_random",
    "frf_sweep",
    "load_fit",
    "load_params",
    "read_record",
    "read_records",
    "simulate_random",
    "simulate_sweep",
    "validate",
    "write_records",
]

if TYPE_CHECKING:  # what linters and type checkers see
    from . import fit
    from .api import evaluate, load_fit, simulate_random, simulate_sweep, validate
    from .errors import QcarIdError
    from .evaluation.run import EvaluateRun
    from .evaluation.run import EvaluateRun as EvaluationResult
    from .fit.options import FitOptions
    from .fit.result import FitResult
    from .fit.validate import ValidateResult
    from .frf.random import random_frf as frf_random
    from .frf.result import FrfResult
    from .frf.sweep import sweep_frf as frf_sweep
    from .params import QuarterCarParams, load_params
    from .records import Record, read_record, read_records, write_records


def __getattr__(name: str):
    from importlib import import_module

    if name == "fit":  # the subpackage, callable: qcar_id.fit(records, ...) (qcar_id/fit/__init__.py)
        return import_module("qcar_id.fit")
    where = _ALIAS.get(name) or ((_WHERE[name], name) if name in _WHERE else None)
    if where is None:
        raise AttributeError(f"module 'qcar_id' has no attribute {name!r}")

    value = getattr(import_module(where[0]), where[1])
    globals()[name] = value  # found once
    return value


def __dir__():
    return sorted({*globals(), *_WHERE, *_ALIAS, "fit"})
