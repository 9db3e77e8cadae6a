"""A minimal client of the Foxglove WebSocket protocol, for the tests (issue 26): what a viewer does.

It connects with a subprotocol (``foxglove.sdk.v1`` by default; the SDK 0.30 also accepts
``foxglove.sdk.v1.1``, and refuses the older ``foxglove.websocket.v1`` with HTTP 400), reads the
serverInfo (name, capabilities), the advertised channels (topic, encoding, schema: inline in each
channel in v1, by ``schemaId`` from a ``schemas`` list in v1.1), subscribes by channel id, and decodes
the binary frames the server sends:

- opcode 1, message data: u32 subscription id, u64 log time [ns], payload;
- opcode 2, time: u64 [ns] (the server's Time capability, ``broadcast_time``);

all little-endian. Payloads are decoded with the schema the server advertised: protobuf (the SDK's
schemas are FileDescriptorSets, base64 in the advertise) through google.protobuf's descriptor pool, or
JSON. Every wait is bounded in time and in frames read; nothing here retries forever.
"""

from __future__ import annotations

import base64
import json
import struct
import time
from collections.abc import Callable, Iterable
from contextlib import ExitStack
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA = 1
OP_TIME = 2
_MSG_HDR = struct.Struct("<BIQ")  # opcode, subscription id, log time
_TIME = struct.Struct("<BQ")


@dataclass(frozen=True)
class ChannelInfo:
    id: int
    topic: str
    encoding: str  # the messages' ("protobuf", "json", ...)
    schema_name: str
    schema_encoding: str  # "protobuf", "jsonschema", ...
    schema: bytes  # protobuf: a FileDescriptorSet; jsonschema: the schema's JSON text (may be empty)


@dataclass(frozen=True)
class MessageData:
    subscription_id: int
    channel: ChannelInfo
    log_time_ns: int
    payload: bytes


@dataclass
class Received:
    """What the client has seen so far (in order of arrival within each list)."""

    server_info: dict[str, Any] | None = None
    messages: list[MessageData] = field(default_factory=list)
    times_ns: list[int] = field(default_factory=list)
    other: list[Any] = field(default_factory=list)  # status, unadvertise, ... as received


