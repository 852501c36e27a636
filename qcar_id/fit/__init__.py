"""qcar-id fit: bounded CasADi identification of the seven quarter-car parameters.

The package is also the front door's ``qcar_id.fit(records, ...)``: calling it calls
:func:`qcar_id.fit.front.fit` (one entry for every structure), since the subpackage and the
function share the name ``qcar_id.fit``.

>>> from qcar_id.fit import FitOptions, fit_records, fit_report   # doctest: +SKIP
>>> result = fit_records([record], FitOptions(domain="frequency"))  # doctest: +SKIP
>>> print(fit_report(result))                                       # doctest: +SKIP
"""

import sys
import types

from .core import fit_records
from .options import FitOptions, parse_bound, resolve_bounds
from .plot import plot_fit
from .result import FitResult, fit_report


class _FitPackage(types.ModuleType):
    """This package, callable: ``qcar_id.fit(records, ...)`` is :func:`qcar_id.fit.front.fit`."""

    def __call__(self, records, **kwargs):
        from .front import fit

        return fit(records, **kwargs)


sys.modules[__name__].__class__ = _FitPackage

__all__ = ["FitOptions", "FitResult", "fit_records", "fit_report", "parse_bound", "plot_fit",
           "resolve_bounds"]
