"""Atomic output writing and JSON helpers shared by every command."""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
from pathlib import Path
from typing import Any

from .errors import OutputError, OutputExistsError, QcarIdError, UsageError

__all__ = ["all_or_none", "atomic_path", "check_free_space", "check_interrupt", "check_output",
           "check_output_folder", "deferred_interrupts", "file_kind", "on_interrupt",
           "output_folder", "wrong_kind", "dumps", "pyplot", "save_figure", "sha256_file",
           "write_text_atomic"]


#: The signal of an interrupt (Ctrl-C, SIGTERM) received and not yet acted on, or 0: the one
#: interrupt flag of the package.  Set by :func:`on_interrupt` (the command line's handler,
#: and the one :func:`deferred_interrupts` puts in place of Python's default) before the
#: KeyboardInterrupt is raised: an interrupt that lands in a weakref callback or a
#: ``__del__`` is printed as "Exception ignored" and swallowed there, and
#: :func:`check_interrupt` raises it again at the next safe point.
INTERRUPTED = [0]

#: Depth of :func:`deferred_interrupts` blocks in the main thread: while above 0,
#: :func:`on_interrupt` only notes the signal.
_DEFERRED = [0]


def on_interrupt(signum, frame) -> None:
    """The package's SIGINT/SIGTERM handler: note the signal in :data:`INTERRUPTED` and
    raise :class:`KeyboardInterrupt`, or inside :func:`deferred_interrupts` only note it
    (the code there polls the flag: the fit's IPOPT iteration callback)."""
    INTERRUPTED[0] = signum
    if not _DEFERRED[0]:
        raise KeyboardInterrupt


@contextlib.contextmanager
def deferred_interrupts():
    """A block in which an interrupt is only noted, in :data:`INTERRUPTED`, for code that
    polls it (IPOPT, whose iteration callback reads the flag and stops the solve: CasADi
    swallows an exception raised inside its callbacks, and a KeyboardInterrupt that lands
    in SWIG's look-ups becomes a RuntimeError).

    Under the command line's handler (:func:`on_interrupt`) the block defers it; in place of
    Python's default handler (a script, a notebook) the block puts :func:`on_interrupt` for
    its length, and an interrupt noted there is raised as :class:`KeyboardInterrupt` when the
    block ends (the flag cleared: nobody else reads it).  Another handler (a batch worker
    that ignores SIGINT, the user's own) is left alone, as are threads other than the main
    one (they cannot handle signals).
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)
    own = previous is signal.default_int_handler
    if own:
        signal.signal(signal.SIGINT, on_interrupt)
    elif previous is not on_interrupt:
        yield
        return
    _DEFERRED[0] += 1
    try:
        yield
    finally:
        _DEFERRED[0] -= 1
        if own:
            signal.signal(signal.SIGINT, previous)
    if own and INTERRUPTED[0]:
        INTERRUPTED[0] = 0
        raise KeyboardInterrupt


def check_interrupt() -> None:
    """Raise :class:`KeyboardInterrupt` if an interrupt was received and not acted on: called
    at safe points (a progress step, a chunk written, before an output is renamed into place).
    Not while that interrupt propagates (the cleanup in ``finally`` blocks, a batch writing
    its table of what was done, must run)."""
    import sys

    if INTERRUPTED[0] and not isinstance(sys.exc_info()[1], KeyboardInterrupt):
        raise KeyboardInterrupt


def check_output(path: str | Path, *, force: bool = False, option: str | None = None) -> Path:
    """Check that ``path`` can be written as an output file, before any computing.

    The one set of output rules: :func:`atomic_path` applies them when it
    writes, and commands call this first so that a bad output fails before
    the work, not after.

    Parameters
    ----------
    path : str or Path
        Output file.
    force : bool
        Whether an existing file may be replaced.
    option : str, optional
        The option naming the file (``"--csv"``), put at the front of the
        folder messages.

    Returns
    -------
    Path
        ``path`` as a :class:`~pathlib.Path`.

    Raises
    ------
    UsageError
        ``path`` is a folder, or its folder does not exist (exit 2).
    OutputExistsError
        ``path`` exists and ``force`` is false (exit 2).
    """
    path = Path(path)
    where = f"{option} {path}" if option else f"{path}"
    try:
        if path.is_dir():
            raise UsageError(f"{where}: is a folder; give an output file name")
        if path.exists() and not force:
            raise OutputExistsError(f"{path}: output exists; pass --force to replace it")
        parent = path.parent if str(path.parent) else Path(".")
        if not parent.is_dir():
            raise UsageError(f"{where}: output folder {parent} does not exist")
        _check_writable(parent, path.name)
    except QcarIdError:
        raise
    except OSError as exc:  # a name too long, a folder that cannot be read, ...
        raise _output_error(where, exc) from None
    return path


#: Errors of a write that failed for a reason of the output's place (a full disk, a file
#: size limit, a read-only file system), whatever file the message names.
_WRITE_ERRNOS = frozenset(getattr(errno, n) for n in ("ENOSPC", "EDQUOT", "EFBIG", "EROFS")
                          if hasattr(errno, n))


def _output_error(where: str, exc: BaseException) -> OutputError:
    """The one-line error of an output ``where`` that could not be written."""
    why = getattr(exc, "strerror", None)
    if not why and isinstance(exc, RuntimeError):
        import re

        found = re.search(r"error message = '([^']*)'", str(exc))
        why = found.group(1) if found else None
    why = why or " ".join(str(exc).split()) or type(exc).__name__
    return OutputError(f"{where}: cannot write the output: {why}")


def _temp_prefix(name: str) -> str:
    # the temporary file's name is longer than the output's: a name near the limit (255
    # bytes) is cut so that the temporary file can be made wherever the output can
    return f".{name[:80]}."


def _check_writable(parent: Path, name: str) -> None:
    """Make and remove a file in ``parent`` as the writer will (a read-only folder or file
    system, a folder in /proc, fails here for root too) and check ``name``'s length."""
    import tempfile

    try:
        limit = os.pathconf(parent, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):
        limit = 255
    if len(os.fsencode(name)) > limit:
        raise OSError(errno.ENAMETOOLONG, f"file name too long ({len(os.fsencode(name))} "
                      f"bytes; the limit is {limit})")
    fd, probe = tempfile.mkstemp(prefix=_temp_prefix(name), suffix=".tmp", dir=parent)
    os.close(fd)
    os.unlink(probe)


