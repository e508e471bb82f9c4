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

The monitor holds at most ``--queue`` messages that it has not shown yet
(:class:`rigctl.monitoring.client.MonitorClient`). A monitor that falls
behind (a slow terminal, a slow ``--json`` pipe) drops the oldest sample
blocks and says so: a line on stderr at most once per :data:`DROP_REPORT_S`,
a ``{"kind": "monitor", "status": "dropping"}`` line with ``--json``, the
view's ``DROPPED`` line, and ``blocks_dropped`` in the closing summary.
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
#: Default queue bound (messages): 5 s of blocks at the default 20 ms block
#: period for a live view, 30 s with --record (a recording rides out longer
#: stalls of the disk or the pipe before it loses data).
QUEUE_VIEW = 250
QUEUE_RECORD = 1500
#: Shortest interval between two reports of dropped messages (s).
DROP_REPORT_S = 1.0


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
    p.add_argument(
        "--rig",
        metavar="NAME",
        help="rig name in the key prefix (default: the configuration's rig name)",
    )
    p.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    p.add_argument(
        "--listen",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="also listen here so the rig (or a router) can connect to the monitor "
        "(repeatable; default: listen nowhere)",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="one JSON object per line (state changes, block summaries, events)",
    )
    p.add_argument("--duration", metavar="S", type=float, help="stop after S seconds")
    p.add_argument("--count", metavar="N", type=int, help="stop after N sample blocks")
    p.add_argument(
        "--record",
        metavar="OUT.mcap",
        help="record the live stream into an MCAP file (the layout of rigctl play -o)",
    )
    p.add_argument(
        "--queue",
        metavar="N",
        type=int,
        default=None,
        help=f"messages held for the view before the oldest blocks are dropped "
        f"(default {QUEUE_VIEW}, {QUEUE_RECORD} with --record)",
    )
    p.add_argument(
        "--abort",
        metavar="REASON",
        help="instead of watching: ask the rig for a controlled ramp to home, wait "
        "for its acknowledgement (exit 0) or not (exit 1)",
    )
    p.add_argument(
        "--sender", metavar="NAME", help="identity recorded with --abort (default: user@host)"
    )
    add_config_option(p)
    p.set_defaults(func=run)


def _check_args(args: argparse.Namespace) -> None:
    if args.duration is not None and not args.duration > 0:
        raise InputError(f"--duration must be > 0 s, got {args.duration}")
    if args.count is not None and args.count < 1:
        raise InputError(f"--count must be >= 1 block, got {args.count}")
    if args.queue is not None and not 1 <= args.queue <= 1_000_000:
        raise InputError(f"--queue must be 1-1000000 messages, got {args.queue}")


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
            max_queued = args.queue or (QUEUE_RECORD if args.record else QUEUE_VIEW)
            client = _open_client(mon, config_args, keys, stop, deadline, max_queued=max_queued)
            if client is None:
                if args.abort is not None:
                    print(
                        "rigctl monitor: abort NOT sent: the rig could not be reached",
                        file=sys.stderr,
                    )
                    return 1
                return _closing(args, view, client=None, recorder=None, keys=keys, t0=t0)
            if args.abort is not None:
                return _send_abort(args, client)
            recorder = (
                StreamRecorder(args.record, {"command": "rigctl monitor", "connect": list(connect)})
                if args.record
                else None
            )
            if args.json:
                emit_json(
                    {
                        "kind": "monitor",
                        "status": "ready",
                        "prefix": keys.prefix,
                        "connect": list(connect),
                        "listen": list(listen),
                        "mode": mode,
                    }
                )
            _loop(
                args,
                client,
                view,
                recorder=recorder,
                keys=keys,
                stop=stop,
                deadline=deadline,
                tty=tty,
            )
    finally:
        if client is not None:
            client.close()
        if recorder is not None:
            recorder.close()
    return _closing(args, view, client=client, recorder=recorder, keys=keys, t0=t0)


