"""The ``rigctl`` command line.

Commands
--------
:data:`COMMANDS` is the command table: one line per command, its name, the
module under ``rigctl.cli`` that implements it and its one-line help. The
table is all that ``rigctl --help`` needs, so listing the commands imports
none of their modules (nor numpy or scipy); a command's module is imported
only when that command runs or its own help is asked for
(``rigctl CMD --help``). To add a command, write a module with a function
``register(subparsers)`` that adds the command's parser (``add_parser(NAME,
help=...)`` with the table's help text and ``set_defaults(func=...)``), and add
its line to the table. One module may implement several commands (``files``:
``convert`` and ``info``).

A module that fails to import breaks only its own commands: the others run,
and running a broken one prints which module failed and why, and exits 1
(the installation is at fault, not the command line).

Every command prints a readable summary or, with ``--json``, one JSON object
on stdout, and returns an exit code: 0 success, 1 a run that failed its
criteria or tripped (or a command that cannot run), 2 bad input or
configuration.

Logging
-------
Library modules log through ``logging.getLogger(__name__)`` (loggers under
``rigctl.`` and ``drivers.``) and never print; :func:`main` sends these
loggers to stderr at ``--log-level`` (default ``warning``) and, with
``--log-file FILE``, to FILE at that level or ``info``, whichever is more
detailed. Both options go before or after the command.

Shell completion uses argcomplete when it is installed (``pip install
rigctl[completion]``; then ``eval "$(register-python-argcomplete rigctl)"``).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Iterator, Sequence
from typing import NamedTuple

from rigctl import __version__
from rigctl.errors import InputError, RigctlError

__all__ = [
    "COMMANDS",
    "EXIT_BAD_INPUT",
    "EXIT_FAILED",
    "EXIT_OK",
    "Command",
    "CommandUnavailable",
    "build_parser",
    "main",
]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2

LOG_LEVELS = ("debug", "info", "warning", "error")


class Command(NamedTuple):
    """One line of the command table."""

    name: str
    module: str  # under rigctl.cli
    help: str


#: The commands, in the order ``rigctl --help`` lists them.
COMMANDS: tuple[Command, ...] = (
    Command(
        "play", "play", "play a drive file on the rig (validate, ramp in, play, ramp out, record)"
    ),
    Command(
        "identify",
        "identify",
        "identify the rig: play noise, estimate the FRF (drives -> responses)",
    ),
    Command("iterate", "iterate", "iterate drive files until the rig reproduces a target"),
    Command("report", "report", "write a test report (HTML or PNG files) of an iteration session"),
    Command("target", "target", "make target files (targets and model-based drives)"),
    Command("model", "model", "pitch-plane vehicle model: modes, transfer functions, estimation"),
    Command(
        "info", "files", "topics, channels, rate, duration and statistics of a time-history file"
    ),
    Command("convert", "files", "convert a time-history file between MCAP, RPC III, CSV and ERD"),
    Command(
        "assess",
        "assess",
        "road-friendliness measures of a run's wheel forces (DLC, peaks, fourth power)",
    ),
    Command("test", "rigtest", "standard tests on the rig (bounce)"),
    Command(
        "programme",
        "programme",
        "test programmes: roads x speeds x loads iterated and assessed, the bounce test, "
        "the report",
    ),
    Command(
        "check",
        "bringup",
        "bring-up check: a small slow step on each actuator; signs, "
        "scales and latency of every channel",
    ),
    Command("zero", "bringup", "measure the offsets at rest (LVDT offsets, static wheel loads)"),
    Command(
        "jog", "bringup", "move one actuator to a position and back, velocity-limited, supervised"
    ),
    Command("home", "bringup", "ramp every actuator to home, velocity-limited, supervised"),
    Command(
        "serve",
        "serve",
        "run the rig as a service: hold it supervised at rest, take commands over Zenoh",
    ),
    Command("recover", "recover", "rebuild a valid MCAP file from a broken one"),
    Command(
        "monitor", "monitor", "watch a rig live over Zenoh (state, channels, iteration, events)"
    ),
    Command(
        "config", "config_cmd", "show the effective configuration or check a configuration file"
    ),
)


class CommandUnavailable(RigctlError):
    """A command's module failed to import."""


class _Parser(argparse.ArgumentParser):
    """argparse exits 2 on bad usage already; keep its message short."""


def _by_name() -> dict[str, Command]:
    return {c.name: c for c in COMMANDS}


def _add_log_options(p: argparse.ArgumentParser, default: object) -> None:
    p.add_argument(
        "--log-level",
        type=str.lower,
        choices=LOG_LEVELS,
        default=default,
        help="messages on stderr from this level up (default: warning)",
    )
    p.add_argument(
        "--log-file",
        metavar="FILE",
        default=default,
        help="also write the log to FILE (at info level or the --log-level, "
        "whichever is more detailed)",
    )


