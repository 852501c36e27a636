"""The command line's vocabulary, once: ranges, lists, outputs, provenance, deprecations.

Every command parses ``LO:HI`` with :func:`parse_range`, comma lists with
:func:`parse_list`, checks its outputs with :func:`check_outputs` before any
work, and records the command line with :func:`command_line`.  Options that
changed spelling are listed in :data:`RENAMED` (and docs/cli/renamed.md);
:func:`deprecated` prints the one ``warning:`` line on stderr.  Only the
standard library and typer are imported here (``qcar-id --help`` stays fast).
"""

from __future__ import annotations

import math
from pathlib import Path

import typer

__all__ = ["FIGURE_FORMATS", "RENAMED", "check_outputs", "command_line", "deprecated",
           "echo_report", "note", "parse_list", "parse_range", "warn"]

#: Figure formats a ``--plot`` file may have, by extension (Matplotlib writes each).
FIGURE_FORMATS: tuple[str, ...] = (".png", ".pdf", ".svg")

#: Options that changed spelling: (command, old) -> new.  The old spelling works for one
#: release with a ``warning:`` on stderr; docs/cli/renamed.md is the table for users.
RENAMED: dict[tuple[str, str], str] = {
    ("simulate random", "--band"): "--w-band",
    ("fit", "--seed"): "--starts-seed",
    ("batch fit", "--seed"): "--starts-seed",
    ("study montecarlo", "--seeds"): "--runs",
    ("batch montecarlo", "--seeds"): "--runs",
    ("study montecarlo", "--first-seed"): "--first-run",
    ("batch montecarlo", "--first-seed"): "--first-run",
    # an absolute std, not the fraction of channel RMS that `--noise` is in simulate
    ("evaluate", "--noise-a-s"): "--noise-std-a-s",
    ("evaluate", "--noise-a-u"): "--noise-std-a-u",
    ("batch evaluate", "--noise-a-s"): "--noise-std-a-s",
    ("batch evaluate", "--noise-a-u"): "--noise-std-a-u",
    # the main output of every command is -o/--out (docs/cli/outputs.md)
    ("live", "--log"): "--out",
}


def warn(message: str) -> None:
    """Print ``warning: message`` on stderr (stdout holds results only)."""
    typer.echo(f"warning: {message}", err=True)


def note(message: str) -> None:
    """Print ``note: message`` on stderr (stdout holds results only)."""
    typer.echo(f"note: {message}", err=True)


def echo_report(text: str) -> None:
    """Print a library's report text: its results on stdout, its ``warning:`` and ``note:``
    lines on stderr (after the results), so stdout holds results only and can be kept."""
    out: list[str] = []
    err: list[str] = []
    for line in text.splitlines():
        (err if line.lstrip().startswith(("warning: ", "note: ")) else out).append(line)
    while out and not out[-1].strip():  # a blank line that led into the moved lines
        out.pop()
    if out:
        typer.echo("\n".join(out))
    for line in err:
        typer.echo(line.lstrip(), err=True)


def deprecated(old: str, new: str, *, what: str = "") -> None:
    """The one deprecation line of a renamed option or syntax, on stderr."""
    warn(f"{old} is deprecated{' ' + what if what else ''} and will be removed in the next "
         f"release; use {new}")


def parse_freqs(text: str, option: str = "--freqs") -> list[float]:
    """Dwell frequencies, Hz: ``START:STOP:STEP`` (decimal, STOP included:
    :func:`qcar_id.simulate.frequency_grid`) or a comma list.

    Raises
    ------
    UsageError
        Neither form, or a grid :func:`~qcar_id.simulate.frequency_grid` refuses (exit 2).
    """
    from ..errors import UsageError

    bad = UsageError(f"{option} must be START:STOP:STEP or a comma list in Hz, got {text!r}")
    if ":" in text:
        from ..simulate import frequency_grid

        parts = text.split(":")
        if len(parts) != 3:
            raise bad
        return frequency_grid(*parts)
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise bad from None


