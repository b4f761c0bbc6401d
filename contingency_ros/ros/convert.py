"""Conversions between the stack's messages and library types, with validation.

Every ``parse_*`` function takes a message off the wire and either returns library values or
raises ``MessageError`` whose text says what was wrong; nodes drop such a message with a
diagnostic. Building functions never validate (their input comes from the library).
"""

from __future__ import annotations

import array
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import AccelStamped, Point
from nav_msgs.msg import Odometry
from numpy.typing import NDArray
from rosgraph_msgs.msg import Clock
from std_msgs.msg import ColorRGBA, Float32MultiArray, MultiArrayDimension, UInt8MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from contingency_msgs.msg import (
    EpisodeEvent,
    GroundTruth,
    PerceivedTarget,
    PlannerDecision,
    PlannerPolicies,
    PolicyAction,
    PolicyEstimate,
    PolicyStatus,
    TargetBelief,
    TargetTruth,
)
from contingency_msgs.msg import PerceivedScene as PerceivedSceneMsg
from contingency_msgs.msg import PolicyDescription as PolicyDescriptionMsg

from ..perception import PerceivedScene, PerceptionError
from .registry import INSTANCE_PATTERN, valid_instance
from .tf_frames import FramePose, SceneFrames
from .topics import EGO_FRAME, MAP_FRAME, Label, LabelError

if TYPE_CHECKING:
    # Types only: a node that never steps the simulator (the policies, the recorder, the
    # monitors) does not load it, its numba kernels or the scenario's geometry.
    from ..geometry import EgoPath
    from ..simulator import SimState, Simulator

NS_PER_S = 1_000_000_000
DIGEST_PREFIX = "sha256:"
NAN = float("nan")


class MessageError(ValueError):
    """A message off the wire is malformed; the text says what and with which value."""


def _label(text: str, what: str) -> Label:
    try:
        return Label.parse(text)
    except LabelError as exc:
        raise MessageError(f"{what}: {exc}") from None


# ---------------------------------------------------------------------------------- time
def time_msg(ns: int) -> Time:
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def time_ns(t: Time) -> int:
    return int(t.sec) * NS_PER_S + int(t.nanosec)


def clock_msg(ns: int) -> Clock:
    return Clock(clock=time_msg(ns))


# --------------------------------------------------------------------------------- scene
@dataclass(frozen=True)
class Scene:
    """A decoded /sim/scene (contingency_msgs/PerceivedScene): what the planner may know."""

    label: Label
    stamp_ns: int
    scene: PerceivedScene


class SceneCodec:
    """contingency_msgs/PerceivedScene <-> ``perception.PerceivedScene``. The label of a scene
    is its ``episode`` and ``decision`` fields; ``header.frame_id`` is the map frame."""

    def __init__(self, max_speed_mps: float, max_targets: int = 1024) -> None:
        # Speeds above this are not physical for this scenario: a corrupted message.
        self._max_speed = 10.0 * max_speed_mps + 100.0
        self._max_targets = max_targets

    def message(self, scene: PerceivedScene, stamp_ns: int) -> PerceivedSceneMsg:
        msg = PerceivedSceneMsg()
        msg.header.stamp = time_msg(stamp_ns)
        msg.header.frame_id = MAP_FRAME
        msg.episode = scene.episode
        msg.decision = scene.decision
        msg.ego_progress_m = scene.ego_s_m
        msg.ego_speed_mps = scene.ego_v_mps
        msg.ego_applied_accel_mps2 = scene.applied_accel_mps2
        msg.targets = [
            PerceivedTarget(id=i, distance_m=d, speed_mps=v, distance_variance_m2=dv,
                            speed_variance_m2ps2=vv)
            for i, d, v, dv, vv in zip(scene.target_id.tolist(), scene.target_d_m.tolist(),
                                       scene.target_v_mps.tolist(),
                                       scene.target_d_var_m2.tolist(),
                                       scene.target_v_var_m2ps2.tolist(), strict=True)]
        return msg

    def parse(self, msg: PerceivedSceneMsg) -> Scene:
        label = Label(int(msg.episode), int(msg.decision))
        targets = list(msg.targets)
        if len(targets) > self._max_targets:
            raise MessageError(f"scene {label}: {len(targets)} targets, more than "
                               f"{self._max_targets}")
        try:
            scene = PerceivedScene(
                episode=label.episode, decision=label.decision,
                ego_s_m=float(msg.ego_progress_m), ego_v_mps=float(msg.ego_speed_mps),
                applied_accel_mps2=float(msg.ego_applied_accel_mps2),
                target_id=np.array([t.id for t in targets], dtype=np.int64),
                target_d_m=np.array([t.distance_m for t in targets], dtype=np.float64),
                target_v_mps=np.array([t.speed_mps for t in targets], dtype=np.float64),
                target_d_var_m2=np.array([t.distance_variance_m2 for t in targets],
                                         dtype=np.float64),
                target_v_var_m2ps2=np.array([t.speed_variance_m2ps2 for t in targets],
                                            dtype=np.float64))
        except PerceptionError as exc:
            raise MessageError(f"scene {label}: {str(exc).removeprefix('perceived scene: ')}"
                               ) from None
        speeds = [scene.ego_v_mps, *scene.target_v_mps.tolist()]
        if max(speeds) > self._max_speed:
            raise MessageError(f"scene {label}: speeds outside [0, {self._max_speed:g}] m/s")
        return Scene(label, time_ns(msg.header.stamp), scene)


