"""The ``qcar-id`` command line (Typer).

Each command parses its options, calls one library function and prints.
Heavy imports (numpy, scipy, casadi, h5py, matplotlib) happen inside the
commands, so ``qcar-id --help`` stays fast.  Command modules live in
:mod:`qcar_id.commands`, one file per command group.

Exit codes: 0 success, 1 internal error, 2 usage, 3 bad input or parameter
file, 4 solver did not converge, 5 batch with failed items.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import MutableMapping

import typer
import typer.core

from . import __version__
from .errors import QcarIdError

# one BLAS thread unless the caller sets one of these (read when numpy is first imported,
# which importing this module does not do): the matrices here have a few rows per sample, the
# heavy work is CasADi's compiled code on one thread, and OpenBLAS's threads, started by the
# first large product, spun 0.2-0.4 s of CPU in a 60 s frequency-domain fit on 2 cores
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")


def _click_errors() -> tuple[type[BaseException], ...]:
    # typer >= 0.29 vendors click (its ClickException is a TyperException: importing click
    # as well cost 0.05 s of every process); older typer raises click's own exceptions
    found = [getattr(typer, "TyperException", None)]
    if not hasattr(typer, "_click"):
        try:
            import click

            found.append(click.ClickException)
        except ImportError:
            pass
    return tuple(e for e in found if e is not None)


_CLICK_ERRORS = _click_errors()

EPILOG = (
    "Exit codes: 0 success; 1 internal error; 2 usage error; 3 bad input file or "
    "parameter file; 4 solver did not converge; 5 batch finished with failed items."
)


def _debug_first(args: list[str]) -> list[str]:
    """``--debug`` is a root option; accept it anywhere before ``--`` (every internal error
    says "rerun with --debug", and users put it at the end of the line they already have)."""
    if "--debug" not in args:
        return args
    end = args.index("--") if "--" in args else len(args)
    head = [a for a in args[:end] if a != "--debug"]
    if len(head) == end:  # only after "--": an argument, not the option
        return args
    return ["--debug", *head, *args[end:]]


class _Group(typer.core.TyperGroup):
    """Root group: a user's mistake becomes one line on stderr and an exit code.

    Its commands (:data:`COMMANDS`) are built when looked up (:class:`_LazyCommands`).
    """

    def __init__(self, *args, commands=None, **kwargs):
        super().__init__(*args, commands=_LazyCommands(commands or {}), **kwargs)

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        from .commands import _coerce, _help

        # click-style metavars and preset lists in every --help: the root's own options here,
        # each command's when it is built
        _help.tidy_command("", self)
        _coerce.install(self, subcommands=False)
        args = _debug_first(sys.argv[1:] if args is None else list(args))
        args = _help.rewrite_renamed(self, args)  # old spellings, with a deprecation warning
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            with _clean_warnings("--debug" in args[:1]), _interrupts():
                rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except _CLICK_ERRORS as exc:
            code = getattr(exc, "exit_code", 2)
            if type(exc).__name__ != "NoArgsIsHelpError":  # the help is printed already
                # a parse error is a user's mistake too: one line, where to look for help
                ctx = getattr(exc, "ctx", None)
                where = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
                msg = exc.format_message() if hasattr(exc, "format_message") else str(exc)
                typer.echo(f"qcar-id: error: {' '.join(msg.split())}{where}", err=True)
            sys.exit(code)
        except typer.Abort:
            typer.echo("qcar-id: aborted", err=True)
            sys.exit(1)
        # without standalone mode an Exit comes back as its code; commands return None
        sys.exit(rv if isinstance(rv, int) else 0)

    def parse_args(self, ctx, args):
        # keep the command line as given, for the provenance attribute of outputs
        ctx.meta["qcar_id.argv"] = list(args)
        return super().parse_args(ctx, args)

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except QcarIdError as exc:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            # one line, whatever the message holds (h5py errors can span lines)
            typer.echo(f"qcar-id: error: {' '.join(str(exc).split())}", err=True)
            ctx.exit(exc.exit_code)
        except KeyboardInterrupt:
            from ._io import INTERRUPTED

            typer.echo("qcar-id: interrupted", err=True)
            code, INTERRUPTED[0] = 128 + (INTERRUPTED[0] or 2), 0  # 130 Ctrl-C, 143 SIGTERM
            ctx.exit(code)
        except (typer.Exit, typer.Abort, SystemExit, *_CLICK_ERRORS):
            raise
        except OSError as exc:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            if exc.filename is None:
                _internal(ctx, exc)
            # a file the library did not check (outputs are checked in qcar_id._io): the
            # file and the system's reason, as a bad input's (exit 3)
            typer.echo(f"qcar-id: error: {exc.filename}: {exc.strerror or exc}", err=True)
            ctx.exit(3)
        except Exception as exc:  # noqa: BLE001 - last line of defence
            if ctx.obj and ctx.obj.get("debug"):
                raise
            from ._io import INTERRUPTED

            if INTERRUPTED[0]:
                # the noted signal surfaced as another exception (a KeyboardInterrupt inside a
                # C extension's import becomes "ImportError: initialization failed", seen in
                # CI): it is the interrupt; the half-initialised module can abort Python's
                # finalisation (SIGABRT), so leave without it, the streams flushed
                typer.echo("qcar-id: interrupted", err=True)
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(128 + INTERRUPTED[0])
            _internal(ctx, exc)


class _interrupts:
    """SIGINT (Ctrl-C) and SIGTERM noted (:data:`qcar_id._io.INTERRUPTED`) and raised as
    :class:`KeyboardInterrupt`: where that lands in a weakref callback or a ``__del__``,
    Python prints "Exception ignored" and goes on, and the note makes the next safe point
    (:func:`qcar_id._io.check_interrupt`: a progress step, a chunk, an output's rename)
    raise it again; a command that returns with an interrupt noted ends interrupted too.
    A SIGINT that is ignored (a job started in the background) stays ignored.  The handler
    is the package's one (:func:`qcar_id._io.on_interrupt`): inside a fit's IPOPT solve it
    only notes the signal, which the solver's iteration callback reads to stop the solve
    (:func:`qcar_id._io.deferred_interrupts`)."""

    def __enter__(self):
        import signal
        import threading

        from ._io import INTERRUPTED, on_interrupt

        INTERRUPTED[0] = 0
        self.saved = {}
        if threading.current_thread() is not threading.main_thread():
            return self
        # an interrupt raised inside a weakref callback or a __del__ is "unraisable": Python
        # would print it with a traceback and go on; the note above re-raises it at the next
        # safe point, so it is not printed (every other unraisable goes to the usual hook)
        self.hook = sys.unraisablehook

        def hook(u, _default=self.hook):
            if not (isinstance(u.exc_value, KeyboardInterrupt) and INTERRUPTED[0]):
                _default(u)

        sys.unraisablehook = hook
        for sig in (signal.SIGINT, signal.SIGTERM):
            old = signal.getsignal(sig)
            if old is signal.SIG_IGN or (sig == signal.SIGTERM and old is not signal.SIG_DFL):
                continue
            self.saved[sig] = old
            signal.signal(sig, on_interrupt)
        return self

    def __exit__(self, exc_type, exc, tb):
        import signal

        from ._io import INTERRUPTED

        for sig, old in self.saved.items():
            signal.signal(sig, old)
        pending, INTERRUPTED[0] = INTERRUPTED[0], 0
        if getattr(self, "hook", None) is not None:
            if pending or (exc_type is not None and issubclass(exc_type, KeyboardInterrupt)):
                # the process ends interrupted: an object an interrupt left half-built (a
                # library's __init__ cut short) may fail in its __del__ at exit; that is the
                # interrupt's echo, not news, and stays off the user's screen
                sys.unraisablehook = lambda u: None
            else:
                sys.unraisablehook = self.hook
        if exc_type is None and pending:
            # the command ran on past a swallowed interrupt: it ends as interrupted
            typer.echo("qcar-id: interrupted", err=True)
            sys.exit(128 + pending)
        return False


class _clean_warnings:
    """Python warnings (numpy's "overflow encountered in ...", scipy's) as one ``note:``
    line each on stderr, once per message, without the file and line of the library that
    raised them: a user reads the note, not numpy's internals.  Raw with ``--debug``."""

    def __init__(self, debug: bool) -> None:
        import warnings

        self.debug = debug
        self._ctx = warnings.catch_warnings()
        self.seen: set[str] = set()

    def __enter__(self):
        import warnings

        self._ctx.__enter__()
        if not self.debug:  # the filters stay Python's (deprecations of libraries hidden)
            warnings.showwarning = self.show
        return self

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)

    def show(self, message, category, filename, lineno, file=None, line=None):
        text = " ".join(str(message).split())
        if text in self.seen:
            return
        self.seen.add(text)
        typer.echo(f"note: numerical warning ({category.__name__}: {text}); a result may hold "
                   "inf or nan", err=True)


