"""The measured numbers of docs/measured.toml: loaded for the tests, rendered into
docs/results.md.

``python tests/_measured.py`` rewrites the generated tables of docs/results.md (between
``<!-- measured:NAME -->`` and ``<!-- /measured -->``); tests/test_docs.py checks the page
matches the file.  The repository root is this file's parent's parent, or ``QCAR_ID_CHECKOUT``
when the tests run from a copy against an installed wheel.
"""

from __future__ import annotations

import os
import re
import sys
from functools import cache
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ROOT = Path(os.environ.get("QCAR_ID_CHECKOUT") or Path(__file__).resolve().parents[1])
MEASURED = ROOT / "docs" / "measured.toml"
RESULTS = ROOT / "docs" / "results.md"
ESTIMATES = ("w", "w_dot", "F_t", "F_d")
LABELS = {"w": "`w`", "w_dot": "`w'`", "F_t": "`F_t`", "F_d": "`F_d`"}


@cache
def load() -> dict:
    """The parsed docs/measured.toml."""
    with MEASURED.open("rb") as f:
        return tomllib.load(f)


def margin_db() -> float:
    return float(load()["margin_db"])


def rows(table: str | None = None) -> list[dict]:
    """The ``[[score]]`` rows, optionally of one results table."""
    return [r for r in load()["score"] if table is None or r["table"] == table]


def scores(record: str, estimator: str = "open-loop", table: str | None = None,
           about: str | None = None) -> dict[str, float]:
    """The documented dB figures of one row: ``{estimate: dB}`` (only the estimates given).

    ``record`` as in the file (``"rig_random"``, ``"reference/thesis_random_rig"``), the row's
    ``estimator``, and where that is not enough its ``table`` and ``about``; exactly one row
    must match, else KeyError.
    """
    found = [r for r in rows(table) if r["record"] == record and r["estimator"] == estimator
             and (about is None or r["about"] == about)]
    if len(found) != 1:
        raise KeyError(f"docs/measured.toml: {len(found)} score rows for {record!r}, "
                       f"{estimator!r}, {table!r}, {about!r}")
    return {k: float(found[0][k]) for k in ESTIMATES if k in found[0]}


def limits(record: str, estimator: str = "open-loop", table: str | None = None,
           about: str | None = None) -> dict[str, float]:
    """Upper limits for a test: each documented figure plus ``margin_db``."""
    return {k: v + margin_db() for k, v in scores(record, estimator, table, about).items()}


def claim(name: str) -> dict:
    """One ``[claim.NAME]``: ``value``, ``unit``, ``band`` (what the test accepts), ``test``."""
    return load()["claim"][name]


def in_band(name: str, measured: float, scale: float = 1.0) -> bool:
    """Whether ``measured * scale`` (e.g. 100 for a fraction against a percent) lies in the
    claim's band."""
    lo, hi = claim(name)["band"]
    return lo <= measured * scale <= hi


# --- rendering --------------------------------------------------------------------------------

def _db(v) -> str:
    return "" if v is None else f"{v:+.1f}"


def _table(header: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines)


def _scores_table(table: str) -> str:
    rs = rows(table)
    cols = [k for k in ESTIMATES if any(k in r for r in rs)]
    header = ["record", "run", *(LABELS[k] + " dB" for k in cols)]
    body = [[f"`{r['record']}.h5`", r["about"], *(_db(r.get(k)) for k in cols)] for r in rs]
    return _table(header, body)


def _claims_table() -> str:
    body = []
    for name, c in load()["claim"].items():
        unit = f" {c['unit']}" if c["unit"] else ""
        lo, hi = c["band"]
        body.append([c["about"], f"{c['value']:g}{unit}", f"{lo:g} .. {hi:g}{unit}",
                     f"`{c['test']}` (`{name}`)"])
    return _table(["claim", "value", "test accepts", "test"], body)


def render(name: str) -> str:
    """The generated Markdown of one marker block of docs/results.md."""
    return _claims_table() if name == "claims" else _scores_table(name)


_BLOCK = re.compile(r"(<!-- measured:([\w-]+) -->\n)(.*?)(<!-- /measured -->)", re.S)


def rendered_page(text: str) -> str:
    """``text`` (docs/results.md) with every generated block rendered from the file."""
    return _BLOCK.sub(lambda m: m.group(1) + render(m.group(2)) + "\n" + m.group(4), text)


def block_names(text: str) -> list[str]:
    return [m.group(2) for m in _BLOCK.finditer(text)]


if __name__ == "__main__":
    page = RESULTS.read_text(encoding="utf-8")
    RESULTS.write_text(rendered_page(page), encoding="utf-8")
    print(f"rendered {', '.join(block_names(page))} into {RESULTS}")