# -------------------------------------------------------------------------- ground truth
def ground_truth_msg(state: SimState, seed: int, episode: int, perceived: NDArray[np.int64],
                     stamp_ns: int) -> GroundTruth:
    """The true scene (batch of 1): mu, desired speeds, exact states, and which targets the
    sensors report (``perceived``: their ids)."""
    msg = GroundTruth()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = MAP_FRAME
    msg.episode = episode
    msg.decision = int(state.decision_index[0])
    msg.seed = seed
    msg.ego_progress_m = float(state.ego_s_m[0])
    msg.ego_speed_mps = float(state.ego_v_mps[0])
    seen = set(perceived.tolist())
    msg.targets = [
        TargetTruth(id=i, behaviour=int(b), desired_speed_mps=v0, distance_m=d, speed_mps=v,
                    perceived=i in seen)
        for i, (b, v0, d, v) in enumerate(zip(state.behaviour[0].tolist(),
                                              state.target_desired_v_mps[0].tolist(),
                                              state.target_d_m[0].tolist(),
                                              state.target_v_mps[0].tolist(), strict=True))]
    return msg


# --------------------------------------------------------------------------- observation
def _f32(values: NDArray[np.floating[Any]]) -> array.array[float]:
    # array('f') is rclpy's fast path for float32[]; a numpy array is converted element-wise.
    return array.array("f", np.ascontiguousarray(values, dtype=np.float32).tobytes())


def observation_msg(obs: NDArray[np.float32], label: Label) -> Float32MultiArray:
    """One observation vector [obs] as Float32MultiArray; dim[0].label is the decision label."""
    msg = Float32MultiArray()
    n = int(obs.size)
    msg.layout.dim = [MultiArrayDimension(label=str(label), size=n, stride=n)]
    msg.data = _f32(obs.reshape(-1))
    return msg


def parse_observation(msg: Float32MultiArray, size: int) -> tuple[Label, NDArray[np.float32]]:
    if not msg.layout.dim:
        raise MessageError("observation: layout.dim is empty (no label)")
    label = _label(msg.layout.dim[0].label, "observation layout.dim[0].label")
    if len(msg.data) != size:
        raise MessageError(f"observation {label}: {len(msg.data)} values, the scenario's "
                           f"observation has {size}")
    obs = np.frombuffer(msg.data, dtype=np.float32).reshape(1, size)
    if not np.isfinite(obs).all():
        raise MessageError(f"observation {label}: holds NaN or inf")
    return label, obs


# -------------------------------------------------------------------------------- action
@dataclass(frozen=True)
class ServedAction:
    label: Label
    action: int
    q_values: NDArray[np.float32]
    digest: str | None       # weights digest the policy node served with (None: not given)
    instance: str | None = None   # the serving process's id (None: not given)


