"""Number formats shared by the report's sections."""

from __future__ import annotations

__all__ = ["LABEL", "dbs", "fmt"]

#: Estimates as the report's Markdown names them.
LABEL = {"w": "`w`", "w_dot": "`w'`", "F_t": "`F_t`", "F_d": "`F_d`"}


def fmt(x: float, digits: int = 4) -> str:
    return f"{x:.{digits}g}"


def dbs(v: float) -> str:
    return "-inf" if v == float("-inf") else f"{v:.1f}"
