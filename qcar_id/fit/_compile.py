"""Compile small CasADi functions to C once and cache the shared object on disk.

CasADi's virtual machine interprets an SX function instruction by instruction;
the per-sample step of the time-domain fit runs 60 000 times per evaluation,
so it is generated as C (``casadi.CodeGenerator``), compiled with the system C
compiler and loaded with ``casadi.external``.  The shared object is stored
under ``$QCAR_ID_CACHE`` (default ``~/.cache/qcar-id``) named by the SHA-256 of
the Function's serialisation (:func:`function_key`), so later runs (and other
processes) load it in milliseconds, and a changed function never loads an
object built from an older one.
Without a working compiler the interpreted function is used (same numbers,
slower); set ``QCAR_ID_NO_COMPILE=1`` to force that.
:func:`compiled_c` does the same for a hand-written C source (loaded with
:mod:`ctypes`; ``None`` without a compiler, the caller then falls back to CasADi).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["cache_dir", "compiled", "compiled_c", "function_key"]

_LOADED: dict[str, ca.Function] = {}


def cache_dir() -> Path:
    """Folder of the compiled-function cache.

    Returns
    -------
    Path
        ``$QCAR_ID_CACHE`` if set, else ``~/.cache/qcar-id``.
    """
    base = os.environ.get("QCAR_ID_CACHE")
    return Path(base) if base else Path.home() / ".cache" / "qcar-id"


def _compiler() -> str | None:
    for cc in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


_CFLAGS = ("-O1", "-fPIC", "-shared")
_CG_OPTS = {"with_header": False}


def function_key(fn: ca.Function) -> str:
    """SHA-256 (24 hex digits) of what the shared object of ``fn`` is made from.

    It covers the CasADi version, the code-generation options, the compiler
    flags and the Function's serialisation (its whole expression graph,
    constants included), so any change of the symbolic step gives a new key:
    a stale object is never loaded.  Serialising costs about 20 ms for the
    time-domain step, generating its C source about 100 ms.
    """
    h = hashlib.sha256()
    h.update(f"{ca.__version__}|{sorted(_CG_OPTS.items())}|{_CFLAGS}|".encode())
    h.update(fn.serialize().encode())
    return h.hexdigest()[:24]


def compiled(fn: ca.Function) -> tuple[ca.Function, str]:
    """A compiled equivalent of ``fn`` (or ``fn`` itself) and how it was obtained.

    Parameters
    ----------
    fn : casadi.Function
        The function to compile (inputs and outputs as dense numbers, any units).

    Returns
    -------
    Function, str
        The function and ``"cached"`` (loaded from memory or from the cache
        folder), ``"compiled"`` or ``"interpreted"`` (no compiler, or
        ``QCAR_ID_NO_COMPILE`` set: ``fn`` itself).
    """
    if os.environ.get("QCAR_ID_NO_COMPILE"):
        return fn, "interpreted"
    name = fn.name()
    key = function_key(fn)
    so = cache_dir() / f"{name}-{key}.so"
    tag = str(so)
    if tag in _LOADED:
        return _LOADED[tag], "cached"
    how = "cached"
    if not so.exists():
        cc = _compiler()
        if cc is None:
            return fn, "interpreted"
        try:
            so.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=so.parent) as tmp:
                cg = ca.CodeGenerator(f"{name}.c", _CG_OPTS)
                cg.add(fn)
                cg.generate(tmp + os.sep)
                c = Path(tmp) / f"{name}.c"
                out = Path(tmp) / so.name
                subprocess.run([cc, *_CFLAGS, "-o", str(out), str(c)],
                               check=True, capture_output=True, timeout=300)
                os.replace(out, so)  # atomic: concurrent processes never see half a file
        except (OSError, subprocess.SubprocessError):
            return fn, "interpreted"
        how = "compiled"
    try:
        ext = ca.external(name, str(so))
    except RuntimeError:
        return fn, "interpreted"
    _LOADED[tag] = ext
    return ext, how


#: flags of the hand-written C (qcar_id/fit/_tdpass.py): unrolled loops (measured 0.6-0.8 us
#: per sample against 0.8-1.0 at -O2 or -O3 with the 7-column loop); no -ffast-math, and no
#: contraction to fused multiply-adds, so every sum keeps the order its source gives it
_CFLAGS_C = ("-O2", "-funroll-loops", "-ffp-contract=off", "-fPIC", "-shared")
_LOADED_C: dict[str, object] = {}


def compiled_c(name: str, source: str):
    """The shared object of the C ``source`` (compiled once, cached like :func:`compiled`).

    Parameters
    ----------
    name : str
        Base name of the object file.
    source : str
        Complete C translation unit.

    Returns
    -------
    ctypes.CDLL or None
        ``None`` without a working compiler or with ``QCAR_ID_NO_COMPILE`` set.
    """
    if os.environ.get("QCAR_ID_NO_COMPILE"):
        return None
    import ctypes

    cc = _compiler()
    h = hashlib.sha256()
    h.update(f"{cc}|{_CFLAGS_C}|".encode())
    h.update(source.encode())
    so = cache_dir() / f"{name}-{h.hexdigest()[:24]}.so"
    tag = str(so)
    if tag in _LOADED_C:
        return _LOADED_C[tag]
    if not so.exists():
        if cc is None:
            return None
        try:
            so.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=so.parent) as tmp:
                c = Path(tmp) / f"{name}.c"
                c.write_text(source)
                out = Path(tmp) / so.name
                subprocess.run([cc, *_CFLAGS_C, "-o", str(out), str(c)],
                               check=True, capture_output=True, timeout=300)
                os.replace(out, so)  # atomic: concurrent processes never see half a file
        except (OSError, subprocess.SubprocessError):
            return None
    try:
        lib = ctypes.CDLL(str(so))
    except OSError:
        return None
    _LOADED_C[tag] = lib
    return lib