def _internal(ctx, exc: BaseException) -> None:
    typer.echo(
        f"qcar-id: internal error: {type(exc).__name__}: {' '.join(str(exc).split())} "
        "(rerun with --debug "
        "for the traceback and please report it)",
        err=True,
    )
    ctx.exit(1)


app = typer.Typer(
    name="qcar-id",
    cls=_Group,
    help="Quarter-car identification, disturbance estimation and frequency responses "
    "from test-rig records.",
    epilog=EPILOG,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    # -h as the ecosystem's tools take it; inherited by every subcommand and group
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"qcar-id {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    ctx: typer.Context,
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks for errors."),
) -> None:
    ctx.obj = {"debug": debug}


#: The commands in the order ``qcar-id --help`` lists them (typer's: commands, then groups):
#: name -> (module in qcar_id.commands, attribute, whether it is a Typer group).  A command's
#: module is imported and its click command built only when that command is looked up (a run
#: of ``qcar-id fit`` builds ``fit`` alone; ``qcar-id --help`` builds them all for their help).
COMMANDS: dict[str, tuple[str, str, bool]] = {
    "info": ("info", "info", False),
    "import": ("import_", "import_", False),
    "report": ("report", "report", False),
    "evaluate": ("evaluate", "evaluate", False),
    "fit": ("fit", "fit", False),
    "validate": ("validate", "validate", False),
    "export": ("export", "export", False),
    "live": ("live", "live", False),
    "replay": ("live", "replay", False),
    "simulate": ("simulate", "app", True),
    "frf": ("frf", "app", True),
    "batch": ("batch", "app", True),
    "study": ("study", "app", True),
}


