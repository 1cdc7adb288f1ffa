"""A Foxglove WebSocket client for the tests of `formation-monitor serve` (tests/tests/foxglove.rs).

Subprotocol `foxglove.sdk.v1`: the Foxglove SDK's name for the foxglove.websocket.v1 protocol
(same messages; the SDK 0.30 server answers HTTP 400 to a client offering only the old name).

It connects (retrying until --connect-timeout), reads the server's `serverInfo` and `advertise`
messages, subscribes to the channels of --topics, and writes every message it receives on a
JSON channel to --out, one JSON object per line: {"topic", "log_time", "msg"}. It ends when the
server closes the connection (the fleet ended) or after --max-seconds.

With --stall S it subscribes, then stops reading for S seconds (a viewer that froze), with the
smallest buffers it can ask for, so that the server's queue for it fills; then it reads what is
left and writes only its counts.

Protocol: https://github.com/foxglove/ws-protocol/blob/main/docs/spec.md (binary opcode 0x01,
MessageData: u32 subscription id, u64 log time in ns, payload; little endian).
"""

import argparse
import json
import socket
import struct
import sys
import time
from urllib.parse import urlparse

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


def exact(value):
    """The message with every float as its repr (shortest round trip, as Python parsed it), so
    the Rust test parses the very double the server sent (serde_json's own float parsing may be
    one ulp off)."""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, dict):
        return {k: exact(v) for k, v in value.items()}
    if isinstance(value, list):
        return [exact(v) for v in value]
    return value


def open_connection(url, timeout, small_buffers):
    """Connects, retrying while the server is not up yet."""
    parsed = urlparse(url)
    deadline = time.monotonic() + timeout
    while True:
        try:
            sock = socket.create_connection((parsed.hostname, parsed.port), timeout=2)
            if small_buffers:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            sock.settimeout(None)
            return connect(
                url,
                sock=sock,
                subprotocols=[SUBPROTOCOL],
                max_size=None,
                # A stalled client keeps at most one frame buffered, so TCP pushes back at once.
                max_queue=1 if small_buffers else 1024,
                compression=None,
                proxy=None,
                open_timeout=5,
            )
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def main():
    """Parses the arguments, connects, and streams."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--topics", required=True, help="comma-separated, or 'all'")
    ap.add_argument("--out", required=True)
    ap.add_argument("--connect-timeout", type=float, default=20.0)
    ap.add_argument("--max-seconds", type=float, default=60.0)
    ap.add_argument("--stall", type=float, default=None)
    args = ap.parse_args()

    with open_connection(args.url, args.connect_timeout, args.stall is not None) as ws:
        stream(ws, args)


def stream(ws, args):
    """Subscribes and reads until the server closes the connection."""
    if ws.subprotocol != SUBPROTOCOL:
        sys.exit(f"server chose subprotocol {ws.subprotocol!r}, not {SUBPROTOCOL}")
    info = json.loads(ws.recv(timeout=10))
    if info.get("op") != "serverInfo":
        sys.exit(f"first message is not serverInfo: {info}")

    wanted = None if args.topics == "all" else set(args.topics.split(","))
    channels = {}  # channel id -> advertised channel
    subs = {}  # subscription id -> channel
    deadline = time.monotonic() + 10
    # Advertisements come as text messages right after serverInfo; subscribe once every wanted
    # topic is there.
    while wanted is None or not wanted <= {c["topic"] for c in channels.values()}:
        if time.monotonic() > deadline:
            sys.exit(f"not advertised: {wanted - {c['topic'] for c in channels.values()}}")
        m = ws.recv(timeout=10)
        if isinstance(m, str):
            op = json.loads(m)
            if op.get("op") == "advertise":
                for c in op["channels"]:
                    channels[c["id"]] = c
                if wanted is None:
                    break
    chosen = [c for c in channels.values() if wanted is None or c["topic"] in wanted]
    for i, c in enumerate(chosen, start=1):
        subs[i] = c
    ws.send(json.dumps({
        "op": "subscribe",
        "subscriptions": [{"id": i, "channelId": c["id"]} for i, c in subs.items()],
    }))

    if args.stall is not None:
        time.sleep(args.stall)

    received = 0
    per_topic = {}
    end = time.monotonic() + args.max_seconds
    with open(args.out, "w") as out:
        while time.monotonic() < end:
            try:
                m = ws.recv(timeout=max(0.1, end - time.monotonic()))
            except (ConnectionClosed, TimeoutError):
                break
            if isinstance(m, str) or len(m) < 13 or m[0] != MESSAGE_DATA:
                continue
            sub, log_time = struct.unpack_from("<IQ", m, 1)
            c = subs.get(sub)
            if c is None:
                sys.exit(f"message for unknown subscription {sub}")
            received += 1
            per_topic[c["topic"]] = per_topic.get(c["topic"], 0) + 1
            if args.stall is None and c["encoding"] == "json":
                msg = exact(json.loads(bytes(m[13:])))
                out.write(json.dumps({"topic": c["topic"], "log_time": log_time, "msg": msg}))
                out.write("\n")
        if args.stall is not None:
            out.write(json.dumps({"received": received, "per_topic": per_topic}) + "\n")
    print(f"received {received} messages: {per_topic}")


if __name__ == "__main__":
    main()
