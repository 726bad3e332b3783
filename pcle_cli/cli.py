"""The ``pcle`` command line: a thin typer app over library functions.

Commands live one per module in :mod:`pcle_cli.commands`; this module only wires
them up and turns every :class:`~pcle_cli.errors.PcleInputError` and every usage
error into exit code 2 with one line on stderr (no traceback). Ctrl-C and SIGTERM end long work
with one line saying what was kept (exit 130 and 143; :func:`pcle_cli.commands._common.long_work`).
Help texts are escaped for rich once, here, so that units such as ``[um]`` survive.
"""

from __future__ import annotations

import importlib
import signal
import sys
import threading
from collections.abc import Sequence
from typing import Annotated, Any

import typer
from typer.core import TyperGroup

from pcle_cli import __version__
from pcle_cli.errors import Interrupted, PcleError, Terminated

#: (command name, module under pcle_cli.commands, attribute). Add one line per command.
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("frameworks", "frameworks_cmd", "frameworks"),
    ("run", "run", "run"),
    ("report", "report", "report"),
    ("compare", "compare", "compare"),
    ("register", "register", "register"),
    ("score", "score", "score"),
    ("mosaic", "mosaic", "mosaic"),
    ("bench", "bench", "bench"),
    ("sweep", "sweep", "sweep"),
    ("stress", "stress", "stress"),
    ("study", "study", "study"),
    ("sensitivity", "sensitivity", "sensitivity"),
    ("experiment", "experiment", "experiment"),
    ("sim-node", "sim_node", "sim_node"),
)
#: Sub-apps (command groups): (name, module, attribute).
GROUPS: tuple[tuple[str, str, str], ...] = (
    ("profile", "profile_cmd", "app"),
)


class PcleGroup(TyperGroup):
    """A typer group whose errors are one line on stderr and exit code 2."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True, **extra: Any) -> Any:
        _escape_help(self)
        previous = _install_sigterm()
        try:
            rv = super().main(args=args, prog_name=prog_name or "pcle", complete_var=complete_var,
                              standalone_mode=False, **extra)
        except Interrupted as exc:
            return _fail(str(exc), exc.exit_code, standalone_mode, prefix="")
        except PcleError as exc:  # bad input (exit 2) or a run that failed as a whole (its own code)
            return _fail(str(exc), getattr(exc, "exit_code", 1), standalone_mode)
        except Terminated:
            return _fail("terminated (SIGTERM); nothing written", 143, standalone_mode, prefix="")
        except (typer.Abort, KeyboardInterrupt):
            return _fail("interrupted; nothing written", 130, standalone_mode, prefix="")
        except Exception as exc:
            # Usage errors of the (vendored or external) click layer: duck-typed, so that
            # pcle works whichever click typer brings.
            if not (hasattr(exc, "format_message") and hasattr(exc, "exit_code")):
                raise
            return _fail(f"{exc.format_message().rstrip('.')}; see 'pcle {_cmd_name(exc)}--help'", 2, standalone_mode)
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
        if standalone_mode:
            sys.exit(rv if isinstance(rv, int) else 0)
        return rv


def _raise_terminated(signum: int, frame: Any) -> None:
    raise Terminated()


def _install_sigterm() -> Any:
    """SIGTERM raises :class:`Terminated` in the main thread (so clean-up runs as for Ctrl-C); the old handler."""
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _raise_terminated)


def _escape_help(group: Any) -> None:
    """Escape rich markup in every help text of ``group``'s commands, once (units like ``[um]`` survive)."""
    from rich.markup import escape

    if getattr(group, "_pcle_help_escaped", False):
        return
    group._pcle_help_escaped = True
    stack = [group]
    while stack:
        cmd = stack.pop()
        for attr in ("help", "short_help", "epilog"):
            text = getattr(cmd, attr, None)
            if isinstance(text, str):
                setattr(cmd, attr, escape(text))
        for param in getattr(cmd, "params", ()):
            if isinstance(getattr(param, "help", None), str):
                param.help = escape(param.help)
        stack.extend(getattr(cmd, "commands", {}).values())


def _cmd_name(exc: Exception) -> str:
    ctx = getattr(exc, "ctx", None)
    if ctx is None or ctx.parent is None:
        return ""
    return " ".join(ctx.command_path.split()[1:]) + " "


def _fail(message: str, code: int, standalone_mode: bool, prefix: str = "error: ") -> int:
    line = " ".join(message.split())
    print(f"{prefix}{line}", file=sys.stderr)
    if standalone_mode:
        sys.exit(code)
    return code


app = typer.Typer(
    name="pcle",
    cls=PcleGroup,
    help="Robot-assisted pCLE scanning of the retina: hybrid control, auto-focus and simulation.",
    context_settings={"help_option_names": ["-h", "--help"]},
    rich_markup_mode="rich",
    pretty_exceptions_enable=False,
    no_args_is_help=True,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"pcle {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Robot-assisted pCLE scanning of the retina: hybrid control, auto-focus and simulation."""


def _register() -> None:
    for name, module, attr in COMMANDS:
        mod = importlib.import_module(f"pcle_cli.commands.{module}")
        app.command(name)(getattr(mod, attr))
    for name, module, attr in GROUPS:
        mod = importlib.import_module(f"pcle_cli.commands.{module}")
        app.add_typer(getattr(mod, attr), name=name)


_register()


def main() -> None:
    """Console-script entry point."""
    app()
