"""``rigctl recover``: rebuild a readable MCAP file from a broken one (a
recorder killed mid-run, a copy cut short).

Exit 0 when messages were recovered; 2 when the input is not MCAP or holds
nothing recoverable.
"""

from __future__ import annotations

import argparse

from rigctl.cli._common import add_json_option, emit_json

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "recover",
        help="rebuild a valid MCAP file from a broken one",
        description=(
            "Copy every complete chunk of a broken MCAP file (no footer, truncated, damaged "
            "chunks) into a new, valid file."
        ),
    )
    p.add_argument("broken", metavar="BROKEN.mcap", help="the damaged file (read only)")
    p.add_argument("-o", "--output", required=True, metavar="FIXED.mcap", help="file to write")
    add_json_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rigctl.io.mcap import recover

    result = recover(args.broken, args.output)
    if args.json:
        emit_json(result.to_dict())
        return 0
    state = "complete data section" if result.complete else "incomplete data section"
    print(f"recovered {result.messages} messages from {result.chunks} chunks ({state})")
    for topic, count in result.topics.items():
        print(f"  {topic}: {count} messages")
    if result.bad_chunks:
        print(f"  dropped {result.bad_chunks} damaged chunks")
    if result.skipped_messages:
        print(f"  skipped {result.skipped_messages} messages of unknown channels")
    for problem in result.problems:
        print(f"  problem: {problem}")
    print(f"wrote {result.destination}")
    return 0
