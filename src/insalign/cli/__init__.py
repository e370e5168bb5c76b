"""Command-line interface (thin: parsing, messages, exit codes). The library does the work.

One module per command (``insalign.cli.<verb>``, listed in :data:`COMMAND_MODULES`, each with
``register(app)``); what they share is in :mod:`insalign.cli.common`. Here: the typer app, the
entry point :func:`main` and how it turns every error into one line and an exit code.

Exit codes: 0 success; 2 bad input — a usage error, a scenario or option that breaks a rule, a
file that cannot be read or written (one line on stderr, ``error: <what>: <why>``, nothing
touched); 3 the run finished but every run failed numerically (one line naming the first
failure, nothing written); 130 interrupted. ``align --debug …`` adds the traceback; any other
exception is a bug and shows its traceback (exit 1).
"""

from __future__ import annotations

import importlib
import sys
from typing import Annotated

import typer
from typer.core import TyperCommand, TyperGroup

from insalign.cli.common import INTERRUPTED_NOTHING_KEPT, BadInput, Stopped  # noqa: F401  (re-exported)
from insalign.core.errors import InsalignError


def _no_flag_type(params) -> None:
    """A flag takes no value: an empty metavar makes typer's help show no ``<bool>`` after it
    (typer 0.29 shows the value type of every option, flags and ``--help`` included)."""
    for p in params:
        if getattr(p, "is_flag", False) and p.metavar is None:
            p.metavar = ""


class _Command(TyperCommand):
    """A command whose flags show no value type in ``--help``."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _no_flag_type(self.params)

    def get_help_option(self, ctx):
        option = super().get_help_option(ctx)
        _no_flag_type([option] if option is not None else [])
        return option


class _Group(TyperGroup):
    """``align`` itself: its ``--help`` and ``--debug`` show no value type either."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _no_flag_type(self.params)

    def get_help_option(self, ctx):
        option = super().get_help_option(ctx)
        _no_flag_type([option] if option is not None else [])
        return option


class _App(typer.Typer):
    """``typer.Typer`` whose commands are :class:`_Command` (typer's ``cls`` hook, no patching)."""

    def command(self, *args, cls=None, **kwargs):
        return super().command(*args, cls=cls or _Command, **kwargs)


app = _App(cls=_Group, add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
           help="insalign: Monte Carlo alignment and calibration of a stationary strapdown INS.")


#: What an interrupted command says when it kept nothing: every writer goes through
#: ``core.files.atomic_write`` (``align run``'s partial file says so itself).


@app.callback()
def _options(debug: Annotated[bool, typer.Option("--debug", help="show the traceback of an error")] = False):
    """insalign: Monte Carlo alignment and calibration of a stationary strapdown INS."""


def _usage_error_types():
    """The exceptions of a command line that does not parse. The installed typer (0.29) raises
    its bundled copy of click's (``typer._click.exceptions.UsageError`` …, all subclasses of the
    public ``typer.TyperException``), not ``click.ClickException``; an older typer raises click's
    own, so both are caught."""
    types = [getattr(typer, "TyperException", None)]
    try:
        import click

        types.append(click.exceptions.ClickException)
    except ImportError:  # pragma: no cover
        pass
    return tuple(t for t in types if t is not None)


#: Commands that live in a module of their own (``insalign.cli.<name>``, each with ``register(app)``
#: adding its typer command); the verbs above move there one by one (one module per command).
COMMAND_MODULES: tuple[str, ...] = ("run", "check", "plot", "summary", "version", "observability",
                                    "covariance", "design", "report", "imu", "process", "export",
                                    "examples", "calibrate", "characterise", "precompile")
for _name in COMMAND_MODULES:
    importlib.import_module(f"{__name__}.{_name}").register(app)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _usage_message(e) -> str:
    """``<command>: <what is wrong> (see <command> --help)`` from a click-style exception."""
    ctx = getattr(e, "ctx", None)
    why = _one_line(e.format_message()).rstrip(".")
    if ctx is None:
        return why
    path = ctx.command_path
    return f"{path}: {why} (see {path} --help)"


def _os_message(e: OSError) -> str:
    if isinstance(e, BlockingIOError):       # HDF5's file lock: another process has the file open
        return f"{_one_line(e)}: the file is in use by another process (another align run on the same target?)"
    return f"{e.filename}: {e.strerror}" if e.filename and e.strerror else _one_line(e)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``align`` console script: every error is one line on stderr (exit 2,
    or 3 for a run without a usable run); ``--debug`` anywhere on the line adds the traceback."""
    import traceback

    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    if debug:                                # accepted anywhere: it belongs to the group, in front
        args = ["--debug", *[a for a in args if a != "--debug"]]

    def fail(msg: str, code: int = 2) -> int:
        if debug:
            traceback.print_exc()
        typer.echo(f"error: {msg}", err=True)
        return code

    from insalign.core.interrupts import INTERRUPTED, raise_if_interrupted, release_held, stop_on_signals

    if release_held():                     # a stop signal while the console script started
        typer.echo(INTERRUPTED_NOTHING_KEPT, err=True)
        return 130
    INTERRUPTED.clear()
    try:
        with stop_on_signals():            # SIGTERM unwinds like Ctrl-C: temporaries removed, locks released
            rv = app(args=args, prog_name="align", standalone_mode=False)
            if not rv:                     # an interrupt swallowed on the way still stops (never exit 0)
                raise_if_interrupted()
        if rv == 130:                      # typer turns a KeyboardInterrupt in a command into a silent 130
            raise KeyboardInterrupt
        if isinstance(rv, int):            # click returns typer.Exit's code in non-standalone mode
            return rv
    except typer.Exit as e:
        return e.exit_code
    except Stopped as e:
        typer.echo(_one_line(e), err=True)
        return 130
    except (KeyboardInterrupt, typer.Abort):
        typer.echo(INTERRUPTED_NOTHING_KEPT, err=True)
        return 130
    except InsalignError as e:              # what the user can fix: one line, the error's own exit code
        return fail(_one_line(e), e.exit_code)
    except _usage_error_types() as e:
        if type(e).__name__ == "NoArgsIsHelpError":   # bare `align`: the help, then the one line
            typer.echo(e.format_message())
            return fail("align: a command is required (listed above)")
        return fail(_usage_message(e))
    except OSError as e:                      # the file system said no (after our own checks)
        return fail(_os_message(e))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