def _typer_app(name: str):
    """The Typer object behind command ``name`` (a group's app, or a command's function)."""
    mod, attr, is_group = COMMANDS[name]
    obj = getattr(importlib.import_module(f".commands.{mod}", __package__), attr)
    if is_group:
        if name in ("study", "batch"):
            # `study montecarlo` runs on the batch engine (qcar_id/commands/montecarlo.py); the
            # same command is also `batch montecarlo`
            from .commands.montecarlo import montecarlo

            if not any(c.callback is montecarlo for c in obj.registered_commands):
                obj.command("montecarlo", epilog=EPILOG)(montecarlo)
        # every subcommand's --help ends with the exit codes, as the top-level commands' do
        for info in obj.registered_commands:
            if info.epilog is None:
                info.epilog = EPILOG
    return obj


def build_command(name: str):
    """The click command of ``qcar-id NAME``, built as typer builds it inside the root group
    (a Typer holding only that command or group), with the help tidied (qcar_id.commands._help)."""
    from .commands import _coerce, _help

    obj = _typer_app(name)
    one = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    if COMMANDS[name][2]:
        one.add_typer(obj, name=name)
        cmd = typer.main.get_command(one).commands[name]
    else:
        one.command(name, epilog=EPILOG)(obj)
        cmd = typer.main.get_command(one)
    if COMMANDS[name][2]:
        _help.tidy(cmd, name)
    else:
        _help.tidy_command(name, cmd)
    _coerce.install(cmd)
    return cmd


class _LazyCommands(MutableMapping):
    """The root group's commands: every name known, each built on first lookup."""

    def __init__(self, built):
        self._built = dict(built)

    def __getitem__(self, name):
        cmd = self._built.get(name)
        if cmd is None:
            if name not in COMMANDS:
                raise KeyError(name)
            cmd = self._built[name] = build_command(name)
        return cmd

    def __setitem__(self, name, cmd):
        self._built[name] = cmd

    def __delitem__(self, name):
        del self._built[name]

    def __contains__(self, name):
        return name in COMMANDS or name in self._built

    def __iter__(self):
        yield from COMMANDS
        yield from (n for n in self._built if n not in COMMANDS)

    def __len__(self):
        return sum(1 for _ in self)


def main() -> None:
    """Console-script entry point."""
    app(prog_name="qcar-id")


if __name__ == "__main__":  # pragma: no cover
    main()
    sys.exit(0)
