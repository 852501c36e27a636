"""README.md and docs/: every fenced code block runs, every page is linked, the README is the
short door it should be, docs/results.md is rendered from docs/measured.toml.

Fence languages, and what happens to each block:

- ``bash``: run by ``bash -euo pipefail`` in a temporary folder per page (the blocks of a
  page in order, in the same folder), with ``datasets`` and ``docs`` there linking to the checkout's
  datasets and ``qcar-id`` / ``python`` on PATH being this interpreter and the qcar_id it
  imports. README's first two blocks (set up a venv, install, run the main job; run the
  tests) are not run here: ``.ci/run`` runs both exactly as written in a fresh venv, and
  the main job after the set-up steps is ``tests/test_fit_cli.py``'s headline test, which
  checks its output (``test_readme_is_the_door`` checks it is the same command).
- ``python``: exec'd in-process with the page's folder as the working directory.
- ``json``, ``toml``: parsed.
- ``text``: output or a synopsis; not run.

Any other fence language (or none) fails the test, so a new block must choose.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import _measured as measured
import pytest

import qcar_id

ROOT = measured.ROOT
README = ROOT / "README.md"
DOCS = ROOT / "docs"
PAGES = [README, *sorted(DOCS.rglob("*.md"))]
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```[ \t]*$", re.M | re.S)
RUN = ("bash", "python")
PARSE = ("json", "toml")
SHOW = ("text",)
SETUP_STEPS = ('python3 -m venv .venv', '. .venv/bin/activate', 'pip install -e ".[test]"',
               'python -m pytest -q -n auto')
LINK = re.compile(r"\]\(([^)\s]+)\)")
README_LIMIT = 8192


def blocks(page: Path) -> list[tuple[str, str, int]]:
    """``(language, code, line)`` of each fenced block of ``page``."""
    text = page.read_text(encoding="utf-8")
    return [(m.group(1).strip(), m.group(2), text.count("\n", 0, m.start()) + 1)
            for m in FENCE.finditer(text)]


def _without_setup(code: str) -> str:
    """README's bash with the set-up steps (run by .ci/run) taken out of each ``&&`` chain."""
    lines = []
    for line in code.splitlines():
        steps = [s.strip() for s in line.split("&&")]
        kept = [s for s in steps if s not in SETUP_STEPS]
        if kept:
            lines.append(" && ".join(kept))
    return "\n".join(lines)


def _rel(page: Path) -> str:
    return page.relative_to(ROOT).as_posix()


@pytest.fixture
def workdir(tmp_path, compile_cache):
    """A page's folder: ``datasets`` reachable, ``qcar-id`` and ``python`` on PATH."""
    (tmp_path / "datasets").symlink_to(ROOT / "datasets", target_is_directory=True)
    # example input files the pages name (docs/examples/...), read from the checkout
    (tmp_path / "docs").symlink_to(ROOT / "docs", target_is_directory=True)
    bindir = tmp_path / ".bin"
    bindir.mkdir()
    for name, cmd in (("qcar-id", f'"{sys.executable}" -m qcar_id'), ("python", f'"{sys.executable}"')):
        shim = bindir / name
        shim.write_text(f'#!/bin/sh\nexec {cmd} "$@"\n')
        shim.chmod(0o755)
    # the qcar_id this test imports: the checkout's, or the installed wheel's
    package_parent = str(Path(qcar_id.__file__).resolve().parents[1])
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ.get('PATH', '')}",
           "PYTHONPATH": package_parent, "MPLBACKEND": "Agg"}
    return tmp_path, env


#: Pages whose code blocks take more than 5 s (measured with --durations on 2 cores): in the
#: full suite, not in the quick subset (``-m "not slow"``), which still runs the others.
SLOW_PAGES = {"README.md", "docs/checks.md", "docs/extensions.md", "docs/formats.md",
              "docs/results.md", "docs/cli/batch.md", "docs/cli/evaluate.md", "docs/cli/fit.md",
              "docs/cli/frf.md", "docs/cli/import.md", "docs/cli/report.md", "docs/cli/export.md", "docs/cli/live.md",
              "docs/cli/simulate.md", "docs/cli/study.md", "docs/cli/validate.md"}


