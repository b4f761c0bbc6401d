"""The planner's handling of the policies it discovers: what each graph poll, description,
weights message, action and liveliness event does to their ``registry.PolicyRecord``, which
log lines and problems that raises, which subscriptions to make or drop, and when the
/planner/policies listing changes. A plain class: ``planner_node`` makes the subscriptions,
publishes and reports what it returns, in order.

A policy is found by its /policy/<name>/description topic. A listed one is subscribed to
(description, weights, action); an unlisted one is never subscribed to and is reported once
while it stays in the graph. From the latched weights a *mirror* of the policy is built for the
rollouts (``decode_checkpoint`` verifies the digest, layout and scenario; a bad one is refused
with a problem). A policy whose action and description topics both have no publisher left the
graph and is dropped.

Each node that publishes a policy's description is watched: the planner subscribes to its
``<node>/transition_event`` (lifecycle_msgs/TransitionEvent), and an event whose goal state is
not ``active`` makes the policy not usable at once (state ``inactive``, the reason naming the
transition); one whose goal is ``active`` makes it usable again (``registry.PolicyRecord``).
The node's get_state service is asked too, once its events can arrive and again at each graph
poll while the policy is inactive: an event published before the planner's subscription matched
is never delivered, and an answer can arrive after a newer event.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from std_msgs.msg import UInt8MultiArray

from contingency_msgs.msg import PolicyAction
from contingency_msgs.msg import PolicyDescription as PolicyDescriptionMsg

from ..scenario import Scenario
from . import topics
from .arbitration import bounded_put
from .convert import (
    MessageError,
    ServedAction,
    parse_action,
    parse_description,
    parse_weights,
)
from .diagnostics import ERROR, WARN
from .effects import Log, Problem
from .registry import Decoder, DescriptionError, PolicyDescription, PolicyRecord, PolicyRegistry


@dataclass(frozen=True)
class Subscribe:
    """Subscribe to the policy's weights, actions and description."""

    record: PolicyRecord


@dataclass(frozen=True)
class Unsubscribe:
    """Drop every subscription of the policy ``name``."""

    name: str


@dataclass(frozen=True)
class Listing:
    """Publish /planner/policies: ``PolicyRegistry.listing``, without its wall time."""

    listing: dict[str, Any]


@dataclass(frozen=True)
class Watch:
    """Subscribe to the lifecycle transition events of ``node`` (its fully qualified name),
    which publishes the description of ``record``."""

    record: PolicyRecord
    node: str


Effect = Problem | Log | Subscribe | Unsubscribe | Listing | Watch

ACTIVE_STATE = 3      # lifecycle_msgs/State PRIMARY_STATE_ACTIVE


@dataclass(frozen=True)
class GraphView:
    """What a poll of the ROS graph shows: every topic with its types, the publisher count of
    each policy topic, the endpoint GIDs of each policy action topic's publishers, the fully
    qualified names of the nodes publishing each description topic (a topic missing from a
    mapping has none)."""

    topics: Sequence[tuple[str, Sequence[str]]]
    publishers: Mapping[str, int] = field(default_factory=dict)
    action_gids: Mapping[str, Sequence[bytes]] = field(default_factory=dict)
    description_nodes: Mapping[str, Sequence[str]] = field(default_factory=dict)


def checkpoint_decoder(scenario: Scenario, allow_other_scenario: bool) -> Decoder:
    """The registry's decoder: ``decode_checkpoint`` against the planner's scenario (a
    checkpoint of another scenario digest only with ``allow_other_scenario``)."""

    def decode(weights: bytes, metadata: Mapping[str, Any], what: str) -> tuple[str, Any]:
        from ..checkpoint import decode_checkpoint

        ckpt = decode_checkpoint(weights, json.dumps(metadata), scenario, allow_other_scenario,
                                 what)
        return ckpt.digest, ckpt.policy()

    return decode


