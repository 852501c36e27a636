"""Comments and docstrings in qcar_id/ point at pages that exist: the manual lives in docs/
(README is the door), so no code cites a README section, and every ``docs/PAGE.md, "Heading"``
names a page and one of its headings."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _sources():
    for path in sorted((ROOT / "qcar_id").rglob("*.py")):
        yield path, " ".join(path.read_text(encoding="utf-8").split())


def test_no_code_cites_a_readme_section():
    cites = [p.relative_to(ROOT).as_posix() for p, text in _sources()
             if re.search(r"README[,:]? (section|\")", text)]
    assert cites == [], cites


def test_cited_docs_pages_and_headings_exist():
    bad, n = [], 0
    for path, text in _sources():
        for m in re.finditer(r"(docs/[\w/.-]+\.md)(?:, \"([^\"]+)\")?", text):
            n += 1
            page = ROOT / m.group(1)
            if not page.is_file():
                bad.append(f"{path.name}: {m.group(1)}")
                continue
            if m.group(2):
                heads = [ln.lstrip("#").strip() for ln in page.read_text().splitlines()
                         if ln.startswith("#")]
                if not any(h.startswith(m.group(2)) for h in heads):
                    bad.append(f"{path.name}: {m.group(1)} has no heading {m.group(2)!r}")
    assert n >= 5, n
    assert bad == [], bad
