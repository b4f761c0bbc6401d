"""policy_node: serves one trained policy over ROS 2, as a managed (lifecycle) node.

For every /sim/observation it publishes its Q-values and greedy action on /policy/<name>/action
(contingency_msgs/PolicyAction) with the observation's label. It advertises itself on latched
topics: /policy/<name>/description (contingency_msgs/PolicyDescription: name, role, checkpoint,
metadata, weights digest, instance) and /policy/<name>/weights
(the safetensors bytes), so that a planner can mirror it for rollouts. ``instance`` is drawn
once per process and every action carries it beside the weights digest: a planner can then
tell a restarted node (same name, maybe other weights) from the one it mirrored. The action
publisher carries AUTOMATIC liveliness with a short lease, so a SIGKILLed node is noticed within
a second.

Lifecycle: configure loads the scenario and the checkpoint (a bad parameter fails it with an
ERROR naming the parameter; the node stays unconfigured) and creates the topics; activate
advertises and serves; deactivate stops serving (no observation answered, no action published);
cleanup and shutdown release the topics and the checkpoint. ``activate_on_start`` (default):
configure and activate at start-up, where a bad parameter ends the process (exit 2). Setting
``checkpoint`` once configured reloads; a file that fails to load is refused with the loader's
reason, and the policy already loaded keeps serving.
"""

from __future__ import annotations

import secrets
import time
from typing import Any

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from std_msgs.msg import Float32MultiArray, UInt8MultiArray

from contingency_msgs.msg import EpisodeEvent, PolicyAction, PolicyDescription
from contingency_ros.checkpoint import ROLES
from contingency_ros.ros import managed, qos, topics
from contingency_ros.ros.convert import (
    MessageError,
    action_msg,
    description_msg,
    parse_episode_event,
    parse_observation,
    weights_msg,
)
from contingency_ros.ros.diagnostics import OK, Diagnostics
from contingency_ros.ros.policy_serving import LabelOrder, Loaded, Serving, configure, load_refusal
from contingency_ros.ros.runtime import ParameterError, declare, describe, guarded
from contingency_ros.ros.topics import Label


