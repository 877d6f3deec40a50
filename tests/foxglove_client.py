"""A Foxglove WebSocket client for tests: what the Foxglove app does when it opens a live stream.

It connects with the SDK's subprotocol, reads the server's ``serverInfo`` and ``advertise``
messages, subscribes to the topics asked for and collects the message-data frames (opcode 1:
subscription id, log time, payload), decoding each payload with the schema the server
advertised for its channel (JSON, or protobuf from the advertised descriptor).  Loopback only.
"""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import time
from dataclasses import dataclass, field

from mcap.records import Schema
from tornado.httpclient import HTTPRequest
from tornado.websocket import websocket_connect

from twin.logs.decoding import decoder

SUBPROTOCOL = "foxglove.sdk.v1"
_MESSAGE_DATA = 0x01
_HEAD = struct.Struct("<BIQ")


@dataclass
class LiveCapture:
    """What a client saw: the negotiated subprotocol, the advertised channels by topic, and the
    decoded messages received per topic as ``(log_time_ns, message)``."""

    subprotocol: str | None = None
    channels: dict[str, dict] = field(default_factory=dict)
    messages: dict[str, list] = field(default_factory=dict)


async def _capture(url: str, topics: tuple[str, ...], want: dict[str, int],
                   timeout_s: float, decode: bool) -> LiveCapture:
    deadline = time.monotonic() + timeout_s
    while True:       # the server may still be starting (it binds in the logging process)
        try:
            conn = await websocket_connect(HTTPRequest(url), subprotocols=[SUBPROTOCOL])
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)
    capture = LiveCapture(subprotocol=conn.selected_subprotocol)
    decoders, by_subscription, subscribed = {}, {}, set()
    try:
        while time.monotonic() < deadline:
            try:
                raw = await asyncio.wait_for(conn.read_message(),
                                             max(0.01, deadline - time.monotonic()))
            except asyncio.TimeoutError:
                break
            if raw is None:
                break
            if isinstance(raw, str):
                op = json.loads(raw)
                if op.get("op") != "advertise":
                    continue
                wanted = []
                for ch in op["channels"]:
                    capture.channels[ch["topic"]] = ch
                    if ch["topic"] in topics and ch["topic"] not in subscribed:
                        data = (base64.b64decode(ch["schema"])
                                if ch.get("schemaEncoding") == "protobuf"
                                else ch["schema"].encode())
                        schema = Schema(id=ch["id"], name=ch["schemaName"],
                                        encoding=ch.get("schemaEncoding", "jsonschema"),
                                        data=data)
                        sub_id = len(by_subscription) + 1
                        by_subscription[sub_id] = ch["topic"]
                        decoders[sub_id] = decoder(schema, ch["encoding"])
                        subscribed.add(ch["topic"])
                        wanted.append({"id": sub_id, "channelId": ch["id"]})
                if wanted:
                    await conn.write_message(json.dumps({"op": "subscribe",
                                                         "subscriptions": wanted}))
                continue
            opcode, sub_id, log_time_ns = _HEAD.unpack_from(raw)
            if opcode != _MESSAGE_DATA or sub_id not in by_subscription:
                continue
            topic = by_subscription[sub_id]
            capture.messages.setdefault(topic, []).append(
                (log_time_ns, decoders[sub_id](raw[_HEAD.size:]) if decode else None))
            if all(len(capture.messages.get(t, ())) >= n for t, n in want.items()):
                break
    finally:
        conn.close()
    return capture


def capture_live(url: str, topics: tuple[str, ...], *, at_least: int = 3,
                 timeout_s: float = 60.0, decode: bool = True) -> LiveCapture:
    """Connect to the live server at ``url`` (ws://127.0.0.1:PORT), subscribe to ``topics`` and
    collect messages until each has ``at_least`` of them, the server closes, or the timeout
    (``decode=False``: each message kept as None, only counted)."""
    assert url.startswith("ws://127."), url
    # a loop of its own, not asyncio.run: that leaves the thread's event loop unset, and a later
    # asyncio.get_event_loop() in the same thread (tornado's, meshcat's) then raises
    loop = asyncio.new_event_loop()
    try:
        return loop.run_until_complete(
            _capture(url, tuple(topics), {t: at_least for t in topics}, timeout_s, decode))
    finally:
        loop.close()
