"""planner_node: hierarchical contingency planning over the policies it discovers.

It polls the ROS graph for /policy/<name>/description topics and subscribes to each policy's
description, weights and action. From the latched weights it builds a *mirror* of the policy
(``decode_checkpoint`` verifies the digest, layout and scenario; a bad one is refused with a
diagnostic) for the rollouts. Which policies are usable is ``contingency_ros.ros.registry``'s
business: a policy is usable while its action publisher is alive (QoS liveliness, so a
SIGKILLed node is dropped after one lease), its description is that of the process serving it
now (a restarted node resets it until its own description arrives) and its mirror was built
from the weights that description names. Usable policies are ordered by role (optimal,
contingency, other), then name.

For each /sim/scene (contingency_msgs/PerceivedScene: what the ego's sensors report, nothing
hidden) it runs ``HierarchicalController.act`` (estimate of the hidden state and belief update,
then batched rollouts of every usable mirror) and publishes /planner/command. It never
subscribes to /sim/ground_truth or /sim/episode. The command is
the action the chosen policy node served for this label if it arrives within
``action_deadline_s`` (wall) of the scene and agrees with the mirror; otherwise the mirror's
action (``"source": "mirror"``, with the reason). With no usable policy the safe fallback
(``SafeFallbackPolicy``) drives (``"source": "fallback"``), reported in the decision message and
on /diagnostics. These rules (scene and observation order, the observation check, which action
becomes the command) are ``contingency_ros.ros.arbitration``'s; this node is the wiring. The
controller starts afresh at the first scene of each episode, with the sampling stream
``planner_rng(seed, episode)`` of its own ``seed`` parameter; with the sim's seed, the stack in
lockstep reproduces offline H-control episode by episode.

The command is the chosen policy's action on the observation of the planner's *estimate* of
the scene (what its rollouts started from). With exact perception that is the observation the
policy nodes receive, and their served action is used; under sensor noise the estimate differs
from the raw reading, and the mirror's action on the estimate is (``"source": "mirror"``).
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Mapping
from typing import Any

import numpy as np
from geometry_msgs.msg import AccelStamped
from rclpy.event_handler import QoSLivelinessChangedInfo, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from rclpy.subscription import Subscription
from std_msgs.msg import Float32MultiArray, UInt8MultiArray

from contingency_msgs.msg import PerceivedScene, PlannerDecision, PlannerPolicies, PolicyAction
from contingency_msgs.msg import PolicyDescription as PolicyDescriptionMsg
from contingency_ros.controller import HierarchicalController
from contingency_ros.episodes import episode_initial_state, planner_rng
from contingency_ros.perception import Perception
from contingency_ros.planner import ContingencyPlanner
from contingency_ros.ros import qos, topics
from contingency_ros.ros.arbitration import (
    CommandArbiter,
    ObservationCheck,
    Pending,
    Planned,
    SceneOrder,
    Verdict,
    bounded_put,
)
from contingency_ros.ros.convert import (
    MessageError,
    Scene,
    SceneCodec,
    command_msg,
    decision_msg,
    parse_action,
    parse_description,
    parse_observation,
    parse_weights,
    planner_policies_msg,
)
from contingency_ros.ros.diagnostics import ERROR, OK, WARN, Diagnostics
from contingency_ros.ros.registry import (
    DEFAULT_POLICIES,
    POLICY_ENTRY_FORMAT,
    DescriptionError,
    PolicyDescription,
    PolicyList,
    PolicyListError,
    PolicyRecord,
    PolicyRegistry,
)
from contingency_ros.ros.runtime import (
    ParameterError,
    declare,
    describe,
    guarded,
    scenario_parameter,
)
from contingency_ros.scripted import SafeFallbackPolicy
from contingency_ros.simulator import Simulator


class PlannerNode(Node):
    scenario_path: str
    action_deadline_s: float
    graph_poll_period_s: float
    samples: int
    liveliness_lease_s: float
    max_weights_bytes: int
    seed: int
    allow_other_scenario: bool
    diagnostics_period_s: float
    allowed: PolicyList

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("planner_node", **kwargs)
        self._declare_parameters()
        self.scenario = scenario_parameter(self.scenario_path)
        self.sim = Simulator(self.scenario)
        self.codec = SceneCodec(self.scenario.ego.max_speed_mps)
        self.decision_dt_s = self.scenario.timing.decision_dt_s
        self.perception = Perception(self.sim)
        self.fallback = SafeFallbackPolicy(self.sim)
        self.controller = HierarchicalController(
            self.sim, [self.fallback], np.random.default_rng(0),
            ContingencyPlanner(self.sim, self.samples or None))
        self.diag = Diagnostics(self)
        self.pub_command = self.create_publisher(AccelStamped, topics.COMMAND, qos.STATE)
        self.pub_decision = self.create_publisher(PlannerDecision, topics.DECISION,
                                                  qos.DECISION)
        self.pub_policies = self.create_publisher(PlannerPolicies, topics.PLANNER_POLICIES,
                                                  qos.LATCHED)
        self.create_subscription(PerceivedScene, topics.SCENE, guarded(self, self._on_scene),
                                 qos.STATE)
        self.create_subscription(Float32MultiArray, topics.OBSERVATION,
                                 guarded(self, self._on_observation), qos.STATE)
        self.add_post_set_parameters_callback(self._apply_change)

        self.registry = PolicyRegistry(self.liveliness_lease_s, self._decode, self.allowed)
        self.subscriptions_of: dict[str, dict[str, Subscription]] = {}
        self._resets_logged: dict[str, int] = {}
        self.order = SceneOrder()
        self.observations = ObservationCheck(self.diag.problem)
        self.arbiter = CommandArbiter(self.observations)
        self.sources: Counter[str] = Counter()
        self.decisions = 0
        self.next_poll = 0.0
        self.next_summary = 0.0
        self._published_policies = ""
        self._logged_usable: list[str] | None = None
        self._warm_up()
        self._publish_policies(time.monotonic())
        self.get_logger().info(f"planning with M = {self.controller.planner.samples}, action "
                               f"deadline {self.action_deadline_s * 1e3:g} ms")

    # ----------------------------------------------------------------------- parameters
    def _declare_parameters(self) -> None:
        self.scenario_path = declare(self, "scenario", "", describe(
            "Scenario YAML the planner models; empty = the packaged left turn.", read_only=True))
        self.action_deadline_s = declare(self, "action_deadline_s", 0.05, describe(
            "Wall seconds after a scene to wait for the chosen node's action; then the mirror's "
            "action is used.", float_range=(0.0, 10.0)))
        self.graph_poll_period_s = declare(self, "graph_poll_period_s", 0.25, describe(
            "Wall seconds between looks at the graph for policies arriving or leaving.",
            float_range=(0.01, 10.0)))
        self.samples = declare(self, "samples", 0, describe(
            "M, configurations rolled out per policy; 0 = the scenario's planner.samples.",
            read_only=True, int_range=(0, 1_000_000)))
        self.liveliness_lease_s = declare(self, "liveliness_lease_s",
                                          qos.POLICY_LIVELINESS_REQUESTED_S, describe(
            "Liveliness lease requested on policy action topics: a policy whose node stops "
            "asserting for this long is dropped.", read_only=True, float_range=(0.05, 60.0)))
        self.max_weights_bytes = declare(self, "max_weights_bytes", 16 << 20, describe(
            "Largest weights message accepted (bytes).", read_only=True,
            int_range=(1, 1 << 30)))
        self.seed = declare(self, "seed", 0, describe(
            "Seed of the planner's own sampling stream: episode k samples with "
            "planner_rng(seed, k). Independent of the sim's seed (the same value reproduces "
            "offline H-control).", read_only=True, int_range=(0, 2**31 - 1)))
        self.allow_other_scenario = declare(self, "allow_other_scenario", False, describe(
            "Mirror checkpoints trained on another scenario digest.", read_only=True))
        self.diagnostics_period_s = declare(self, "diagnostics_period_s", 1.0, describe(
            "Wall seconds between status summaries on /diagnostics.",
            float_range=(0.05, 3600.0)))
        entries = declare(self, "policies", list(DEFAULT_POLICIES), describe(
            f"The policies allowed to drive, one '{POLICY_ENTRY_FORMAT}' entry each (role: "
            "optimal, contingency or other; sha256prefix: 8 to 64 hex digits the weights' "
            "digest must start with). An unlisted policy is ignored, a listed one declaring "
            "another role or weights is refused.", read_only=True))
        allow_unlisted = declare(self, "allow_unlisted_policies", False, describe(
            "Experiments only: mirror and plan with policies not in 'policies' too, with the "
            "role they declare (listed ones are still checked).", read_only=True))
        try:
            self.allowed = PolicyList.parse(entries, allow_unlisted)
        except PolicyListError as exc:
            raise ParameterError(f"parameter 'policies': {exc}") from None

    def _apply_change(self, params: list[Parameter]) -> None:
        for p in params:
            if p.name in ("action_deadline_s", "graph_poll_period_s", "diagnostics_period_s"):
                setattr(self, p.name, float(p.value))

    def _warm_up(self) -> None:
        """Compile and allocate before the first real decision (numba, first serialisation)."""
        state = episode_initial_state(self.sim, 0, 0)
        rng = np.random.default_rng(0)
        self.controller.act(self.perception.sense(state, rng), policies=[self.fallback])
        self.sim.step(state, np.array([0]))
        self.controller.act(self.perception.sense(state, rng, 0, float(
            self.sim.accelerations_mps2[0])), policies=[self.fallback])
        self.controller.reset()
        for msg in (AccelStamped(), PlannerDecision(), PlannerPolicies()):
            serialize_message(msg)
        import contingency_ros.checkpoint  # noqa: F401 - torch loads now, not at the first mirror

    # ------------------------------------------------------------------------- policies
    def _poll_graph(self) -> None:
        now = time.monotonic()
        unlisted: list[str] = []
        for topic, types in self.get_topic_names_and_types():
            parsed = topics.parse_policy_topic(topic)
            if (parsed is None or parsed[1] != "description" or parsed[0] in self.registry
                    or topics.DESCRIPTION_TYPE not in types or self.count_publishers(topic) == 0):
                continue
            if not self.registry.admits(parsed[0]):
                unlisted.append(parsed[0])      # never subscribed to: it cannot drive
                continue
            self._add_entry(parsed[0])
        for name in self.registry.note_unlisted(unlisted):
            self.diag.problem("unlisted_policy", f"policy {name} publishes "
                              f"{topics.policy_topic(name, 'description')} but is not in the "
                              f"planner's policies parameter ({self.allowed}): ignored. Add "
                              f"'{name}:<role>' to it, or set allow_unlisted_policies for "
                              "experiments", WARN, values={"policy": name})
        for rec in list(self.registry.records.values()):
            infos = self.get_publishers_info_by_topic(topics.policy_topic(rec.name, "action"))
            rec.on_publishers(bytes(i.endpoint_gid) for i in infos)
            self._log_reset(rec)
            described = self.count_publishers(topics.policy_topic(rec.name, "description"))
            if rec.publishers == 0 and described == 0:
                self._remove_entry(rec, "left the graph")
        self._publish_policies(now)

    def _add_entry(self, name: str) -> None:
        rec = self.registry.add(name)

        def on_liveliness(info: QoSLivelinessChangedInfo) -> None:
            self._on_liveliness(rec, info)

        def on_weights(msg: UInt8MultiArray) -> None:
            self._on_weights(rec, msg)

        def on_action(msg: PolicyAction) -> None:
            self._on_action(rec, msg)

        events = SubscriptionEventCallbacks(liveliness=guarded(self, on_liveliness))
        self.subscriptions_of[name] = {
            "weights": self.create_subscription(
                UInt8MultiArray, topics.policy_topic(name, "weights"), guarded(self, on_weights),
                qos.LATCHED),
            "action": self.create_subscription(
                PolicyAction, topics.policy_topic(name, "action"), guarded(self, on_action),
                qos.action_subscription(self.liveliness_lease_s), event_callbacks=events),
        }
        self._subscribe_description(rec)
        self.get_logger().info(f"discovered policy {name}")

    def _subscribe_description(self, rec: PolicyRecord) -> None:
        """(Re)subscribe to the latched description: a new subscription receives the latest one
        of every live publisher, i.e. the serving process's."""
        subs = self.subscriptions_of[rec.name]
        if "description" in subs:
            self.destroy_subscription(subs.pop("description"))

        def on_description(msg: PolicyDescriptionMsg) -> None:
            self._on_description(rec, msg)

        subs["description"] = self.create_subscription(
            PolicyDescriptionMsg, topics.policy_topic(rec.name, "description"),
            guarded(self, on_description), qos.LATCHED)

    def _remove_entry(self, rec: PolicyRecord, why: str) -> None:
        for sub in self.subscriptions_of.pop(rec.name).values():
            self.destroy_subscription(sub)
        self.registry.remove(rec.name)
        self._resets_logged.pop(rec.name, None)
        self.get_logger().info(f"policy {rec.name} {why}")

    def _log_reset(self, rec: PolicyRecord) -> None:
        if rec.resets > self._resets_logged.get(rec.name, 0):
            self._resets_logged[rec.name] = rec.resets
            self.get_logger().info(f"policy {rec.name}: {rec.reset_reason}; not usable until "
                                   "its current description arrives")

    def _on_liveliness(self, rec: PolicyRecord, info: QoSLivelinessChangedInfo) -> None:
        rec.on_liveliness(int(info.alive_count), int(info.not_alive_count),
                          int(info.alive_count_change))
        self._log_reset(rec)
        self._publish_policies(time.monotonic())

    def _on_description(self, rec: PolicyRecord, msg: PolicyDescriptionMsg) -> None:
        try:
            desc = PolicyDescription.parse(
                parse_description(msg, f"policy {rec.name} description"), rec.name)
        except (MessageError, DescriptionError) as exc:
            self.diag.problem("bad_description", str(exc), values={"policy": rec.name})
            return
        rec.on_description(desc)
        if rec.disallowed is not None:
            self.diag.problem("refused_policy", rec.disallowed, ERROR,
                              values={"policy": rec.name})
        self._try_mirror(rec)

    def _on_weights(self, rec: PolicyRecord, msg: UInt8MultiArray) -> None:
        try:
            weights, claimed = parse_weights(msg, self.max_weights_bytes)
        except MessageError as exc:
            rec.refuse_weights(f"policy {rec.name}: {exc}")
            self.diag.problem("refused_weights", str(rec.refused), ERROR,
                              values={"policy": rec.name})
            self._publish_policies(time.monotonic())
            return
        rec.on_weights(weights, claimed)
        self._try_mirror(rec)

    def _decode(self, weights: bytes, metadata: Mapping[str, Any],
                what: str) -> tuple[str, Any]:
        from contingency_ros.checkpoint import decode_checkpoint

        ckpt = decode_checkpoint(weights, json.dumps(metadata), self.scenario,
                                 self.allow_other_scenario, what)
        return ckpt.digest, ckpt.policy()

    def _try_mirror(self, rec: PolicyRecord) -> None:
        if rec.mirror_due():
            ok, text = rec.build_mirror(self._decode)
            if ok:
                self.get_logger().info(f"mirrored policy {rec.name} ({rec.role}), weights "
                                       f"{text[:12]}..., instance {rec.instance}")
            else:
                self.diag.problem("refused_weights", text, ERROR, values={"policy": rec.name})
        self._publish_policies(time.monotonic())

    def ordered_usable(self) -> list[PolicyRecord]:
        return self.registry.usable(time.monotonic())

    def _publish_policies(self, now: float) -> None:
        for rec in self.registry.lost(now):
            self.diag.problem("policy_lost", f"policy {rec.name}: action publisher lost "
                              "liveliness and no action since; dropped",
                              values={"policy": rec.name})
        listing = self.registry.listing(now)
        text = json.dumps(listing, sort_keys=True)
        if text != self._published_policies:
            self._published_policies = text
            listing["wall_time_s"] = time.time()
            self.pub_policies.publish(planner_policies_msg(listing))
            if listing["usable"] != self._logged_usable:
                self._logged_usable = listing["usable"]
                self.get_logger().info(f"usable policies: "
                                       f"{listing['usable'] or 'none (fallback)'}")

    def _on_action(self, rec: PolicyRecord, msg: PolicyAction) -> None:
        try:
            served = parse_action(msg, self.sim.n_actions)
        except MessageError as exc:
            self.diag.problem("bad_action", f"policy {rec.name}: {exc}",
                              values={"policy": rec.name})
            return
        resets = rec.resets
        rec.on_action(served.digest, served.instance, time.monotonic())
        if rec.resets != resets:
            self._log_reset(rec)
            self._publish_policies(time.monotonic())
        bounded_put(rec.actions, served.label, served)
        self._finish(self.arbiter.on_served(rec, served))

    # ---------------------------------------------------------------------- episodes, scenes
    @property
    def episode(self) -> int | None:
        """The episode of the latest scene."""
        return self.order.episode

    def _begin_episode(self, episode: int) -> None:
        self.order.begin_episode(episode)
        self.controller.reset()
        self.controller.rng = planner_rng(self.seed, episode)

    def _on_observation(self, msg: Float32MultiArray) -> None:
        try:
            label, obs = parse_observation(msg, self.sim.observation_size)
        except MessageError as exc:
            self.diag.problem("bad_observation", str(exc))
            return
        refused = self.observations.on_wire(label, obs, self.order.last_label)
        if refused is not None:
            self.diag.problem(refused.kind, refused.text)

    def _on_scene(self, msg: PerceivedScene) -> None:
        received = time.monotonic()
        try:
            scene = self.codec.parse(msg)
        except MessageError as exc:
            self.diag.problem("bad_scene", str(exc))
            return
        refused = self.order.check(scene.label, scene.stamp_ns)
        if refused is not None:
            self.diag.problem(refused.kind, refused.text)
            return
        if self.order.begins_episode(scene.label):
            self._begin_episode(scene.label.episode)
        self._decide(scene, received)

    # ------------------------------------------------------------------------- deciding
    def _decide(self, scene: Scene, received: float) -> None:
        self._finish(self.arbiter.supersede())
        self.order.take(scene.label, scene.stamp_ns)
        records = self.registry.usable(received)
        used = [Planned.of(r) for r in records]
        policies = [r.mirror for r in records]
        step = self.controller.act(scene.scene, policies=policies or [self.fallback])
        self.observations.on_scene(scene.label, self.perception.observation(scene.scene))
        chosen = used[step.policy_index] if used else None
        pending = Pending(scene, received, received + self.action_deadline_s, step, used,
                          chosen, time.monotonic(), self.action_deadline_s)
        if chosen is None:
            self.diag.problem("no_usable_policy", f"decision {scene.label}: no usable policy; "
                              "safe fallback drives", ERROR)
        self._finish(self.arbiter.open(pending))

    def _finish(self, verdict: Verdict | None) -> None:
        """Publish the command and the decision of a finished decision (None: none)."""
        if verdict is None:
            return
        p, served, source, reason = verdict.pending, verdict.served, verdict.source, \
            verdict.reason
        label = p.scene.label
        action = p.step.action
        if verdict.served_mismatch:
            self.diag.problem("served_action_mismatch", f"decision {label}: {reason}")
        accel = float(self.sim.accelerations_mps2[action])
        self.pub_command.publish(command_msg(label, p.scene.stamp_ns, accel))
        latency_ms = (time.monotonic() - p.received) * 1e3
        self.sources[source] += 1
        self.decisions += 1
        d = p.step.decision
        payload: dict[str, Any] = {
            "label": str(label), "episode": label.episode, "decision": label.decision,
            "planner_seed": self.seed, "stamp_s": p.scene.stamp_ns / 1e9,
            "policies": [{"name": e.name, "role": e.role, "weights_sha256": e.digest,
                          "instance": e.instance,
                          "collision_rate": float(d.collision_rate[i]),
                          "clear_decisions": round(float(d.clear_decisions[i]), 3)}
                         for i, e in enumerate(p.used)],
            "chosen": p.chosen.name if p.chosen is not None else "fallback",
            "source": source, "action": action, "accel_mps2": accel,
            "served_action": served.action if served is not None else None,
            "belief": [round(float(x), 6) for x in d.belief.p_aggressive()],
            "target_ids": p.step.estimate.target_id.tolist(),
            "configurations": d.configurations, "enumerated": d.enumerated,
            "rollout_decisions": d.rollout_decisions,
            "compute_time_ms": round(d.compute_time_s * 1e3, 3),
            "act_ms": round((p.planned - p.received) * 1e3, 3),
            "latency_ms": round(latency_ms, 3),
            "observation_consistent": verdict.consistent,
        }
        if p.chosen is None:
            payload["fallback_collision_rate"] = float(d.collision_rate[0])
        if reason is not None:
            payload["reason"] = reason
        self.pub_decision.publish(decision_msg(payload, p.scene.stamp_ns, self.decision_dt_s))

    # ------------------------------------------------------------------------- the loop
    def wake_timeout_s(self) -> float:
        now = time.monotonic()
        wake = min(self.next_poll, self.next_summary)
        deadline = self.arbiter.deadline()
        if deadline is not None:
            wake = min(wake, deadline)
        return min(wake, self.registry.next_expiry(now)) - now

    def on_wake(self) -> None:
        now = time.monotonic()
        self._finish(self.arbiter.expire(now))
        if now >= self.next_poll:
            self.next_poll = now + self.graph_poll_period_s
            self._poll_graph()
        elif any(r.was_alive and not r.alive(now) for r in self.registry.records.values()):
            self._publish_policies(now)
        for rec in list(self.registry.records.values()):
            if rec.take_resync():
                # Not from the callback that reset it: a subscription is not destroyed while
                # the executor may be dispatching to it.
                self._subscribe_description(rec)
        if now >= self.next_summary:
            self.next_summary = now + self.diagnostics_period_s
            usable = [e.name for e in self.ordered_usable()]
            self.diag.summary(OK if usable else WARN,
                              f"usable policies: {', '.join(usable) or 'none (fallback)'}", {
                "decisions": self.decisions, **{f"source.{k}": n for k, n in
                                                sorted(self.sources.items())},
                "episode": self.episode if self.episode is not None else "",
                "planner_seed": self.seed,
                "ignored_policies": ",".join(sorted(self.registry.ignored))})
