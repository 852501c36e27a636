"""The one protocol of qcar-id's result objects: :class:`Result`.

Every result the library returns (a fit, a validation, an evaluation, ...) is a
document first: :meth:`~Result.to_dict` gives its JSON-ready form and
:meth:`~Result.from_dict` is the inverse, so ``type(r).from_json(r.to_json())``
holds the same numbers to the bit.  Time signals kept for plots (a fit's model
outputs, a validation's simulated channels) are not part of the document and
come back empty.  Around the two the mixin adds :meth:`~Result.to_json`,
:meth:`~Result.from_json` and :meth:`~Result.save` (atomic, through
:mod:`qcar_id._io`); each result gives its own :meth:`report`,
:meth:`to_pandas` and :meth:`plot` (matplotlib imported there, never here).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

__all__ = ["Result", "ResultProtocol"]


@runtime_checkable
class ResultProtocol(Protocol):
    """What a caller may rely on for every result (structural: no base class needed).

    ``plot`` draws into ``ax`` (a matplotlib Axes, or an array of them for a plot of several
    panels; ``None``: a new figure) and returns the :class:`matplotlib.figure.Figure`; its
    other arguments are keywords (``path=``, ``force=``, ...).
    """

    def to_dict(self) -> dict[str, Any]: ...

    def to_json(self) -> str: ...

    def save(self, path: str | Path, *, force: bool = True) -> Path: ...

    def to_pandas(self): ...

    def report(self) -> str: ...

    def plot(self, ax=None, **kwargs): ...


class Result:
    """Mixin of :meth:`to_json`, :meth:`from_json` and :meth:`save` over a class's
    ``to_dict`` / ``from_dict`` (no fields: frozen dataclasses inherit it as they are)."""

    __slots__ = ()

    def to_dict(self) -> dict[str, Any]:  # pragma: no cover - every result defines it
        raise NotImplementedError(f"{type(self).__name__}.to_dict")

    @classmethod
    def from_dict(cls, doc: dict[str, Any]):  # pragma: no cover - every result defines it
        raise NotImplementedError(f"{cls.__name__}.from_dict")

    def to_json(self) -> str:
        """Strict JSON text of :meth:`to_dict` (non-finite numbers as ``null``).

        Returns
        -------
        str
        """
        from ._io import dumps

        return dumps(self.to_dict())

    @classmethod
    def from_json(cls, text: str):
        """The result a :meth:`to_json` text describes (the inverse of :meth:`to_json`).

        Parameters
        ----------
        text : str
            JSON text of the document.

        Returns
        -------
        The result (an instance of the class it is called on).

        Raises
        ------
        InputError
            Text that is not JSON or not an object.
        """
        from .errors import InputError

        try:
            doc = json.loads(text)
        except ValueError as exc:
            raise InputError(f"not a JSON document: {exc}") from None
        if not isinstance(doc, dict):
            raise InputError(f"not a {cls.__name__} document: a JSON {type(doc).__name__}, "
                             "not an object")
        return cls.from_dict(doc)

    def save(self, path: str | Path, *, force: bool = True) -> Path:
        """Write :meth:`to_json` to ``path`` atomically (:func:`qcar_id._io.write_text_atomic`).

        Parameters
        ----------
        path : str or Path
            The JSON file.
        force : bool
            Replace a file that exists (``False``: refuse with :class:`~qcar_id.errors.UsageError`).

        Returns
        -------
        Path
            ``path``.
        """
        from ._io import write_text_atomic

        return write_text_atomic(path, self.to_json() + "\n", force=force)


def array_from(rows: Any) -> Any:
    """A float array from nested lists, ``null`` entries as NaN (the inverse of ``dumps``)."""
    import numpy as np

    return np.array([[np.nan if v is None else v for v in row] for row in rows], dtype=float)
