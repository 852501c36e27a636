"""Help text that reads as the ecosystem's: metavars, presets, choices, old spellings.

Typer shows Python type names (``<bool>``, ``<list[Path]>``, ``{data}...``);
:func:`tidy` walks the finished command tree once and gives every parameter
a click-style metavar (``FILE``, ``DIR``, ``LO:HI``, ``[time|frequency]``,
nothing for a flag), adds the preset names to every option that takes a
preset, and turns the renamed options' old spellings into the new ones with
a deprecation warning (:func:`rewrite_renamed`).  The vocabulary is one table
here, so one thing has one spelling in every command.
"""

from __future__ import annotations

from ._common import RENAMED, deprecated

#: Metavar of an option by its long name, in every command.
METAVARS: dict[str, str] = {
    "--params": "PRESET|FILE", "--initial": "PRESET|FILE",
    "--domain": "[time|frequency]", "--hold": "[hermite|tustin]",
    "--method": "[hermite|tustin|zoh|foh]", "--integrator": "[ideal|single|complex]",
    "--highpass": "[none|single|complex]", "--estimator": "NAME",
    "--road": "[bandpass|second-order|iso8608|random-walk|fit]",
    "--fd": "[lowpass|markov|random-walk|none]", "--plant": "[exact|tustin]",
    "--phase-ref": "[w|F_t]", "--iso-class": "[A-H]", "--class": "[A-H]",
    "--channels": "CHANNEL,...", "--noise-channels": "CHANNEL,...",
    "--band": "LO:HI", "--w-band": "LO:HI", "--road-band": "LO:HI", "--thresholds": "LO:HI",
    "--freqs": "START:STOP:STEP|LIST",
    "--bound": "NAME=SPEC", "--fix": "NAME", "--map": "CHANNEL=NAME", "--unit": "CHANNEL=UNIT",
    "--scale": "CHANNEL=FACTOR", "--derive": "CHANNEL=FROM", "--lowpass": "CHANNEL=HZ",
    "--group": "GROUP", "--scheduler": "ADDRESS", "--plot-dir": "DIR",
    "--noise": "FRACTION", "--noise-std-a-s": "STD", "--noise-std-a-u": "STD",
}
#: What leaving out an option without a value means, by its long name (``(command, name)``
#: for one command): shown as ``[default: ...]`` where the help does not say it already, so
#: every option's default shows in ``--help``.
DEFAULT_MEANS: dict[str | tuple[str, str], str] = {
    "--group": "the file's only record", "--csv": "not written", "--plot": "not drawn",
    "--out": "not written", "--plot-dir": "no figures", "--bound": "the preset bounds",
    "--fix": "none fixed", "--scheduler": "a local cluster of --workers processes",
    "--ft-ac-hz": "DC-coupled", "--adc-bits": "no quantisation",
    "--road-from": "the evaluated record", "--record": "a random record",
    "--model": "the linear car", "--config": "no channel map file",
    "--map": "columns named like channels", "--unit": "SI units in the file",
    "--scale": "1", "--derive": "none", "--lowpass": "none", "--fs": "the time column",
    "--resample": "the file's own times", "--start": "the first sample",
    "--stop": "the last sample",
    "--compare-models": "one structure, --model", "--validate": "none (needed by --compare-models)",
}
#: Output folders (every other path option is a file).
_DIRS = {("batch", "--out"), ("report", "--out"), ("montecarlo", "--out")}
# value names, not Click's type names (INTEGER, FLOAT, TEXT): the help reads as the docs
_BY_TYPE = {"int": "N", "float": "NUMBER", "str": "VALUE", "Path": "FILE", "bool": "BOOLEAN"}


def _type_name(param) -> str:
    """The element type's Python name (``Path`` for ``list[Path]``)."""
    name = param.bare_type()
    return name[5:-1] if name.startswith("list[") else name


def _presets() -> str:
    from ..params import PRESETS

    return ", ".join(sorted(PRESETS))


def _metavar(cmd_name: str, param) -> str:
    long = next((o for o in param.opts if o.startswith("--")), None)
    if long in METAVARS:
        return METAVARS[long]
    if (cmd_name, long) in _DIRS:
        return "DIR"
    tname = _type_name(param)
    if tname == "Path" and long is not None and long.endswith("-dir"):
        return "DIR"
    return _BY_TYPE.get(tname, tname.upper())


