"""The rclpy glue without DDS traffic: message conversions and their validation, the safe
fallback, the parameter file against the parameters the nodes declare, and the installable
entry points (node scripts, launch file)."""

from __future__ import annotations

import ast
import math
import os
import stat
from pathlib import Path

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import AccelStamped
from rclpy.parameter import Parameter
from std_msgs.msg import Float32MultiArray, String, UInt8MultiArray

from contingency_ros.cli.stack import read_config, stack_nodes
from contingency_ros.episodes import episode_initial_state
from contingency_ros.ros import topics
from contingency_ros.ros.convert import (
    MarkerBuilder,
    MessageError,
    SceneCodec,
    action_msg,
    command_msg,
    observation_msg,
    odom_msg,
    parse_action,
    parse_command,
    parse_episode_event,
    parse_observation,
    parse_weights,
    weights_msg,
)
from contingency_ros.ros.processes import ros_value
from contingency_ros.ros.testing import write_checkpoints
from contingency_ros.ros.topics import Label, LabelError
from contingency_ros.scripted import SafeFallbackPolicy
from contingency_ros.simulator import Simulator

REPO = Path(__file__).resolve().parents[1]


def test_labels_and_policy_topics() -> None:
    assert str(Label(3, 14)) == "e3/d14"
    assert Label.parse("e3/d14") == Label(3, 14)
    assert Label(3, 14) < Label(3, 15) < Label(4, 0)
    for bad in ("", "e3", "e-1/d2", "e3/d14/x", "3/14", "e1/d" + "9" * 12):
        with pytest.raises(LabelError):
            Label.parse(bad)
    assert topics.policy_topic("pi1", "action") == "/policy/pi1/action"
    assert topics.parse_policy_topic("/policy/pi_star/description") == ("pi_star", "description")
    assert topics.parse_policy_topic("/policy/a/b/description") is None
    assert topics.parse_policy_topic("/sim/scene") is None
    with pytest.raises(ValueError):
        topics.policy_topic("bad name", "action")


def test_scene_round_trip_is_exact(sim: Simulator) -> None:
    codec = SceneCodec(sim.scenario.targets.count, sim.scenario.ego.max_speed_mps)
    state = episode_initial_state(sim, 4, 2)
    sim.step(state, np.array([4]))
    msg = codec.message(state, Label(2, 1), 1_500_000_000, -1.0)
    assert msg.header.frame_id == "e2/d1" and msg.header.stamp.sec == 1
    assert msg.name[:2] == ["ego", "target_0"] and len(msg.name) == state.target_count + 1
    scene = codec.parse(msg)
    assert scene.label == Label(2, 1) and scene.stamp_ns == 1_500_000_000
    assert scene.applied_accel_mps2 == -1.0
    for f in ("ego_s_m", "ego_v_mps", "target_d_m", "target_v_mps", "target_desired_v_mps"):
        assert np.array_equal(getattr(scene.state, f), getattr(state, f)), f
    assert scene.state.decision_index.tolist() == [1]
    assert not scene.state.behaviour.any()          # behaviour never travels
    np.testing.assert_array_equal(sim.observation(scene.state), sim.observation(state))


def test_scene_validation(sim: Simulator) -> None:
    n = sim.scenario.targets.count
    codec = SceneCodec(n, sim.scenario.ego.max_speed_mps)
    good = codec.message(episode_initial_state(sim, 0, 0), Label(0, 0), 0, 0.0)

    def bad(**changes: object) -> str:
        msg = codec.message(episode_initial_state(sim, 0, 0), Label(0, 0), 0, 0.0)
        for k, v in changes.items():
            if k == "frame_id":
                msg.header.frame_id = str(v)
            else:
                setattr(msg, k, v)
        with pytest.raises(MessageError) as err:
            codec.parse(msg)
        return str(err.value)

    assert codec.parse(good).label == Label(0, 0)
    assert "inconsistent array lengths" in bad(velocity=[1.0] * n)
    assert "targets" in bad(name=good.name[:-1], position=good.position[:-1],
                            velocity=good.velocity[:-1], effort=good.effort[:-1])
    assert "joint names" in bad(name=["x"] * (n + 1))
    assert "NaN or inf" in bad(position=[math.inf] * (n + 1))
    assert "speeds outside" in bad(velocity=[-1.0] * (n + 1))
    assert "not of the form" in bad(frame_id="map")


def test_observation_and_action_round_trip_and_validation(sim: Simulator) -> None:
    size = sim.observation_size
    obs = sim.observation(episode_initial_state(sim, 0, 1))[0]
    label, back = parse_observation(observation_msg(obs, Label(1, 2)), size)
    assert label == Label(1, 2) and np.array_equal(back[0], obs)
    for msg, needle in (
            (observation_msg(obs[:-1], Label(1, 2)), "values"),
            (observation_msg(np.full(size, np.nan, np.float32), Label(1, 2)), "NaN"),
            (Float32MultiArray(data=obs.tolist()), "layout.dim is empty")):
        with pytest.raises(MessageError, match=needle):
            parse_observation(msg, size)

    q = np.arange(6, dtype=np.float32)
    served = parse_action(action_msg(Label(1, 2), 5, q, "ab" * 32), 6)
    assert (served.label, served.action, served.digest) == (Label(1, 2), 5, "ab" * 32)
    assert np.array_equal(served.q_values, q)
    for index in (6.0, -1.0, 2.5, math.nan):
        msg = action_msg(Label(1, 2), 0, q, "ab" * 32)
        msg.data[0] = index
        with pytest.raises(MessageError):
            parse_action(msg, 6)