def action_msg(label: Label, action: int, q_values: NDArray[np.float32],
               digest: str, instance: str = "", accel_mps2: float = 0.0,
               stamp_ns: int = 0) -> PolicyAction:
    """contingency_msgs/PolicyAction: the Q-values, the greedy ``action`` (index, and its
    acceleration), the decision it answers (``label``, also ``header.frame_id``), the weights
    ``digest`` that computed it and the serving process's ``instance``."""
    msg = PolicyAction()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = str(label)
    msg.episode = label.episode
    msg.decision = label.decision
    msg.action = action
    msg.accel_mps2 = float(accel_mps2)
    msg.q_values = _f32(q_values.reshape(-1))
    msg.weights_sha256 = digest
    msg.instance = instance
    return msg


def parse_action(msg: PolicyAction, n_actions: int) -> ServedAction:
    label = Label(int(msg.episode), int(msg.decision))
    if len(msg.q_values) != n_actions:
        raise MessageError(f"action {label}: {len(msg.q_values)} Q-values, expected {n_actions}")
    q = np.frombuffer(msg.q_values, dtype=np.float32)
    if not np.isfinite(q).all():
        raise MessageError(f"action {label}: Q-values hold NaN or inf")
    a = int(msg.action)
    if not 0 <= a < n_actions:
        raise MessageError(f"action {label}: action index {a} is not one of 0..{n_actions - 1}")
    digest = str(msg.weights_sha256) or None
    instance = str(msg.instance) or None
    if instance is not None and not valid_instance(instance):
        shown = instance if len(instance) <= 40 else instance[:40] + "..."
        raise MessageError(f"action {label}: instance {shown!r} does not match "
                           f"{INSTANCE_PATTERN}")
    return ServedAction(label, a, q.copy(), digest, instance)


# ------------------------------------------------------------------------------- command
def command_msg(label: Label, stamp_ns: int, accel_mps2: float) -> AccelStamped:
    msg = AccelStamped()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = str(label)
    msg.accel.linear.x = float(accel_mps2)
    return msg


def parse_command(msg: AccelStamped, accelerations_mps2: NDArray[np.float64],
                  ) -> tuple[Label, int]:
    """(label, action index): the acceleration must be one of the scenario's action set."""
    label = _label(msg.header.frame_id, "command header.frame_id")
    a = float(msg.accel.linear.x)
    if not math.isfinite(a):
        raise MessageError(f"command {label}: acceleration is {a}")
    hit = np.flatnonzero(np.abs(accelerations_mps2 - a) <= 1e-6)
    if hit.size != 1:
        raise MessageError(f"command {label}: acceleration {a:g} m/s^2 is not in the action set "
                           f"{accelerations_mps2.tolist()}")
    return label, int(hit[0])


# ------------------------------------------------------------------------------- weights
def weights_msg(weights: bytes, digest: str) -> UInt8MultiArray:
    """The safetensors bytes; dim[0].label ``sha256:<digest>`` names the checkpoint they claim
    to be (the receiver recomputes the digest)."""
    msg = UInt8MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=DIGEST_PREFIX + digest, size=len(weights),
                                          stride=len(weights))]
    msg.data = weights     # bytes: rclpy's fast path (a numpy array takes ~100x longer)
    return msg


def parse_weights(msg: UInt8MultiArray, max_bytes: int) -> tuple[bytes, str | None]:
    n = len(msg.data)
    if n > max_bytes:
        raise MessageError(f"weights: {n} bytes, more than the limit of {max_bytes}")
    if n == 0:
        raise MessageError("weights: empty")
    claimed = None
    if msg.layout.dim and msg.layout.dim[0].label.startswith(DIGEST_PREFIX):
        claimed = msg.layout.dim[0].label[len(DIGEST_PREFIX):]
    return bytes(msg.data), claimed


