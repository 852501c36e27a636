"""Model structure as data: the linear quarter car plus named grey-box extensions.

A structure is a set of extensions, each written ``KIND=VALUE`` as on the
command line (``friction=unsprung,delay=a_s``); each adds named parameters in
SI units.  The empty set is the linear car of :mod:`qcar_id.model`.

===========================  =============  =======  ==============================================
extension                    parameter      unit     default
===========================  =============  =======  ==============================================
``friction=sprung``          ``Ff_s``       N        1 % of the static weight ``(m_s + m_u) g``
``friction=unsprung``        ``Ff_u``       N        1 % of the static weight
``friction=suspension``      ``Ff_su``      N        1 % of the static weight
(any friction)               ``v_eps``      m/s      1e-3 (held by the fit unless freed)
``delay=CH``                 ``tau_CH``     s        0
``damper=asymmetric``        ``b_sr``       N s/m    ``b_s`` (then symmetric)
``spring=cubic``             ``k3_s``,      N/m^3    0
                             ``k3_u``
``contact=unilateral``       ``F_static``   N        the static load ``(m_s + m_u) g``
``stribeck=PLACE``           ``Fst_*``      N        1 % of the static weight (with ``friction=PLACE``)
                             ``vst_*``      m/s      1e-2
``inerter``                  ``b_in``       kg       0
``freeplay=tire``            ``gap_u``      m        0
``freeplay=suspension``      ``gap_s``      m        0
``actuator=lag``             ``tau_act``    s        0
                             ``g_act``      1        1 (held by the fit unless freed)
``hysteresis=PLACE``         ``Fh_*``       N        1 % of the static weight
                             ``xh_*``       m        1e-3 (the pre-sliding displacement)
===========================  =============  =======  ==============================================

Friction is Coulomb friction in the smooth form ``F_f tanh(v / v_eps)``:
against ground on a mass (``v`` its absolute velocity) or across the
suspension (``v = v_u - v_s``).  ``delay=CH`` is a pure, fractional delay of
channel ``CH``: an input (``w`` delays the road, ``w`` and ``w_dot``
together; ``F_d``, ``F_c``) or a measured output (``a_s``, ``a_u``, ``x_s``,
``x_u``, ``F_t``).  ``damper=asymmetric`` makes ``b_s`` the compression
damping (``v_u > v_s``) and adds the rebound damping ``b_sr``;
``spring=cubic`` adds ``k3_s (x_u - x_s)^3`` to the spring and
``k3_u (w - x_u)^3`` to the tire; ``contact=unilateral`` lets the tire
leave the road when the static load plus the dynamic tire force reaches zero.
``stribeck=PLACE`` (with ``friction=PLACE``) raises the friction level at low
speed to ``Ff + Fst exp(-(v / vst)^2)`` (break-away ``Ff + Fst``);
``inerter`` adds ``b_in (x_u'' - x_s'')`` between the masses;
``freeplay=tire|suspension`` puts a smoothed dead zone of half-width ``gap_u``
or ``gap_s`` in that spring; ``actuator=lag`` applies ``F_a`` with
``F_a' = (g_act F_c - F_a) / tau_act`` instead of the logged command ``F_c``.
``hysteresis=sprung|unsprung|suspension`` adds a Dahl bristle force ``Fh z`` at
that place (against the velocity ``v`` as the friction there), ``z`` a state of
the model (dimensionless, 0 at the start of a record) with
``z' = (v - |v| z) / xh`` (``|v|`` smoothed as ``v tanh(v / v_eps)``): Dahl's
model ``F' = sigma_0 v (1 - F sgn(v) / Fh)`` with ``alpha = 1`` and the bristle
stiffness ``sigma_0 = Fh / xh``; ``Fh`` is the level the force reaches on sliding.

In a parameter or fit file the structure is the member ``"model"`` beside
``"parameters"`` (which keeps the seven linear names only)::

    {"parameters": {"m_s": 250.0, ...},
     "model": {"extensions": ["friction=unsprung"], "parameters": {"Ff_u": 1.2, "v_eps": 0.001}}}

A file without ``"model"`` is the linear car.
"""

