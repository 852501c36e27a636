"""One exception family for qcar-id.

Every error a user can cause is a :class:`QcarIdError`; each subclass also
derives from the matching built-in so library callers can catch either.  The
CLI maps ``exit_code`` to the process exit status (docs/formats.md, "Exit codes").
"""

from __future__ import annotations

from collections.abc import Mapping

__all__ = [
    "EXIT_CODES",
    "InputError",
    "OutputError",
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
    2: "usage error (bad option or argument, output exists without --force, an output that "
       "cannot be written)",
    3: "bad input file or parameter file (unreadable, malformed, missing channel)",
    4: "a solver did not converge (results are still written, marked failed)",
    5: "a batch finished but some of its items failed",
}


class QcarIdError(Exception):
    """Base class of every error qcar-id raises on purpose.

    The library names parameters (``skip_s``), never command-line flags: an
    error made with :meth:`naming` keeps its message as a template with a
    ``{name}`` placeholder per parameter, and a front end that spells them
    otherwise (the CLI's ``--skip``) asks for :meth:`respelled`.
    """

    exit_code = 1
    #: The message with ``{name}`` placeholders (errors made by :meth:`naming`).
    template: str | None = None
    #: The parameters the template names.
    names: tuple[str, ...] = ()
    #: The library's own words for placeholders that are not spelled as their names.
    words: Mapping[str, str] = {}

    @classmethod
    def naming(cls, template: str, *names: str, **words: str) -> QcarIdError:
        """An error whose message names parameters at ``{name}`` placeholders in ``template``.

        Parameters
        ----------
        template : str
            The message, each named parameter written ``{name}`` (plain text
            otherwise: no other braces are read).
        *names : str
            Parameters the message spells as their names.
        **words : str
            Placeholders the message spells otherwise in the library
            (``tune="tuning"``), by placeholder.

        Returns
        -------
        QcarIdError
            Of this class, its message ``template`` with the placeholders filled.
        """
        exc = cls(_spell(template, (*names, *words), words))
        exc.template, exc.names, exc.words = template, (*names, *words), dict(words)
        return exc

    def respelled(self, spelling: Mapping[str, str]) -> QcarIdError:
        """This error with its parameters spelled as ``spelling`` says (e.g. as flags).

        Returns ``self`` when the error names none of ``spelling``'s keys.
        """
        if self.template is None or not any(n in spelling for n in self.names):
            return self
        exc = type(self)(_spell(self.template, self.names, {**self.words, **spelling}))
        exc.template, exc.names, exc.words = self.template, self.names, self.words
        return exc


def _spell(template: str, names: tuple[str, ...], spelling: Mapping[str, str]) -> str:
    for n in names:
        template = template.replace("{" + n + "}", spelling.get(n, n))
    return template


class UsageError(QcarIdError, ValueError):
    """An option or argument value that cannot be used (exit 2)."""

    exit_code = 2


class OutputExistsError(QcarIdError, FileExistsError):
    """An output file exists and ``force`` was not given (exit 2)."""

    exit_code = 2


class OutputError(QcarIdError, OSError):
    """An output that cannot be written: a read-only folder, a name too long, a full disk
    (exit 2).  The message names the output file."""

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