def _tidy_command(path: str, cmd, argument_cls) -> None:
    import typer.core

    words = path.split()
    key = "montecarlo" if words[-1:] == ["montecarlo"] else (words[0] if words else "")
    ctx = typer.Context(cmd, help_option_names=["-h", "--help"])
    helpopt = cmd.get_help_option(ctx)  # made once and cached by click
    if helpopt is not None:
        helpopt.metavar = ""
    for p in cmd.params:
        if isinstance(p, typer.core.TyperArgument):
            if p.metavar is None:
                name = "FILE" if _type_name(p) == "Path" else p.name.upper()
                p.metavar = name + ("..." if p.nargs != 1 else "")
            p.__class__ = argument_cls
            continue
        if getattr(p, "is_flag", False):
            p.metavar = ""  # a flag takes no value: no type column
        elif p.metavar is None:
            p.metavar = _metavar(key, p)
            if getattr(p, "multiple", False):
                p.metavar += " (repeatable)"
        if p.metavar == "PRESET|FILE" and p.help and "Presets:" not in p.help:
            p.help = f"{p.help.rstrip()} Presets: {_presets()}."
        _say_default(path, p)


_OPTION_CLS = None


def _option_cls():
    global _OPTION_CLS
    if _OPTION_CLS is None:
        import typer.core

        class DescribedDefault(typer.core.TyperOption):
            """An option whose default (None) is said in words: ``[default: not written]``
            as typer shows a value, not click's ``[default: (not written)]``."""

            def _get_default_string(self, *, ctx, show_default_is_str, default_value) -> str:
                if show_default_is_str:
                    return str(self.show_default)
                return super()._get_default_string(ctx=ctx, show_default_is_str=False,
                                                   default_value=default_value)

        _OPTION_CLS = DescribedDefault
    return _OPTION_CLS


def _say_default(path: str, p) -> None:
    """``[default: ...]`` for an option whose default (None) the help does not explain."""
    import typer.core

    if getattr(p, "is_flag", False) or p.required or p.default is not None:
        return
    if "default" in (p.help or "").lower():
        return
    long = next((o for o in p.opts if o.startswith("--")), None)
    means = DEFAULT_MEANS.get((path, long), DEFAULT_MEANS.get(long))
    if means is not None and type(p) is typer.core.TyperOption:
        # shown as typer shows a value, [default: not written]: one default style in --help
        p.show_default = means
        p.__class__ = _option_cls()


_ARGUMENT_CLS = None


def _argument_cls():
    global _ARGUMENT_CLS
    if _ARGUMENT_CLS is None:
        import typer.core

        class ClickArgument(typer.core.TyperArgument):
            """An argument shown as click shows it: ``FILE...`` in the usage, no type column."""

            def _usage_display_name(self) -> str:
                name = self.metavar or self.name.upper()
                return name if self.required else f"[{name}]"

            def display_type_rich(self, ctx):
                return None

        _ARGUMENT_CLS = ClickArgument
    return _ARGUMENT_CLS


def tidy_command(path: str, cmd) -> None:
    """:func:`tidy` for one command (or a group's own options), not its subcommands."""
    _tidy_command(path, cmd, _argument_cls())


def tidy(group, path: str = "") -> None:
    """Give every command of ``group`` (recursively) click-style metavars and preset lists.

    Idempotent; called by the root group before it parses anything.
    """
    _tidy_command(path, group, _argument_cls())  # the group's own options and -h
    for name, cmd in getattr(group, "commands", {}).items():
        sub = f"{path} {name}".strip()
        if getattr(cmd, "commands", None):
            tidy(cmd, sub)
        else:
            _tidy_command(sub, cmd, _argument_cls())


def rewrite_renamed(group, args: list[str]) -> list[str]:
    """``args`` with the old spellings of renamed options (:data:`RENAMED`) made new.

    The command path is read from the leading words that name (sub)commands;
    each old spelling used prints one deprecation warning on stderr.
    """
    words, cmd, i = [], group, 0
    while i < len(args) and getattr(cmd, "commands", None):
        a = args[i]
        if a.startswith("-"):
            i += 1
            continue
        if a not in cmd.commands:
            break
        words.append(a)
        cmd = cmd.commands[a]
        i += 1
    path = " ".join(words)
    renames = {old: new for (c, old), new in RENAMED.items() if c == path}
    if not renames:
        return args
    end = args.index("--") if "--" in args else len(args)
    out = list(args)
    for j in range(i, end):
        old, eq, value = out[j].partition("=")
        if old in renames:
            deprecated(f"'{path} {old}'", renames[old])
            out[j] = renames[old] + eq + value
    return out