from __future__ import annotations

import difflib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ParameterError, UsageError
from .params import QuarterCarParams, load_params

__all__ = [
    "DELAY_CHANNELS",
    "EXTENSION_KINDS",
    "G",
    "ModelStructure",
    "ParamSpec",
    "load_model",
    "parse_extensions",
]

#: Standard gravity, m/s^2.
G = 9.80665
#: Values of each extension kind.
DELAY_CHANNELS = ("w", "F_d", "F_c", "a_s", "a_u", "x_s", "x_u", "F_t")
EXTENSION_KINDS: dict[str, tuple[str, ...]] = {
    "friction": ("sprung", "unsprung", "suspension"),
    "delay": DELAY_CHANNELS,
    "damper": ("asymmetric",),
    "spring": ("cubic",),
    "contact": ("unilateral",),
    "stribeck": ("sprung", "unsprung", "suspension"),
    "inerter": ("on",),
    "freeplay": ("tire", "suspension"),
    "actuator": ("lag",),
    "hysteresis": ("sprung", "unsprung", "suspension"),
}
#: Kinds written without a value (``inerter`` is ``inerter=on``).
_BARE = ("inerter",)
#: Kinds that may appear more than once (with different values).
_REPEATABLE = ("friction", "delay", "stribeck", "freeplay", "hysteresis")
#: Default Stribeck velocity, m/s.
VST_DEFAULT = 1e-2
#: Friction levels default to this fraction of the static weight (m_s + m_u) g.
FRICTION_DEFAULT_FRACTION = 0.01
#: Default pre-sliding displacement of the Dahl bristle state (``Fh / sigma_0``), m.
XH_DEFAULT = 1e-3
#: Places of the friction-like extensions and the suffix of their parameters.
PLACE_SUFFIX = {"sprung": "s", "unsprung": "u", "suspension": "su"}
#: Default velocity scale of the smooth Coulomb friction (held by the fit unless freed), m/s.
V_EPS_DEFAULT = 1e-3


@dataclass(frozen=True)
class ParamSpec:
    """One parameter an extension adds."""

    name: str
    unit: str
    doc: str


def _closest(name: str, known) -> str:
    close = difflib.get_close_matches(str(name), list(known), n=1, cutoff=0.0)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"{name!r}{hint}; known: {' '.join(known)}"


def _params_of(ext: str) -> tuple[ParamSpec, ...]:
    kind, value = ext.split("=", 1)
    if kind == "friction":
        mass = {"sprung": "s", "unsprung": "u", "suspension": "su"}[value]
        where = {"sprung": "sprung mass to ground", "unsprung": "unsprung mass to ground",
                 "suspension": "across the suspension"}[value]
        return (ParamSpec(f"Ff_{mass}", "N", f"Coulomb friction level, {where}"),)
    if kind == "delay":
        return (ParamSpec(f"tau_{value}", "s", f"pure delay of channel {value}"),)
    if kind == "damper":
        return (ParamSpec("b_sr", "N s/m", "rebound damping (suspension extending); b_s is compression"),)
    if kind == "spring":
        return (ParamSpec("k3_s", "N/m^3", "cubic term of the suspension spring"),
                ParamSpec("k3_u", "N/m^3", "cubic term of the tire spring"))
    if kind == "stribeck":
        mass = {"sprung": "s", "unsprung": "u", "suspension": "su"}[value]
        return (ParamSpec(f"Fst_{mass}", "N", f"Stribeck break-away level above Ff_{mass}"),
                ParamSpec(f"vst_{mass}", "m/s", "Stribeck velocity (the excess decays as exp(-(v/vst)^2))"))
    if kind == "inerter":
        return (ParamSpec("b_in", "kg", "inertance between the masses"),)
    if kind == "freeplay":
        mass = {"tire": "u", "suspension": "s"}[value]
        return (ParamSpec(f"gap_{mass}", "m", f"half-width of the dead zone of the {value} spring"),)
    if kind == "hysteresis":
        mass = PLACE_SUFFIX[value]
        where = {"sprung": "sprung mass to ground", "unsprung": "unsprung mass to ground",
                 "suspension": "across the suspension"}[value]
        return (ParamSpec(f"Fh_{mass}", "N", f"Dahl (pre-sliding) friction level, {where}"),
                ParamSpec(f"xh_{mass}", "m", "pre-sliding displacement Fh / sigma_0 of the Dahl "
                          "bristle (63 % of Fh after it from rest)"))
    if kind == "actuator":
        return (ParamSpec("tau_act", "s", "time constant of the actuator lag from F_c"),
                ParamSpec("g_act", "1", "static gain of the actuator from F_c"))
    return (ParamSpec("F_static", "N", "static tire load (the tire lifts off at zero total load)"),)


