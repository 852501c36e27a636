"""Name suggestions for messages: the names that are there, closest first."""

from __future__ import annotations

import difflib
from collections.abc import Iterable

__all__ = ["closest_first", "names_hint"]


def closest_first(name: str, names: Iterable[str]) -> list[str]:
    """``names`` sorted by similarity to ``name`` (difflib ratio, case-folded), best first.

    Ties keep the given order, so equally distant names stay in file order.
    """
    names = list(dict.fromkeys(names))
    key = name.casefold()

    def score(n: str) -> float:
        return difflib.SequenceMatcher(None, key, n.casefold()).ratio()

    return sorted(names, key=score, reverse=True)


def names_hint(name: str, names: Iterable[str], limit: int = 8) -> str:
    """``'a', 'b', ... (N more)`` of :func:`closest_first`, quoted, for one-line messages."""
    ordered = closest_first(name, names)
    if not ordered:
        return "none"
    shown = ", ".join(repr(n) for n in ordered[:limit])
    more = len(ordered) - limit
    return shown + (f" (and {more} more)" if more > 0 else "")
