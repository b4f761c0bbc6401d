"""policy_node: serves one trained policy over ROS 2.

For every /sim/observation it publishes its Q-values and greedy action on /policy/<name>/action
(contingency_msgs/PolicyAction) with the observation's label. It advertises itself on latched
topics: /policy/<name>/description (contingency_msgs/PolicyDescription: name, role, checkpoint,
metadata, weights digest, instance) and /policy/<name>/weights
(the safetensors bytes), so that a planner can mirror it for rollouts. ``instance`` is drawn
once per process and every action carries it beside the weights digest: a planner can then
tell a restarted node (same name, maybe other weights) from the one it mirrored. The action
publisher carries AUTOMATIC liveliness with a short lease, so a SIGKILLed node is noticed within
a second.

Setting the ``checkpoint`` parameter at run time reloads: a file that fails to load (unreadable,
tampered, other observation layout or scenario) is refused with the loader's reason, and the
policy already loaded keeps serving.
"""

from __future__ import annotations

import secrets
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from std_msgs.msg import Float32MultiArray, UInt8MultiArray

from contingency_msgs.msg import EpisodeEvent, PolicyAction, PolicyDescription
from contingency_ros.checkpoint import ROLES, CheckpointError, PolicyCheckpoint, decode_checkpoint
from contingency_ros.ros import paths, qos, topics
from contingency_ros.ros.convert import (
    MessageError,
    action_msg,
    description_msg,
    parse_episode_event,
    parse_observation,
    weights_msg,
)
from contingency_ros.ros.diagnostics import OK, Diagnostics
from contingency_ros.ros.runtime import (
    ParameterError,
    declare,
    describe,
    guarded,
    scenario_parameter,
)
from contingency_ros.ros.topics import Label
from contingency_ros.scenario import Scenario

if TYPE_CHECKING:
    from contingency_ros.greedy_policy import GreedyQPolicy



@dataclass(frozen=True)
class Loaded:
    path: Path
    weights: bytes
    checkpoint: PolicyCheckpoint
    policy: GreedyQPolicy


def load(path_text: str, scenario: Scenario, allow_other_scenario: bool) -> Loaded:
    """Read and verify a checkpoint (``<path>.safetensors`` + ``<path>.json``); raises
    CheckpointError with the reason."""
    path = paths.resolve(path_text, ("", ".safetensors"))
    if path is None:
        raise CheckpointError(f"checkpoint {path_text!r} not found (looked in "
                              f"{', '.join(str(r) for r in paths.search_roots())})")
    path = path.with_suffix(".safetensors")
    try:
        weights = path.read_bytes()
        meta_text = path.with_suffix(".json").read_text()
    except OSError as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc.strerror}") from None
    ckpt = decode_checkpoint(weights, meta_text, scenario, allow_other_scenario, str(path))
    return Loaded(path, weights, ckpt, ckpt.policy())


