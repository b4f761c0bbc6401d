"""The rclpy glue without DDS traffic: message conversions and their validation, the safe
fallback, the parameter file against the parameters the nodes declare, and the installable
entry points (node scripts, launch file)."""

from __future__ import annotations

import ast
import copy
import json
import math
import os
import stat
from pathlib import Path

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import AccelStamped
from rclpy.parameter import Parameter
from std_msgs.msg import Float32MultiArray, UInt8MultiArray

from contingency_msgs.msg import EpisodeEvent, PerceivedTarget, PlannerDecision, PlannerPolicies
from contingency_msgs.msg import PerceivedScene as PerceivedSceneMsg
from contingency_ros.cli.stack import read_config, stack_nodes
from contingency_ros.episodes import episode_initial_state
from contingency_ros.perception import PerceivedScene, Perception
from contingency_ros.ros import topics
from contingency_ros.ros.convert import (
    MarkerBuilder,
    MessageError,
    SceneCodec,
    action_msg,
    command_msg,
    decision_msg,
    description_msg,
    episode_end_msg,
    episode_start_msg,
    ground_truth_msg,
    observation_msg,
    odom_msg,
    parse_action,
    parse_command,
    parse_decision,
    parse_description,
    parse_episode_event,
    parse_observation,
    parse_planner_policies,
    parse_weights,
    planner_policies_msg,
    weights_msg,
)
from contingency_ros.ros.processes import ros_value
from contingency_ros.ros.topics import Label, LabelError
from contingency_ros.scenario import load_scenario
from contingency_ros.scripted import SafeFallbackPolicy
from contingency_ros.simulator import SimState, Simulator
from contingency_ros.world_conditions import OCCLUDED_CORNER_POLYGON_M, by_name
from contingency_testing.stack import write_checkpoints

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
    for name in ("pi1_rbinit", "pi2_rbinit"):     # the default stack's contingency policies
        assert topics.valid_policy_name(name)
        assert topics.parse_policy_topic(topics.policy_topic(name, "action")) == (name, "action")
    assert topics.parse_policy_topic("/policy/a/b/description") is None
    assert topics.parse_policy_topic("/sim/scene") is None
    with pytest.raises(ValueError):
        topics.policy_topic("bad name", "action")


def _scene(sim: Simulator, seed: int = 4, episode: int = 2, steps: int = 1,
           noise: np.random.Generator | None = None) -> tuple[SimState, PerceivedScene]:
    """The true state and its perceived scene after ``steps`` decisions of episode
    ``episode`` of run ``seed`` (the last action applied: index 4)."""
    state = episode_initial_state(sim, seed, episode)
    for _ in range(steps):
        sim.step(state, np.array([4]))
    applied = float(sim.accelerations_mps2[4]) if steps else 0.0
    return state, Perception(sim).sense(state, noise, episode, applied)


def test_scene_round_trip_is_exact(sim: Simulator) -> None:
    codec = SceneCodec(sim.scenario.ego.max_speed_mps)
    state, seen = _scene(sim)
    msg = codec.message(seen, 1_500_000_000)
    assert isinstance(msg, PerceivedSceneMsg)
    assert (msg.episode, msg.decision) == (2, 1)
    assert msg.header.frame_id == topics.MAP_FRAME and msg.header.stamp.sec == 1
    assert [t.id for t in msg.targets] == seen.target_id.tolist()
    scene = codec.parse(msg)
    assert scene.label == Label(2, 1) and scene.stamp_ns == 1_500_000_000
    back = scene.scene
    assert back.applied_accel_mps2 == seen.applied_accel_mps2 == sim.accelerations_mps2[4]
    for f in ("ego_s_m", "ego_v_mps", "episode", "decision"):
        assert getattr(back, f) == getattr(seen, f), f
    for f in ("target_id", "target_d_m", "target_v_mps", "target_d_var_m2",
              "target_v_var_m2ps2"):
        assert np.array_equal(getattr(back, f), getattr(seen, f)), f
    # Nothing hidden travels: no behaviour, no desired speed anywhere in the message.
    fields = set(PerceivedSceneMsg.get_fields_and_field_types()) | set(
        PerceivedTarget.get_fields_and_field_types())
    assert not {f for f in fields if "behaviour" in f or "desired" in f}, fields
    perception = Perception(sim)
    np.testing.assert_array_equal(perception.observation(back), perception.observation(seen))
    # Exact perception: the observation of the scene is the simulator's own.
    np.testing.assert_array_equal(perception.observation(back), sim.observation(state))