# ----------------------------------------------------------------------- description
def description_msg(name: str, role: str, checkpoint: str, digest: str, weights_bytes: int,
                    metadata: Mapping[str, Any], node: str, instance: str,
                    since_wall_s: float) -> PolicyDescriptionMsg:
    """contingency_msgs/PolicyDescription; ``metadata`` (the checkpoint's) goes as JSON, with
    NaN and Infinity as Python writes them: a checkpoint's own .json may hold them (an
    undefined selection metric), and ``json.loads`` reads them back."""
    return PolicyDescriptionMsg(
        name=name, role=role, checkpoint=checkpoint, weights_sha256=digest,
        weights_bytes=weights_bytes,
        metadata_json=json.dumps(metadata, separators=(",", ":")),
        node=node, instance=instance, since_wall_s=float(since_wall_s))


def parse_description(msg: PolicyDescriptionMsg, what: str,
                      max_bytes: int = 1 << 20) -> dict[str, Any]:
    """The description's fields as a dict (``metadata`` decoded from ``metadata_json``; an
    empty ``instance`` is None, a non-finite ``since_wall_s`` None), for
    ``registry.PolicyDescription.parse`` to validate."""
    text = str(msg.metadata_json)
    if len(text) > max_bytes:
        raise MessageError(f"{what}: metadata_json has {len(text)} characters, more than "
                           f"{max_bytes}")
    try:
        metadata = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise MessageError(f"{what}: metadata_json is not valid JSON ({exc})") from None
    if not isinstance(metadata, dict):
        raise MessageError(f"{what}: metadata_json is a {type(metadata).__name__}, expected "
                           "an object")
    since = float(msg.since_wall_s)
    return {"name": str(msg.name), "role": str(msg.role), "checkpoint": str(msg.checkpoint),
            "weights_sha256": str(msg.weights_sha256), "weights_bytes": int(msg.weights_bytes),
            "metadata": metadata, "node": str(msg.node), "instance": str(msg.instance) or None,
            "since_wall_s": since if math.isfinite(since) else None}


# -------------------------------------------------------------------------- decision
def _opt_str(value: Any) -> str:
    return "" if value is None else str(value)


def _opt_float(value: Any) -> float:
    return NAN if value is None else float(value)


def decision_msg(payload: Mapping[str, Any], stamp_ns: int,
                 decision_dt_s: float) -> PlannerDecision:
    """contingency_msgs/PlannerDecision from the planner's decision (the dict
    ``parse_decision`` returns, without ``label`` and ``stamp_s``: those are the header);
    ``decision_dt_s`` converts each policy's ``clear_decisions`` to ``clear_time_s``."""
    msg = PlannerDecision()
    label = Label(int(payload["episode"]), int(payload["decision"]))
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = str(label)
    msg.episode, msg.decision = label.episode, label.decision
    msg.planner_seed = int(payload["planner_seed"])
    msg.policies = [
        PolicyEstimate(name=p["name"], role=p["role"], weights_sha256=_opt_str(
            p["weights_sha256"]), instance=_opt_str(p.get("instance")),
            collision_rate=float(p["collision_rate"]),
            clear_decisions=float(p["clear_decisions"]),
            clear_time_s=float(p["clear_decisions"]) * decision_dt_s)
        for p in payload["policies"]]
    msg.chosen = str(payload["chosen"])
    msg.source = str(payload["source"])
    msg.reason = _opt_str(payload.get("reason"))
    msg.action = int(payload["action"])
    msg.accel_mps2 = float(payload["accel_mps2"])
    served = payload.get("served_action")
    msg.served_action = -1 if served is None else int(served)
    msg.targets = [TargetBelief(id=int(i), p_aggressive=float(p))
                   for i, p in zip(payload["target_ids"], payload["belief"], strict=True)]
    msg.configurations = int(payload["configurations"])
    msg.enumerated = bool(payload["enumerated"])
    msg.rollout_decisions = int(payload["rollout_decisions"])
    msg.compute_time_ms = float(payload["compute_time_ms"])
    msg.act_ms = float(payload["act_ms"])
    msg.latency_ms = float(payload["latency_ms"])
    consistent = payload.get("observation_consistent")
    msg.observation_checked = consistent is not None
    msg.observation_consistent = bool(consistent)
    msg.fallback_collision_rate = _opt_float(payload.get("fallback_collision_rate"))
    msg.model_error = bool(payload.get("model_error", False))
    msg.model_error_score = float(payload.get("model_error_score", 0.0))
    return msg


