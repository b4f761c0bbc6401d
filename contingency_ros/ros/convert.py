"""Conversions between the stack's messages and library types, with validation.

Every ``parse_*`` function takes a message off the wire and either returns library values or
raises ``MessageError`` whose text says what was wrong; nodes drop such a message with a
diagnostic. Building functions never validate (their input comes from the library).
"""

from __future__ import annotations

import array
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import AccelStamped, Point
from nav_msgs.msg import Odometry
from numpy.typing import NDArray
from rosgraph_msgs.msg import Clock
from std_msgs.msg import ColorRGBA, Float32MultiArray, MultiArrayDimension, String, UInt8MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from contingency_msgs.msg import GroundTruth, PerceivedTarget, TargetTruth
from contingency_msgs.msg import PerceivedScene as PerceivedSceneMsg

from ..geometry import EgoPath
from ..perception import PerceivedScene, PerceptionError
from ..simulator import SimState, Simulator
from .registry import INSTANCE_PATTERN, valid_instance
from .topics import EGO_FRAME, MAP_FRAME, Label, LabelError

NS_PER_S = 1_000_000_000
DIGEST_PREFIX = "sha256:"
INSTANCE_PREFIX = "instance:"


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
               digest: str, instance: str = "") -> Float32MultiArray:
    """[action_index, q_0..q_{A-1}] as a 1 x (1 + A) array: dim[0].label is the decision label,
    dim[1].label ``sha256:<digest>`` the weights that computed it and, when given, a third
    dimension of size 1 (the layout stays 1 x (1 + A) x 1) labels ``instance:<id>`` the
    process that served it."""
    msg = Float32MultiArray()
    width = 1 + int(q_values.size)
    msg.layout.dim = [MultiArrayDimension(label=str(label), size=1, stride=width),
                      MultiArrayDimension(label=DIGEST_PREFIX + digest, size=width, stride=width)]
    if instance:
        msg.layout.dim.append(MultiArrayDimension(label=INSTANCE_PREFIX + instance, size=1,
                                                  stride=1))
    row = np.empty(width, dtype=np.float32)
    row[0] = action
    row[1:] = q_values.reshape(-1)
    msg.data = _f32(row)
    return msg


def parse_action(msg: Float32MultiArray, n_actions: int) -> ServedAction:
    if not msg.layout.dim:
        raise MessageError("action: layout.dim is empty (no label)")
    label = _label(msg.layout.dim[0].label, "action layout.dim[0].label")
    if len(msg.data) != 1 + n_actions:
        raise MessageError(f"action {label}: {len(msg.data)} values, expected 1 + {n_actions}")
    row = np.frombuffer(msg.data, dtype=np.float32)
    if not np.isfinite(row).all():
        raise MessageError(f"action {label}: holds NaN or inf")
    a = float(row[0])
    if a != int(a) or not 0 <= int(a) < n_actions:
        raise MessageError(f"action {label}: action index {a} is not one of 0..{n_actions - 1}")
    digest = instance = None
    if len(msg.layout.dim) > 1 and msg.layout.dim[1].label.startswith(DIGEST_PREFIX):
        digest = msg.layout.dim[1].label[len(DIGEST_PREFIX):]
    if len(msg.layout.dim) > 2 and msg.layout.dim[2].label.startswith(INSTANCE_PREFIX):
        instance = msg.layout.dim[2].label[len(INSTANCE_PREFIX):]
        if not valid_instance(instance):
            shown = instance if len(instance) <= 40 else instance[:40] + "..."
            raise MessageError(f"action {label}: instance {shown!r} does not match "
                               f"{INSTANCE_PATTERN}")
    return ServedAction(label, int(a), row[1:].copy(), digest, instance)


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


# ---------------------------------------------------------------------------------- JSON
def json_msg(payload: dict[str, Any]) -> String:
    return String(data=json.dumps(payload, separators=(",", ":"), allow_nan=False))


def parse_json(msg: String, what: str, max_bytes: int = 1 << 20) -> dict[str, Any]:
    if len(msg.data) > max_bytes:
        raise MessageError(f"{what}: {len(msg.data)} characters, more than {max_bytes}")
    try:
        value = json.loads(msg.data)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise MessageError(f"{what}: not valid JSON ({exc})") from None
    if not isinstance(value, dict):
        raise MessageError(f"{what}: JSON is a {type(value).__name__}, expected an object")
    return value


EPISODE_OUTCOMES = ("success", "collision", "timeout")


def parse_episode_event(msg: String) -> dict[str, Any]:
    """A /sim/episode event with the fields every consumer relies on checked."""
    event = parse_json(msg, "episode event")
    kind = event.get("event")
    if kind not in ("start", "end"):
        raise MessageError(f"episode event: 'event' is {kind!r}, expected 'start' or 'end'")
    for key in ("episode", "seed"):
        v = event.get(key)
        if not isinstance(v, int) or isinstance(v, bool):
            raise MessageError(f"episode event: '{key}' is {v!r}, expected an integer")
    if event["episode"] < 0:
        raise MessageError(f"episode event: 'episode' is {event['episode']}, must be >= 0")
    if kind == "end" and event.get("outcome") not in EPISODE_OUTCOMES:
        raise MessageError(f"episode event: outcome {event.get('outcome')!r} is not one of "
                           f"{EPISODE_OUTCOMES}")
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


class MarkerBuilder:
    """The scene as markers: ego, targets, road edges and the ego's path. Targets are coloured
    by where they are (approaching the conflict zone, or past it), never by behaviour."""

    def __init__(self, sim: Simulator) -> None:
        sc = sim.scenario
        self.path = sim.path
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

    def _box(self, ns: str, ident: int, x: float, y: float, yaw: float,
             colour: ColorRGBA) -> Marker:
        m = Marker(ns=ns, id=ident, type=Marker.CUBE, action=Marker.ADD, color=colour)
        m.pose.position.x, m.pose.position.y, m.pose.position.z = x, y, 0.75
        m.pose.orientation.z, m.pose.orientation.w = _yaw_quaternion(yaw)
        m.scale.x, m.scale.y, m.scale.z = self.length_m, self.width_m, 1.5
        return m

    def message(self, state: SimState, stamp_ns: int) -> MarkerArray:
        stamp = time_msg(stamp_ns)
        x, y, yaw = self.path.pose(state.ego_s_m[:1])
        markers = [self._road, self._path,
                   self._box("ego", 0, float(x[0]), float(y[0]), float(yaw[0]), _EGO_COLOUR)]
        d = state.target_d_m[0]
        tx, ty = self.path.target_centre(d)
        for i in range(d.size):
            colour = _APPROACHING_COLOUR if d[i] >= self.clear_d_m else _PAST_COLOUR
            markers.append(self._box("targets", i, float(tx[i]), float(ty[i]), -math.pi / 2.0,
                                     colour))
        for m in markers:
            m.header.frame_id = MAP_FRAME
            m.header.stamp = stamp
        return MarkerArray(markers=markers)
