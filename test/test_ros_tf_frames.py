"""The tf2 frames sim_node publishes (``contingency_ros.ros.tf_frames``): ``map`` -> ``ego`` and
``map`` -> ``target_<id>`` on /tf, ``map`` -> ``conflict_point`` on /tf_static, at the poses the
scenario's geometry gives (checked against numbers worked out from the geometry here), each
marker box in its vehicle's frame where the map-frame pose of that vehicle puts it, and every
transform stamped with the scene's stamp."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from tf2_msgs.msg import TFMessage

from contingency_ros.episodes import episode_initial_state
from contingency_ros.ros import topics
from contingency_ros.ros.convert import MarkerBuilder, command_msg, time_ns
from contingency_ros.ros.sim_parameters import SimParameters
from contingency_ros.ros.sim_session import SIM_TIME_START_NS, Publish, SimSession
from contingency_ros.ros.tf_frames import CONFLICT_FRAME, SceneFrames, target_frame
from contingency_ros.scenario import load_scenario
from contingency_ros.simulator import Simulator
from contingency_ros.worlds import make_world


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator(load_scenario(None))


def yaw_of(q: object) -> float:
    """The yaw of a quaternion that rotates about z only."""
    assert q.x == 0.0 and q.y == 0.0  # type: ignore[attr-defined]
    return 2.0 * math.atan2(q.z, q.w)  # type: ignore[attr-defined]


def by_child(msg: TFMessage) -> dict[str, object]:
    return {t.child_frame_id: t for t in msg.transforms}


def test_ego_frame_follows_the_left_turn_path(sim: Simulator) -> None:
    """The ego's origin from the geometry by hand: on the approach x = w/2, y runs north from
    w/2 - R - L, heading north; at the arc's end it is at (w/2 - R, w/2) heading west."""
    g = sim.scenario.geometry
    w, R, L = g.lane_width_m, g.turn_radius_m, g.approach_length_m
    frames = SceneFrames(sim)
    state = episode_initial_state(sim, 0, 0)
    for s_m, (x, y, yaw) in [
            (0.0, (w / 2, w / 2 - R - L, math.pi / 2)),
            (L - 3.0, (w / 2, w / 2 - R - 3.0, math.pi / 2)),
            (L + R * math.pi / 2, (w / 2 - R, w / 2, math.pi)),
            (L + R * math.pi / 2 + 4.0, (w / 2 - R - 4.0, w / 2, math.pi))]:
        state.ego_s_m[:] = s_m
        (ego,) = [t for t in frames.message(state, 5).transforms if t.child_frame_id == "ego"]
        assert (ego.header.frame_id, ego.child_frame_id) == ("map", "ego")
        tr = ego.transform.translation
        assert (tr.x, tr.y, tr.z) == pytest.approx((x, y, 0.0), abs=1e-9), s_m
        assert yaw_of(ego.transform.rotation) == pytest.approx(yaw, abs=1e-9)


def test_target_frames_sit_on_the_oncoming_lane_by_distance(sim: Simulator) -> None:
    """target_<i> is at x = -w/2 (the southbound lane's centre), d_i north of the conflict
    point, heading south; the conflict point is where the path crosses x = -w/2."""
    g = sim.scenario.geometry
    w, R, L = g.lane_width_m, g.turn_radius_m, g.approach_length_m
    theta = math.acos((R - w) / R)
    conflict_y = w / 2 - R + R * math.sin(theta)
    frames = SceneFrames(sim)
    (static,) = frames.static_message(7).transforms
    assert (static.header.frame_id, static.child_frame_id) == ("map", CONFLICT_FRAME)
    assert (static.transform.translation.x, static.transform.translation.y) == pytest.approx(
        (-w / 2, conflict_y), abs=1e-9)
    assert sim.path.conflict_s_m == pytest.approx(L + R * theta)
    assert yaw_of(static.transform.rotation) == 0.0

    state = episode_initial_state(sim, 2, 1)
    n = state.target_count
    assert n >= 2
    state.target_d_m[0, :] = np.linspace(-5.0, 40.0, n)
    msg = frames.message(state, 7)
    assert [t.child_frame_id for t in msg.transforms] == ["ego", *(f"target_{i}"
                                                                    for i in range(n))]
    got = by_child(msg)
    for i in range(n):
        t = got[target_frame(i)]
        assert t.header.frame_id == "map"  # type: ignore[attr-defined]
        tr = t.transform.translation  # type: ignore[attr-defined]
        assert (tr.x, tr.y, tr.z) == pytest.approx(
            (-w / 2, conflict_y + state.target_d_m[0, i], 0.0), abs=1e-9)
        assert yaw_of(t.transform.rotation) == pytest.approx(-math.pi / 2)  # type: ignore
        q = t.transform.rotation  # type: ignore[attr-defined]
        assert (q.z, q.w) == pytest.approx((-math.sqrt(0.5), math.sqrt(0.5)))