def _open_client(mon, config_args, keys, stop, deadline, *, max_queued):
    """Open the session; a client retries until the rig (or router) is up
    (None: stopped or out of time before that)."""
    import zenoh

    from rigctl.monitoring.client import MonitorClient
    from rigctl.monitoring.session import config_from_monitoring, zenoh_error_message

    said = False
    while True:
        try:
            return MonitorClient(
                config_from_monitoring(mon, **config_args), keys, max_queued=max_queued
            )
        except zenoh.ZError as exc:
            why = zenoh_error_message(exc)
            if config_args["mode"] != "client" or "Unable to connect" not in why:
                raise ConfigError(f"cannot open the Zenoh session: {why}") from None
            if not said:
                said = True
                print(
                    f"rigctl monitor: waiting for {', '.join(config_args['connect'])} ...",
                    file=sys.stderr,
                    flush=True,
                )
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
        if (
            msg is not None
            and msg.kind == "events"
            and msg.body.get("reason") == "remote_abort_request"
            and msg.body.get("sender") == sender[:80]
        ):
            ack = {
                "kind": "abort",
                "acknowledged": True,
                "sender": msg.body["sender"],
                "run_active": msg.body.get("run_active"),
                "rig": msg.body.get("rig"),
            }
            if args.json:
                emit_json(ack)
            else:
                what = (
                    "the run ramps to home"
                    if ack["run_active"]
                    else "no run was active: the next one stops before moving"
                )
                print(f"abort acknowledged by {ack['rig']} ({what})")
            return 0
    if args.json:
        emit_json({"kind": "abort", "acknowledged": False, "sender": sender})
    else:
        print(
            f"abort sent as {sender}, but no rig acknowledged it within {ABORT_ACK_S:g} s",
            file=sys.stderr,
        )
    return 1


def _loop(args, client, view, *, recorder, keys, stop, deadline, tty) -> None:
    from rigctl.monitoring.client import drain

    info_box: list[dict[str, Any] | None] = []
    threading.Thread(
        target=lambda: info_box.append(client.query_info(INFO_TIMEOUT_S)),
        daemon=True,
        name="rigctl-monitor-info",
    ).start()
    info_shown = False
    last_draw = 0.0
    drops = _DropReport(client, view, as_json=args.json)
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
        drops.check(now)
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


class _DropReport:
    """Tells, at most once per :data:`DROP_REPORT_S`, that the client dropped
    messages because the monitor fell behind."""

    def __init__(self, client, view, *, as_json: bool) -> None:
        self.client, self.view, self.as_json = client, view, as_json
        self.reported = (0, 0)
        self.last_s = -float("inf")

    def check(self, now: float) -> None:
        c = self.client
        counts = (c.dropped_blocks, c.dropped_other)
        self.view.dropped_blocks, self.view.dropped_other = counts
        if counts == self.reported or now - self.last_s < DROP_REPORT_S:
            return
        new = counts[0] - self.reported[0], counts[1] - self.reported[1]
        self.reported, self.last_s = counts, now
        if self.as_json:
            emit_json(
                {
                    "kind": "monitor",
                    "status": "dropping",
                    "blocks_dropped": counts[0],
                    "messages_dropped_other": counts[1],
                    "new_blocks_dropped": new[0],
                    "max_queued": c.max_queued,
                    "queued_s": self.view.queued_s,
                }
            )
        else:
            print(
                f"rigctl monitor: fell behind the stream: dropped {new[0]} sample blocks"
                + (f" and {new[1]} other messages" if new[1] else "")
                + f" (oldest first; {counts[0]} blocks in all, queue of {c.max_queued})",
                file=sys.stderr,
                flush=True,
            )


def _closing(args, view, *, client, recorder, keys, t0) -> int:
    closing = {
        "kind": "monitor",
        "status": "closed",
        "prefix": keys.prefix,
        "duration_s": time.monotonic() - t0,
        "blocks_received": view.blocks,
        "blocks_missing": view.missing,
        "blocks_out_of_order": view.out_of_order,
        "runs": len(view.runs),
        "events": view.events_seen,
        "blocks_dropped": client.dropped_blocks if client is not None else 0,
        "messages_dropped_other": client.dropped_other if client is not None else 0,
        "max_queued": client.max_queued if client is not None else None,
        "decode_errors": client.decode_errors if client is not None else 0,
        "recorded": [str(p) for p in recorder.files] if recorder else [],
    }
    if args.json:
        emit_json(closing)
    else:
        sys.stdout.write(view.render(keys.prefix))
        dropped = (
            f" ({client.dropped_blocks} dropped here: the monitor fell behind)"
            if client is not None and client.dropped_blocks
            else ""
        )
        print(
            f"{view.blocks} blocks received, {view.missing} missing{dropped}, "
            f"{view.out_of_order} out of order, {view.events_seen} events"
            + (f"; recorded {', '.join(closing['recorded'])}" if closing["recorded"] else "")
        )
    return 0


def _handle(msg, view, recorder, as_json: bool) -> None:
    kind, body = msg.kind, msg.body
    if kind == "samples":
        line = view.on_samples(body, msg.rows, msg.received_s, msg.queued_s)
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