def _parsers(p: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    """``p`` and every parser below it."""
    yield p
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):  # aliases once
                yield from _parsers(child)


def import_command(name: str):
    """The module of command ``name``, imported now.

    Raises
    ------
    CommandUnavailable
        The module failed to import (any exception): names the module and
        the exception.
    """
    module = f"{__name__}.{_by_name()[name].module}"
    try:
        return importlib.import_module(module)
    except Exception as exc:
        raise CommandUnavailable(
            f"the command's module {module} failed to import: {type(exc).__name__}: {exc}"
        ) from exc


def build_parser(command: str | None = None, *, full: bool = False) -> argparse.ArgumentParser:
    """The ``rigctl`` parser.

    Parameters
    ----------
    command : str, optional
        The command whose module is imported and whose full parser is built;
        the other commands are placeholders that only name themselves.
    full : bool
        Build every command's parser (imports every module; for completion
        and for tests that walk all arguments).

    Raises
    ------
    CommandUnavailable
        The module of ``command`` (or, with ``full``, of any command) fails to import.
    """
    parser = _Parser(
        prog="rigctl",
        description="Controller for two-post servohydraulic shaker rigs.",
        epilog="`rigctl COMMAND --help` describes a command.",
    )
    parser.add_argument(
        "--version",
        action="version",
        version=f"rigctl {__version__}",
        help="print the version and exit",
    )
    _add_log_options(parser, None)
    sub = parser.add_subparsers(
        dest="command", metavar="COMMAND", required=True, parser_class=_Parser
    )
    wanted = [c.name for c in COMMANDS] if full else [command] if command else []
    for name in wanted:
        if name not in sub.choices:
            import_command(name).register(sub)
    for c in COMMANDS:
        if c.name not in sub.choices:
            # A placeholder: takes any arguments, so a first pass finds the command.
            sub.add_parser(c.name, help=c.help, add_help=False, prefix_chars="\0")
    # The logging options after the command too; SUPPRESS keeps a value given
    # before the command.
    for name in wanted:
        for p in _parsers(sub.choices[name]):
            _add_log_options(p, argparse.SUPPRESS)
    return parser


def _command_in(argv: Sequence[str]) -> str | None:
    """The command named by ``argv`` (exits as argparse does for --help,
    --version, a missing or unknown command)."""
    args, _ = build_parser().parse_known_args(argv)
    return args.command


def _completion() -> None:
    """Shell completion when argcomplete is installed (it exits when completing)."""
    if "_ARGCOMPLETE" not in os.environ:
        return
    try:
        import argcomplete
    except ImportError:
        return
    words = os.environ.get("COMP_LINE", "").split()[1:]
    command = next((w for w in words if w in _by_name()), None)
    try:
        parser = build_parser(command)
    except CommandUnavailable:
        parser = build_parser()
    argcomplete.autocomplete(parser)


class _StderrHandler(logging.StreamHandler):
    """stderr as it is at each message (tests and the CLI may replace it)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def _configure_logging(level_name: str | None, log_file: str | None) -> list:
    """Handlers on the ``rigctl`` and ``drivers`` loggers; returns what to undo."""
    from rigctl.runtime.runlog import file_handler

    level = getattr(logging, (level_name or "warning").upper())
    stderr = _StderrHandler()
    stderr.setLevel(level)
    stderr.setFormatter(logging.Formatter("rigctl: %(levelname)s: %(message)s"))
    handlers: list[logging.Handler] = [stderr]
    if log_file:
        try:
            handlers.append(file_handler(log_file, level=min(level, logging.INFO)))
        except OSError as exc:
            raise InputError(f"--log-file {log_file}: cannot open: {exc.strerror or exc}") from None
    undo = []
    for name in ("rigctl", "drivers"):
        logger = logging.getLogger(name)
        undo.append((logger, logger.level, handlers))
        for h in handlers:
            logger.addHandler(h)
        logger.setLevel(min(h.level for h in handlers))
    return undo


def _unconfigure(undo: list) -> None:
    for logger, level, handlers in undo:
        for h in handlers:
            logger.removeHandler(h)
        logger.setLevel(level)
    for h in {h for _, _, hs in undo for h in hs}:
        h.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rigctl`` console script; returns the exit code."""
    _completion()
    argv = list(sys.argv[1:] if argv is None else argv)
    command = _command_in(argv)
    try:
        parser = build_parser(command)
    except CommandUnavailable as exc:
        print(f"rigctl {command}: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    args = parser.parse_args(argv)
    undo: list = []
    try:
        undo = _configure_logging(args.log_level, args.log_file)
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"rigctl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except RigctlError as exc:
        print(f"rigctl {args.command}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"rigctl {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_OK
    finally:
        _unconfigure(undo)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
