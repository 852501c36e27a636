"""Quarter-car parameters: the frozen dataclass, presets and parameter files.

The seven parameters of the thesis's linear quarter-car model, in SI units.
A parameter file is JSON: a flat object with the seven names, or any object
with a ``"parameters"`` member holding them (a fit result is a valid
parameter file).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from . import thesis
from .errors import ParameterError

__all__ = [
    "PARAM_NAMES",
    "PARAM_UNITS",
    "PRESETS",
    "QuarterCarParams",
    "load_params",
]

#: Parameter names in the order used for arrays throughout qcar-id.
PARAM_NAMES: tuple[str, ...] = ("m_s", "m_u", "k_s", "k_u", "b_s", "b_u", "b_sf")

#: SI unit of each parameter.
PARAM_UNITS: dict[str, str] = {
    "m_s": "kg",
    "m_u": "kg",
    "k_s": "N/m",
    "k_u": "N/m",
    "b_s": "N s/m",
    "b_u": "N s/m",
    "b_sf": "N s/m",
}


@dataclass(frozen=True)
class QuarterCarParams:
    """Parameters of the linear quarter-car model (thesis sec. 3.1).

    All values must be positive and finite.

    Examples
    --------
    >>> p = QuarterCarParams.preset("thesis")
    >>> p.m_s, p.k_u
    (250.0, 423645.0)
    >>> p.scaled(2.0).m_s
    500.0
    """

    m_s: float
    """Sprung mass, kg."""
    m_u: float
    """Unsprung mass (wheel, upright, brake, half the strut and arms), kg."""
    k_s: float
    """Suspension spring stiffness, N/m."""
    k_u: float
    """Tire vertical stiffness, N/m."""
    b_s: float
    """Suspension damping coefficient, N s/m."""
    b_u: float
    """Tire damping coefficient, N s/m."""
    b_sf: float
    """Viscous friction of the sprung-mass linear guides, on the sprung mass's
    absolute velocity, N s/m."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            try:
                if isinstance(value, (bool, str, bytes)):  # JSON true or "250" is a typo, not 1.0
                    raise TypeError
                x = float(value)
            except (TypeError, ValueError):
                raise ParameterError(
                    f"parameter {f.name} must be a number in {PARAM_UNITS[f.name]}, got {value!r}"
                ) from None
            if not math.isfinite(x) or x <= 0.0:
                raise ParameterError(
                    f"parameter {f.name} must be positive and finite "
                    f"({PARAM_UNITS[f.name]}), got {x!r}"
                )
            object.__setattr__(self, f.name, x)

    # --- construction -------------------------------------------------
    @classmethod
    def from_mapping(cls, data: dict[str, Any], *, source: str = "mapping",
                     strict: bool = False) -> QuarterCarParams:
        """Build from a mapping with the seven names.

        Parameters
        ----------
        data : dict
            Mapping of parameter name to value in SI units.
        source : str
            What the mapping came from, used in error messages.
        strict : bool
            Refuse keys other than the seven names (a parameter file's typo such
            as ``"b_sff"`` or ``"k_t"``), naming the closest known name.  Extra
            keys are ignored when False.
        """
        if not isinstance(data, dict):
            raise ParameterError(f"{source}: parameters must be a JSON object, got {type(data).__name__}")
        if strict:
            unknown = [k for k in data if k not in PARAM_NAMES]
            if unknown:
                raise ParameterError(f"{source}: {_unknown_names_text(unknown)}")
        missing = [n for n in PARAM_NAMES if n not in data]
        if missing:
            raise ParameterError(
                f"{source}: missing parameter(s) {', '.join(missing)} "
                f"(need all of {' '.join(PARAM_NAMES)})"
            )
        try:
            return cls(**{n: data[n] for n in PARAM_NAMES})
        except ParameterError as exc:
            raise ParameterError(f"{source}: {exc}") from None

    @classmethod
    def from_array(cls, values) -> QuarterCarParams:
        """Build from a sequence in :data:`PARAM_NAMES` order."""
        values = list(values)
        if len(values) != len(PARAM_NAMES):
            raise ParameterError(f"need {len(PARAM_NAMES)} values in order {PARAM_NAMES}, got {len(values)}")
        return cls(**dict(zip(PARAM_NAMES, values, strict=True)))

    @classmethod
    def preset(cls, name: str) -> QuarterCarParams:
        """A named preset: ``thesis`` (Table 4-2) or ``thesis-initial`` (Table 5-1)."""
        try:
            return PRESETS[name]
        except KeyError:
            raise ParameterError(
                f"unknown parameter preset {name!r} (known: {', '.join(sorted(PRESETS))})"
            ) from None

    # --- views ----------------------------------------------------------
    def to_dict(self) -> dict[str, float]:
        """The seven values as a plain dict, SI units."""
        return asdict(self)

    def as_array(self):
        """The values as a numpy array in :data:`PARAM_NAMES` order."""
        import numpy as np

        return np.array([getattr(self, n) for n in PARAM_NAMES], dtype=float)

    def replace(self, **changes: float) -> QuarterCarParams:
        """A copy with some values changed."""
        unknown = set(changes) - set(PARAM_NAMES)
        if unknown:
            raise ParameterError(f"unknown parameter name(s) {sorted(unknown)}; known: {PARAM_NAMES}")
        return replace(self, **changes)

    def scaled(self, factor: float) -> QuarterCarParams:
        """All seven values times ``factor``.

        With ``F_d = F_c = 0`` this leaves the accelerations unchanged (the
        scale direction that accelerations alone cannot identify).
        """
        return QuarterCarParams.from_array(self.as_array() * float(factor))

    def ratios(self) -> dict[str, float]:
        """Scale-free ratios ``p / m_s`` for the six other parameters."""
        return {f"{n}/m_s": getattr(self, n) / self.m_s for n in PARAM_NAMES if n != "m_s"}

    def to_json(self) -> str:
        """JSON text of a valid parameter file."""
        return json.dumps({"parameters": self.to_dict(), "units": PARAM_UNITS}, indent=2)