def test_scene_with_noise_round_trips_its_variances() -> None:
    noisy = Simulator(load_scenario(overrides=["perception.speed_noise_std_mps=0.5",
                                               "perception.position_noise_std_m=0.5"]))
    codec = SceneCodec(noisy.scenario.ego.max_speed_mps)
    _, seen = _scene(noisy, noise=np.random.default_rng(3))
    back = codec.parse(codec.message(seen, 0)).scene
    assert np.array_equal(back.target_d_m, seen.target_d_m)
    assert np.array_equal(back.target_v_var_m2ps2, np.full(seen.target_count, 0.25))
    assert np.array_equal(back.target_d_var_m2, np.full(seen.target_count, 0.25))


def test_scene_validation(sim: Simulator) -> None:
    codec = SceneCodec(sim.scenario.ego.max_speed_mps, max_targets=16)
    _, seen = _scene(sim, steps=0)
    good = codec.message(seen, 0)
    n = len(good.targets)

    def bad(msg: PerceivedSceneMsg) -> str:
        with pytest.raises(MessageError) as err:
            codec.parse(msg)
        return str(err.value)

    def changed(ego: dict[str, float] | None = None, target: int = 0,
                **fields: float) -> PerceivedSceneMsg:
        msg = copy.deepcopy(good)
        for k, v in (ego or {}).items():
            setattr(msg, k, v)
        for k, v in fields.items():
            setattr(msg.targets[target], k, v)
        return msg

    assert codec.parse(good).label == Label(2, 0)
    assert n >= 2
    assert "NaN or inf" in bad(changed(distance_m=math.nan))
    assert "NaN or inf" in bad(changed(target=1, speed_mps=math.inf))
    assert "ego_speed_mps" not in bad(changed({"ego_progress_m": math.nan}))
    assert "ego_s_m is nan" in bad(changed({"ego_progress_m": math.nan}))
    assert "applied_accel_mps2 is inf" in bad(changed({"ego_applied_accel_mps2": math.inf}))
    assert "negative" in bad(changed(speed_mps=-1.0))
    assert "negative" in bad(changed({"ego_speed_mps": -0.5}))
    assert "variance is negative" in bad(changed(speed_variance_m2ps2=-1.0))
    assert "variance is negative" in bad(changed(distance_variance_m2=-1e-9))
    assert "speeds outside" in bad(changed(speed_mps=1e6))
    dup = copy.deepcopy(good)
    dup.targets[1].id = dup.targets[0].id
    assert "must be distinct" in bad(dup)
    many = copy.deepcopy(good)
    many.targets = [PerceivedTarget(id=i, distance_m=10.0 + i, speed_mps=5.0)
                    for i in range(17)]
    assert "17 targets, more than 16" in bad(many)
    # Targets the scenario does not have are not malformed (another perception stack may
    # track more, or fewer): they are planned with.
    other = copy.deepcopy(good)
    other.targets = [PerceivedTarget(id=100 + i, distance_m=20.0 * i, speed_mps=8.0)
                     for i in range(3)]
    assert codec.parse(other).scene.target_id.tolist() == [100, 101, 102]
    assert codec.parse(PerceivedSceneMsg()).scene.target_count == 0