def test_command_weights_and_episode_events(sim: Simulator) -> None:
    accels = sim.accelerations_mps2
    assert parse_command(command_msg(Label(0, 3), 5, -2.0), accels) == (Label(0, 3),
                                                                        int(np.flatnonzero(
                                                                            accels == -2.0)[0]))
    for value in (3.3, math.nan, math.inf):
        msg = AccelStamped()
        msg.header.frame_id = "e0/d3"
        msg.accel.linear.x = value
        with pytest.raises(MessageError):
            parse_command(msg, accels)
    blob = bytes(range(256)) * 10
    assert parse_weights(weights_msg(blob, "cd" * 32), 1 << 20) == (blob, "cd" * 32)
    with pytest.raises(MessageError, match="limit"):
        parse_weights(weights_msg(blob, "cd" * 32), 100)
    with pytest.raises(MessageError):
        parse_weights(UInt8MultiArray(), 100)
    event = parse_episode_event(String(data='{"event":"end","episode":2,"seed":1,'
                                            '"outcome":"success","steps":9}'))
    assert event["outcome"] == "success"
    for text in ("[]", "{", '{"event":"start","episode":-1,"seed":0}',
                 '{"event":"end","episode":1,"seed":0,"outcome":"crash"}',
                 '{"event":"start","episode":true,"seed":0}'):
        with pytest.raises(MessageError):
            parse_episode_event(String(data=text))


def test_odometry_and_markers_never_reveal_behaviour(sim: Simulator) -> None:
    state = episode_initial_state(sim, 0, 3)
    odom = odom_msg(sim.path, 0.0, 6.0, 0)
    x, y, yaw = sim.path.pose(np.array([0.0]))
    assert (odom.pose.pose.position.x, odom.pose.pose.position.y) == (x[0], y[0])
    assert math.isclose(2 * math.atan2(odom.pose.pose.orientation.z,
                                       odom.pose.pose.orientation.w), yaw[0])
    builder = MarkerBuilder(sim)
    flipped = state.copy()
    flipped.behaviour[:] = 1 - flipped.behaviour
    a, b = builder.message(state, 7), builder.message(flipped, 7)
    assert len(a.markers) == 3 + state.target_count
    assert a == b


def test_safe_fallback_stops_before_the_zone_and_clears_it_when_committed(
        sim: Simulator) -> None:
    fallback = SafeFallbackPolicy(sim)
    for k in range(20):
        state = episode_initial_state(sim, 9, k)
        for _ in range(sim.scenario.timing.max_decisions):
            out = sim.step(state, fallback(sim.observation(state)))
            assert not out.collided[0] and not out.success[0]
        assert state.ego_s_m[0] < sim.table.zone_enter_s_m
        assert state.ego_v_mps[0] == 0.0
    inside = episode_initial_state(sim, 9, 0)
    inside.ego_s_m[:] = sim.table.zone_enter_s_m + 0.5
    inside.ego_v_mps[:] = 2.0
    assert fallback(sim.observation(inside))[0] == int(np.argmax(sim.accelerations_mps2))


def test_ros_values_for_the_command_line() -> None:
    assert [ros_value(v) for v in (True, False, "", "x", 2, 0.5)] == [
        "true", "false", "''", "x", "2", "0.5"]


def test_stack_yaml_names_only_declared_parameters(tmp_path: Path) -> None:
    """Every value of config/stack.yaml is a parameter its node declares, of the same type."""
    from planner_node.node import PlannerNode
    from policy_nodes.node import PolicyNode
    from sim_node.node import SimNode

    config = read_config(REPO / "config" / "stack.yaml")
    specs = stack_nodes(config, record=False)
    assert [s.name for s in specs] == ["sim_node", "policy_pi_star", "policy_pi1",
                                       "planner_node"]
    assert [s.params["policy_name"] for s in specs if s.executable == "policy_node"] == [
        "pi_star", "pi1"]
    models = write_checkpoints(tmp_path, [("pi_star", "optimal", 0)])
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=199)
    try:
        classes = {"sim_node": SimNode, "policy_node": PolicyNode, "planner_node": PlannerNode}
        for spec in specs:
            params = {**config["/**"], **spec.params}
            overrides = [Parameter("checkpoint", value=str(models / "pi_star"))]
            node = classes[spec.executable](context=ctx, parameter_overrides=overrides)
            try:
                for name, value in params.items():
                    if name == "checkpoint":
                        continue
                    assert node.has_parameter(name), f"{spec.name}: {name} is not declared"
                    declared = node.get_parameter(name).value
                    assert type(declared) is type(value), (spec.name, name, declared, value)
            finally:
                node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_node_scripts_and_launch_file_are_installable() -> None:
    for exe, package in (("sim_node", "sim_node"), ("policy_node", "policy_nodes"),
                         ("planner_node", "planner_node")):
        path = REPO / "scripts" / "nodes" / exe
        text = path.read_text()
        assert text.startswith("#!/usr/bin/env python3\n")
        assert os.stat(path).st_mode & stat.S_IXUSR
        assert f"from {package}.main import main" in text
        compile(text, str(path), "exec")
    launch = (REPO / "launch" / "contingency.launch.py").read_text()
    tree = ast.parse(launch)
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description"
               for n in tree.body)
    for exe in ("sim_node", "policy_node", "planner_node", "recorder_node"):
        assert f'executable="{exe}"' in launch
    assert '"config", "stack.yaml"' in launch