def parse_decision(msg: PlannerDecision) -> dict[str, Any]:
    """A /planner/decision as the dict of its fields: ``label`` (``e<k>/d<j>``) and ``stamp_s``
    from the header, ``served_action`` and ``observation_consistent`` None when there was none,
    ``reason`` only when given and ``fallback_collision_rate`` only for the fallback; the
    belief as ``target_ids`` and ``belief`` (p(aggressive) of each)."""
    label = Label(int(msg.episode), int(msg.decision))
    d: dict[str, Any] = {
        "label": str(label), "episode": label.episode, "decision": label.decision,
        "planner_seed": int(msg.planner_seed), "stamp_s": time_ns(msg.header.stamp) / NS_PER_S,
        "policies": [{"name": str(p.name), "role": str(p.role),
                      "weights_sha256": str(p.weights_sha256),
                      "instance": str(p.instance) or None,
                      "collision_rate": float(p.collision_rate),
                      "clear_decisions": float(p.clear_decisions),
                      "clear_time_s": float(p.clear_time_s)} for p in msg.policies],
        "chosen": str(msg.chosen), "source": str(msg.source), "action": int(msg.action),
        "accel_mps2": float(msg.accel_mps2),
        "served_action": int(msg.served_action) if msg.served_action >= 0 else None,
        "belief": [float(t.p_aggressive) for t in msg.targets],
        "target_ids": [int(t.id) for t in msg.targets],
        "configurations": int(msg.configurations), "enumerated": bool(msg.enumerated),
        "rollout_decisions": int(msg.rollout_decisions),
        "compute_time_ms": float(msg.compute_time_ms), "act_ms": float(msg.act_ms),
        "latency_ms": float(msg.latency_ms),
        "observation_consistent": (bool(msg.observation_consistent)
                                   if msg.observation_checked else None),
        "model_error": bool(msg.model_error),
        "model_error_score": float(msg.model_error_score),
    }
    if d["source"] == PlannerDecision.SOURCE_FALLBACK:
        d["fallback_collision_rate"] = float(msg.fallback_collision_rate)
    if msg.reason:
        d["reason"] = str(msg.reason)
    return d


# ---------------------------------------------------------------------- planner policies
def planner_policies_msg(listing: Mapping[str, Any]) -> PlannerPolicies:
    """contingency_msgs/PlannerPolicies from ``PolicyRegistry.listing`` (plus its
    ``wall_time_s``); None becomes "" (strings) or NaN (``advertised_wall_s``)."""
    return PlannerPolicies(
        wall_time_s=_opt_float(listing.get("wall_time_s")),
        usable=[str(n) for n in listing["usable"]],
        policies=[PolicyStatus(
            name=str(p["name"]), role=_opt_str(p.get("role")),
            weights_sha256=_opt_str(p.get("weights_sha256")),
            instance=_opt_str(p.get("instance")), state=str(p["state"]),
            alive=bool(p.get("alive")), reason=_opt_str(p.get("reason")),
            resets=int(p.get("resets") or 0),
            advertised_wall_s=_opt_float(p.get("advertised_wall_s")))
            for p in listing["policies"]])


def _none_if(value: str) -> str | None:
    return value or None


def parse_planner_policies(msg: PlannerPolicies) -> dict[str, Any]:
    """A /planner/policies as the listing dict it was built from ("" and NaN back to None)."""
    wall = float(msg.wall_time_s)
    return {
        "usable": [str(n) for n in msg.usable],
        "policies": [{"name": str(p.name), "role": str(p.role),
                      "weights_sha256": _none_if(str(p.weights_sha256)),
                      "instance": _none_if(str(p.instance)), "state": str(p.state),
                      "alive": bool(p.alive), "reason": _none_if(str(p.reason)),
                      "resets": int(p.resets),
                      "advertised_wall_s": (float(p.advertised_wall_s)
                                            if math.isfinite(p.advertised_wall_s) else None)}
                     for p in msg.policies],
        "wall_time_s": wall if math.isfinite(wall) else None,
    }