def parse_extensions(spec: str | list | tuple | None) -> tuple[str, ...]:
    """Extensions from ``EXT[,EXT...]`` (``"linear"`` or empty: none), canonical order.

    Parameters
    ----------
    spec : str or sequence of str or None
        ``"friction=unsprung,delay=a_s"``, or a list of such items.

    Returns
    -------
    tuple of str
        Each ``KIND=VALUE``, sorted by kind as in :data:`EXTENSION_KINDS`, then value.

    Raises
    ------
    UsageError
        An unknown kind or value (naming the closest), an item without ``=``, a repeated
        item, or a second value of a kind that allows one.
    """
    if spec is None:
        return ()
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    out: list[str] = []
    for raw in items:
        item = str(raw).strip()
        if not item or item == "linear":
            continue
        if item in _BARE:
            item = f"{item}=on"
        if "=" not in item:
            if item in EXTENSION_KINDS:
                raise UsageError(f"model extension {item!r}: give a value, {item}="
                                 f"{'|'.join(EXTENSION_KINDS[item])}")
            raise UsageError(f"unknown model extension {_closest(item, EXTENSION_KINDS)}")
        kind, value = (s.strip() for s in item.split("=", 1))
        if kind not in EXTENSION_KINDS:
            raise UsageError(f"unknown model extension {_closest(kind, EXTENSION_KINDS)}")
        if kind == "delay" and value == "w_dot":
            raise UsageError("delay=w_dot: the road rate is delayed with the road, use delay=w")
        if value not in EXTENSION_KINDS[kind]:
            raise UsageError(f"{kind}={value}: unknown value {_closest(value, EXTENSION_KINDS[kind])}")
        canon = f"{kind}={value}"
        if canon in out:
            raise UsageError(f"model extension {canon} given twice")
        if kind not in _REPEATABLE and any(e.startswith(kind + "=") for e in out):
            raise UsageError(f"model extension {kind} given twice; it takes one value")
        out.append(canon)
    for e in out:
        if e.startswith("stribeck=") and "friction=" + e.split("=")[1] not in out:
            raise UsageError(f"model extension {e} needs friction={e.split('=')[1]} (the Coulomb "
                             "level the break-away rises above)")
    if "actuator=lag" in out and "delay=F_c" in out:
        raise UsageError("actuator=lag with delay=F_c: not supported together (a short lag "
                         "acts as a delay of F_c); use one")
    kinds = list(EXTENSION_KINDS)
    return tuple(sorted(out, key=lambda e: (kinds.index(e.split("=")[0]),
                                            EXTENSION_KINDS[e.split("=")[0]].index(e.split("=")[1]))))