class PolicyNode(Node):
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
        self.scenario = scenario_parameter(self.scenario_path)
        self.obs_size = self.scenario.observation.size
        self.accelerations_mps2 = [float(a) for a in self.scenario.ego.accelerations_mps2]
        self.n_actions = len(self.accelerations_mps2)
        try:
            self.loaded = load(self.checkpoint_path, self.scenario, self.allow_other_scenario)
        except CheckpointError as exc:
            raise ParameterError(f"parameter 'checkpoint': {exc}") from None
        if not self.policy_name:
            self.policy_name = self.loaded.checkpoint.name
        if not topics.valid_policy_name(self.policy_name):
            raise ParameterError(f"parameter 'policy_name' = {self.policy_name!r}: must match "
                                 f"{topics.POLICY_NAME_PATTERN} (one topic name token)")
        if not self.role:
            self.role = self.loaded.checkpoint.role
        self._pending: Loaded | None = None
        self.instance = secrets.token_hex(8)     # this process, for the planner's registry
        self.diag = Diagnostics(self)
        name = self.policy_name
        self.pub_action = self.create_publisher(
            PolicyAction, topics.policy_topic(name, "action"),
            qos.action_publisher(self.liveliness_lease_s))
        self.pub_description = self.create_publisher(
            PolicyDescription, topics.policy_topic(name, "description"), qos.LATCHED)
        self.pub_weights = self.create_publisher(
            UInt8MultiArray, topics.policy_topic(name, "weights"), qos.LATCHED)
        self.create_subscription(Float32MultiArray, topics.OBSERVATION,
                                 guarded(self, self._on_observation), qos.STATE)
        self.create_subscription(EpisodeEvent, topics.EPISODE, guarded(self, self._on_episode),
                                 qos.EPISODE)
        self.add_on_set_parameters_callback(self._validate_change)
        self.add_post_set_parameters_callback(self._apply_change)
        self.last_label: Label | None = None
        self.served = 0
        self.reloads = 0
        self.next_summary = 0.0
        # The first serialisation of a type costs tens of ms: not in the first decision.
        serialize_message(action_msg(Label(0, 0), 0, np.zeros(self.n_actions, np.float32), "",
                                     self.instance))
        self._advertise()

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
            "working directory or the package (models/pi_star). Setting it at run time "
            "reloads; a bad file is refused and the old policy keeps serving."))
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
        if not self.checkpoint_path:
            raise ParameterError("parameter 'checkpoint' is required (e.g. models/pi_star)")

    def _validate_change(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name == "checkpoint":
                try:
                    self._pending = load(str(p.value), self.scenario, self.allow_other_scenario)
                except Exception as exc:   # CheckpointError, or any loader failure
                    reason = str(exc) if isinstance(exc, CheckpointError) else (
                        f"{p.value}: cannot load ({type(exc).__name__}: {exc})")
                    self.diag.problem("refused_checkpoint", reason)
                    return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_change(self, params: list[Parameter]) -> None:
        for p in params:
            if p.name == "checkpoint" and self._pending is not None:
                old = self.loaded.checkpoint.digest[:12]
                self.loaded, self._pending = self._pending, None
                self.checkpoint_path = str(p.value)
                self.reloads += 1
                self.get_logger().info(f"reloaded {self.loaded.path}: weights {old}... -> "
                                       f"{self.loaded.checkpoint.digest[:12]}...")
                self._advertise()
            elif p.name == "diagnostics_period_s":
                self.diagnostics_period_s = float(p.value)

    def _advertise(self) -> None:
        ck = self.loaded.checkpoint
        self.pub_description.publish(description_msg(
            self.policy_name, self.role, str(self.loaded.path), ck.digest,
            len(self.loaded.weights), ck.metadata, self.get_fully_qualified_name(),
            self.instance, time.time()))
        self.pub_weights.publish(weights_msg(self.loaded.weights, ck.digest))
        self.get_logger().info(f"serving {self.policy_name} ({self.role}) from "
                               f"{self.loaded.path}, weights {ck.digest[:12]}..., instance "
                               f"{self.instance}")

    # ---------------------------------------------------------------------- observations
    def _on_episode(self, msg: EpisodeEvent) -> None:
        try:
            event = parse_episode_event(msg)
        except MessageError as exc:
            self.diag.problem("bad_episode_event", str(exc))
            return
        if event["event"] == "start":
            # A new episode (or a restarted sim): labels count again from its decision 0.
            self.last_label = Label(event["episode"], -1)

    def _on_observation(self, msg: Float32MultiArray) -> None:
        try:
            label, obs = parse_observation(msg, self.obs_size)
        except MessageError as exc:
            self.diag.problem("bad_observation", str(exc))
            return
        if self.last_label is not None and label <= self.last_label:
            kind = "duplicate_label" if label == self.last_label else "out_of_order_label"
            self.diag.problem(kind, f"observation {label} after {self.last_label}: dropped")
            return
        self.last_label = label
        q = self.loaded.policy.q_values(obs)[0]
        action = int(np.argmax(q))
        self.pub_action.publish(action_msg(label, action, q, self.loaded.checkpoint.digest,
                                           self.instance, self.accelerations_mps2[action],
                                           self.get_clock().now().nanoseconds))
        self.served += 1

    # ------------------------------------------------------------------------- the loop
    def wake_timeout_s(self) -> float:
        return max(0.0, self.next_summary - time.monotonic())

    def on_wake(self) -> None:
        now = time.monotonic()
        if now >= self.next_summary:
            self.next_summary = now + self.diagnostics_period_s
            self.diag.summary(OK, f"serving {self.policy_name}", {
                "role": self.role, "checkpoint": str(self.loaded.path),
                "weights_sha256": self.loaded.checkpoint.digest, "instance": self.instance,
                "served": self.served,
                "reloads": self.reloads, "last_label": str(self.last_label or "")})

