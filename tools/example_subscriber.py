#!/usr/bin/env python3
"""A minimal subscriber to a rigctl rig's live data.

It uses only the ``zenoh`` package and the payload format documented in
``docs/monitoring.md`` (no rigctl code), as a starting point for dashboards
and for ports to other languages. It prints one line per message:

    samples seq=12 t=0.240 s n=20 middle_lvdt=0.00123 ...
    state running phase=drive
    event abort reason=abort source=zenoh:alice

and, on exit, a line ``summary blocks=N missing=M out_of_order=K dropped=D``.

zenoh-python runs the subscriber's callback on a thread of its own, fed by
an unbounded channel, so the callback only queues the payload; the main
thread decodes. The queue holds at most ``--queue`` messages: a main thread
that falls behind drops the oldest ones and counts them (``dropped``, also
among ``missing``) instead of falling further and further behind.

Example::

    python tools/example_subscriber.py --connect tcp/127.0.0.1:7447 --prefix rigctl/sim-rig
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import struct
import sys
import time

import zenoh


def session_config(connect: list[str], listen: list[str]) -> zenoh.Config:
    """Every network setting explicit: no multicast scouting, only the given endpoints.
    A listening subscriber is a peer; a connecting one a client (Zenoh routers do
    not forward between two peers)."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("peer" if listen else "client"))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return cfg


def decode_samples(payload: bytes) -> tuple[dict, list[list[float]]]:
    """Bytes 0-3 b"RGS1", 4-7 header length H (uint32 LE), then H bytes of
    JSON header, then n_samples x n_channels float64 LE, row-major."""
    magic, n_head = struct.unpack_from("<4sI", payload, 0)
    if magic != b"RGS1":
        raise ValueError(f"not a rigctl samples payload (magic {magic!r})")
    header = json.loads(payload[8 : 8 + n_head].decode("utf-8"))
    n, m = header["n_samples"], len(header["channels"])
    flat = struct.unpack_from(f"<{n * m}d", payload, 8 + n_head)
    rows = [list(flat[i * m : (i + 1) * m]) for i in range(n)]
    return header, rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", action="append", default=[], help="endpoint to connect to")
    ap.add_argument("--listen", action="append", default=[], help="endpoint to listen on")
    ap.add_argument("--prefix", default="rigctl/sim-rig", help="the rig's key prefix")
    ap.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    ap.add_argument("--count", type=int, default=None, help="stop after N sample blocks")
    ap.add_argument("--queue", type=int, default=1000, help="messages held before dropping")
    args = ap.parse_args()

    inbox: queue.Queue = queue.Queue(maxsize=max(1, args.queue))
    dropped = [0]

    def on_sample(s: zenoh.Sample) -> None:
        item = (str(s.key_expr), s.payload.to_bytes())
        while True:
            try:
                inbox.put_nowait(item)
                return
            except queue.Full:  # the main thread fell behind: drop the oldest
                try:
                    inbox.get_nowait()
                    dropped[0] += 1
                except queue.Empty:
                    pass

    while True:  # a client waits for the rig or router to come up
        try:
            session = zenoh.open(session_config(args.connect, args.listen))
            break
        except zenoh.ZError:
            if args.listen:
                raise
            time.sleep(0.2)
    # Zenoh calls back from its own thread; hand the payloads to the main thread.
    sub = session.declare_subscriber(f"{args.prefix}/**", on_sample)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    print(f"ready {args.prefix}", flush=True)
    blocks = missing = out_of_order = 0
    expected: dict[str, int] = {}  # run_id -> next sequence number
    t_end = None if args.duration is None else time.monotonic() + args.duration
    try:
        while not stop and (t_end is None or time.monotonic() < t_end):
            try:
                key, payload = inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            what = key.rsplit("/", 1)[-1]
            if what == "samples":
                header, rows = decode_samples(payload)
                run, seq = header["run_id"], header["seq"]
                nxt = expected.get(run, 0)
                if seq > nxt:
                    missing += seq - nxt
                elif seq < nxt:
                    out_of_order += 1
                expected[run] = max(nxt, seq + 1)
                blocks += 1
                names = [c["name"] for c in header["channels"]]
                last = " ".join(f"{n}={v:.6g}" for n, v in zip(names, rows[-1], strict=True))
                print(
                    f"samples seq={seq} t={header['start_time_s']:.3f} s "
                    f"n={header['n_samples']} {last}",
                    flush=True,
                )
                if args.count is not None and blocks >= args.count:
                    break
            elif what == "state":
                st = json.loads(payload)
                print(f"state {st['state']} phase={st.get('phase')}", flush=True)
            elif what == "events":
                ev = json.loads(payload)
                print(
                    f"event {ev['type']} reason={ev.get('reason')} source={ev.get('source')}",
                    flush=True,
                )
    finally:
        sub.undeclare()
        session.close()
    print(
        f"summary blocks={blocks} missing={missing} out_of_order={out_of_order} "
        f"dropped={dropped[0]}",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
