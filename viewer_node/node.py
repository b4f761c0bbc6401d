"""viewer_node: the stack served live to Foxglove over the Foxglove WebSocket protocol.

It subscribes raw (serialized bytes, never decoded) to /sim/markers, /tf, /tf_static,
/sim/ego_odom, /planner/decision, /sim/episode and /diagnostics and forwards each message's CDR
bytes on a Foxglove channel of the same topic, encoding ``cdr``, whose schema is the type's
``ros2msg`` text as rosbag2 stores it (``contingency_ros.bag.msgdefs``): Foxglove decodes them
as it does a bag, and its 3D panel places each marker by the frames of /tf and /tf_static.
From each /planner/decision it also derives one JSON message on /view/belief
(``viewer_node.belief``): the belief p(aggressive) of each track and each policy's estimated
collision rate, for the Plot panel. That decode is skipped while no client subscribes to it.

The server is ``foxglove-sdk``'s (``pip install 'contingency_ros[view]'``), on ``host:port``
(default 127.0.0.1:8765). The protocol has no authentication: anyone who can reach the port
reads every forwarded topic, so the default serves this computer only; ``host:=0.0.0.0``
serves the network (docs/view.md). Each log time is the wall time the viewer received the
message: Foxglove's live timeline runs on it.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import foxglove
from foxglove import Channel, Context, Schema
from foxglove.websocket import ChannelView, Client, ServerListener, WebSocketServer
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from contingency_msgs.msg import PlannerDecision
from contingency_ros.bag.errors import BagError
from contingency_ros.bag.msgdefs import MessageDefinitions
from contingency_ros.bag.replay import message_class
from contingency_ros.ros import qos, topics
from contingency_ros.ros.convert import parse_decision
from contingency_ros.ros.diagnostics import OK, Diagnostics
from contingency_ros.ros.runtime import ParameterError, declare, describe, guarded

from .belief import BELIEF_SCHEMA, BELIEF_TOPIC, belief_message

DEFAULT_PORT = 8765
# The topics forwarded and the QoS each is subscribed with (the publishers' own profiles:
# the latched episode events reach a client that connects mid-run).
FORWARDED = {
    topics.MARKERS: qos.MARKERS,
    topics.TF: qos.TF,                  # the markers' frames: Foxglove's 3D panel places
    topics.TF_STATIC: qos.TF_STATIC,    # each vehicle's box by them
    topics.EGO_ODOM: qos.STATE,
    topics.DECISION: qos.DECISION,
    topics.EPISODE: qos.EPISODE,
    topics.DIAGNOSTICS: qos.DIAGNOSTICS,
}


class _Subscriptions(ServerListener):
    """Counts client subscriptions per channel (the server calls these from its own thread)."""

    def __init__(self) -> None:
        super().__init__()
        self._lock = threading.Lock()
        self.by_channel: dict[int, set[int]] = {}
        self.clients_seen: set[int] = set()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self.by_channel.setdefault(channel.id, set()).add(client.id)
            self.clients_seen.add(client.id)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self.by_channel.get(channel.id, set()).discard(client.id)

    def clients(self) -> int:
        """Clients subscribed to at least one channel now."""
        with self._lock:
            return len(set().union(*self.by_channel.values())) if self.by_channel else 0

    def subscriptions(self) -> int:
        with self._lock:
            return sum(len(c) for c in self.by_channel.values())


class ViewerNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("viewer_node", **kwargs)
        self.host: str = declare(self, "host", "127.0.0.1", describe(
            "Address the WebSocket server binds: 127.0.0.1 serves this computer only; 0.0.0.0 "
            "every interface (the protocol has no authentication).", read_only=True))
        self.port: int = declare(self, "port", DEFAULT_PORT, describe(
            "TCP port of the WebSocket server; 0 = any free port (logged).",
            read_only=True, int_range=(0, 65535)))
        self.summary_period_s: float = declare(self, "summary_period_s", 5.0, describe(
            "Wall s between status summaries on /diagnostics.", float_range=(0.1, 3600.0)))
        self.diag = Diagnostics(self)

        self.fox_context = Context()
        definitions = MessageDefinitions()
        self.channels: dict[str, Channel] = {}
        self.forwarded: dict[str, int] = dict.fromkeys(FORWARDED, 0)
        for topic, profile in FORWARDED.items():
            type_name = topics.TOPIC_TYPES[topic]
            try:
                schema = definitions.schema_text(type_name)
            except BagError as exc:
                raise ParameterError(f"cannot serve {topic}: {exc}") from None
            self.channels[topic] = Channel(
                topic, message_encoding="cdr", context=self.fox_context,
                schema=Schema(name=type_name, encoding="ros2msg", data=schema.encode("utf-8")))
            self.create_subscription(message_class(type_name), topic,
                                     guarded(self, self._forwarder(topic), f"forward({topic})"),
                                     profile, raw=True)
        self.belief = Channel(BELIEF_TOPIC, schema=BELIEF_SCHEMA, context=self.fox_context)
        self.beliefs = 0

        self.listener = _Subscriptions()
        try:
            self.server: WebSocketServer | None = foxglove.start_server(
                name="contingency_ros", host=self.host, port=self.port, context=self.fox_context,
                server_listener=self.listener)
        except Exception as exc:     # the SDK raises its own error types (address in use...)
            raise ParameterError(
                f"cannot serve on ws://{self.host}:{self.port}: {exc}. Is another viewer (or "
                "foxglove_bridge) running? Pick another port with port:=N "
                "(contingency-stack --view-port N)") from None
        self.bound_port = self.server.port
        self.next_summary = time.monotonic() + self.summary_period_s
        self.get_logger().info(
            f"serving {', '.join(FORWARDED)} and {BELIEF_TOPIC} to Foxglove on "
            f"ws://{self.host}:{self.bound_port}")

    # -------------------------------------------------------------------------- messages
    def _forwarder(self, topic: str) -> Any:
        channel = self.channels[topic]
        is_decision = topic == topics.DECISION

        def forward(data: bytes) -> None:
            now_ns = time.time_ns()
            channel.log(data, log_time=now_ns)
            self.forwarded[topic] += 1
            if is_decision and self.belief.has_sinks():
                self._log_belief(data, now_ns)

        forward.__name__ = f"forward_{topic.strip('/').replace('/', '_')}"
        return forward

    def _log_belief(self, data: bytes, now_ns: int) -> None:
        try:
            decision = parse_decision(deserialize_message(data, PlannerDecision))
            message = belief_message(decision)
        except (ValueError, KeyError, TypeError, RuntimeError) as exc:
            # Bad input from another node (forwarded as it came, refused for the plot).
            self.diag.problem("bad_decision", f"{topics.DECISION}: {type(exc).__name__}: {exc}")
            return
        self.belief.log(message, log_time=now_ns)
        self.beliefs += 1

    # ------------------------------------------------------------------------- the loop
    def wake_timeout_s(self) -> float:
        return self.next_summary - time.monotonic()

    def on_wake(self) -> None:
        now = time.monotonic()
        if now < self.next_summary:
            return
        self.next_summary = now + self.summary_period_s
        self.diag.summary(OK, f"serving ws://{self.host}:{self.bound_port}", {
            "port": self.bound_port, "clients": self.listener.clients(),
            "subscriptions": self.listener.subscriptions(), "beliefs": self.beliefs,
            **{f"forwarded.{t}": n for t, n in self.forwarded.items()}})

    def destroy_node(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None
        super().destroy_node()
