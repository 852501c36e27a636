"""One base for the settings dataclasses: ``to_dict``, strict ``from_dict``, ``replace``.

A settings class is a frozen dataclass that also derives from :class:`Settings`::

    @dataclass(frozen=True)
    class SensorSettings(Settings):
        noise: float = 0.0

Its :meth:`~Settings.to_dict` is JSON-ready (tuples become lists, nested
settings and objects with a ``to_dict`` become dicts, paths become strings), :meth:`~Settings.from_dict` refuses an unknown key
naming the closest known one, and :meth:`~Settings.replace` is
:func:`dataclasses.replace` with the same check.  Only the standard library
is imported.
"""

from __future__ import annotations

import dataclasses
import difflib
from pathlib import Path, PurePath
from typing import Any, TypeVar

from .errors import UsageError

__all__ = ["Settings"]

S = TypeVar("S", bound="Settings")


def _plain(v: Any) -> Any:
    if isinstance(v, PurePath):
        return str(v)
    if hasattr(v, "to_dict") and not isinstance(v, type):  # QuarterCarParams and others
        return v.to_dict()
    if isinstance(v, Settings):
        return v.to_dict()
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return dataclasses.asdict(v)
    return v


class Settings:
    """Mixin of the settings dataclasses (see the module docstring)."""

    #: How error messages name the settings (``"estimator setting"``); the class name otherwise.
    _what: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict (field name to value, units as the field docs)."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def check_keys(cls, keys) -> None:
        """Refuse keys that are not fields, naming the closest field (:class:`UsageError`)."""
        known = [f.name for f in dataclasses.fields(cls)]
        bad = [k for k in keys if k not in known]
        if bad:
            what = cls._what or cls.__name__
            hints = []
            for k in bad:
                close = difflib.get_close_matches(str(k), known, n=1)
                hints.append(f"{k!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
            raise UsageError(f"unknown {what} key(s) {', '.join(hints)}; known: "
                             f"{', '.join(known)}")

    @classmethod
    def from_dict(cls: type[S], data: dict[str, Any]) -> S:
        """Settings from a dict as :meth:`to_dict` gives (lists back to tuples).

        Raises
        ------
        UsageError
            An unknown key (the message names the closest known key) or a bad value.
        """
        cls.check_keys(data)
        kw = {}
        for f in dataclasses.fields(cls):
            if f.name in data:
                v = data[f.name]
                if isinstance(v, list) and _is_tuple(f):
                    v = _tuples(v)
                elif isinstance(v, str) and _type_name(f).startswith("Path"):
                    v = Path(v)
                kw[f.name] = v
        return cls(**kw)

    def replace(self: S, **changes: Any) -> S:
        """A copy with ``changes`` (field names checked, values validated again)."""
        self.check_keys(changes)
        return dataclasses.replace(self, **changes)


def _tuples(v: Any) -> Any:
    # a tuple field's lists come back as tuples at every depth ((name, (lo, hi)) pairs)
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def _type_name(f: dataclasses.Field) -> str:
    return str(f.type if isinstance(f.type, str) else getattr(f.type, "__name__", ""))


def _is_tuple(f: dataclasses.Field) -> bool:
    return _type_name(f).startswith("tuple")