class PolicyNode(LifecycleNode):
    policy_name: str
    role: str
    checkpoint_path: str
    scenario_path: str
    allow_other_scenario: bool
    liveliness_lease_s: float
    diagnostics_period_s: float

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("policy_node", **kwargs)
        self._declare_parameters()
        activate_on_start = managed.declare_activate_on_start(self)
        self.instance = secrets.token_hex(8)     # this process, for the planner's registry
        self.diag = Diagnostics(self)
        self.serving: Serving | None = None      # None while unconfigured
        self.active = False
        self._pending: Loaded | None = None
        self._pubs: list[Any] = []
        self._subs: list[Any] = []
        self.labels = LabelOrder()
        self.served = 0
        self.reloads = 0
        self.next_summary = 0.0
        self.configure_errors: list[str] = []
        self.add_on_set_parameters_callback(self._validate_change)
        self.add_post_set_parameters_callback(self._apply_change)
        managed.start(self, activate_on_start, self.configure_errors)

    # ----------------------------------------------------------------------- lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            s = configure(self.checkpoint_path, self.scenario_path, self.allow_other_scenario,
                          self.policy_name, self.role)
        except ParameterError as exc:
            self.configure_errors.append(str(exc))
            self.get_logger().error(f"configure failed: {exc}")
            return managed.FAILURE
        self.serving = s
        self.pub_action, self.pub_description, self.pub_weights = self._pubs = [
            self.create_lifecycle_publisher(msg_type, topics.policy_topic(s.policy_name, what),
                                            profile)
            for msg_type, what, profile in (
                (PolicyAction, "action", qos.action_publisher(self.liveliness_lease_s)),
                (PolicyDescription, "description", qos.LATCHED),
                (UInt8MultiArray, "weights", qos.LATCHED))]
        self._subs = [self.create_subscription(Float32MultiArray, topics.OBSERVATION,
                                               guarded(self, self._on_observation), qos.STATE),
                      self.create_subscription(EpisodeEvent, topics.EPISODE,
                                               guarded(self, self._on_episode), qos.EPISODE)]
        # The first serialisation of a type costs tens of ms: not in the first decision.
        serialize_message(action_msg(Label(0, 0), 0, np.zeros(len(s.accelerations_mps2),
                                                              np.float32), "", self.instance))
        self.get_logger().info(f"configured {s.policy_name} ({s.role}) from {s.loaded.path}")
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_activate(state)       # enables the lifecycle publishers
        self.active = True
        self._advertise()
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._release()
        return super().on_shutdown(state)

    def _release(self) -> None:
        for pub in self._pubs:
            self.destroy_lifecycle_publisher(pub)
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._pubs, self._subs = [], []
        self.serving = self._pending = None

    # ----------------------------------------------------------------------- parameters
    def _declare_parameters(self) -> None:
        self.policy_name = declare(self, "policy_name", "", describe(
            "Name of the policy: its topics are /policy/<name>/...; empty = the checkpoint's.",
            read_only=True))
        self.role = declare(self, "role", "", describe(
            "Role the planner gives it: optimal (pi*, wins ties), contingency (pi1), other; "
            "empty = the checkpoint's.", read_only=True, choices=ROLES),
            choices=(*ROLES, ""))
        self.checkpoint_path = declare(self, "checkpoint", "", describe(
            "Checkpoint path (.safetensors + .json beside it), absolute or relative to the "
            "working directory or the package (models/pi_star). Loaded at configure; setting "
            "it once configured reloads, and a bad file is refused while the old policy keeps "
            "serving."))
        self.scenario_path = declare(self, "scenario", "", describe(
            "Scenario YAML the checkpoint must fit; empty = the packaged left turn.",
            read_only=True))
        self.allow_other_scenario = declare(self, "allow_other_scenario", False, describe(
            "Serve a checkpoint trained on another scenario digest (same observation layout "
            "and actions).", read_only=True))
        self.liveliness_lease_s = declare(self, "liveliness_lease_s",
                                                 qos.POLICY_LIVELINESS_OFFERED_S, describe(
            "Liveliness lease offered on the action topic (the planner requests "
            f"{qos.POLICY_LIVELINESS_REQUESTED_S} s; offered must not exceed it).",
            read_only=True, float_range=(0.05, 60.0)))
        self.diagnostics_period_s = declare(self, "diagnostics_period_s", 1.0, describe(
            "Wall seconds between status summaries on /diagnostics.",
            float_range=(0.05, 3600.0)))

    def _validate_change(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name == "checkpoint" and self.serving is not None:
                loaded = load_refusal(str(p.value), self.serving.scenario,
                                      self.allow_other_scenario)
                if isinstance(loaded, str):
                    self.diag.problem("refused_checkpoint", loaded)
                    return SetParametersResult(successful=False, reason=loaded)
                self._pending = loaded
        return SetParametersResult(successful=True)

    def _apply_change(self, params: list[Parameter]) -> None:
        for p in params:
            if p.name == "checkpoint":
                self.checkpoint_path = str(p.value)     # unconfigured: read at configure
                if self.serving is not None and self._pending is not None:
                    old = self.serving.loaded.checkpoint.digest[:12]
                    self.serving.loaded, self._pending = self._pending, None
                    self.reloads += 1
                    new = self.serving.loaded
                    self.get_logger().info(f"reloaded {new.path}: weights {old}... -> "
                                           f"{new.checkpoint.digest[:12]}...")
                    if self.active:
                        self._advertise()
            elif p.name == "diagnostics_period_s":
                self.diagnostics_period_s = float(p.value)

    def _advertise(self) -> None:
        s = self.serving
        assert s is not None
        ck = s.loaded.checkpoint
        self.pub_description.publish(description_msg(
            s.policy_name, s.role, str(s.loaded.path), ck.digest, len(s.loaded.weights),
            ck.metadata, self.get_fully_qualified_name(), self.instance, time.time()))
        self.pub_weights.publish(weights_msg(s.loaded.weights, ck.digest))
        self.get_logger().info(f"serving {s.policy_name} ({s.role}) from {s.loaded.path}, "
                               f"weights {ck.digest[:12]}..., instance {self.instance}")

    # ---------------------------------------------------------------------- observations
    def _on_episode(self, msg: EpisodeEvent) -> None:
        try:
            event = parse_episode_event(msg)
        except MessageError as exc:
            self.diag.problem("bad_episode_event", str(exc))
            return
        if event["event"] == "start":
            self.labels.on_start(event["episode"])

    def _on_observation(self, msg: Float32MultiArray) -> None:
        s = self.serving
        if s is None or not self.active:
            return
        try:
            label, obs = parse_observation(msg, s.scenario.observation.size)
        except MessageError as exc:
            self.diag.problem("bad_observation", str(exc))
            return
        refused = self.labels.refusal(label)
        if refused is not None:
            self.diag.problem(*refused)
            return
        q = s.loaded.policy.q_values(obs)[0]
        action = int(np.argmax(q))
        self.pub_action.publish(action_msg(label, action, q, s.loaded.checkpoint.digest,
                                           self.instance, s.accelerations_mps2[action],
                                           self.get_clock().now().nanoseconds))
        self.served += 1

    # ------------------------------------------------------------------------- the loop
    def wake_timeout_s(self) -> float:
        return max(0.0, self.next_summary - time.monotonic())

    def on_wake(self) -> None:
        now = time.monotonic()
        if now < self.next_summary:
            return
        self.next_summary = now + self.diagnostics_period_s
        state, s = managed.current_state(self)[1], self.serving
        if s is None:
            self.diag.summary(OK, f"{state}: not serving", {"state": state})
            return
        self.diag.summary(OK, f"{'serving' if self.active else state} {s.policy_name}", {
            "state": state, "role": s.role, "checkpoint": str(s.loaded.path),
            "weights_sha256": s.loaded.checkpoint.digest, "instance": self.instance,
            "served": self.served, "reloads": self.reloads,
            "last_label": str(self.labels.last or "")})
