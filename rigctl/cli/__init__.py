"""The ``rigctl`` command line.

Each module in this package adds one group of subcommands through a function
``register(subparsers)``; the modules are discovered, so a command lives next
to nothing but its own code. Every command prints a readable summary or, with
``--json``, one JSON object on stdout, and returns an exit code: 0 success,
1 a run that failed its criteria or tripped, 2 bad input or configuration.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from rigctl import __version__
from rigctl.errors import InputError, RigctlError

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_OK", "build_parser", "main"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    """argparse exits 2 on bad usage already; keep its message short."""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="rigctl",
        description="Controller for two-post servohydraulic shaker rigs.",
    )
    parser.add_argument("--version", action="version", version=f"rigctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:  # a helper module (the progress view) adds no command
            register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rigctl`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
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


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
