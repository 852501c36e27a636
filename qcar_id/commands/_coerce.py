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
"""

from __future__ import annotations

import re
from pathlib import Path

__all__ = ["install"]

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
                return [self.leaf(v, param, ctx) for v in value]
            return self.leaf(value, param, ctx)
        except _Slow:
            return self.typer_coerce(value, param, ctx)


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
                p._runtime_param = conv
    if subcommands:
        for sub in getattr(cmd, "commands", {}).values():
            install(sub)
