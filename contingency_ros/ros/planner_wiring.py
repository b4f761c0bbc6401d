"""The planner's subscriptions to the policies it tracks: per policy its weights, actions (with
the liveliness events), latched description and the lifecycle transition events of each node
that publishes the description; and the view of the ROS graph that ``PolicyTracker.poll``
reads. ``planner_node`` owns one while configured and hands what arrives to its
``PolicyTracker``; the effects go back through ``apply``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from lifecycle_msgs.msg import TransitionEvent
from lifecycle_msgs.srv import GetState
from rclpy.client import Client
from rclpy.event_handler import QoSLivelinessChangedInfo, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.subscription import Subscription
from std_msgs.msg import UInt8MultiArray

from contingency_msgs.msg import PolicyAction
from contingency_msgs.msg import PolicyDescription as PolicyDescriptionMsg

from . import qos, topics
from .convert import ServedAction
from .planner_policies import GraphView, PolicyTracker
from .registry import PolicyRecord
from .runtime import guarded

# rcl_lifecycle publishes transition events reliable and volatile.
TRANSITION_EVENTS = QoSProfile(depth=10)
# A get_state request unanswered this long is given up on and sent again (a response the
# server wrote before it matched the planner's reader is never delivered).
STATE_ANSWER_TIMEOUT_S = 5.0


def node_name(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


@dataclass
class WatchedNode:
    """A node that publishes ``record``'s description: its transition events and get_state."""

    record: PolicyRecord
    node: str
    events: Subscription
    client: Client
    events_seen: int = 0          # transition events received
    asked: bool = False           # get_state answered at least once
    requests: int = 0             # get_state requests sent
    pending: tuple[int, int, float] | None = None   # outstanding: request, events_seen, sent


class PolicyWiring:
    def __init__(self, node: Node, tracker: PolicyTracker, lease_s: float,
                 apply: Callable[[Iterable[Any]], None],
                 on_served: Callable[[PolicyRecord, ServedAction], None]) -> None:
        self.node, self.tracker, self.lease_s = node, tracker, lease_s
        self.apply, self.on_served = apply, on_served
        self.subscriptions_of: dict[str, dict[str, Subscription]] = {}
        self.watched: list[WatchedNode] = []

    def graph(self) -> GraphView:
        n = self.node
        names = n.get_topic_names_and_types()
        policy = [t for t, _ in names if topics.parse_policy_topic(t) is not None]
        return GraphView(
            names, {t: n.count_publishers(t) for t in policy},
            {t: [bytes(i.endpoint_gid) for i in n.get_publishers_info_by_topic(t)]
             for t in policy if t.endswith("/action")},
            {t: sorted({node_name(i.node_namespace, i.node_name)
                        for i in n.get_publishers_info_by_topic(t)})
             for t in policy if t.endswith("/description")})

    def subscribe(self, rec: PolicyRecord) -> None:
        now, tracker, n = time.monotonic, self.tracker, self.node

        def on_liveliness(info: QoSLivelinessChangedInfo) -> None:
            self.apply(tracker.on_liveliness(
                rec, int(info.alive_count), int(info.not_alive_count),
                int(info.alive_count_change), now()))

        def on_weights(msg: UInt8MultiArray) -> None:
            self.apply(tracker.on_weights(rec, msg, now()))

        def on_action(msg: PolicyAction) -> None:
            served, effects = tracker.on_action(rec, msg, now())
            self.apply(effects)
            if served is not None:
                self.on_served(rec, served)

        events = SubscriptionEventCallbacks(liveliness=guarded(n, on_liveliness))
        self.subscriptions_of[rec.name] = {
            "weights": n.create_subscription(
                UInt8MultiArray, topics.policy_topic(rec.name, "weights"),
                guarded(n, on_weights), qos.LATCHED),
            "action": n.create_subscription(
                PolicyAction, topics.policy_topic(rec.name, "action"), guarded(n, on_action),
                qos.action_subscription(self.lease_s), event_callbacks=events),
        }
        self.subscribe_description(rec)

    def subscribe_description(self, rec: PolicyRecord) -> None:
        """(Re)subscribe to the latched description: a new subscription receives the latest one
        of every live publisher, i.e. the serving process's."""
        subs = self.subscriptions_of[rec.name]
        if "description" in subs:
            self.node.destroy_subscription(subs.pop("description"))

        def on_description(msg: PolicyDescriptionMsg) -> None:
            self.apply(self.tracker.on_description(rec, msg, time.monotonic()))

        subs["description"] = self.node.create_subscription(
            PolicyDescriptionMsg, topics.policy_topic(rec.name, "description"),
            guarded(self.node, on_description), qos.LATCHED)

    def watch(self, rec: PolicyRecord, node: str) -> None:
        """Follow the lifecycle transition events of ``node`` (fully qualified), and ask its
        get_state (``ask_states``): a node deactivated before the planner found it sends no
        event, while its latched description still arrives; and an event published before this
        subscription matched is never delivered."""
        entry: WatchedNode

        def on_transition(msg: TransitionEvent) -> None:
            entry.events_seen += 1
            self.apply(self.tracker.on_transition(
                rec, node, str(msg.transition.label), str(msg.start_state.label),
                str(msg.goal_state.label), int(msg.goal_state.id), time.monotonic()))

        events = self.node.create_subscription(TransitionEvent, f"{node}/transition_event",
                                               guarded(self.node, on_transition),
                                               TRANSITION_EVENTS)
        client = self.node.create_client(GetState, f"{node}/get_state")
        entry = WatchedNode(rec, node, events, client)
        self.subscriptions_of[rec.name][f"transition_event {node}"] = events
        self.watched.append(entry)

    def ask_states(self) -> None:
        """Call get_state of each watched node with no request outstanding: first once its
        service is discovered and its transition events publisher matched, then again while
        its policy is inactive. An answer is applied only if no transition event of the node
        arrived after the request went out (the event is newer)."""
        now = time.monotonic()
        for entry in self.watched:
            if entry.pending is not None and now - entry.pending[2] < STATE_ANSWER_TIMEOUT_S:
                continue
            if not entry.client.service_is_ready():
                continue
            if entry.asked and entry.record.inactive is None:
                continue
            if not entry.asked and entry.events.get_publisher_count() == 0:
                continue
            entry.requests += 1
            entry.pending = (entry.requests, entry.events_seen, now)

            def on_state(future: Any, entry: WatchedNode = entry,
                         request: int = entry.requests) -> None:
                if entry.pending is None or entry.pending[0] != request:
                    return              # given up on (a newer request went out)
                events_then, entry.pending = entry.pending[1], None
                result = future.result()
                if result is None or events_then != entry.events_seen \
                        or entry not in self.watched:
                    return
                entry.asked = True
                self.apply(self.tracker.on_state(
                    entry.record, entry.node, int(result.current_state.id),
                    str(result.current_state.label), time.monotonic()))

            entry.client.call_async(GetState.Request()).add_done_callback(
                guarded(self.node, on_state))

    def unsubscribe(self, name: str) -> None:
        for sub in self.subscriptions_of.pop(name, {}).values():
            self.node.destroy_subscription(sub)
        for entry in self.watched:
            if entry.record.name == name:
                self.node.destroy_client(entry.client)
        self.watched = [e for e in self.watched if e.record.name != name]

    def close(self) -> None:
        for name in list(self.subscriptions_of):
            self.unsubscribe(name)
