"""``rigctl monitor``: watch a rig live over Zenoh from any machine.

A plain-text view (state, per-channel current value and min/max/RMS over the
last second, iteration progress, events) redrawn twice a second; ``--json``
prints one JSON object per line instead, each with a ``"kind"`` field:
``"monitor"`` (start and end of the monitor itself), ``"info"`` (the rig
description), ``"state"`` (state changes), ``"samples"`` (one summary per
sample block, with its sequence number), ``"event"`` and ``"iteration"``.
``--record`` writes the stream into the MCAP layout of ``rigctl play -o``.
Ctrl-C (or SIGTERM) stops it cleanly; so do ``--duration`` and ``--count``.
``--abort REASON`` sends a remote abort instead (exit 0 when a rig
acknowledged it, 1 when none did). Exit 0, or 2 on bad input.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from typing import Any

from rigctl.cli._common import add_config_option, emit_json, load_config
from rigctl.errors import ConfigError, InputError

__all__ = ["register", "run"]

#: Wall time between redraws of the terminal view (s).
REDRAW_S = 0.5
#: Wait for a rig to acknowledge --abort (s), and for the subscription to settle.
ABORT_ACK_S = 3.0
ABORT_SETTLE_S = 0.2
#: Wait between attempts to reach the rig or router (s).
RETRY_S = 0.2
#: Wait for the info reply at start (s).
INFO_TIMEOUT_S = 1.0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "monitor",
        help="watch a rig live over Zenoh (state, channels, iteration, events)",
        description=(
            "Subscribe to a rig's live data. By default connects where the rig configuration "
            "listens (tcp/127.0.0.1:7447 for the built-in rig). Multicast scouting stays off "
            "unless the configuration turns it on. Stop with Ctrl-C, --duration or --count."
        ),
    )
    p.add_argument("--rig", metavar="NAME", help="rig name in the key prefix (default: the "
                   "configuration's rig name)")
    p.add_argument("--connect", metavar="ENDPOINT", action="append", default=None,
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--listen", metavar="ENDPOINT", action="append", default=None,
                   help="also listen here so the rig (or a router) can connect to the monitor "
                        "(repeatable; default: listen nowhere)")
    p.add_argument("--json", action="store_true",
                   help="one JSON object per line (state changes, block summaries, events)")
    p.add_argument("--duration", metavar="S", type=float, help="stop after S seconds")
    p.add_argument("--count", metavar="N", type=int, help="stop after N sample blocks")
    p.add_argument("--record", metavar="OUT.mcap",
                   help="record the live stream into an MCAP file (the layout of rigctl play -o)")
    p.add_argument("--abort", metavar="REASON",
                   help="instead of watching: ask the rig for a controlled ramp to home, wait "
                        "for its acknowledgement (exit 0) or not (exit 1)")
    p.add_argument("--sender", metavar="NAME",
                   help="identity recorded with --abort (default: user@host)")
    add_config_option(p)
    p.set_defaults(func=run)


def _check_args(args: argparse.Namespace) -> None:
    if args.duration is not None and not args.duration > 0:
        raise InputError(f"--duration must be > 0 s, got {args.duration}")
    if args.count is not None and args.count < 1:
        raise InputError(f"--count must be >= 1 block, got {args.count}")


class _Stop:
    """Ctrl-C and SIGTERM end the monitor through its normal exit path, so the
    session is closed and the recording finished."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _Stop:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._previous[s] = signal.signal(s, lambda *_: self.event.set())
        return self

    def __exit__(self, *exc: object) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)


def run(args: argparse.Namespace) -> int:
    from rigctl.monitoring.client import LiveView, StreamRecorder
    from rigctl.monitoring.session import KeyExpressions, resolve_prefix

    _check_args(args)
    rig = load_config(args)
    mon = rig.monitoring
    keys = KeyExpressions(resolve_prefix(mon.key_prefix, args.rig or rig.name))
    listen = args.listen or []
    if args.connect is not None:
        connect = args.connect
    elif listen:
        connect = []  # a listening monitor waits for the rig to connect to it
    else:
        connect = mon.connect or mon.listen  # where the rig listens
    # Only a monitor that listens is a peer. One that connects is a client:
    # Zenoh routers do not forward between two peers (peers are expected to
    # mesh), while a client is served by the router or the peer it reaches.
    mode = "peer" if listen else "client"
    config_args = {"listen": listen, "connect": connect, "mode": mode}
    recorder = None
    view = LiveView()
    t0 = time.monotonic()
    deadline = None if args.duration is None else t0 + args.duration
    tty = sys.stdout.isatty()
    client = None
    try:
        with _Stop() as stop:
            client = _open_client(mon, config_args, keys, stop, deadline)
            if client is None:
                if args.abort is not None:
                    print("rigctl monitor: abort NOT sent: the rig could not be reached",
                          file=sys.stderr)
                    return 1
                return _closing(args, view, client=None, recorder=None, keys=keys, t0=t0)
            if args.abort is not None:
                return _send_abort(args, client)
            recorder = StreamRecorder(args.record, {"command": "rigctl monitor",
                                                    "connect": list(connect)}) \
                if args.record else None
            if args.json:
                emit_json({"kind": "monitor", "status": "ready", "prefix": keys.prefix,
                           "connect": list(connect), "listen": list(listen), "mode": mode})
            _loop(args, client, view, recorder=recorder, keys=keys, stop=stop, deadline=deadline,
                  tty=tty)
    finally:
        if client is not None:
            client.close()
        if recorder is not None:
            recorder.close()
    return _closing(args, view, client=client, recorder=recorder, keys=keys, t0=t0)