def test_markers_are_drawn_in_the_frames_where_the_poses_put_them(sim: Simulator) -> None:
    """Each box is centred 0.75 m over its frame's origin with no rotation of its own, so in
    map it stands where the frame is: the ego at its path pose, each target at its lane
    position; the road and the path stay in map."""
    builder = MarkerBuilder(sim)
    state = episode_initial_state(sim, 4, 2)
    state.ego_s_m[:] = sim.path.approach_length_m + 2.0         # on the arc: yaw not pi/2
    markers = builder.message(state, 123).markers
    tf = by_child(builder.frames.message(state, 123))
    assert [(m.ns, m.header.frame_id) for m in markers[:2]] == [("road", "map"), ("road", "map")]
    boxes = markers[2:]
    assert [m.header.frame_id for m in boxes] == ["ego", *(f"target_{i}"
                                                         for i in range(state.target_count))]
    ex, ey, eyaw = sim.path.pose(state.ego_s_m[:1])
    tx, ty = sim.path.target_centre(state.target_d_m[0])
    expected = [(float(ex[0]), float(ey[0]), float(eyaw[0]))] + [
        (float(a), float(b), -math.pi / 2) for a, b in zip(tx, ty, strict=True)]
    for m, (x, y, yaw) in zip(boxes, expected, strict=True):
        p, q = m.pose.position, m.pose.orientation
        assert (p.x, p.y, p.z, q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.75, 0.0, 0.0, 0.0, 1.0)
        frame = tf[m.header.frame_id].transform  # type: ignore[attr-defined]
        assert (frame.translation.x, frame.translation.y) == pytest.approx((x, y), abs=1e-9)
        assert yaw_of(frame.rotation) == pytest.approx(yaw, abs=1e-9)
        assert time_ns(m.header.stamp) == 123
    assert all(time_ns(t.header.stamp) == 123  # type: ignore[attr-defined]
               for t in tf.values())


def test_session_publishes_tf_with_each_scene_stamp_and_the_static_frames() -> None:
    """Over a lockstep episode: one /tf per decision, stamped with that decision's scene and
    holding the ego (at the scene's progress) and every target, the scene's track ids among
    them; /tf_static once at the episode's start; both survive CDR."""
    scenario = load_scenario(None)
    params = SimParameters(seed=5, episodes=1)
    s = SimSession(make_world(params.world, scenario), scenario, scenario, params)
    n_targets = episode_initial_state(s.sim, 5, 0).target_count
    accel = float(s.sim.accelerations_mps2.max())
    outs = list(s.start(0.0))
    s.published(0.0)
    now = 0.0
    while not s.done:
        now += 0.01
        label = s.label
        assert label is not None
        assert s.on_command(command_msg(label, s.sim_ns, accel), now) is None
        outs += list(s.advance(now))
        s.published(now)
    pubs = [o for o in outs if isinstance(o, Publish)]
    statics = [o.msg for o in pubs if o.topic == topics.TF_STATIC]
    assert len(statics) == 1
    assert [t.child_frame_id for t in statics[0].transforms] == [CONFLICT_FRAME]
    assert time_ns(statics[0].transforms[0].header.stamp) == SIM_TIME_START_NS
    scenes = [o.msg for o in pubs if o.topic == topics.SCENE]
    tfs = [o.msg for o in pubs if o.topic == topics.TF]
    assert len(tfs) == len(scenes) >= 2
    path = s.sim.path
    for scene, tf in zip(scenes, tfs, strict=True):
        stamps = {time_ns(t.header.stamp) for t in tf.transforms}
        assert stamps == {time_ns(scene.header.stamp)}
        frames = by_child(deserialize_message(serialize_message(tf), TFMessage))
        x, y, _ = path.pose(np.array([scene.ego_progress_m]))
        ego = frames["ego"].transform.translation  # type: ignore[attr-defined]
        assert (ego.x, ego.y) == pytest.approx((x[0], y[0]), abs=1e-9)
        assert {target_frame(t.id) for t in scene.targets} <= frames.keys()
        assert len(frames) == 1 + n_targets
