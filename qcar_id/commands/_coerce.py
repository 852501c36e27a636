"""Option values converted without pydantic where the conversion is plain.

typer >= 0.29 converts each parameter's value with a pydantic ``TypeAdapter``
built on first use: importing pydantic and building the adapters of one
command took 0.3-0.4 s of a ``qcar-id fit`` process (the import floor of
numpy, h5py and casadi together is 0.32 s).  :func:`install` gives each
parameter of a command whose type is ``str``, ``int``, ``float``, ``bool``,
``Path`` or a list of one of them a converter that handles the values a user
types in the plain spellings (``"200"``, ``"1e-3"``, ``"run.h5"``) and the
defaults, and hands everything else, every malformed value included, to
typer's own conversion.  So typer's messages are unchanged ("Invalid value
for '--starts': Input should be a valid integer ...") and the results are the
ones typer gives (tests/test_cli_process.py compares the two).

Only typer's parameters that build their conversion lazily (``_runtime_param``)
are touched; with another typer nothing changes.  Only the standard library
is imported here.

Every number option is range-checked here, whichever way it was converted:
:data:`LIMITS` by spelling, and otherwise an integer in 0..2**31-1 and a
finite float, so that ``--max-iter 4294967296`` or ``--fs nan`` is one line
(exit 2) before the work, not a solver's crash or a silent wrap-around.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

__all__ = ["INT_MAX", "LIMITS", "install"]

#: The largest integer option (a C ``int``: IPOPT's iteration limit, a seed, a count).
INT_MAX = 2**31 - 1

#: Range of number options by spelling: (low, high, whether low itself is refused, unit).
#: An option not listed: an integer in 0..INT_MAX, a finite float.
LIMITS: dict[str, tuple[float, float, bool, str]] = {
    "--max-iter": (1, 100_000, False, ""),
    "--starts": (1, 10_000, False, ""),
    "--fs": (1.0, 1e6, False, "Hz"),
    "--resample": (1.0, 1e6, False, "Hz"),
    "--duration": (0.0, 1e9, True, "s"),
    "--oversample": (1, 1000, False, ""),
    "--break-hz": (0.0, 1e6, True, "Hz"),
    "--hp-hz": (0.0, 1e6, True, "Hz"),
    "--far-pole": (0.0, 1e6, False, ""),  # a multiple of k_u/b_u; 0: no far poles
    "--road-f0": (0.0, 1e6, True, "Hz"),
    "--fd-hz": (0.0, 1e6, True, "Hz"),
    "--fd-fc": (0.0, 1e6, True, "Hz"),
    "--ft-ac-hz": (0.0, 1e6, True, "Hz"),
    "--zeta": (0.0, 100.0, True, ""),
    "--hp-zeta": (0.0, 100.0, True, ""),
    "--road-zeta": (0.0, 100.0, True, ""),
    "--road-order": (1, 20, False, ""),
    "--speed": (0.0, 1000.0, True, "m/s"),
    "--nperseg": (2, INT_MAX, False, ""),
    "--min-periods": (1, 10_000, False, ""),
    "--adc-bits": (1, 64, False, ""),
    "--adc-full-scale-g": (0.0, 1e6, True, "g"),
    "--noise": (0.0, 1e3, False, ""),
    "--w-rms": (0.0, 1e3, False, "m"),
    "--fd-rms": (0.0, 1e9, False, "N"),
    "--road-rms": (0.0, 1e3, False, "m"),
    "--amplitude": (0.0, 1e3, False, "m"),
    "--noise-std-a-s": (0.0, 1e9, False, "m/s^2"),
    "--noise-std-a-u": (0.0, 1e9, False, "m/s^2"),
    "--settle": (0.0, 1e9, False, "s"),
    "--dwell": (0.0, 1e9, True, "s"),
}

#: Number options the library checks itself, with messages that name the parameter and
#: the limit (``lag_s``, ``--harmonics >= 1``, ``--coherence-min in (0, 1]``, ``skip``):
#: not checked twice.
CHECKED_BY_THE_LIBRARY = frozenset({"--lag", "--harmonics", "--coherence-min", "--skip"})

_INT = re.compile(r"[+-]?[0-9]+")
_FLOAT = re.compile(r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?")


class _Slow(Exception):
    """The value is not one of the plain cases: typer converts it."""


def _str(value, param, ctx):
    if isinstance(value, str):
        return value
    raise _Slow


def _bool(value, param, ctx):
    if isinstance(value, bool):
        return value
    raise _Slow


def _int_in(lo, hi):
    def conv(value, param, ctx):
        if isinstance(value, int) and not isinstance(value, bool):
            v = value
        elif isinstance(value, str) and _INT.fullmatch(value):
            v = int(value)
        else:
            raise _Slow
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise _Slow  # typer says what the range is
        return v
    return conv


def _float_in(lo, hi):
    def conv(value, param, ctx):
        if isinstance(value, float):
            v = value
        elif isinstance(value, int) and not isinstance(value, bool):
            v = float(value)
        elif isinstance(value, str) and _FLOAT.fullmatch(value):
            v = float(value)
        else:
            raise _Slow
        if (lo is not None and not v >= lo) or (hi is not None and not v <= hi):
            raise _Slow
        return v
    return conv


def _path(value, param, ctx):
    from typer._param_types import coerce_cli_path

    if isinstance(value, str) and value:
        value = Path(value)
    if not isinstance(value, Path):
        raise _Slow
    # typer's own checks (exists, file_okay, readable, ...) on the path pydantic would make
    return coerce_cli_path(value, param.type_descriptor.parameter_info, path_type=Path,
                           param=param, ctx=ctx)


def _in_range(value, param, ctx):
    """``value`` of number option ``param`` if it is in its range (:data:`LIMITS`)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return value
    opts = tuple(getattr(param, "opts", ()) or ())
    if any(o in CHECKED_BY_THE_LIBRARY for o in opts):
        return value
    name = next((o for o in opts if o in LIMITS), None)
    if name is not None:
        lo, hi, open_lo, unit = LIMITS[name]
    elif isinstance(value, int):
        lo, hi, open_lo, unit = 0, INT_MAX, False, ""
    else:
        lo, hi, open_lo, unit = -math.inf, math.inf, False, ""
    ok = math.isfinite(value) and (value > lo if open_lo else value >= lo) and value <= hi
    if ok:
        return value
    import typer

    if isinstance(value, int):
        want = f"an integer from {lo} to {hi}"
    elif math.isinf(lo) and math.isinf(hi):
        want = "a finite number"
    else:
        u = f" {unit}" if unit else ""
        want = (f"a number above {lo:g}{u}" if open_lo else f"a number from {lo:g}{u}") \
            + ("" if math.isinf(hi) else f" up to {hi:g}{u}")
    raise typer.BadParameter(f"must be {want}, got {value!r}", ctx=ctx, param=param)


