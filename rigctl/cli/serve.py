"""``rigctl serve``: run the rig as a long-running service.

Takes the rig lock, configures the driver, zeroes and holds the rig
supervised at rest, and serves the command API over Zenoh under
``<prefix>/api/...`` (docs/service.md) until SIGINT/SIGTERM: a moving rig
then ramps home first (a second signal does not skip the ramp). Exit 0 after
a clean shutdown, 1 when the rig is taken by another process or fails at
start, 2 on bad configuration.
"""

from __future__ import annotations

import argparse
import logging
import sys

from rigctl.cli._common import add_clock_options, add_config_option, load_config

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "serve",
        help="run the rig as a service: hold it supervised at rest, take commands over Zenoh",
        description=(
            "Serve the rig: lock it, configure the driver, zero and hold it supervised at rest, "
            "and accept commands over Zenoh (status, drives/put, play, identify, iterate, stop, "
            "abort, zero, jog, home; see docs/service.md). One controller at a time holds the "
            "lease; anyone may abort. Without authentication only loopback clients are "
            "accepted. Ctrl-C or SIGTERM: ramp home if moving, then exit."
        ),
    )
    clock = p.add_mutually_exclusive_group()
    add_clock_options(clock)
    p.add_argument(
        "--state-dir",
        metavar="DIR",
        help="drives, recordings, sessions and the log (default: service.state_dir)",
    )
    add_config_option(p)
    p.set_defaults(func=run, clock=None)


def run(args: argparse.Namespace) -> int:
    from rigctl.service.service import RigService

    rig = load_config(args, service__state_dir=args.state_dir)
    logging.basicConfig(
        level=logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    service = RigService(rig, clock=args.clock)
    service.install_signal_handlers()
    service.start()
    try:
        assert service.runner is not None
        print(
            f"rigctl serve: rig {rig.name} held at rest [{service.runner.clock_kind} clock, "
            f"{service.runner.process} process]; "
            f"API under {service.keys.prefix}/api on {', '.join(rig.monitoring.listen)}",
            flush=True,
        )
        service.serve_forever()
    finally:
        service.close()
    print("rigctl serve: stopped", flush=True)
    return 0