def test_ground_truth_message_carries_what_the_scene_does_not(sim: Simulator) -> None:
    state, seen = _scene(sim, steps=2)
    msg = ground_truth_msg(state, 4, 2, seen.target_id, 7)
    assert (msg.episode, msg.decision, msg.seed) == (2, 2, 4)
    assert [t.behaviour for t in msg.targets] == state.behaviour[0].tolist()
    assert [t.desired_speed_mps for t in msg.targets] == state.target_desired_v_mps[0].tolist()
    assert [t.id for t in msg.targets] == list(range(state.target_count))
    assert all(t.perceived == (t.id in seen.target_id.tolist()) for t in msg.targets)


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
    assert served.instance is None
    assert np.array_equal(served.q_values, q)
    # contingency_msgs/PolicyAction: the label as fields and header.frame_id, the action's
    # acceleration, the serving process's instance id.
    msg = action_msg(Label(1, 2), 5, q, "ab" * 32, "0123abcd", 2.0, 1_500_000_000)
    assert (msg.episode, msg.decision, msg.header.frame_id) == (1, 2, "e1/d2")
    assert (msg.action, msg.accel_mps2, msg.header.stamp.sec) == (5, 2.0, 1)
    assert parse_action(msg, 6).instance == "0123abcd"
    msg.instance = "x y"
    with pytest.raises(MessageError, match="instance"):
        parse_action(msg, 6)
    msg = action_msg(Label(1, 2), 6, q, "ab" * 32)
    with pytest.raises(MessageError, match="action index 6"):
        parse_action(msg, 6)
    for bad_q, needle in ((q[:5], "5 Q-values"), (np.full(6, np.nan, np.float32), "NaN")):
        with pytest.raises(MessageError, match=needle):
            parse_action(action_msg(Label(1, 2), 0, bad_q, "ab" * 32), 6)


