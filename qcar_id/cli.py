"""The ``qcar-id`` command line (Typer).

Each command parses its options, calls one library function and prints.
Heavy imports (numpy, scipy, casadi, h5py, matplotlib) happen inside the
commands, so ``qcar-id --help`` stays fast.  Command modules live in
:mod:`qcar_id.commands`, one file per command group.

Exit codes: 0 success, 1 internal error, 2 usage, 3 bad input or parameter
file, 4 solver did not converge, 5 batch with failed items.
"""

from __future__ import annotations

import sys

import typer
import typer.core

from . import __version__
from .commands import batch as _batch
from .commands import evaluate as _evaluate
from .commands import fit as _fit
from .commands import frf as _frf
from .commands import import_ as _import
from .commands import info as _info
from .commands import montecarlo as _montecarlo
from .commands import report as _report
from .commands import simulate as _simulate
from .commands import study as _study
from .commands import validate as _validate
from .errors import QcarIdError


def _click_errors() -> tuple[type[BaseException], ...]:
    # typer >= 0.29 vendors click; older typer re-exports click's exceptions
    found = [getattr(typer, "TyperException", None)]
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
    """Root group: a user's mistake becomes one line on stderr and an exit code."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        from .commands import _help

        _help.tidy(self)  # click-style metavars and preset lists in every --help
        args = _debug_first(sys.argv[1:] if args is None else list(args))
        args = _help.rewrite_renamed(self, args)  # old spellings, with a deprecation warning
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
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
            typer.echo("qcar-id: interrupted", err=True)
            ctx.exit(130)
        except (typer.Exit, typer.Abort, SystemExit, *_CLICK_ERRORS):
            raise
        except Exception as exc:  # noqa: BLE001 - last line of defence
            if ctx.obj and ctx.obj.get("debug"):
                raise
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


# every subcommand's --help ends with the exit codes, as the top-level commands' do
for _sub in (_simulate.app, _frf.app, _batch.app, _study.app):
    for _info_cmd in _sub.registered_commands:
        if _info_cmd.epilog is None:
            _info_cmd.epilog = EPILOG

app.add_typer(_simulate.app, name="simulate")
app.add_typer(_frf.app, name="frf")
app.add_typer(_batch.app, name="batch")
app.command("info", epilog=EPILOG)(_info.info)
app.command("import", epilog=EPILOG)(_import.import_)
app.command("report", epilog=EPILOG)(_report.report)
app.command("evaluate", epilog=EPILOG)(_evaluate.evaluate)
app.add_typer(_study.app, name="study")
app.command("fit", epilog=EPILOG)(_fit.fit)
app.command("validate", epilog=EPILOG)(_validate.validate)
# `study montecarlo` runs on the batch engine (qcar_id/commands/montecarlo.py); the same
# command is also `batch montecarlo`
_study.app.command("montecarlo", epilog=EPILOG)(_montecarlo.montecarlo)
_batch.app.command("montecarlo", epilog=EPILOG)(_montecarlo.montecarlo)


def main() -> None:
    """Console-script entry point."""
    app(prog_name="qcar-id")


if __name__ == "__main__":  # pragma: no cover
    main()
    sys.exit(0)