@dataclass(frozen=True)
class ModelStructure:
    """The linear car plus extensions, with the extensions' parameter values (SI).

    Examples
    --------
    >>> s = ModelStructure.from_spec("friction=unsprung", QuarterCarParams.preset("thesis"))
    >>> s.extensions, sorted(s.values)
    (('friction=unsprung',), ['Ff_u', 'v_eps'])
    >>> round(s.values["Ff_u"], 3)   # 1 % of (250 + 34) kg g
    27.851
    """

    extensions: tuple[str, ...] = ()
    """``KIND=VALUE`` items in canonical order (:func:`parse_extensions`)."""
    values: dict[str, float] = field(default_factory=dict)
    """Value of every extension parameter (:meth:`param_names`), SI."""

    @property
    def is_linear(self) -> bool:
        """True for the empty set of extensions."""
        return not self.extensions

    def specs(self) -> tuple[ParamSpec, ...]:
        """The parameters the extensions add (``v_eps`` once with any friction)."""
        out: list[ParamSpec] = []
        for e in self.extensions:
            out += _params_of(e)
        if self.frictions or self.hystereses:
            out.append(ParamSpec("v_eps", "m/s", "velocity scale of the smooth friction tanh(v / v_eps)"))
        return tuple(out)

    def param_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.specs())

    def units(self) -> dict[str, str]:
        return {s.name: s.unit for s in self.specs()}

    @property
    def frictions(self) -> tuple[str, ...]:
        """Friction places: ``sprung``, ``unsprung``, ``suspension``."""
        return tuple(e.split("=")[1] for e in self.extensions if e.startswith("friction="))

    @property
    def stribecks(self) -> tuple[str, ...]:
        """Stribeck places: ``sprung``, ``unsprung``, ``suspension``."""
        return tuple(e.split("=")[1] for e in self.extensions if e.startswith("stribeck="))

    @property
    def hystereses(self) -> tuple[str, ...]:
        """Places of a Dahl bristle state, in the order of its states:
        ``sprung``, ``unsprung``, ``suspension``."""
        return tuple(e.split("=")[1] for e in self.extensions if e.startswith("hysteresis="))

    @property
    def n_states(self) -> int:
        """States of the model: ``x_s v_s x_u v_u`` and one bristle state ``z_*`` per
        :attr:`hystereses` place."""
        return 4 + len(self.hystereses)

    @property
    def delays(self) -> tuple[str, ...]:
        """Delayed channels."""
        return tuple(e.split("=")[1] for e in self.extensions if e.startswith("delay="))

    def has(self, ext: str) -> bool:
        return ext in self.extensions

    @staticmethod
    def defaults(extensions, p: QuarterCarParams) -> dict[str, float]:
        """Documented default values of the parameters of ``extensions`` for the car ``p``, SI."""
        weight = (p.m_s + p.m_u) * G
        out: dict[str, float] = {}
        for spec in ModelStructure(tuple(extensions), {}).specs():
            n = spec.name
            if n.startswith("Ff_"):
                out[n] = FRICTION_DEFAULT_FRACTION * weight
            elif n == "v_eps":
                out[n] = V_EPS_DEFAULT
            elif n.startswith("tau_") or n.startswith("k3_"):
                out[n] = 0.0
            elif n == "b_sr":
                out[n] = p.b_s
            elif n == "F_static":
                out[n] = weight
            elif n.startswith(("Fst_", "Fh_")):
                out[n] = FRICTION_DEFAULT_FRACTION * weight
            elif n.startswith("xh_"):
                out[n] = XH_DEFAULT
            elif n.startswith("vst_"):
                out[n] = VST_DEFAULT
            elif n in ("b_in", "gap_u", "gap_s", "tau_act"):
                out[n] = 0.0
            elif n == "g_act":
                out[n] = 1.0
        return out

    @classmethod
    def from_spec(cls, spec, p: QuarterCarParams, values: dict[str, Any] | None = None,
                  *, source: str = "model") -> ModelStructure:
        """A structure from ``EXT[,EXT...]`` with defaults for ``p``, overridden by ``values``.

        Raises
        ------
        UsageError
            A bad extension list.
        ParameterError
            A value for a parameter the structure does not have (naming the closest),
            or a value out of its range (friction, ``b_sr``, ``F_static``, ``v_eps`` > 0
            or >= 0 as stated; delays >= 0; all finite).
        """
        exts = parse_extensions(spec)
        vals = cls.defaults(exts, p)
        for k, v in (values or {}).items():
            if k not in vals:
                known = tuple(vals) or ("(none: the linear car has no extension parameters)",)
                raise ParameterError(f"{source}: unknown extension parameter {_closest(k, known)}")
            if isinstance(v, (bool, str)) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(f"{source}: extension parameter {k} must be a finite number, got {v!r}")
            vals[k] = float(v)
        for k, v in vals.items():
            positive = k in ("v_eps", "F_static", "g_act") or k.startswith(("vst_", "xh_"))
            if (v <= 0 if positive else v < 0) and not k.startswith("k3_"):
                raise ParameterError(f"{source}: extension parameter {k} must be "
                                     f"{'> 0' if positive else '>= 0'}, got {v!r}")
        return cls(exts, vals)

    def to_dict(self) -> dict[str, Any]:
        """The ``"model"`` member of a parameter or fit file."""
        return {"extensions": list(self.extensions), "parameters": dict(self.values),
                "units": self.units()}

    def replace_values(self, **values: float) -> ModelStructure:
        unknown = set(values) - set(self.values)
        if unknown:
            raise ParameterError(f"unknown extension parameter {_closest(sorted(unknown)[0], self.values)}")
        return ModelStructure(self.extensions, {**self.values, **values})