def size_text(n_bytes: float) -> str:
    """``"3.2 GB"``: a size in bytes for messages (powers of 1000)."""
    for unit, f in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n_bytes >= f:
            return f"{n_bytes / f:.3g} {unit}"
    return f"{int(n_bytes)} bytes"


def check_free_space(path: str | Path, n_bytes: float) -> int:
    """Refuse an output of about ``n_bytes`` that would not fit on the disk of ``path``'s
    folder (before the work: a simulation of days of samples filled the disk after an hour).

    Returns
    -------
    int
        The free bytes there.

    Raises
    ------
    OutputError
        ``n_bytes`` above the free space (exit 2).
    """
    import shutil

    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    free = shutil.disk_usage(parent).free
    if n_bytes > free:
        raise OutputError(f"{path}: the output would take about {size_text(n_bytes)}, more than "
                          f"the {size_text(free)} free on its disk; make it shorter")
    return free


@contextlib.contextmanager
def atomic_path(path: str | Path, *, force: bool = False):
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    The output appears whole or not at all.  ``path`` must pass
    :func:`check_output`: without ``force`` an existing ``path`` is an
    :class:`~qcar_id.errors.OutputExistsError`.
    """
    path = check_output(path, force=force)
    import tempfile  # here: a command that writes nothing does not import it (6 ms)

    parent = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path.name), suffix=".tmp", dir=parent)
    except OSError as exc:
        raise _output_error(str(path), exc) from None
    os.close(fd)
    try:
        yield Path(tmp)
        check_interrupt()  # an interrupt swallowed during the block: no output appears
        # mkstemp makes 0600 files; give the output the usual umask-based mode
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if not isinstance(exc, QcarIdError) and _of_output(exc, tmp):
            raise _output_error(str(path), exc) from exc
        raise


def _of_output(exc: BaseException, tmp: str) -> bool:
    """Whether ``exc``, raised while writing ``tmp``, is the output's failure (not, say, an
    input read in the same block): a full disk, or an error that names the file."""
    import re

    if isinstance(exc, OSError):
        return (exc.errno in _WRITE_ERRNOS or exc.filename in (tmp, Path(tmp))
                or os.path.basename(tmp) in str(exc))
    # HDF5 reports a full disk while closing as a RuntimeError that quotes the errno
    found = re.search(r"errno = (\d+)", str(exc)) if isinstance(exc, RuntimeError) else None
    return found is not None and int(found.group(1)) in _WRITE_ERRNOS


@contextlib.contextmanager
def all_or_none(*paths: str | Path | None):
    """The outputs ``paths`` appear together or not at all.

    Each file is written atomically (:func:`atomic_path`), but a command writes several one
    after the other; when the block fails or is interrupted (Ctrl-C), the files among
    ``paths`` that did not exist before it are removed again, so a run that did not finish
    leaves no output behind.  ``None`` entries are skipped.
    """
    new = [Path(p) for p in paths if p is not None and not Path(p).exists()]
    try:
        yield
    except BaseException:
        for p in new:
            with contextlib.suppress(OSError):
                p.unlink()
        raise


def check_output_folder(path: str | Path, *, option: str | None = None) -> Path:
    """Check that the output folder ``path`` can be made (or is there) and written into,
    before any computing; nothing is created.

    Raises
    ------
    UsageError
        ``path``, or the nearest existing one of its parents, is a file (exit 2).
    OutputError
        A name too long, a folder that cannot be written (exit 2).
    """
    path = Path(path)
    where = f"{option} {path}" if option else f"{path}"
    try:
        for part in path.parts:
            if len(os.fsencode(part)) > 255:
                raise OSError(errno.ENAMETOOLONG, f"file name too long ({len(os.fsencode(part))} "
                              "bytes; the limit is 255)")
        there = next(d for d in (path, *path.parents) if d == Path(d.anchor or ".") or d.exists())
        if not there.is_dir():
            raise UsageError(f"{where}: {there} is a file; give an output folder")
        _check_writable(there, "probe")
    except QcarIdError:
        raise
    except OSError as exc:
        raise _output_error(where, exc) from None
    return path


@contextlib.contextmanager
def output_folder(path: str | Path):
    """Create the output folder ``path`` (and missing parents) for the block's outputs.

    Every output folder is created, not required to exist; when the block fails or is
    interrupted (Ctrl-C), the folders this call created are removed again with what was
    written into them, so no empty or half-filled folder is left.  A folder that existed
    is kept (remove what was written into it with :func:`all_or_none`).
    """
    import shutil

    path = check_output_folder(path)
    made = [d for d in (path, *path.parents) if not d.exists()]
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _output_error(str(path), exc) from None
    try:
        yield path
    except BaseException:
        if made:
            shutil.rmtree(made[-1], ignore_errors=True)
        raise


def write_text_atomic(path: str | Path, text: str, *, force: bool = True) -> Path:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    with atomic_path(path, force=force) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def with_units(df, units: dict[str, str]):
    """``df`` with each column that has a unit renamed ``"name [unit]"``, for a CSV file.

    The one convention of every CSV qcar-id writes (docs/formats.md): the unit strings
    are those of the JSON documents' ``units`` (``m``, ``m/s``, ``m/s^2``, ``N``, ``Hz``,
    ``deg``, ``dB``, ``1`` for a ratio or flag); a column of text keeps its name.

    Parameters
    ----------
    df : pandas.DataFrame
    units : dict of str to str
        Column name to unit; columns not named keep their name.

    Returns
    -------
    pandas.DataFrame
        A renamed copy.
    """
    return df.rename(columns={c: f"{c} [{units[c]}]" for c in df.columns if c in units})


def save_figure(fig, path: str | Path, *, force: bool = False, format: str | None = "png",
                dpi: int = 110, close: bool = True) -> Path:
    """Save a Matplotlib figure to ``path`` atomically (:func:`atomic_path`), then close it
    (unless ``close`` is false).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or Path
        Output file.
    force : bool
        Whether an existing file may be replaced.
    format : str or None
        File format given to ``savefig`` (``"png"``, ``"pdf"``, ``"svg"``); ``None``:
        from the suffix of ``path`` (``"png"`` without one).
    dpi : int
        Resolution, dots per inch.
    close : bool
        Close the figure in pyplot afterwards (a figure the caller made itself
        stays open for the caller).

    Returns
    -------
    Path
    """
    import matplotlib.pyplot as plt

    path = Path(path)
    if format is None:
        format = path.suffix.lstrip(".") or "png"
    with atomic_path(path, force=force) as tmp:
        fig.savefig(tmp, format=format, dpi=dpi)
    if close:
        plt.close(fig)
    return path


def pyplot():
    """``matplotlib.pyplot`` for the plot functions, imported on first use.

    The first plot of a script or of the CLI selects the non-interactive Agg
    backend (files need no display); once pyplot is loaded, or with
    ``MPLBACKEND`` set (a notebook), the backend chosen there is kept.
    """
    import sys

    if "matplotlib.pyplot" not in sys.modules and not os.environ.get("MPLBACKEND"):
        import matplotlib

        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


#: What :func:`file_kind` calls each kind of file, for "X is a record, not a ..." messages.
KINDS = {"record": "a record (HDF5)", "fit": "a fit result (JSON)",
         "params": "a parameter file (JSON)", "json": "a JSON file", "map": "a channel map (TOML)",
         "table": "a text table", "mat": "a MATLAB file", "image": "an image",
         "pdf": "a PDF document", "binary": "a binary file"}


def file_kind(path: str | Path) -> str | None:
    """The kind of file ``path`` is, from its first bytes: a key of :data:`KINDS` (``"record"``
    for HDF5, ``"fit"`` for a ``qcar-id.fit/1`` JSON, ``"params"``, ``"table"``, ...), or
    ``None`` when it cannot be read or is empty.  Reads at most 64 KiB (a JSON document
    longer than that is told from its first key)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(1 << 16)
    except OSError:
        return None
    if not head:
        return None
    if head.startswith(b"\x89HDF\r\n\x1a\n"):
        return "record"
    if head.startswith(b"MATLAB"):
        return "mat"
    if head.startswith((b"\x89PNG", b"GIF8", b"\xff\xd8\xff")) or head[:5] == b"<?xml" \
            and b"<svg" in head:
        return "image"
    if head.startswith(b"%PDF"):
        return "pdf"
    if head.startswith((b"\xff\xfe", b"\xfe\xff", b"\xef\xbb\xbf")):
        head = head.decode("utf-16" if head[:2] in (b"\xff\xfe", b"\xfe\xff") else "utf-8-sig",
                           "replace").encode()
    if b"\x00" in head:
        return "binary"
    text = head.decode("utf-8", "replace").lstrip()
    import re

    toml_table = re.match(r"\[\[?[A-Za-z_\"][^\]\n]*\]\]?[ \t]*(#[^\n]*)?\r?\n", text)
    if text.startswith("{") or (text.startswith("[") and toml_table is None
                                and _parses_as_json(head)):
        if '"qcar-id.fit/' in text[:4096] or '"solver"' in text[:4096]:
            return "fit"
        if '"parameters"' in text[:4096] or '"m_s"' in text[:4096]:
            return "params"
        return "json"
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if lines and any(ln.startswith("[") and ln.endswith("]") for ln in lines[:20]) and \
            any(" = " in ln or ln.split("=")[0].strip().isidentifier() for ln in lines[:20] if "=" in ln):
        return "map"
    return "table"


def _parses_as_json(head: bytes) -> bool:
    try:
        json.loads(head)
    except ValueError:
        return False
    return True


def wrong_kind(path: str | Path, want: str, *, allowed: tuple[str, ...]) -> str | None:
    """``"run1.h5 is a record, not a fit or parameter file"`` when ``path`` is a file of a
    kind (:func:`file_kind`) not in ``allowed``; ``None`` when it is one of them or its kind
    cannot be told."""
    kind = file_kind(path)
    if kind is None or kind in allowed:
        return None
    what = KINDS[kind].split(" (")[0]
    return f"{path} is {what}, not {want}"


def _default(obj: Any):
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "to_dict"):
        return obj.to_dict()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _clean(obj: Any):
    """Replace non-finite floats by None so the output is strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def dumps(obj: Any, *, indent: int | None = 2) -> str:
    """Strict JSON text (numpy values converted, NaN/Inf as null)."""
    return json.dumps(_clean(json.loads(json.dumps(obj, default=_default))), indent=indent,
                      allow_nan=False)


def sha256_file(path: str | Path) -> str:
    """SHA-256 hex digest of a file's bytes."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