def test_decision_policies_and_description_round_trip() -> None:
    payload = {
        "episode": 3, "decision": 7, "planner_seed": 5,
        "policies": [{"name": "pi_star", "role": "optimal", "weights_sha256": "ab" * 32,
                      "instance": "0123abcd", "collision_rate": 0.25, "clear_decisions": 6.5},
                     {"name": "pi1", "role": "contingency", "weights_sha256": "cd" * 32,
                      "instance": None, "collision_rate": 0.0, "clear_decisions": 9.0}],
        "chosen": "pi1", "source": "mirror", "action": 2, "accel_mps2": -1.0,
        "served_action": None, "belief": [0.5, 0.875], "target_ids": [0, 3],
        "configurations": 4, "enumerated": True, "rollout_decisions": 20,
        "compute_time_ms": 1.5, "act_ms": 2.0, "latency_ms": 2.5,
        "observation_consistent": None, "reason": "no action from pi1 within 50 ms",
        "model_error": True, "model_error_score": 2.5}
    msg = decision_msg(payload, 2_500_000_000, 0.5)
    assert msg.model_error and msg.model_error_score == 2.5
    assert msg.header.frame_id == "e3/d7" and msg.served_action == -1
    assert [p.clear_time_s for p in msg.policies] == [3.25, 4.5]
    assert [(t.id, t.p_aggressive) for t in msg.targets] == [(0, 0.5), (3, 0.875)]
    d = parse_decision(msg)
    for p in d["policies"]:
        p.pop("clear_time_s")
    assert d == {**payload, "label": "e3/d7", "stamp_s": 2.5}
    # The fallback: its own collision rate; a checked observation; a served action.
    fallback = {**payload, "policies": [], "chosen": "fallback", "source": "fallback",
                "served_action": 4, "observation_consistent": False,
                "fallback_collision_rate": 0.125}
    del fallback["reason"]
    d = parse_decision(decision_msg(fallback, 0, 0.5))
    assert d == {**fallback, "label": "e3/d7", "stamp_s": 0.0}
    assert PlannerDecision.SOURCE_FALLBACK == PlannerDecision.CHOSEN_FALLBACK == "fallback"
    with pytest.raises(ValueError):
        decision_msg({**payload, "belief": [0.5]}, 0, 0.5)    # one per target id

    listing = {"usable": ["pi_star"], "wall_time_s": 12.5, "policies": [
        {"name": "pi1", "role": "", "weights_sha256": None, "instance": None,
         "state": "no_description", "alive": False, "reason": None, "resets": 0,
         "advertised_wall_s": None},
        {"name": "pi_star", "role": "optimal", "weights_sha256": "ab" * 32,
         "instance": "0123abcd", "state": "usable", "alive": True, "reason": None,
         "resets": 2, "advertised_wall_s": 11.0}]}
    assert parse_planner_policies(planner_policies_msg(listing)) == listing
    assert parse_planner_policies(PlannerPolicies())["wall_time_s"] == 0.0

    desc = description_msg("pi1", "contingency", "/m/pi1.safetensors", "cd" * 32, 1234,
                           {"name": "pi1", "nested": {"x": [1, 2]}}, "/policy_pi1",
                           "0123abcd", 99.5)
    assert parse_description(desc, "policy pi1 description") == {
        "name": "pi1", "role": "contingency", "checkpoint": "/m/pi1.safetensors",
        "weights_sha256": "cd" * 32, "weights_bytes": 1234,
        "metadata": {"name": "pi1", "nested": {"x": [1, 2]}}, "node": "/policy_pi1",
        "instance": "0123abcd", "since_wall_s": 99.5}
    # A checkpoint's metadata may hold NaN (an undefined selection metric): it goes through.
    nan_meta = parse_description(description_msg(
        "pi1", "contingency", "", "cd" * 32, 1, {"avg_metric": math.nan}, "", "", 0.0),
        "policy pi1 description")["metadata"]
    assert math.isnan(nan_meta["avg_metric"])
    # Every shipped checkpoint's metadata can be described.
    for meta_path in sorted((REPO / "models").glob("*.json")):
        meta = json.loads(meta_path.read_text())
        desc_meta = parse_description(description_msg(
            meta["name"], meta["role"], "", meta["weights_sha256"], 1, meta, "", "", 0.0),
            meta_path.name)["metadata"]
        assert json.dumps(desc_meta) == json.dumps(meta), meta_path
    for text, needle in (("{", "not valid JSON"), ("[1]", "a list"), ("", "not valid JSON"),
                         ("[" * 100_000, "not valid JSON")):
        desc.metadata_json = text
        with pytest.raises(MessageError, match=needle):
            parse_description(desc, "policy pi1 description")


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
    event = parse_episode_event(episode_end_msg(2, 1, "lockstep", 3_000_000_000, "success",
                                                9, -0.9, 0, 1))
    assert event == {"event": "end", "episode": 2, "seed": 1, "outcome": "success",
                     "steps": 9, "score": -0.9, "late_commands": 0, "fallback_decisions": 1,
                     "sim_time_s": 3.0}
    start = episode_start_msg(4, 1, "realtime", 1_000_000_000)
    assert (start.header.stamp.sec, start.header.frame_id) == (1, "map")
    assert parse_episode_event(start) == {"event": "start", "episode": 4, "seed": 1,
                                          "mode": "realtime", "sim_time_s": 1.0}
    for bad in (EpisodeEvent(), EpisodeEvent(event="restart"),
                EpisodeEvent(event="end", outcome="crash"), EpisodeEvent(event="end")):
        with pytest.raises(MessageError):
            parse_episode_event(bad)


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


def test_markers_outline_the_worlds_occluders() -> None:
    sim = Simulator(load_scenario(None, by_name("occluded_corner").world_overrides))
    state = episode_initial_state(sim, 0, 3)
    markers = MarkerBuilder(sim).message(state, 7).markers
    (truck,) = [m for m in markers if m.ns == "occluders"]
    assert truck.header.frame_id == "map" and truck.type == truck.LINE_STRIP
    assert [(p.x, p.y) for p in truck.points] == list(OCCLUDED_CORNER_POLYGON_M)
    assert len(markers) == 4 + state.target_count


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
    assert [s.name for s in specs] == ["sim_node", "policy_pi_star", "policy_pi1_rbinit",
                                       "policy_pi2_rbinit", "planner_node"]
    assert [s.params["policy_name"] for s in specs if s.executable == "policy_node"] == [
        "pi_star", "pi1_rbinit", "pi2_rbinit"]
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