# ------------------------------------------------------------------------ episode events
EPISODE_OUTCOMES = (EpisodeEvent.OUTCOME_SUCCESS, EpisodeEvent.OUTCOME_COLLISION,
                    EpisodeEvent.OUTCOME_TIMEOUT)


def episode_start_msg(episode: int, seed: int, mode: str, stamp_ns: int) -> EpisodeEvent:
    msg = EpisodeEvent(episode=episode, event=EpisodeEvent.EVENT_START, seed=seed, mode=mode,
                       sim_time_s=stamp_ns / NS_PER_S)
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = MAP_FRAME
    return msg


def episode_end_msg(episode: int, seed: int, mode: str, stamp_ns: int, outcome: str,
                    steps: int, score: float, late_commands: int,
                    fallback_decisions: int) -> EpisodeEvent:
    msg = episode_start_msg(episode, seed, mode, stamp_ns)
    msg.event = EpisodeEvent.EVENT_END
    msg.outcome, msg.steps, msg.score = outcome, steps, float(score)
    msg.late_commands, msg.fallback_decisions = late_commands, fallback_decisions
    return msg


def parse_episode_event(msg: EpisodeEvent) -> dict[str, Any]:
    """A /sim/episode event as a dict, with the fields every consumer relies on checked:
    ``{"event": "start", "episode", "seed", "mode", "sim_time_s"}`` or ``{"event": "end",
    "episode", "seed", "outcome", "steps", "score", "late_commands", "fallback_decisions",
    "sim_time_s"}``."""
    kind = str(msg.event)
    if kind not in (EpisodeEvent.EVENT_START, EpisodeEvent.EVENT_END):
        shown = kind if len(kind) <= 40 else kind[:40] + "..."
        raise MessageError(f"episode event: event is {shown!r}, expected 'start' or 'end'")
    event: dict[str, Any] = {"event": kind, "episode": int(msg.episode), "seed": int(msg.seed)}
    if kind == EpisodeEvent.EVENT_START:
        event["mode"] = str(msg.mode)
    else:
        outcome = str(msg.outcome)
        if outcome not in EPISODE_OUTCOMES:
            shown = outcome if len(outcome) <= 40 else outcome[:40] + "..."
            raise MessageError(f"episode event: outcome {shown!r} is not one of "
                               f"{EPISODE_OUTCOMES}")
        event.update(outcome=outcome, steps=int(msg.steps), score=float(msg.score),
                     late_commands=int(msg.late_commands),
                     fallback_decisions=int(msg.fallback_decisions))
    event["sim_time_s"] = float(msg.sim_time_s)
    return event


# -------------------------------------------------------------------------- odom, markers
def _yaw_quaternion(yaw: float) -> tuple[float, float]:
    return math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def odom_msg(path: EgoPath, ego_s_m: float, ego_v_mps: float, stamp_ns: int) -> Odometry:
    """The ego's pose in the map frame (x east, y north; intersection at the origin) and its
    speed along its heading."""
    x, y, yaw = path.pose(np.array([ego_s_m]))
    msg = Odometry()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = MAP_FRAME
    msg.child_frame_id = EGO_FRAME
    msg.pose.pose.position.x = float(x[0])
    msg.pose.pose.position.y = float(y[0])
    qz, qw = _yaw_quaternion(float(yaw[0]))
    msg.pose.pose.orientation.z = qz
    msg.pose.pose.orientation.w = qw
    msg.twist.twist.linear.x = float(ego_v_mps)
    return msg


_EGO_COLOUR = ColorRGBA(r=0.1, g=0.4, b=1.0, a=1.0)
_APPROACHING_COLOUR = ColorRGBA(r=1.0, g=0.6, b=0.0, a=1.0)
_PAST_COLOUR = ColorRGBA(r=0.5, g=0.5, b=0.5, a=0.6)
_ROAD_COLOUR = ColorRGBA(r=0.9, g=0.9, b=0.9, a=1.0)
_PATH_COLOUR = ColorRGBA(r=0.1, g=0.4, b=1.0, a=0.5)
_OCCLUDER_COLOUR = ColorRGBA(r=0.35, g=0.35, b=0.35, a=1.0)