class PolicyTracker:
    """The registry of the planner's policies, fed by hand. Every method takes the monotonic
    time and returns the effects, in order."""

    def __init__(self, registry: PolicyRegistry, max_weights_bytes: int, n_actions: int
                 ) -> None:
        self.registry = registry
        self.max_weights_bytes = max_weights_bytes
        self.n_actions = n_actions
        self._resets_logged: dict[str, int] = {}
        self._published = ""
        self._logged_usable: list[str] | None = None
        self.watched: dict[str, set[str]] = {}      # policy -> nodes whose events it follows

    def usable(self, now: float) -> list[PolicyRecord]:
        return self.registry.usable(now)

    # ------------------------------------------------------------------------ the graph
    def poll(self, graph: GraphView, now: float) -> list[Effect]:
        """Subscribe to listed policies newly described in the graph, report unlisted ones,
        note each record's action publishers and drop those that left."""
        out: list[Effect] = []
        unlisted: list[str] = []
        for topic, types in graph.topics:
            parsed = topics.parse_policy_topic(topic)
            if (parsed is None or parsed[1] != "description" or parsed[0] in self.registry
                    or topics.DESCRIPTION_TYPE not in types
                    or graph.publishers.get(topic, 0) == 0):
                continue
            if not self.registry.admits(parsed[0]):
                unlisted.append(parsed[0])      # never subscribed to: it cannot drive
                continue
            out += [Subscribe(self.registry.add(parsed[0])),
                    Log(f"discovered policy {parsed[0]}")]
        for name in self.registry.note_unlisted(unlisted):
            out.append(Problem(
                "unlisted_policy", f"policy {name} publishes "
                f"{topics.policy_topic(name, 'description')} but is not in the planner's "
                f"policies parameter ({self.registry.allowed}): ignored. Add '{name}:<role>' to "
                "it, or set allow_unlisted_policies for experiments", WARN,
                values={"policy": name}))
        for rec in list(self.registry.records.values()):
            rec.on_publishers(graph.action_gids.get(topics.policy_topic(rec.name, "action"), ()))
            out += self._log_reset(rec)
            topic = topics.policy_topic(rec.name, "description")
            described = graph.publishers.get(topic, 0)
            if rec.publishers == 0 and described == 0:
                out += self._remove(rec, "left the graph")
                continue
            watched = self.watched.setdefault(rec.name, set())
            for node in graph.description_nodes.get(topic, ()):
                if node not in watched:
                    watched.add(node)
                    out.append(Watch(rec, node))
        return out + self.publish(now)

    def _remove(self, rec: PolicyRecord, why: str) -> list[Effect]:
        self.registry.remove(rec.name)
        self._resets_logged.pop(rec.name, None)
        self.watched.pop(rec.name, None)
        return [Unsubscribe(rec.name), Log(f"policy {rec.name} {why}")]

    def resyncs(self) -> list[PolicyRecord]:
        """The records whose latched description is to be subscribed to again (a reset)."""
        return [rec for rec in list(self.registry.records.values()) if rec.take_resync()]

    def _log_reset(self, rec: PolicyRecord) -> list[Effect]:
        if rec.resets <= self._resets_logged.get(rec.name, 0):
            return []
        self._resets_logged[rec.name] = rec.resets
        return [Log(f"policy {rec.name}: {rec.reset_reason}; not usable until its current "
                    "description arrives")]

    # ------------------------------------------------------------------------- messages
    def on_liveliness(self, rec: PolicyRecord, alive_count: int, not_alive_count: int,
                      alive_count_change: int, now: float) -> list[Effect]:
        rec.on_liveliness(alive_count, not_alive_count, alive_count_change)
        return self._log_reset(rec) + self.publish(now)

    def on_description(self, rec: PolicyRecord, msg: PolicyDescriptionMsg, now: float
                       ) -> list[Effect]:
        try:
            desc = PolicyDescription.parse(
                parse_description(msg, f"policy {rec.name} description"), rec.name)
        except (MessageError, DescriptionError) as exc:
            return [Problem("bad_description", str(exc), values={"policy": rec.name})]
        rec.on_description(desc)
        out: list[Effect] = []
        if rec.disallowed is not None:
            out.append(Problem("refused_policy", rec.disallowed, ERROR,
                               values={"policy": rec.name}))
        return out + self._try_mirror(rec, now)

    def on_weights(self, rec: PolicyRecord, msg: UInt8MultiArray, now: float) -> list[Effect]:
        try:
            weights, claimed = parse_weights(msg, self.max_weights_bytes)
        except MessageError as exc:
            rec.refuse_weights(f"policy {rec.name}: {exc}")
            return [Problem("refused_weights", str(rec.refused), ERROR,
                            values={"policy": rec.name}), *self.publish(now)]
        rec.on_weights(weights, claimed)
        return self._try_mirror(rec, now)

    def _try_mirror(self, rec: PolicyRecord, now: float) -> list[Effect]:
        out: list[Effect] = []
        if rec.mirror_due():
            ok, text = rec.build_mirror(self.registry.decode)
            if ok:
                out.append(Log(f"mirrored policy {rec.name} ({rec.role}), weights "
                               f"{text[:12]}..., instance {rec.instance}"))
            else:
                out.append(Problem("refused_weights", text, ERROR, values={"policy": rec.name}))
        return out + self.publish(now)

    def on_action(self, rec: PolicyRecord, msg: PolicyAction, now: float
                  ) -> tuple[ServedAction | None, list[Effect]]:
        """The served action (kept in ``rec.actions`` by label; None: malformed) and the
        effects."""
        try:
            served = parse_action(msg, self.n_actions)
        except MessageError as exc:
            return None, [Problem("bad_action", f"policy {rec.name}: {exc}",
                                  values={"policy": rec.name})]
        resets = rec.resets
        rec.on_action(served.digest, served.instance, now)
        out: list[Effect] = []
        if rec.resets != resets:
            out = self._log_reset(rec) + self.publish(now)
        bounded_put(rec.actions, served.label, served)
        return served, out

    def on_transition(self, rec: PolicyRecord, node: str, transition: str, start: str,
                      goal: str, goal_id: int, now: float) -> list[Effect]:
        """A lifecycle transition event of ``node``, which publishes ``rec``'s description."""
        active = goal_id == ACTIVE_STATE
        why = (f"node {node}: lifecycle transition {start} -> {goal}"
               + (f" ({transition})" if transition else "")
               + ("" if active else "; not usable until it is active again"))
        if not rec.on_lifecycle(active, why):
            return []
        return [Log(f"policy {rec.name}: {why}"), *self.publish(now)]

    def on_state(self, rec: PolicyRecord, node: str, state_id: int, label: str, now: float
                 ) -> list[Effect]:
        """The answer of ``node``'s get_state service, asked when no transition event of the
        node has arrived since (``PolicyWiring`` drops answers overtaken by an event): a state
        other than active makes ``rec`` inactive, active makes it active again (an activation
        event the planner missed, or one that arrived before an older answer)."""
        active = state_id == ACTIVE_STATE
        why = f"node {node}: lifecycle state {label}" + (
            "" if active else "; not usable until it is active")
        if not rec.on_lifecycle(active, why):
            return []
        return [Log(f"policy {rec.name}: node {node} is {label}"), *self.publish(now)]

    # ---------------------------------------------------------------------- the listing
    def refresh(self, now: float) -> list[Effect]:
        """Between polls: publish again once a policy alive when last listed is not now."""
        if any(r.was_alive and not r.alive(now) for r in self.registry.records.values()):
            return self.publish(now)
        return []

    def publish(self, now: float) -> list[Effect]:
        """Report policies that lost liveliness, and the listing when it changed (with a log
        line when the usable ones changed)."""
        out: list[Effect] = [
            Problem("policy_lost", f"policy {rec.name}: action publisher lost liveliness and "
                    "no action since; dropped", values={"policy": rec.name})
            for rec in self.registry.lost(now)]
        listing = self.registry.listing(now)
        text = json.dumps(listing, sort_keys=True)
        if text != self._published:
            self._published = text
            out.append(Listing(listing))
            if listing["usable"] != self._logged_usable:
                self._logged_usable = listing["usable"]
                out.append(Log(f"usable policies: {listing['usable'] or 'none (fallback)'}"))
        return out