@pytest.mark.parametrize("page", [pytest.param(p, marks=pytest.mark.slow)
                                  if _rel(p) in SLOW_PAGES else p for p in PAGES], ids=_rel)
def test_code_blocks_run(page, workdir, monkeypatch):
    work, env = workdir
    monkeypatch.chdir(work)
    for i, (lang, code, line) in enumerate(blocks(page)):
        where = f"{_rel(page)}:{line}"
        if lang in SHOW or (page == README and i < 2):
            continue
        if lang == "json":
            json.loads(code)
        elif lang == "toml":
            measured.tomllib.loads(code)
        elif lang == "python":
            exec(compile(code, where, "exec"), {"__name__": "__docs__"})
        elif lang == "bash":
            proc = subprocess.run(["bash", "-euo", "pipefail", "-c", code], cwd=work, env=env,
                                  capture_output=True, text=True, timeout=900)
            assert proc.returncode == 0, f"{where}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
        else:
            pytest.fail(f"{where}: fence language {lang!r}: use one of {RUN + PARSE + SHOW}")


def test_readme_is_the_door():
    data = README.read_bytes()
    assert len(data) < README_LIMIT, f"README.md is {len(data)} bytes (limit {README_LIMIT})"
    first, second = blocks(README)[:2]
    # the two commands come first: set up AND run the main job, then the tests
    assert first[0] == second[0] == "bash"
    assert first[1].startswith('python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[test]" && qcar-id ')
    main_job = _without_setup(first[1]).strip()
    assert main_job.startswith("qcar-id fit datasets/")
    # ... and it is the command the headline test runs and checks
    assert f'"{main_job.removeprefix("qcar-id ")}"' in (ROOT / "tests" / "test_fit_cli.py").read_text()
    assert second[1].strip() == "python -m pytest -q -n auto"
    assert data.index(b"```") < 400  # nothing before them but the title and one sentence


def test_every_docs_page_is_linked_from_readme():
    text = README.read_text(encoding="utf-8")
    linked = {(ROOT / target.split("#")[0]).resolve() for target in LINK.findall(text)
              if not target.startswith(("http:", "https:", "#"))}
    pages = [p for p in DOCS.rglob("*") if p.is_file() and p.suffix in (".md", ".toml")]
    missing = [_rel(p) for p in pages if p.resolve() not in linked]
    assert not missing, f"README.md does not link: {missing}"


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_relative_links_resolve(page):
    text = page.read_text(encoding="utf-8")
    bad = [t for t in LINK.findall(text) if not t.startswith(("http:", "https:", "#", "mailto:"))
           and not (page.parent / t.split("#")[0]).exists()]
    assert not bad, f"{_rel(page)}: broken links {bad}"


def test_every_fence_has_a_known_language():
    unknown = [(_rel(p), line, lang) for p in PAGES for lang, _, line in blocks(p)
               if lang not in RUN + PARSE + SHOW]
    assert not unknown, unknown


def test_results_page_is_rendered_from_measured_file():
    text = measured.RESULTS.read_text(encoding="utf-8")
    tables = {r["table"] for r in measured.rows()} | {"claims"}
    assert set(measured.block_names(text)) == tables
    assert measured.rendered_page(text) == text, "run `python tests/_measured.py`"


def test_one_version():
    """qcar_id.__version__ is the package version (pyproject reads it; no second copy)."""
    assert re.fullmatch(r"\d+\.\d+\.\d+(\.dev\d+|rc\d+)?", qcar_id.__version__)
    try:
        installed = metadata.version("qcar-id")
    except metadata.PackageNotFoundError:  # pragma: no cover - run from a bare checkout
        installed = None
    if installed is not None and Path(qcar_id.__file__).resolve().parents[1] != ROOT.resolve():
        assert installed == qcar_id.__version__  # the installed wheel carries the same version
    pyproject = ROOT / "pyproject.toml"
    if pyproject.exists():
        project = measured.tomllib.loads(pyproject.read_text(encoding="utf-8"))["project"]
        assert "version" not in project and "version" in project["dynamic"]