def test_the_default_stack_is_the_recommended_controller() -> None:
    """config/stack.yaml runs H-control + init. over pi*, pi1 + init. and pi2 + init. (the
    offline controller hcontrol_rbinit_pi1_pi2's policies, in its planning order), each policy
    named after its checkpoint, and the sim waits for all three; config/paper_pair.yaml is the
    same file without pi2_rbinit."""
    from contingency_ros.evaluation import HCONTROL_POLICIES

    stack = read_config(REPO / "config" / "stack.yaml")
    checkpoints = [Path(p["checkpoint"]).name for p in stack.values() if "checkpoint" in p]
    assert checkpoints == list(HCONTROL_POLICIES["hcontrol_rbinit_pi1_pi2"])
    assert stack["planner_node"]["policies"] == ["pi_star:optimal", "pi1_rbinit:contingency",
                                                 "pi2_rbinit:contingency"]
    # Each policy is named after the checkpoint it serves (models/pi1_rbinit: pi1_rbinit).
    assert [p["policy_name"] for p in stack.values() if "checkpoint" in p] == checkpoints
    assert [k for k, p in stack.items() if "checkpoint" in p] == [
        f"policy_{name}" for name in checkpoints]
    assert stack["sim_node"]["min_usable_policies"] == 3
    pair = read_config(REPO / "config" / "paper_pair.yaml")
    assert [Path(p["checkpoint"]).name for p in pair.values() if "checkpoint" in p] == list(
        HCONTROL_POLICIES["hcontrol_rbinit"])
    expected = {k: dict(v) for k, v in stack.items() if k != "policy_pi2_rbinit"}
    expected["planner_node"]["policies"] = ["pi_star:optimal", "pi1_rbinit:contingency"]
    expected["sim_node"]["min_usable_policies"] = 2
    assert pair == expected


def test_node_scripts_and_launch_file_are_installable() -> None:
    for exe in ("sim_node", "policy_node", "planner_node"):
        path = REPO / "scripts" / "nodes" / exe
        text = path.read_text()
        assert text.startswith("#!/usr/bin/env python3\n")
        assert os.stat(path).st_mode & stat.S_IXUSR
        assert '"' + exe + '": "' in text       # its entry in the launcher's ENTRY_POINTS
        compile(text, str(path), "exec")
    launch = (REPO / "launch" / "contingency.launch.py").read_text()
    tree = ast.parse(launch)
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description"
               for n in tree.body)
    # The launch file starts what the params file lists, as contingency-stack does
    # (test_ros2_cli.py runs it under the real ros2 launch).
    assert "stack_nodes(" in launch and 'executable="stack_summary"' in launch
    from contingency_ros.cli.stack import read_config, stack_nodes

    specs = stack_nodes(read_config(REPO / "config" / "stack.yaml"), True)
    assert {s.executable for s in specs} == {"sim_node", "policy_node", "planner_node",
                                             "recorder_node"}
    for s in specs:
        assert (REPO / "scripts" / "nodes" / s.executable).exists()
    assert '"config", "stack.yaml"' in launch


def test_runtime_docs_topic_table_names_the_types_the_code_uses() -> None:
    from builders import runtime_topic_table

    table = runtime_topic_table()
    code = {**topics.TOPIC_TYPES, topics.SIM_START: "std_srvs/srv/Trigger",
            **{f"/policy/<name>/{leaf}": t for leaf, t in topics.POLICY_TYPES.items()}}
    assert {t: row["type"] for t, row in table.items()} == code
    assert table[topics.DECISION]["publishers"] == ("planner_node",)
    subscribers = table[topics.GROUND_TRUTH]["subscribers"]
    assert isinstance(subscribers, tuple) and "planner_node" not in subscribers
    # Every contingency_msgs type of the table is one of the interface package's messages.
    msgs = {p.stem for p in (REPO / "contingency_msgs" / "msg").glob("*.msg")}
    for row in table.values():
        package, _, name = str(row["type"]).partition("/msg/")
        assert package != "contingency_msgs" or name in msgs, row
