"""The stack's coordinate frames and the tf2 transforms that place them (/tf, /tf_static).

Frames (x east, y north, z up; metres, yaw in radians about z, 0 = east):

- ``map``: the junction, fixed; the two roads cross at its origin. The road edges and the ego's
  path are drawn in it; every other frame's parent.
- ``ego``: the ego's base link at the centre of its footprint on the ground, x forward along
  its heading (``EgoPath.pose`` at its arc length): it moves each decision (/tf).
- ``target_<id>``: each target of the world, ``<id>`` the track id the perceived scene gives it
  (/sim/scene ``targets[].id``, its index in the world), at the centre of its footprint on the
  oncoming lane, heading south (yaw -pi/2), x forward (/tf). These are the world's true poses,
  as the markers draw them; what the sensors report of them (noisy, only those in range) is
  on /sim/scene.
- ``conflict_point``: fixed (/tf_static), where the ego path crosses the oncoming lane's centre
  line (``EgoPath.conflict_point``), axes as ``map``'s; target distances count from here.

``SceneFrames`` computes the poses from the simulator's geometry and state; the markers
(``convert.MarkerBuilder``) are drawn in these frames from the same poses, and ``tf_message``
turns poses into the ``tf2_msgs/TFMessage`` sim_node publishes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from builtin_interfaces.msg import Time
from geometry_msgs.msg import TransformStamped
from tf2_msgs.msg import TFMessage

from .topics import EGO_FRAME, MAP_FRAME

if TYPE_CHECKING:
    from ..simulator import SimState, Simulator

CONFLICT_FRAME = "conflict_point"
TARGET_FRAME_PREFIX = "target_"
TARGET_YAW = -math.pi / 2.0          # targets drive south on the oncoming lane
_NS_PER_S = 1_000_000_000


def target_frame(track_id: int) -> str:
    """The frame of the target whose track id is ``track_id``: ``target_<id>``."""
    return f"{TARGET_FRAME_PREFIX}{int(track_id)}"


@dataclass(frozen=True)
class FramePose:
    """Frame ``child`` in frame ``parent``: its origin (x, y, z) and its yaw about z."""

    parent: str
    child: str
    x: float
    y: float
    z: float
    yaw: float


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """The rotation by ``yaw`` about z as a quaternion (x, y, z, w)."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def transform_msg(pose: FramePose, stamp_ns: int) -> TransformStamped:
    """``pose`` as a geometry_msgs/TransformStamped stamped ``stamp_ns``."""
    msg = TransformStamped()
    msg.header.stamp = Time(sec=stamp_ns // _NS_PER_S, nanosec=stamp_ns % _NS_PER_S)
    msg.header.frame_id = pose.parent
    msg.child_frame_id = pose.child
    t = msg.transform
    t.translation.x, t.translation.y, t.translation.z = pose.x, pose.y, pose.z
    r = t.rotation
    r.x, r.y, r.z, r.w = yaw_quaternion(pose.yaw)
    return msg


def tf_message(poses: Sequence[FramePose], stamp_ns: int) -> TFMessage:
    """The poses as one tf2_msgs/TFMessage, each transform stamped ``stamp_ns``."""
    return TFMessage(transforms=[transform_msg(p, stamp_ns) for p in poses])


class SceneFrames:
    """The frames' poses for one simulator (its scenario's geometry)."""

    def __init__(self, sim: Simulator) -> None:
        self.path = sim.path
        cx, cy = self.path.conflict_point
        self._static = [FramePose(MAP_FRAME, CONFLICT_FRAME, cx, cy, 0.0, 0.0)]

    def static_poses(self) -> list[FramePose]:
        """The fixed frames (/tf_static)."""
        return list(self._static)

    def ego_pose(self, state: SimState) -> FramePose:
        """The ``ego`` frame of environment 0 of ``state``."""
        x, y, yaw = self.path.pose(state.ego_s_m[:1])
        return FramePose(MAP_FRAME, EGO_FRAME, float(x[0]), float(y[0]), 0.0, float(yaw[0]))

    def target_poses(self, state: SimState) -> list[FramePose]:
        """The ``target_<id>`` frame of each target of environment 0 of ``state``, by id."""
        tx, ty = self.path.target_centre(state.target_d_m[0])
        return [FramePose(MAP_FRAME, target_frame(i), float(tx[i]), float(ty[i]), 0.0,
                          TARGET_YAW) for i in range(tx.size)]

    def poses(self, state: SimState) -> list[FramePose]:
        """The moving frames (/tf): the ego's, then every target's by id."""
        return [self.ego_pose(state), *self.target_poses(state)]

    def message(self, state: SimState, stamp_ns: int) -> TFMessage:
        """/tf of ``state`` at ``stamp_ns`` (the scene's stamp)."""
        return tf_message(self.poses(state), stamp_ns)

    def static_message(self, stamp_ns: int) -> TFMessage:
        """/tf_static, stamped ``stamp_ns``."""
        return tf_message(self._static, stamp_ns)