def _open_client(mon, config_args, keys, stop, deadline):
    """Open the session; a client retries until the rig (or router) is up
    (None: stopped or out of time before that)."""
    import zenoh

    from rigctl.monitoring.client import MonitorClient
    from rigctl.monitoring.session import config_from_monitoring, zenoh_error_message

    said = False
    while True:
        try:
            return MonitorClient(config_from_monitoring(mon, **config_args), keys)
        except zenoh.ZError as exc:
            why = zenoh_error_message(exc)
            if config_args["mode"] != "client" or "Unable to connect" not in why:
                raise ConfigError(f"cannot open the Zenoh session: {why}") from None
            if not said:
                said = True
                print(f"rigctl monitor: waiting for {', '.join(config_args['connect'])} ...",
                      file=sys.stderr, flush=True)
        if stop.event.wait(RETRY_S) or (deadline is not None and time.monotonic() >= deadline):
            return None


def _send_abort(args: argparse.Namespace, client) -> int:
    """Send the abort and wait for the rig's acknowledgement event."""
    import getpass
    import socket

    from rigctl.monitoring.client import drain

    sender = args.sender or f"{getpass.getuser()}@{socket.gethostname()}"
    time.sleep(ABORT_SETTLE_S)  # let the subscription for the acknowledgement propagate
    client.send_abort(sender, args.abort)
    deadline = time.monotonic() + ABORT_ACK_S
    while time.monotonic() < deadline:
        msg = drain(client, 0.05)
        if msg is not None and msg.kind == "events" and \
                msg.body.get("reason") == "remote_abort_request" and \
                msg.body.get("sender") == sender[:80]:
            ack = {"kind": "abort", "acknowledged": True, "sender": msg.body["sender"],
                   "run_active": msg.body.get("run_active"), "rig": msg.body.get("rig")}
            if args.json:
                emit_json(ack)
            else:
                what = "the run ramps to home" if ack["run_active"] else \
                    "no run was active: the next one stops before moving"
                print(f"abort acknowledged by {ack['rig']} ({what})")
            return 0
    if args.json:
        emit_json({"kind": "abort", "acknowledged": False, "sender": sender})
    else:
        print(f"abort sent as {sender}, but no rig acknowledged it within {ABORT_ACK_S:g} s",
              file=sys.stderr)
    return 1


def _loop(args, client, view, *, recorder, keys, stop, deadline, tty) -> None:
    from rigctl.monitoring.client import drain

    info_box: list[dict[str, Any] | None] = []
    threading.Thread(target=lambda: info_box.append(client.query_info(INFO_TIMEOUT_S)),
                     daemon=True, name="rigctl-monitor-info").start()
    info_shown = False
    last_draw = 0.0
    while not stop.event.is_set():
        now = time.monotonic()
        if deadline is not None and now >= deadline:
            break
        if not info_shown and info_box:
            info_shown = True
            view.info = info_box[0]
            if args.json and view.info is not None:
                emit_json({**view.info, "kind": "info"})
        msg = drain(client, 0.05)
        if msg is not None:
            _handle(msg, view, recorder, args.json)
            if args.count is not None and view.blocks >= args.count:
                break
        elif recorder is not None:
            recorder.poll()
        if not args.json and now - last_draw >= REDRAW_S:
            last_draw = now
            text = view.render(keys.prefix)
            sys.stdout.write(("\x1b[H\x1b[2J" if tty else "\n") + text)
            sys.stdout.flush()


def _closing(args, view, *, client, recorder, keys, t0) -> int:
    closing = {
        "kind": "monitor", "status": "closed", "prefix": keys.prefix,
        "duration_s": time.monotonic() - t0, "blocks_received": view.blocks,
        "blocks_missing": view.missing, "blocks_out_of_order": view.out_of_order,
        "runs": len(view.runs), "events": view.events_seen,
        "decode_errors": client.decode_errors if client is not None else 0,
        "recorded": [str(p) for p in recorder.files] if recorder else [],
    }
    if args.json:
        emit_json(closing)
    else:
        sys.stdout.write(view.render(keys.prefix))
        print(f"{view.blocks} blocks received, {view.missing} missing, "
              f"{view.out_of_order} out of order, {view.events_seen} events"
              + (f"; recorded {', '.join(closing['recorded'])}" if closing["recorded"] else ""))
    return 0


def _handle(msg, view, recorder, as_json: bool) -> None:
    kind, body = msg.kind, msg.body
    if kind == "samples":
        line = view.on_samples(body, msg.rows, msg.received_s)
        if recorder is not None:
            recorder.on_samples(body, msg.rows)
        if as_json:
            emit_json(line)
    elif kind == "state":
        if view.on_state(body) and as_json:
            emit_json({**body, "kind": "state"})
        if recorder is not None:
            recorder.on_state(body)
    elif kind == "events":
        view.on_event(body)
        if recorder is not None:
            recorder.on_event(body)
        if as_json:
            emit_json({**body, "kind": "event"})
    elif kind == "iteration":
        view.on_iteration(body)
        if as_json:
            emit_json({**body, "kind": "iteration"})