class _Plain:
    """A parameter's conversion: ``leaf`` for the plain values, typer's for the rest."""

    def __init__(self, leaf, is_list):
        self.leaf, self.is_list = leaf, is_list
        self._typer = None

    def typer_coerce(self, value, param, ctx):
        if self._typer is None:
            from typer._coercion import build_runtime_param

            self._typer = build_runtime_param(param.type_descriptor)
        return self._typer.coerce(value, param=param, ctx=ctx)

    def coerce(self, value, param, ctx):
        if value is None:  # as typer's RuntimeParam.coerce
            return () if param.multiple or param.nargs == -1 else None
        try:
            if self.is_list:
                if not isinstance(value, (list, tuple)):
                    raise _Slow
                out = [self.leaf(v, param, ctx) for v in value]
            else:
                out = self.leaf(value, param, ctx)
        except _Slow:
            out = self.typer_coerce(value, param, ctx)
        return out


class _Ranged:
    """A parameter's conversion (:class:`_Plain`) followed by the range check
    (:func:`_in_range`) of each number it gives."""

    def __init__(self, conv):
        self.conv = conv

    def coerce(self, value, param, ctx):
        out = self.conv.coerce(value, param, ctx)
        for v in out if isinstance(out, (list, tuple)) else (out,):
            _in_range(v, param, ctx)
        return out


def _leaf(annotation, info):
    if getattr(info, "parser", None) is not None or getattr(info, "click_type", None) is not None:
        return None
    lo, hi = getattr(info, "min", None), getattr(info, "max", None)
    clamp = getattr(info, "clamp", False)
    if annotation is str:
        return _str
    if annotation is bool:
        return _bool
    if annotation is int and not clamp:
        return _int_in(lo, hi)
    if annotation is float and not clamp:
        return _float_in(lo, hi)
    if annotation is Path and getattr(info, "path_type", None) is None:
        return _path
    return None


def converter(param):
    """The :class:`_Plain` conversion for ``param``, or ``None`` when typer's is kept."""
    desc = getattr(param, "type_descriptor", None)
    if desc is None or getattr(desc, "file_annotation", None) is not None:
        return None
    ann, info = desc.annotation, desc.parameter_info
    is_list = getattr(ann, "__origin__", None) is list
    if is_list:
        args = getattr(ann, "__args__", ())
        if len(args) != 1:
            return None
        ann = args[0]
    leaf = _leaf(ann, info)
    return None if leaf is None else _Plain(leaf, is_list)


def install(cmd, *, subcommands: bool = True) -> None:
    """Give the parameters of ``cmd`` (and of its subcommands, recursively) :class:`_Plain`
    conversions where typer builds a pydantic one lazily and the type is a plain one."""
    import typer

    # -h/--help too: click makes it once per command (the context's names as the root's)
    ctx = typer.Context(cmd, help_option_names=["-h", "--help"])
    helpopt = cmd.get_help_option(ctx)
    for p in [*getattr(cmd, "params", ()), *([helpopt] if helpopt is not None else [])]:
        if "_runtime_param" in vars(p) and p._runtime_param is None:
            conv = converter(p)
            if conv is not None:
                p._runtime_param = _Ranged(conv)
    _refuse_both_flags(cmd)
    if subcommands:
        for sub in getattr(cmd, "commands", {}).values():
            install(sub)


def _refuse_both_flags(cmd) -> None:
    """``--detrend --no-detrend`` on one command line is a usage error, not "the last wins"
    (the user meant one of them, and which is not known)."""
    pairs = [(p, tuple(p.opts), tuple(p.secondary_opts)) for p in getattr(cmd, "params", ())
             if getattr(p, "is_flag", False) and getattr(p, "secondary_opts", None)]
    if not pairs or getattr(cmd, "_qcar_id_flags", False):
        return
    parse = cmd.parse_args

    def parse_args(ctx, args):
        head = args[:args.index("--")] if "--" in args else args
        for p, on, off in pairs:
            if any(a in on for a in head) and any(a in off for a in head):
                import typer

                raise typer.BadParameter(f"{on[0]} and {off[0]} both given; give one", ctx=ctx,
                                         param=p)
        return parse(ctx, args)

    cmd.parse_args = parse_args
    cmd._qcar_id_flags = True
