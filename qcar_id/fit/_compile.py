"""Compile small CasADi functions to C once and cache the shared object on disk.

CasADi's virtual machine interprets an SX function instruction by instruction;
the per-sample step of the time-domain fit runs 60 000 times per evaluation,
so it is generated as C (``casadi.CodeGenerator``), compiled with the system C
compiler and loaded with ``casadi.external``.  The shared object is stored
under ``$QCAR_ID_CACHE`` (default ``~/.cache/qcar-id``) named by the SHA-256 of
the Function's serialisation and of the toolchain (platform, architecture, compiler
version: :func:`toolchain`; :func:`function_key`), so later runs (and other
processes) load it in milliseconds, a changed function never loads an
object built from an older one, and no process loads one another toolchain built.
The compiler is ``$QCAR_ID_CC`` when set (empty or not found: none), else the first of
``$CC``, ``cc``, ``gcc``, ``clang`` on PATH (:func:`_compiler`).
Without a working compiler the interpreted function is used (same numbers,
slower; one warning line on stderr per process says so and how much slower:
:func:`warn_interpreted`); set ``QCAR_ID_NO_COMPILE=1`` to force that.
:func:`compiled_c` does the same for a C source (loaded with
:mod:`ctypes`; ``None`` without a compiler, the caller then falls back to CasADi), given as
text or, with a key naming what it is made from, as a function called only to build it
(the frequency-domain pass, whose model CasADi generates: :mod:`qcar_id.fit._fdpass`).
The hand-written sources, the loops that do not depend on the model, are real files of the package,
``qcar_id/fit/csrc/*.c`` (package data, read by :func:`c_source`), compiled at first use
rather than when the package is built: each object is specialised for its sizes
(``#define`` lines put before the file, so the loops unroll) and, with ``native=True``,
for the CPU it runs on, which a wheel built once cannot know; the wheel stays
platform-independent and installs without a compiler;
with ``native=True`` it is built for this machine's instruction set
(``-march=native``), the object's name holding a hash of the CPU's identification
and flags (:func:`_machine`), so a cache shared between machines never loads one
built for another CPU; where the CPU is unknown or the flags are refused, the
portable build.

:func:`compiled_for` finds the object without building the Function at all: it
is named by what the Function is built from (a label, the structure arguments
and the code that builds it: the source files and names of the builder
functions, looked up when called) and carries a sidecar ``.json`` with the
Function's name and the shapes of its inputs and outputs.  Building the
time-domain step's expression graph and serialising it for the key cost
0.1 s of every ``qcar-id fit`` process.  An entry that does not load or whose
shapes differ from its sidecar is built and compiled again, never used.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

__all__ = ["COMPILERS", "CacheEntry", "c_source", "cache_dir", "cache_entries", "cache_report",
           "clear_cache", "code_version", "compiled", "compiled_c", "compiled_for",
           "function_key", "toolchain"]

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


#: the compilers looked for on PATH, in order, after ``$CC``
COMPILERS = ("cc", "gcc", "clang")


def _compiler() -> str | None:
    """The C compiler this process uses, or ``None``.

    ``$QCAR_ID_CC`` alone when it is set (a name on PATH or a path; empty, or not found:
    no compiler, as on a machine without one), else the first of ``$CC``, ``cc``, ``gcc``
    and ``clang`` found on PATH.
    """
    forced = os.environ.get("QCAR_ID_CC")
    if forced is not None:
        return forced if forced and shutil.which(forced) else None
    for cc in (os.environ.get("CC"), *COMPILERS):
        if cc and shutil.which(cc):
            return cc
    return None


#: the warning without a compiler (measured on datasets/rig_random.h5, whole ``qcar-id fit``
#: processes, compiled against interpreted: time domain 9.7x the CPU time, the extended model
#: 5.1x, the frequency domain 2.3x; benchmarks/bench_compiled.py, benchmarks/README.md)
SLOWER = ("the model code runs interpreted, a fit 2-10x slower (time domain about 10x); "
          "install one or see docs/cli/fit.md")
_WARNED: list = []


def no_compile() -> bool:
    """``True`` when ``$QCAR_ID_NO_COMPILE`` is set (nothing is compiled; warned once)."""
    if os.environ.get("QCAR_ID_NO_COMPILE"):
        warn_interpreted()
        return True
    return False


def warn_interpreted(why: str | None = None) -> None:
    """Say once per process, on stderr, that compiled code runs interpreted and what that costs.

    Called where compiled code falls back to its interpreted path: no compiler found,
    ``QCAR_ID_NO_COMPILE`` set, or (``why``) a build that failed; later calls in the process
    print nothing.
    """
    if _WARNED:
        return
    _WARNED.append(True)
    if why is None and os.environ.get("QCAR_ID_NO_COMPILE"):
        why = "QCAR_ID_NO_COMPILE is set"
    elif why is None and os.environ.get("QCAR_ID_CC") is not None:
        why = f"no C compiler found (QCAR_ID_CC={os.environ['QCAR_ID_CC']!r})"
    elif why is None:
        why = f"no C compiler found ({', '.join(COMPILERS)})"
    sys.stderr.write(f"warning: {why}: {SLOWER}\n")
    sys.stderr.flush()


_TOOLCHAIN: dict[str, str] = {}


def toolchain(cc: str | None = None) -> str:
    """The platform, the architecture and the compiler's version, as one line of the cache key.

    Parameters
    ----------
    cc : str, optional
        The compiler (default :func:`_compiler`'s).

    Returns
    -------
    str
        ``platform|machine|compiler path|first line of `cc --version```` (``none`` for the
        compiler without one); the version is asked once per process and compiler (about
        2 ms).  Every object in the cache and every ``.failed`` marker is named by a hash
        that includes it, so a cache shared between machines, or kept across an upgrade of
        the compiler, never loads an object another toolchain built, and a build that
        failed with one compiler is tried again with another.
    """
    import platform

    cc = _compiler() if cc is None else cc
    path = (shutil.which(cc) or cc) if cc else "none"
    if path not in _TOOLCHAIN:
        version = "none"
        if cc:
            try:
                out = subprocess.run([path, "--version"], capture_output=True, text=True,
                                     timeout=60)
                lines = (out.stdout or out.stderr).strip().splitlines()
                version = lines[0].strip() if lines else f"unknown (exit {out.returncode})"
            except (OSError, subprocess.SubprocessError):
                version = "unknown"
        _TOOLCHAIN[path] = f"{sys.platform}|{platform.machine()}|{path}|{version}"
    return _TOOLCHAIN[path]


_CFLAGS = ("-O1", "-fPIC", "-shared")
_CG_OPTS = {"with_header": False}


def function_key(fn: ca.Function) -> str:
    """SHA-256 (24 hex digits) of what the shared object of ``fn`` is made from.

    It covers the platform, architecture and compiler version (:func:`toolchain`), the
    CasADi version, the code-generation options, the compiler flags and the Function's
    serialisation (its whole expression graph,
    constants included), so any change of the symbolic step gives a new key:
    a stale object is never loaded.  Serialising costs about 20 ms for the
    time-domain step, generating its C source about 100 ms.
    """
    h = hashlib.sha256()
    h.update(f"{toolchain()}|{ca.__version__}|{sorted(_CG_OPTS.items())}|{_CFLAGS}|".encode())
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
    if no_compile():
        return fn, "interpreted"
    name = fn.name()
    so = cache_dir() / f"{name}-{function_key(fn)}.so"
    tag = str(so)
    if tag in _LOADED:
        return _LOADED[tag], "cached"
    how = "cached"
    if not so.exists():
        if not _build_so(fn, so):
            return fn, "interpreted"
        how = "compiled"
    try:
        ext = ca.external(name, str(so))
    except RuntimeError:
        return fn, "interpreted"
    _LOADED[tag] = ext
    return ext, how


def _build_so(fn: ca.Function, so: Path) -> bool:
    """Generate, compile and move the shared object of ``fn`` to ``so`` (atomically)."""
    cc = _compiler()
    if cc is None:
        warn_interpreted()
        return False
    name = fn.name()

    def write(folder: str) -> Path:
        cg = ca.CodeGenerator(f"{name}.c", _CG_OPTS)
        cg.add(fn)
        cg.generate(folder + os.sep)
        return Path(folder) / f"{name}.c"

    return _cc_shared(cc, _CFLAGS, write, so)


def _cc_shared(cc: str, flags, write, so: Path, quiet: bool = False) -> bool:
    """Compile the C file ``write(folder)`` puts in a temporary folder beside ``so`` into
    the shared object ``so``, moved there atomically (concurrent processes never see half a
    file); ``False`` when that fails, said once per process (:func:`warn_interpreted`) unless
    ``quiet`` (a build with a fallback of its own: the native flags)."""
    import tempfile  # here: a process that finds every object cached does not import it

    try:
        so.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=so.parent, prefix=_BUILD_PREFIX) as tmp:
            c = write(tmp)
            out = Path(tmp) / so.name
            subprocess.run([cc, *flags, "-o", str(out), str(c)],
                           check=True, capture_output=True, timeout=300)
            os.replace(out, so)
    except subprocess.CalledProcessError as exc:
        err = (exc.stderr or b"").decode(errors="replace").strip().splitlines()
        first = next((ln for ln in err if "error" in ln), err[0] if err else f"exit {exc.returncode}")
        why = f"the C compiler {cc} failed on {so.name} ({first.strip()})"
    except subprocess.TimeoutExpired:
        why = f"the C compiler {cc} took over 300 s on {so.name}"
    except OSError as exc:
        why = f"cannot build in the compiled-code cache {so.parent} ({exc.strerror or exc})"
    else:
        return True
    if not quiet:
        warn_interpreted(why)
    return False


def c_source(name: str) -> str:
    """The text of the package's C file ``qcar_id/fit/csrc/<name>`` (package data).

    The loops that do not depend on the model (the time-domain pass, the simulation of a
    fit's result, the pass over the DFT bins, the sensitivities of a fit through a
    measurement chain) are real ``.c`` files, shipped in the wheel
    and read here, with the header they share (``csrc/vec.h``, the lane vectors) in place
    of their ``#include "vec.h"``; the sizes they are specialised for come as ``#define`` lines before
    them (:func:`compiled_c`).
    """
    from importlib.resources import files

    folder = files(__package__).joinpath("csrc")

    def header(m):  # a header of the package goes in as text: the object's cache key is
        # the whole translation unit, and the build folder holds one file; any other
        # (fdpass.c's generated physics.h) is the caller's to put in
        h = folder.joinpath(m.group(1))
        return h.read_text(encoding="utf-8") if h.is_file() else m.group(0)

    return _INCLUDE.sub(header, folder.joinpath(name).read_text(encoding="utf-8"))


_INCLUDE = re.compile(r'^#include "([A-Za-z0-9_]+\.h)"$', re.MULTILINE)


_SOURCES: dict[str, str] = {}

# -- the cache folder as a user sees it: list and clear (``qcar-id info --cache``) -----------

#: the temporary folder of a build in progress (left behind when a process is killed)
_BUILD_PREFIX = ".qcar-build-"
#: the files this module writes: ``NAME[-MACHINE]-[s]HASH.so`` (``s``: a :func:`compiled_for`
#: entry, with its sidecar ``.json``), the ``.failed`` marker of a build that failed, and the
#: temporary ``.NAME.json.PID`` a sidecar is written through
_ENTRY = re.compile(r"(?P<name>[A-Za-z0-9_]+?)(?:-(?P<machine>[0-9a-f]{16}))?-(?P<s>s?)"
                    r"[0-9a-f]{24}\.(?P<ext>so|json|failed)")
_SIDECAR_TMP = re.compile(r"\.[A-Za-z0-9_]+-s[0-9a-f]{24}\.json\.[0-9]+")
#: what builds an object, by the start of its name
_BUILDERS = (
    ("qcar_td_pass_", "time-domain fit: pass over the record (C, qcar_id/fit/csrc/tdpass.c)"),
    ("qcar_sim_", "fitted model simulated over a record (C, qcar_id/fit/csrc/simpass.c)"),
    ("qcar_fd_pass_", "frequency-domain fit: pass over the DFT bins (C, qcar_id/fit/csrc/fdpass.c, "
                      "with the model CasADi generates from the one definition)"),
    ("qcar_chain_sens", "time-domain fit through a measurement chain: per-sample outputs and "
     "sensitivities (C, qcar_id/fit/csrc/chainsens.c)"),
    ("qcar_ext_oblk_", "extended model through a measurement chain: CasADi block of per-sample "
     "outputs and sensitivities (qcar_id/fit/extkernel.py)"),
    ("qcar_fit_step", "time-domain fit: CasADi step (qcar_id/fit/timedomain.py)"),
    ("qcar_freq_bin_", "frequency-domain fit: CasADi per-bin function (qcar_id/fit/freqdomain.py)"),
    ("qcar_ext_", "extended model: CasADi fit or simulation kernel (qcar_id/fit/extkernel.py)"),
    ("qcar_ekf_", "extended Kalman filter: CasADi step with its loop over a chunk of samples "
     "(qcar_id/estimator/ekf.py)"),
)
_KINDS = {"so": "object", "json": "sidecar", "failed": "failed"}


@dataclass(frozen=True)
class CacheEntry:
    """One file (or leftover build folder) of the compiled-code cache."""

    #: file name in the cache folder
    name: str
    #: ``"object"`` (a compiled shared object), ``"sidecar"`` (the ``.json`` describing a
    #: :func:`compiled_for` object), ``"failed"`` (a build that failed: not tried again with
    #: this toolchain and these flags) or ``"partial"`` (left by an interrupted build)
    kind: str
    #: bytes (a folder: the sum of its files)
    size: int
    #: seconds since it was last written
    age_s: float
    #: what builds it and where its code lives
    builds: str
    #: the object's ``-march=native`` build: the CPU signature (:func:`_machine`), else ``None``
    machine: str | None = None

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "size_bytes": self.size,
                "age_s": self.age_s, "builds": self.builds, "machine": self.machine}


def _builds(name: str) -> str:
    for prefix, what in _BUILDERS:
        if name.startswith(prefix):
            return what
    return f"compiled function {name}"


def _entry(path: Path, now: float) -> CacheEntry | None:
    """The cache entry of ``path``, or ``None`` when qcar-id did not make it."""
    m = _ENTRY.fullmatch(path.name)
    try:
        st = path.stat()
        if m and path.is_file():
            kind = _KINDS[m["ext"]]
            if kind == "sidecar" and not m["s"]:
                return None  # only compiled_for entries have sidecars
            return CacheEntry(path.name, kind, st.st_size, max(0.0, now - st.st_mtime),
                              _builds(m["name"]), m["machine"])
        if path.name.startswith(_BUILD_PREFIX) and path.is_dir():
            size = sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
            return CacheEntry(path.name, "partial", size, max(0.0, now - st.st_mtime),
                              "an interrupted build (removed by --clear)")
        if _SIDECAR_TMP.fullmatch(path.name) and path.is_file():
            return CacheEntry(path.name, "partial", st.st_size, max(0.0, now - st.st_mtime),
                              "an interrupted sidecar write (removed by --clear)")
    except OSError:  # removed meanwhile (another process clearing or building)
        return None
    return None


def cache_entries(folder: Path | None = None) -> list[CacheEntry]:
    """The files of the compiled-code cache that qcar-id made, by name.

    Parameters
    ----------
    folder : Path, optional
        The cache folder (default :func:`cache_dir`).

    Returns
    -------
    list of CacheEntry
        Empty when the folder does not exist; other files in it are not listed.
    """
    import time

    folder = cache_dir() if folder is None else Path(folder)
    if not folder.is_dir():
        return []
    now = time.time()
    got = (_entry(p, now) for p in sorted(folder.iterdir()))
    return [e for e in got if e is not None]


def clear_cache(folder: Path | None = None) -> list[CacheEntry]:
    """Remove the files of the compiled-code cache that qcar-id made (:func:`cache_entries`).

    Other files in the folder, and the folder itself, stay.  A later fit compiles what it
    needs again.

    Returns
    -------
    list of CacheEntry
        What was removed (an entry another process removed first is left out).
    """
    folder = cache_dir() if folder is None else Path(folder)
    removed = []
    for e in cache_entries(folder):
        path = folder / e.name
        try:
            if e.kind == "partial" and path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink()
        except FileNotFoundError:
            continue
        removed.append(e)
    _LOADED.clear()
    _LOADED_C.clear()
    return removed


def _size_text(n: int) -> str:
    for unit, k in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= k:
            return f"{n / k:.1f} {unit}"
    return f"{n} B"


def _age_text(s: float) -> str:
    for unit, k in (("d", 86400), ("h", 3600), ("min", 60)):
        if s >= k:
            return f"{s / k:.0f} {unit}"
    return f"{s:.0f} s"


def cache_report(entries: list[CacheEntry], folder: Path, *, removed: bool = False) -> str:
    """The text of ``qcar-id info --cache`` (``removed``: of ``--clear``)."""
    total = sum(e.size for e in entries)
    counts = {k: sum(e.kind == k for e in entries) for k in ("object", "sidecar", "failed", "partial")}
    what = "removed from" if removed else "compiled-code cache"
    head = (f"{what} {folder}: {counts['object']} objects, {counts['failed']} failed markers, "
            f"{counts['sidecar']} sidecars, {counts['partial']} partial, {_size_text(total)}")
    if not folder.is_dir() and not removed:
        head = f"compiled-code cache {folder}: does not exist (nothing compiled yet)"
    lines = [head, f"toolchain: {toolchain()}"]
    if entries:
        w = max(len(e.name) for e in entries)
        lines.append(f"{'name':<{w}}  {'kind':<7}  {'size':>8}  {'age':>6}  builds")
        for e in entries:
            lines.append(f"{e.name:<{w}}  {e.kind:<7}  {_size_text(e.size):>8}  "
                         f"{_age_text(e.age_s):>6}  {e.builds}")
    return "\n".join(lines)


def code_version(*builders) -> str:
    """SHA-256 (24 hex digits) of the code of the functions that build a Function.

    Each builder counts by its module, qualified name and the source file of its module
    (read once per process): editing the file, or putting another function in its place,
    gives a new version.
    """
    h = hashlib.sha256()
    for f in builders:
        mod = getattr(f, "__module__", None) or ""
        h.update(f"{mod}:{getattr(f, '__qualname__', repr(f))}|".encode())
        path = getattr(sys.modules.get(mod), "__file__", None)
        if path not in _SOURCES:
            try:
                _SOURCES[path] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
            except (OSError, TypeError):
                _SOURCES[path] = f"unreadable:{path}"
        h.update(_SOURCES[path].encode())
    return h.hexdigest()[:24]


def _shapes(fn) -> dict:
    return {"name": fn.name(),
            "in": [[fn.size1_in(i), fn.size2_in(i)] for i in range(fn.n_in())],
            "out": [[fn.size1_out(i), fn.size2_out(i)] for i in range(fn.n_out())]}


def _load_checked(so: Path, meta: Path):
    """The external function of a cache entry, or ``None`` when it is missing, does not
    load, or its name and shapes differ from the sidecar written with it."""
    if not (so.exists() and meta.exists()):
        return None
    try:
        want = json.loads(meta.read_text())
        ext = ca.external(want["name"], str(so))
    except (OSError, ValueError, KeyError, TypeError, RuntimeError):
        return None
    return ext if _shapes(ext) == {k: want.get(k) for k in ("name", "in", "out")} else None


def compiled_for(label: str, args: tuple, build, builders=()) -> tuple[ca.Function, str]:
    """:func:`compiled` of ``build()``, found without calling ``build`` when it is cached.

    Parameters
    ----------
    label : str
        Prefix of the cache entry's name.
    args : tuple
        Everything ``build`` depends on besides the code (sizes, channel names), as
        values with a stable ``repr``.
    build : callable
        Returns the :class:`casadi.Function` (called only when the entry is missing,
        does not load or does not match).
    builders : sequence of functions
        The functions whose code builds it (:func:`code_version`).

    Returns
    -------
    Function, str
        As :func:`compiled`: ``"cached"``, ``"compiled"`` or ``"interpreted"``.
    """
    if no_compile():
        return build(), "interpreted"
    h = hashlib.sha256()
    h.update(f"{toolchain()}|{ca.__version__}|{sorted(_CG_OPTS.items())}|{_CFLAGS}|{label}|"
             f"{args!r}|".encode())
    h.update(code_version(*builders).encode())
    so = cache_dir() / f"{label}-s{h.hexdigest()[:24]}.so"
    tag = str(so)
    if tag in _LOADED:
        return _LOADED[tag], "cached"
    meta = so.with_suffix(".json")
    ext = _load_checked(so, meta)
    how = "cached"
    if ext is None:  # missing, broken or not what the sidecar says: build it again
        fn = build()
        if not _build_so(fn, so):
            return fn, "interpreted"
        try:
            ext = ca.external(fn.name(), str(so))
        except RuntimeError:
            return fn, "interpreted"
        if _shapes(ext) != _shapes(fn):
            return fn, "interpreted"
        tmp = meta.with_name(f".{meta.name}.{os.getpid()}")
        try:  # written after the object: a process that sees no sidecar builds it again
            tmp.write_text(json.dumps({**_shapes(fn), "label": label, "args": repr(args)}))
            os.replace(tmp, meta)
        except OSError:
            pass
        how = "compiled"
    _LOADED[tag] = ext
    return ext, how


#: flags of the hand-written C (qcar_id/fit/_tdpass.py): unrolled loops (measured 0.6-0.8 us
#: per sample against 0.8-1.0 at -O2 or -O3 with the 7-column loop); no -ffast-math, and no
#: contraction to fused multiply-adds, so every sum keeps the order its source gives it
_CFLAGS_C = ("-O2", "-funroll-loops", "-ffp-contract=off", "-fPIC", "-shared")
#: the same for this machine's instruction set (``compiled_c(..., native=True)``): wider
#: vectors for a source written with vector extensions (the time-domain pass at -O3: 5-15 %
#: less than -O2 -funroll-loops with AVX-512 or AVX2); still no contraction, so the sums are
#: the portable build's to the bit
_CFLAGS_NATIVE = ("-O3", "-march=native", "-ffp-contract=off", "-fPIC", "-shared")
_LOADED_C: dict[str, object] = {}
_MACHINE: list = []
#: the lines of /proc/cpuinfo that say which instructions ``-march=native`` may use (x86:
#: vendor, family, model, flags; ARM: implementer, part, features)
_CPU_KEYS = ("vendor_id", "cpu family", "model", "model name", "flags", "cpu implementer",
             "cpu architecture", "cpu variant", "cpu part", "features", "isa")


def _machine() -> str | None:
    """SHA-256 (16 hex digits) of this CPU's identification and instruction-set flags (first
    processor of /proc/cpuinfo), or ``None`` where that is not known: then nothing is built
    for the machine, only with the portable flags.  It names the native objects in the cache,
    so a cache shared between machines never loads one built for another CPU."""
    if not _MACHINE:
        sig = None
        try:
            with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
                lines = []
                for line in f:
                    if not line.strip():
                        if lines:
                            break  # the first processor's block
                        continue
                    key, _, val = line.partition(":")
                    if key.strip().lower() in _CPU_KEYS:
                        lines.append(f"{key.strip().lower()}={' '.join(sorted(val.split()))}")
            if any(k.startswith(("flags=", "features=")) for k in lines):
                sig = hashlib.sha256("\n".join(sorted(lines)).encode()).hexdigest()[:16]
        except OSError:
            pass
        _MACHINE.append(sig)
    return _MACHINE[0]


def compiled_c(name: str, source, native: bool = False, key: str | None = None):
    """The shared object of the C ``source`` (compiled once, cached like :func:`compiled`).

    Parameters
    ----------
    name : str
        Base name of the object file.
    source : str or callable
        Complete C translation unit, or (with ``key``) what returns it: called only when the
        object is not in the cache (a source CasADi generates costs its graph's build).
    native : bool
        Build it for this machine's instruction set (``-march=native``, the object named by
        :func:`_machine` too); where that is unknown or does not compile (recorded in the
        cache, not tried again), with the portable flags.
    key : str, optional
        What the source is made from (for a callable ``source``: the code that writes it and
        its arguments, :func:`code_version`), hashed instead of the source text.

    Returns
    -------
    ctypes.CDLL or None
        ``None`` without a working compiler or with ``QCAR_ID_NO_COMPILE`` set.
    """
    if no_compile():
        return None
    if callable(source) and key is None:
        raise ValueError("compiled_c: a source given as a callable needs its key")
    if callable(source):  # written at most once per process, only when it is built
        made: list[str] = []
        text = source

        def source():
            if not made:
                made.append(text())
            return made[0]
    if native:
        sig = _machine()
        if sig is not None:
            lib = _compiled_c(name, source, _CFLAGS_NATIVE, f"-{sig}", key)
            if lib is not None:
                return lib
    return _compiled_c(name, source, _CFLAGS_C, "", key)


def _compiled_c(name: str, source, flags: tuple, machine: str, key: str | None = None):
    import ctypes

    cc = _compiler()
    h = hashlib.sha256()
    h.update(f"{toolchain(cc)}|{flags}|{machine + '|' if machine else ''}".encode())
    h.update((f"key:{ca.__version__}|{key}" if key is not None else source).encode())
    so = cache_dir() / f"{name}{machine}-{h.hexdigest()[:24]}.so"
    tag = str(so)
    if tag in _LOADED_C:
        return _LOADED_C[tag]
    failed = so.with_suffix(".failed")  # these flags did not compile here: not tried again
    if not so.exists():
        if cc is None:
            warn_interpreted()
            return None
        if machine and failed.exists():
            return None
        def write(folder: str) -> Path:
            c = Path(folder) / f"{name}.c"
            c.write_text(source() if callable(source) else source)
            return c

        if not _cc_shared(cc, flags, write, so, quiet=bool(machine)):
            if machine:
                try:
                    failed.touch()
                except OSError:
                    pass
            return None
    try:
        lib = ctypes.CDLL(str(so))
    except OSError:
        return None
    _LOADED_C[tag] = lib
    return lib