PRESETS: dict[str, QuarterCarParams] = {
    # Table 4-2, the "optimized" column of Table 5-1: used everywhere in the thesis.
    "thesis": QuarterCarParams(**thesis.TABLE_4_2),
    # The "initial value" column of Table 5-1, where the thesis's fit started.
    "thesis-initial": QuarterCarParams(**thesis.TABLE_5_1_INITIAL),
}


def load_params(spec: str | Path | QuarterCarParams | dict) -> QuarterCarParams:
    """Parameters from a preset name, a JSON parameter file, a mapping or an instance.

    Parameters
    ----------
    spec : str, Path, QuarterCarParams or dict
        A preset name (``thesis``, ``thesis-initial``), the path of a JSON
        file (flat, or with a ``"parameters"`` member), a mapping, or a
        :class:`QuarterCarParams` (returned as is).

    Returns
    -------
    QuarterCarParams

    Raises
    ------
    ParameterError
        Unknown preset, unreadable or malformed file, missing or invalid value, or a
        fit result whose solver did not converge (``"solver": {"success": false}``).
    """
    if isinstance(spec, QuarterCarParams):
        return spec
    if isinstance(spec, dict):
        _refuse_failed_fit(spec, "mapping")
        data = spec.get("parameters", spec)
        return QuarterCarParams.from_mapping(data, strict="parameters" in spec)
    text = str(spec)
    if text in PRESETS:
        return PRESETS[text]
    path = Path(text)
    if not path.exists():
        raise ParameterError(
            f"{text}: neither a parameter preset ({', '.join(sorted(PRESETS))}) nor an existing file"
        )
    from ._io import wrong_kind

    wrong = wrong_kind(path, "a fit or parameter file", allowed=("fit", "params", "json"))
    if wrong is not None:  # a record where the fit belongs: say so, not "byte 0x89"
        raise ParameterError(wrong)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{path}: cannot read parameter file: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ParameterError(
            f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None
    if isinstance(data, dict):
        _refuse_failed_fit(data, str(path))
        if "parameters" in data:
            data = data["parameters"]
    # a parameter file holds the seven names and nothing else: a typo is refused, not ignored
    return QuarterCarParams.from_mapping(data, source=str(path), strict=True)


def _unknown_names_text(unknown: list[str]) -> str:
    """``unknown parameter 'b_sff' (did you mean 'b_sf'?; known: ...)``."""
    import difflib

    parts = []
    for name in unknown:
        close = difflib.get_close_matches(str(name), PARAM_NAMES, n=1, cutoff=0.0)
        parts.append(f"{name!r} (did you mean {close[0]!r}?)" if close else repr(name))
    word = "parameter" if len(unknown) == 1 else "parameters"
    return f"unknown {word} {', '.join(parts)}; known: {' '.join(PARAM_NAMES)}"


def _refuse_failed_fit(doc: dict, source: str) -> None:
    """A fit result whose solver failed is not a parameter set to build on."""
    solver = doc.get("solver")
    if isinstance(solver, dict) and solver.get("success") is False:
        raise ParameterError(
            f"{source}: a fit that did not converge (solver status "
            f"{solver.get('status', 'unknown')!r}); its parameters are not an estimate. Refit, or "
            "copy the values into a plain parameter file to use them anyway"
        )