class MarkerBuilder:
    """The scene as markers: ego, targets, road edges, the ego's path and the world's occluders
    (outlines in ``map``, namespace ``occluders``). Targets are coloured
    by where they are (approaching the conflict zone, or past it), never by behaviour.

    The road edges and the path are in ``map``; each box is in its vehicle's own frame
    (``ego``, ``target_<id>``: ``tf_frames``), centred over the frame's origin, so that a viewer
    places it by /tf. ``frames`` gives the poses sim_node publishes on /tf."""

    def __init__(self, sim: Simulator) -> None:
        sc = sim.scenario
        self.path = sim.path
        self.frames = SceneFrames(sim)
        self.clear_d_m = sim.table.clear_d_m
        self.length_m = sc.vehicles.length_m
        self.width_m = sc.vehicles.width_m
        w = sc.geometry.lane_width_m
        reach = sc.geometry.approach_length_m + sc.geometry.turn_radius_m + 2.0 * w
        edges = []
        # Two roads crossing at the origin, one lane each way: their outer edges.
        for sign in (-1.0, 1.0):
            edges += [(sign * w, -reach), (sign * w, -w), (sign * w, w), (sign * w, reach),
                      (-reach, sign * w), (-w, sign * w), (w, sign * w), (reach, sign * w)]
        self._road = Marker(ns="road", id=0, type=Marker.LINE_LIST, action=Marker.ADD,
                            color=_ROAD_COLOUR, points=[Point(x=x, y=y) for x, y in edges])
        self._road.scale.x = 0.15
        self._road.pose.orientation.w = 1.0
        s = np.linspace(0.0, self.path.goal_s_m, 60)
        px, py, _ = self.path.pose(s)
        points = [Point(x=float(a), y=float(b)) for a, b in zip(px, py, strict=True)]
        self._path = Marker(ns="road", id=1, type=Marker.LINE_STRIP, action=Marker.ADD,
                            color=_PATH_COLOUR, points=points)
        self._path.scale.x = 0.1
        self._path.pose.orientation.w = 1.0
        self._road.header.frame_id = self._path.header.frame_id = MAP_FRAME
        # The world's occluders (``perception.occluders``), outlined in ``map``.
        self._occluders = []
        for k, occluder in enumerate(sc.perception.occluders):
            m = Marker(ns="occluders", id=k, type=Marker.LINE_STRIP, action=Marker.ADD,
                       color=_OCCLUDER_COLOUR,
                       points=[Point(x=float(x), y=float(y)) for x, y in occluder.polygon_m])
            m.scale.x = 0.2
            m.pose.orientation.w = 1.0
            m.header.frame_id = MAP_FRAME
            self._occluders.append(m)

    def _box(self, ns: str, ident: int, frame: FramePose, colour: ColorRGBA) -> Marker:
        """A vehicle's box in its own frame: 1.5 m tall, standing on the frame's origin."""
        m = Marker(ns=ns, id=ident, type=Marker.CUBE, action=Marker.ADD, color=colour)
        m.header.frame_id = frame.child
        m.pose.position.z = 0.75
        m.pose.orientation.w = 1.0
        m.scale.x, m.scale.y, m.scale.z = self.length_m, self.width_m, 1.5
        return m

    def message(self, state: SimState, stamp_ns: int) -> MarkerArray:
        stamp = time_msg(stamp_ns)
        markers = [self._road, self._path, *self._occluders,
                   self._box("ego", 0, self.frames.ego_pose(state), _EGO_COLOUR)]
        d = state.target_d_m[0]
        for i, frame in enumerate(self.frames.target_poses(state)):
            colour = _APPROACHING_COLOUR if d[i] >= self.clear_d_m else _PAST_COLOUR
            markers.append(self._box("targets", i, frame, colour))
        for m in markers:
            m.header.stamp = stamp
        return MarkerArray(markers=markers)
