"""Compile small CasADi functions to C once and cache the shared object on disk.

CasADi's virtual machine interprets an SX function instruction by instruction;
the per-sample step of the time-domain fit runs 60 000 times per evaluation,
so it is generated as C (``casadi.CodeGenerator``), compiled with the system C
compiler and loaded with ``casadi.external``.  The shared object is stored
under ``$QCAR_ID_CACHE`` (default ``~/.cache/qcar-id``) named by the SHA-256 of
its source, so later runs (and other processes) load it in milliseconds.
Without a working compiler the interpreted function is used (same numbers,
slower); set ``QCAR_ID_NO_COMPILE=1`` to force that.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["cache_dir", "compiled"]

_LOADED: dict[str, ca.Function] = {}


def cache_dir() -> Path:
    """Folder of the compiled-function cache."""
    base = os.environ.get("QCAR_ID_CACHE")
    return Path(base) if base else Path.home() / ".cache" / "qcar-id"


def _compiler() -> str | None:
    for cc in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


#: Bump when the generated functions change, so cached objects keyed by shape are rebuilt.
CODE_VERSION = "2"


def compiled_by_key(name: str, key: str, build) -> tuple[ca.Function, str]:
    """Like :func:`compiled`, but looks the object up by ``name`` and ``key`` first.

    ``build()`` makes the CasADi function only when the cache misses, which
    skips building the symbolic graph and generating its C code (seconds for
    the time-domain step) on every later run.
    """
    if os.environ.get("QCAR_ID_NO_COMPILE"):
        return build(), "interpreted"
    tag = hashlib.sha256(f"{ca.__version__}|{CODE_VERSION}|{name}|{key}".encode()).hexdigest()[:24]
    if tag in _LOADED:
        return _LOADED[tag], "cached"
    so = cache_dir() / f"{name}-k{tag}.so"
    if so.exists():
        try:
            ext = ca.external(name, str(so))
            _LOADED[tag] = ext
            return ext, "cached"
        except RuntimeError:
            pass
    fn, how = compiled(build(), so_path=so)
    if how != "interpreted":
        _LOADED[tag] = fn
    return fn, how


def compiled(fn: ca.Function, so_path: Path | None = None) -> tuple[ca.Function, str]:
    """A compiled equivalent of ``fn`` (or ``fn`` itself) and how it was obtained.

    Returns
    -------
    Function, str
        The function and ``"cached"``, ``"compiled"`` or ``"interpreted"``.
    """
    if os.environ.get("QCAR_ID_NO_COMPILE"):
        return fn, "interpreted"
    name = fn.name()
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        cg.add(fn)
        cg.generate(tmp + os.sep)
        src = (Path(tmp) / f"{name}.c").read_text()
    key = hashlib.sha256((ca.__version__ + src).encode()).hexdigest()[:24]
    if key in _LOADED:
        return _LOADED[key], "cached"
    so = so_path or cache_dir() / f"{name}-{key}.so"
    how = "cached"
    if not so.exists():
        cc = _compiler()
        if cc is None:
            return fn, "interpreted"
        try:
            so.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=so.parent) as tmp:
                c = Path(tmp) / f"{name}.c"
                c.write_text(src)
                out = Path(tmp) / so.name
                subprocess.run([cc, "-O1", "-fPIC", "-shared", "-o", str(out), str(c)],
                               check=True, capture_output=True, timeout=300)
                os.replace(out, so)  # atomic: concurrent processes never see half a file
        except (OSError, subprocess.SubprocessError):
            return fn, "interpreted"
        how = "compiled"
    try:
        ext = ca.external(name, str(so))
    except RuntimeError:
        return fn, "interpreted"
    _LOADED[key] = ext
    return ext, how
