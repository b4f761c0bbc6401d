"""A small client of the Foxglove WebSocket protocol (v1), written to the published
specification (github.com/foxglove/ws-protocol, ``docs/spec.md``), not to our server:
test/test_viewer.py and bench/viewer.py check viewer_node with it.

It offers the subprotocols ``foxglove.sdk.v1`` and ``foxglove.websocket.v1``, as the Foxglove app
does: servers built on the Foxglove SDK (foxglove-sdk 0.30 here, foxglove_bridge 3.x) accept
only the first, whose framing is v1's; older servers only the second. It never offers
``foxglove.sdk.v1.1`` (advertise with a schema table).

What it speaks: the server's JSON ``serverInfo``, ``status``, ``advertise`` and
``unadvertise`` ops; the client's ``subscribe`` and ``unsubscribe``; binary server frames of
opcode 0x01 (Message Data: ``u32`` subscription id, ``u64`` receive time [ns], payload, little
endian) and 0x02 (Time). Needs the ``websockets`` package (``pip install websockets``).
"""

from __future__ import annotations

import json
import struct
import time
from dataclasses import dataclass, field
from typing import Any

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
OP_MESSAGE_DATA = 0x01
OP_TIME = 0x02
_MESSAGE_HEADER = struct.Struct("<BIQ")     # opcode, subscription id, receive time [ns]


class ProtocolError(RuntimeError):
    """The server sent something the specification does not allow."""


@dataclass(frozen=True)
class AdvertisedChannel:
    """One channel of an ``advertise`` op, as the specification names its fields."""

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema: str
    schema_encoding: str | None

    @classmethod
    def parse(cls, d: dict[str, Any]) -> AdvertisedChannel:
        try:
            return cls(int(d["id"]), str(d["topic"]), str(d["encoding"]), str(d["schemaName"]),
                       str(d["schema"]), d.get("schemaEncoding"))
        except (KeyError, TypeError, ValueError) as exc:
            raise ProtocolError(f"advertised channel {d!r}: {exc}") from None


@dataclass(frozen=True)
class MessageData:
    subscription_id: int
    channel: AdvertisedChannel
    receive_time_ns: int
    payload: bytes


@dataclass
class FoxgloveClient:
    """A connection to ``url`` (``ws://host:port``); ``receive()`` handles one frame."""

    url: str
    open_timeout_s: float = 10.0
    server_info: dict[str, Any] | None = None
    channels: dict[int, AdvertisedChannel] = field(default_factory=dict)
    statuses: list[dict[str, Any]] = field(default_factory=list)
    subscriptions: dict[int, int] = field(default_factory=dict)   # subscription id -> channel
    unknown_subscription_frames: int = 0

    def __post_init__(self) -> None:
        from websockets.sync.client import connect
        from websockets.typing import Subprotocol

        # Entered as a context manager: websockets >= 17.1 warns about a bare connection.
        self.ws = connect(self.url, subprotocols=[Subprotocol(p) for p in SUBPROTOCOLS],
                          open_timeout=self.open_timeout_s, max_size=None,
                          compression=None).__enter__()
        if self.ws.subprotocol not in SUBPROTOCOLS:
            self.ws.close()
            raise ProtocolError(f"server chose subprotocol {self.ws.subprotocol!r}, "
                                f"expected one of {SUBPROTOCOLS}")
        self._next_sub = 1

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------------- receiving
    def receive(self, timeout_s: float) -> MessageData | None:
        """One frame: JSON ops update ``server_info``, ``channels``, ``statuses``; a Message
        Data frame of one of our subscriptions is returned. None on timeout or other frames."""
        try:
            frame = self.ws.recv(timeout=timeout_s)
        except TimeoutError:
            return None
        if isinstance(frame, str):
            self._on_json(json.loads(frame))
            return None
        if not frame:
            raise ProtocolError("empty binary frame")
        if frame[0] == OP_MESSAGE_DATA:
            if len(frame) < _MESSAGE_HEADER.size:
                raise ProtocolError(f"message data frame of {len(frame)} bytes")
            _, sub_id, t_ns = _MESSAGE_HEADER.unpack_from(frame)
            channel_id = self.subscriptions.get(sub_id)
            if channel_id is None or channel_id not in self.channels:
                self.unknown_subscription_frames += 1
                return None
            return MessageData(sub_id, self.channels[channel_id], t_ns,
                               bytes(frame[_MESSAGE_HEADER.size:]))
        if frame[0] == OP_TIME:
            return None
        raise ProtocolError(f"binary frame with unknown opcode 0x{frame[0]:02x}")

    def _on_json(self, msg: dict[str, Any]) -> None:
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            for d in msg.get("channels", []):
                ch = AdvertisedChannel.parse(d)
                self.channels[ch.id] = ch
        elif op == "unadvertise":
            for cid in msg.get("channelIds", []):
                self.channels.pop(int(cid), None)
        elif op == "status":
            self.statuses.append(msg)

    def wait_for_topics(self, wanted: set[str], timeout_s: float) -> dict[str, AdvertisedChannel]:
        """Receive until ``serverInfo`` came and every topic of ``wanted`` is advertised; the
        advertised channels by topic (every one, not only the wanted)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            by_topic = {c.topic: c for c in self.channels.values()}
            if self.server_info is not None and wanted <= by_topic.keys():
                return by_topic
            self.receive(max(0.01, end - time.monotonic()))
        missing = wanted - {c.topic for c in self.channels.values()}
        raise TimeoutError(f"within {timeout_s:g} s: serverInfo "
                           f"{'received' if self.server_info else 'missing'}, topics not "
                           f"advertised: {sorted(missing)}")

    # ------------------------------------------------------------------------ sending
    def subscribe(self, channels: list[AdvertisedChannel]) -> dict[int, AdvertisedChannel]:
        """Subscribe to each channel; subscription id -> channel."""
        subs = []
        out: dict[int, AdvertisedChannel] = {}
        for ch in channels:
            sid = self._next_sub
            self._next_sub += 1
            self.subscriptions[sid] = ch.id
            subs.append({"id": sid, "channelId": ch.id})
            out[sid] = ch
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        return out

    def unsubscribe(self, subscription_ids: list[int]) -> None:
        self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": subscription_ids}))
        for sid in subscription_ids:
            self.subscriptions.pop(sid, None)


def cdr_decoder(channel: AdvertisedChannel) -> Any:
    """A decoder of a ``cdr`` channel's payloads from its advertised ``ros2msg`` schema text,
    by ``mcap_ros2`` (independent of the ROS Python message classes): bytes -> namespace."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    if channel.encoding != "cdr" or channel.schema_encoding != "ros2msg":
        raise ProtocolError(f"{channel.topic}: encoding {channel.encoding!r} schema encoding "
                            f"{channel.schema_encoding!r}, expected cdr / ros2msg")
    decoder = DecoderFactory().decoder_for("cdr", Schema(
        id=channel.id, data=channel.schema.encode("utf-8"), encoding="ros2msg",
        name=channel.schema_name))
    if decoder is None:
        raise ProtocolError(f"{channel.topic}: mcap_ros2 has no decoder for its schema")
    return decoder