def model_from_doc(doc: dict, p: QuarterCarParams, *, source: str) -> ModelStructure:
    """The structure of a parameter or fit document (linear when it has no ``"model"``)."""
    m = doc.get("model") if isinstance(doc, dict) else None
    if m is None:
        return ModelStructure()
    if not isinstance(m, dict):
        raise ParameterError(f"{source}: \"model\" must be an object with \"extensions\" and "
                             f"\"parameters\", got {type(m).__name__}")
    unknown = [k for k in m if k not in ("extensions", "parameters", "units")]
    if unknown:
        raise ParameterError(f"{source}: \"model\": unknown member "
                             f"{_closest(unknown[0], ('extensions', 'parameters', 'units'))}")
    exts = m.get("extensions", [])
    if not isinstance(exts, list):
        raise ParameterError(f"{source}: \"model\".\"extensions\" must be a list of KIND=VALUE strings")
    vals = m.get("parameters", {})
    if not isinstance(vals, dict):
        raise ParameterError(f"{source}: \"model\".\"parameters\" must be an object")
    try:
        return ModelStructure.from_spec(exts, p, vals, source=source)
    except UsageError as exc:
        raise ParameterError(f"{source}: \"model\": {exc}") from None


def load_model(spec) -> tuple[QuarterCarParams, ModelStructure]:
    """Parameters and structure from a preset, a parameter/fit file, a mapping or an instance.

    Parameters
    ----------
    spec : str, Path, dict, QuarterCarParams or (QuarterCarParams, ModelStructure)
        As :func:`qcar_id.params.load_params`; a file or mapping may hold ``"model"``.

    Returns
    -------
    params : QuarterCarParams
    structure : ModelStructure
        Linear (no extensions) for a preset, an instance or a document without ``"model"``.

    Raises
    ------
    ParameterError
        What :func:`~qcar_id.params.load_params` refuses, and a malformed ``"model"``.
    """
    if isinstance(spec, tuple) and len(spec) == 2 and isinstance(spec[1], ModelStructure):
        return spec
    p = load_params(spec)
    if isinstance(spec, QuarterCarParams):
        return p, ModelStructure()
    if isinstance(spec, dict):
        return p, model_from_doc(spec, p, source="mapping")
    path = Path(str(spec))
    if not path.is_file():  # a preset
        return p, ModelStructure()
    doc = json.loads(path.read_text(encoding="utf-8"))  # load_params has read it already
    return p, model_from_doc(doc, p, source=str(path))


def params_document(p: QuarterCarParams, structure: ModelStructure) -> dict[str, Any]:
    """A parameter file's document: ``"parameters"`` and, with extensions, ``"model"``."""
    doc: dict[str, Any] = json.loads(p.to_json())
    if not structure.is_linear:
        doc["model"] = structure.to_dict()
    return doc