@lru_cache(maxsize=64)
def protobuf_class(schema_name: str, schema: bytes) -> type:
    """The message class of ``schema_name`` in a FileDescriptorSet (a pool of its own per schema)."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema)
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    for _ in range(len(pending) + 1):  # in dependency order, whatever the set's order (bounded)
        left = []
        for f in pending:
            try:
                pool.Add(f)
            except (TypeError, KeyError):  # a dependency not added yet
                left.append(f)
        if not left:
            break
        pending = left
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def decode_payload(channel: ChannelInfo, payload: bytes) -> Any:
    """A message of this channel: a protobuf message object, or the JSON value."""
    if channel.encoding == "protobuf":
        return protobuf_class(channel.schema_name, channel.schema).FromString(payload)
    if channel.encoding == "json":
        return json.loads(payload)
    raise ValueError(f"{channel.topic}: no decoder for encoding {channel.encoding!r}")


class FoxgloveClient:
    """One connection. ``with FoxgloveClient(url) as c: c.wait_for_topics([...]); c.subscribe(...)``."""

    def __init__(self, url: str, subprotocol: str = SUBPROTOCOL, open_timeout_s: float = 5.0) -> None:
        self._stack = ExitStack()  # websockets 17 wants connect() entered as a context manager
        self.ws = self._stack.enter_context(connect(url, subprotocols=[subprotocol], open_timeout=open_timeout_s,
                                                    max_size=None, close_timeout=2.0))
        self.subprotocol = self.ws.subprotocol
        self.channels: dict[int, ChannelInfo] = {}
        self.subscriptions: dict[int, int] = {}  # subscription id -> channel id
        self.received = Received()
        self._next_sub = 1

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stack.close()

    # --- reading ------------------------------------------------------------------------------------------
    def _handle_text(self, text: str) -> None:
        msg = json.loads(text)
        op = msg.get("op")
        if op == "serverInfo":
            self.received.server_info = msg
        elif op == "advertise":
            schemas = {s["id"]: s for s in msg.get("schemas", [])}  # v1.1: shared schemas, by id
            for ch in msg["channels"]:
                if "schemaId" in ch:
                    s = schemas[ch["schemaId"]]
                    name, enc, data = s["name"], s.get("encoding", ""), s.get("data", "")
                else:
                    name, enc, data = ch.get("schemaName", ""), ch.get("schemaEncoding", ""), ch.get("schema", "")
                binary = enc in ("protobuf", "flatbuffer", "ros2idl") or ch["encoding"] in ("protobuf", "flatbuffer")
                raw = base64.b64decode(data) if binary else data.encode()
                self.channels[ch["id"]] = ChannelInfo(ch["id"], ch["topic"], ch["encoding"], name, enc, raw)
        elif op == "unadvertise":
            for cid in msg.get("channelIds", []):
                self.channels.pop(cid, None)
            self.received.other.append(msg)
        else:
            self.received.other.append(msg)

    def _handle_binary(self, data: bytes) -> None:
        op = data[0]
        if op == OP_MESSAGE_DATA:
            _, sub, log_time = _MSG_HDR.unpack_from(data)
            cid = self.subscriptions.get(sub)
            if cid is not None and cid in self.channels:
                self.received.messages.append(MessageData(sub, self.channels[cid], log_time,
                                                          bytes(data[_MSG_HDR.size:])))
        elif op == OP_TIME:
            self.received.times_ns.append(_TIME.unpack_from(data)[1])
        else:
            self.received.other.append(("binary", op, len(data)))

    def poll(self, timeout_s: float) -> bool:
        """Read and handle at most one frame within timeout_s; False if none came."""
        try:
            frame = self.ws.recv(timeout=max(0.0, timeout_s))
        except TimeoutError:
            return False
        if isinstance(frame, str):
            self._handle_text(frame)
        else:
            self._handle_binary(frame)
        return True

    def wait_until(self, done: Callable[[], bool], timeout_s: float = 5.0, max_frames: int = 100_000) -> bool:
        """Read frames until done() (checked before each), timeout_s elapsed or max_frames read."""
        deadline = time.monotonic() + timeout_s
        for _ in range(max_frames):
            if done():
                return True
            left = deadline - time.monotonic()
            if left <= 0.0:
                break
            self.poll(min(left, 0.5))
        return done()

    def wait_for_topics(self, topics: Iterable[str], timeout_s: float = 5.0) -> dict[str, ChannelInfo]:
        """The server info and the channels of these topics, read within timeout_s (AssertionError if not)."""
        want = set(topics)
        ok = self.wait_until(lambda: self.received.server_info is not None
                             and want <= {c.topic for c in self.channels.values()}, timeout_s)
        if not ok:
            have = sorted(c.topic for c in self.channels.values())
            raise AssertionError(f"not advertised within {timeout_s} s: {sorted(want - set(have))} (have {have})")
        return {c.topic: c for c in self.channels.values() if c.topic in want}

    # --- subscribing --------------------------------------------------------------------------------------
    def subscribe(self, channel_ids: Iterable[int]) -> dict[int, int]:
        """Subscribe to these channels; returns {subscription id: channel id} of this call."""
        subs = {}
        for cid in channel_ids:
            subs[self._next_sub] = cid
            self._next_sub += 1
        self.subscriptions.update(subs)
        self.ws.send(json.dumps({"op": "subscribe",
                                 "subscriptions": [{"id": s, "channelId": c} for s, c in subs.items()]}))
        return subs

    def unsubscribe(self, subscription_ids: Iterable[int]) -> None:
        ids = list(subscription_ids)
        self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": ids}))
        for s in ids:
            self.subscriptions.pop(s, None)

    def messages_on(self, topic: str) -> list[MessageData]:
        return [m for m in self.received.messages if m.channel.topic == topic]

    def decoded(self, topic: str) -> list[tuple[int, Any]]:
        """(log time [ns], decoded message) of every message received on a topic."""
        return [(m.log_time_ns, decode_payload(m.channel, m.payload)) for m in self.messages_on(topic)]
