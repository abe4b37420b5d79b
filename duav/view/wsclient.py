"""A Foxglove WebSocket protocol client, written from the public specification (protocol v1).

Used by the tests and the benchmark as "a viewer": it connects (offering the subprotocols
``foxglove.sdk.v1`` and ``foxglove.websocket.v1``, which carry the same v1 messages), reads
``serverInfo`` and ``advertise``, subscribes to channels and decodes each *Message Data*
frame (opcode 0x01: uint32 subscription id, uint64 receive time in ns, little endian, then
the payload) with the schema the server advertised: ``protobuf`` (a base64
``FileDescriptorSet``) or ``json`` (a JSON schema).  No Foxglove code is involved, so a
test with it checks the server against the protocol, not against itself.
"""

from __future__ import annotations

import base64
import contextlib
import json
import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
_MSG_HEAD = struct.Struct("<BIQ")  # opcode 0x01, subscription id, receive time ns


class ProtocolError(ValueError):
    """The server broke the protocol (a message this client cannot interpret)."""


def protobuf_decoder(schema_name: str, fds: bytes) -> Callable[[bytes], Any]:
    """A decoder of ``schema_name`` messages from a serialized ``FileDescriptorSet``."""
    fdset = descriptor_pb2.FileDescriptorSet.FromString(fds)
    pool = descriptor_pool.DescriptorPool()
    for f in fdset.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
    return cls.FromString


def json_decoder(_schema: bytes | str) -> Callable[[bytes], Any]:
    return lambda payload: json.loads(payload)


def decoder_for(encoding: str, schema_name: str, schema_encoding: str,
                schema: bytes) -> Callable[[bytes], Any]:
    """The payload decoder of a channel (raises :class:`ProtocolError` for an unknown one)."""
    if encoding == "protobuf" and schema_encoding == "protobuf":
        return protobuf_decoder(schema_name, schema)
    if encoding == "json":
        return json_decoder(schema)
    raise ProtocolError(f"no decoder for encoding {encoding!r} / schema {schema_encoding!r}")


@dataclass
class ChannelInfo:
    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    schema: bytes  # protobuf: the FileDescriptorSet; json: the JSON schema text

    @staticmethod
    def from_advertise(ch: dict[str, Any]) -> ChannelInfo:
        enc = ch["encoding"]
        senc = ch.get("schemaEncoding") or enc
        raw = ch.get("schema", "")
        # Binary schema encodings travel base64 encoded; text ones (jsonschema) as text.
        schema = base64.b64decode(raw) if senc in ("protobuf", "flatbuffer") else raw.encode()
        return ChannelInfo(int(ch["id"]), ch["topic"], enc, ch.get("schemaName", ""), senc,
                           schema)


@dataclass
class Received:
    channel: ChannelInfo
    recv_ns: int
    payload: bytes
    message: Any


class FoxgloveWsClient:
    """One connection to a Foxglove WebSocket server (see the module docstring)."""

    def __init__(self, url: str, timeout_s: float = 10.0) -> None:
        self._stack = contextlib.ExitStack()
        # max_queue=None: the connection's thread reads every frame as it comes, however slow
        # the caller; with a bounded queue it stops reading when the caller lags (a loaded
        # machine), the server's pongs wait behind the data and the keepalive closes the
        # connection ("1011 keepalive ping timeout")
        self.ws: ClientConnection = self._stack.enter_context(connect(
            url, subprotocols=list(SUBPROTOCOLS), open_timeout=timeout_s, max_size=None,
            max_queue=None))
        self.subprotocol = self.ws.subprotocol
        self.channels: dict[int, ChannelInfo] = {}
        self.status: list[dict[str, Any]] = []
        self._subs: dict[int, ChannelInfo] = {}
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self._next_sub = 1
        first = self._recv_json(timeout_s)
        if first.get("op") != "serverInfo":
            raise ProtocolError(f"first message is not serverInfo: {first.get('op')!r}")
        self.server_info = first

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> FoxgloveWsClient:
        return self

    def __exit__(self, *_exc: Any) -> None:
        self.close()

    def _recv_json(self, timeout_s: float) -> dict[str, Any]:
        raw = self.ws.recv(timeout=timeout_s)
        if not isinstance(raw, str):
            raise ProtocolError("expected a JSON text message")
        return json.loads(raw)

    def _on_text(self, msg: dict[str, Any]) -> None:
        op = msg.get("op")
        if op == "advertise":
            for ch in msg["channels"]:
                info = ChannelInfo.from_advertise(ch)
                self.channels[info.id] = info
        elif op == "unadvertise":
            for cid in msg["channelIds"]:
                self.channels.pop(int(cid), None)
        elif op == "status":
            self.status.append(msg)

    def wait_topics(self, topics: Iterable[str], timeout_s: float = 10.0) -> dict[str, ChannelInfo]:
        """Read until every topic in ``topics`` is advertised; returns topic -> channel."""
        want = set(topics)
        deadline = time.monotonic() + timeout_s
        while True:
            have = {c.topic: c for c in self.channels.values() if c.topic in want}
            if set(have) == want:
                return have
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"topics not advertised within {timeout_s} s: "
                                   f"{sorted(want - set(have))}")
            try:
                raw = self.ws.recv(timeout=left)
            except TimeoutError:
                continue
            if isinstance(raw, str):
                self._on_text(json.loads(raw))

    def subscribe(self, channels: Iterable[ChannelInfo]) -> None:
        subs = []
        for ch in channels:
            sid = self._next_sub
            self._next_sub += 1
            self._subs[sid] = ch
            self._decoders[sid] = decoder_for(ch.encoding, ch.schema_name, ch.schema_encoding,
                                              ch.schema)
            subs.append({"id": sid, "channelId": ch.id})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def unsubscribe_all(self) -> None:
        self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": list(self._subs)}))
        self._subs.clear()

    def receive(self, timeout_s: float, decode: bool = True) -> Received | None:
        """The next data message (None at the timeout); text messages are handled on the way."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            try:
                raw = self.ws.recv(timeout=left)
            except TimeoutError:
                return None
            if isinstance(raw, str):
                self._on_text(json.loads(raw))
                continue
            if not raw or raw[0] != 0x01:
                continue  # time (0x02) and other binary ops are not data
            if len(raw) < _MSG_HEAD.size:
                raise ProtocolError(f"message data of {len(raw)} bytes")
            _, sid, recv_ns = _MSG_HEAD.unpack_from(raw, 0)
            ch = self._subs.get(sid)
            if ch is None:
                continue  # a message in flight for a subscription we dropped
            payload = bytes(raw[_MSG_HEAD.size:])
            msg = self._decoders[sid](payload) if decode else None
            return Received(ch, recv_ns, payload, msg)

    def collect(self, duration_s: float, decode: bool = True,
                until: Callable[[dict[str, list[Received]]], bool] | None = None,
                check_every_s: float = 0.2) -> dict[str, list[Received]]:
        """Every data message for ``duration_s`` (or until ``until(got)``), by topic.

        ``until`` is asked at most every ``check_every_s`` (and at the end), so a check that
        looks at everything received so far costs O(n) per check, not O(n^2) in all."""
        got: dict[str, list[Received]] = {}
        deadline = time.monotonic() + duration_s
        next_check = 0.0
        while (left := deadline - time.monotonic()) > 0:
            try:
                r = self.receive(min(left, check_every_s), decode)
            except ConnectionClosed:
                break
            if r is not None:
                got.setdefault(r.channel.topic, []).append(r)
            if until is not None and time.monotonic() >= next_check:
                if until(got):
                    break
                next_check = time.monotonic() + check_every_s
        return got
