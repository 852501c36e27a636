"""One exception family for qcar-id.

Every error a user can cause is a :class:`QcarIdError`; each subclass also
derives from the matching built-in so library callers can catch either.  The
CLI maps ``exit_code`` to the process exit status (see README, "Exit codes").
"""

from __future__ import annotations

__all__ = [
    "EXIT_CODES",
    "InputError",
    "OutputExistsError",
    "ParameterError",
    "QcarIdError",
    "RecordError",
    "SolverError",
    "UsageError",
]

#: Documented process exit codes of the ``qcar-id`` command.
EXIT_CODES = {
    0: "success",
    1: "internal error (a bug: please report it with --debug output)",
    2: "usage error (bad option or argument, output exists without --force)",
    3: "bad input file or parameter file (unreadable, malformed, missing channel)",
    4: "a solver did not converge (results are still written, marked failed)",
    5: "a batch finished but some of its items failed",
}


class QcarIdError(Exception):
    """Base class of every error qcar-id raises on purpose."""

    exit_code = 1


class UsageError(QcarIdError, ValueError):
    """An option or argument value that cannot be used (exit 2)."""

    exit_code = 2


class OutputExistsError(QcarIdError, FileExistsError):
    """An output file exists and ``force`` was not given (exit 2)."""

    exit_code = 2


class InputError(QcarIdError, ValueError):
    """A bad input file or parameter file (exit 3)."""

    exit_code = 3


class RecordError(InputError):
    """A record file that breaks the ``qcar-id.record/1`` schema (exit 3)."""


class ParameterError(InputError):
    """An invalid parameter value, preset name or parameter file (exit 3)."""


class SolverError(QcarIdError, RuntimeError):
    """A numerical solver that did not converge (exit 4)."""

    exit_code = 4