def parse_range(text: str | None, option: str, *, unit: str = "Hz",
                legacy_comma: bool = False) -> tuple[float, float] | None:
    """``"LO:HI"`` as two floats (``None`` passes through).

    Parameters
    ----------
    text : str or None
        The option's value, ``LO:HI`` (``-40:-20`` works: the separator is the colon).
    option : str
        The option's spelling, for messages (``"--band"``).
    unit : str
        Unit of both ends, for messages.
    legacy_comma : bool
        Also accept the old ``LO,HI`` spelling of this option, with a deprecation warning.

    Returns
    -------
    tuple of float or None

    Raises
    ------
    UsageError
        Not two finite numbers separated by one colon (exit 2).
    """
    from ..errors import UsageError

    if text is None:
        return None
    s = str(text).strip()
    sep = ":"
    if legacy_comma and ":" not in s and s.count(",") == 1:
        deprecated(f"{option} LO,HI", f"{option} LO:HI", what="(comma between the ends)")
        sep = ","
    parts = s.split(sep)
    try:
        if len(parts) != 2:
            raise ValueError
        lo, hi = float(parts[0]), float(parts[1])
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError
    except ValueError:
        raise UsageError(f"{option} must be LO:HI in {unit}, got {text!r}") from None
    return lo, hi


def parse_list(text: str | None, option: str, *, allowed: tuple[str, ...] | None = None,
               empty_ok: bool = False) -> tuple[str, ...]:
    """A comma list (``"a_s,a_u"``) as a tuple of stripped, non-empty items.

    Raises
    ------
    UsageError
        An item not in ``allowed``, or no item unless ``empty_ok`` (exit 2).
    """
    from ..errors import UsageError

    items = tuple(x.strip() for x in (text or "").split(",") if x.strip())
    bad = [x for x in items if allowed is not None and x not in allowed]
    if bad or not (items or empty_ok):
        choice = f"{', '.join(allowed[:-1])} or {allowed[-1]}" if allowed else "items"
        raise UsageError(f"{option} must list {choice} (comma-separated), got {text!r}")
    return items


def check_outputs(*outputs: tuple[str, Path | None], force: bool = False,
                  figures: tuple[str, ...] = ("--plot",)) -> None:
    """Check every output before any work: one name each, writable, a figure format.

    Parameters
    ----------
    *outputs : (option, path) pairs
        The output options and their paths (``None``: not asked for).
    force : bool
        Whether existing files may be replaced.
    figures : tuple of str
        Options whose file is a figure: its extension must be one of
        :data:`FIGURE_FORMATS` (the format is taken from it).

    Raises
    ------
    UsageError
        Two outputs with one name, an unknown figure extension, a folder or a
        missing folder (exit 2).
    OutputExistsError
        An output exists and ``force`` is false (exit 2).
    """
    from .._io import check_output
    from ..errors import UsageError

    given = [(opt, Path(p)) for opt, p in outputs if p is not None]
    seen: dict[Path, str] = {}
    for opt, path in given:
        key = path.resolve()
        if key in seen:
            raise UsageError(f"{seen[key]} and {opt} name the same file {path}; give two file names")
        seen[key] = opt
    for opt, path in given:
        # check_output first when the path is a folder or cannot be looked at (a name too
        # long): "is a folder" says more than "not a figure format"
        try:
            first = path.is_dir()
        except OSError:
            first = True
        if first:
            check_output(path, force=force, option=opt)
        if opt in figures and path.suffix.lower() not in FIGURE_FORMATS:
            raise UsageError(f"{opt} {path}: a figure is written as "
                             f"{', '.join(f.lstrip('.').upper() for f in FIGURE_FORMATS)}; "
                             f"name the file with one of {', '.join(FIGURE_FORMATS)}")
        check_output(path, force=force, option=opt)


def command_line(ctx: typer.Context | None = None) -> str:
    """The command line as given (kept by the root group), for an output's provenance."""
    import shlex
    import sys

    argv = None
    while ctx is not None and argv is None:
        argv = ctx.meta.get("qcar_id.argv")
        ctx = ctx.parent
    if argv is None:  # not run through the root group
        argv = sys.argv[1:]
    return " ".join(shlex.quote(a) for a in ["qcar-id", *argv])
