"""qcar-id fit: bounded CasADi identification of the seven quarter-car parameters.

>>> from qcar_id.fit import FitOptions, fit_records, fit_report   # doctest: +SKIP
>>> result = fit_records([record], FitOptions(domain="frequency"))  # doctest: +SKIP
>>> print(fit_report(result))                                       # doctest: +SKIP
"""

from .core import fit_records
from .options import FitOptions, parse_bound, resolve_bounds
from .plot import plot_fit
from .result import FitResult, fit_report

__all__ = ["FitOptions", "FitResult", "fit_records", "fit_report", "parse_bound", "plot_fit",
           "resolve_bounds"]
