"""The planner's scene handling (``contingency_ros.ros.planner_scenes.ScenePlanner``) without
ROS: which scenes and observations it takes and the problems it returns, and that each episode
plans with its own sampling stream, as offline H-control does."""

from __future__ import annotations

import numpy as np
import pytest

from contingency_msgs.msg import PerceivedScene as PerceivedSceneMsg
from contingency_ros.controller import HierarchicalController
from contingency_ros.episodes import episode_initial_state, planner_rng
from contingency_ros.planner import ContingencyPlanner
from contingency_ros.ros.convert import Scene, observation_msg
from contingency_ros.ros.diagnostics import ERROR, WARN
from contingency_ros.ros.effects import Problem
from contingency_ros.ros.planner_scenes import ScenePlanner
from contingency_ros.ros.topics import Label
from contingency_ros.scenario import Scenario

SEED, SAMPLES, DEADLINE_S = 3, 8, 0.05


@pytest.fixture
def planner(scenario: Scenario) -> ScenePlanner:
    return ScenePlanner(scenario, SAMPLES, SEED)


def scene_msg(planner: ScenePlanner, episode: int, stamp_ns: int) -> PerceivedSceneMsg:
    state = episode_initial_state(planner.sim, SEED, episode)
    return planner.codec.message(planner.perception.sense(state, None, episode), stamp_ns)


def test_each_episode_plans_with_its_own_stream(planner: ScenePlanner) -> None:
    for episode in (0, 1):
        scene = planner.take(scene_msg(planner, episode, 10**9 * (episode + 1)))
        assert isinstance(scene, Scene)
        assert scene.label == Label(episode, 0) and planner.episode == episode
        pending, problems = planner.plan(scene, 5.0, [], DEADLINE_S)
        assert problems == [Problem("no_usable_policy", f"decision e{episode}/d0: no usable "
                                    "policy; safe fallback drives", ERROR)]
        assert pending.deadline == 5.0 + DEADLINE_S and pending.deadline_s == DEADLINE_S
        assert pending.chosen is None and pending.used == [] and pending.planned >= 0.0
        offline = HierarchicalController(planner.sim, [planner.fallback],
                                         planner_rng(SEED, episode),
                                         ContingencyPlanner(planner.sim, SAMPLES))
        step = offline.act(scene.scene, policies=[planner.fallback])
        assert pending.step.action == step.action
        np.testing.assert_array_equal(pending.step.decision.collision_rate,
                                      step.decision.collision_rate)
        verdict = planner.arbiter.open(pending)
        assert verdict is not None and verdict.source == "fallback" and verdict.reason is None
        assert planner.arbiter.pending is None


def test_scenes_out_of_order_or_malformed_are_refused(planner: ScenePlanner) -> None:
    msg = scene_msg(planner, 1, 2 * 10**9)
    scene = planner.take(msg)
    assert isinstance(scene, Scene)
    planner.plan(scene, 0.0, [], DEADLINE_S)
    assert planner.take(msg) == Problem("duplicate_label", "scene e1/d0 after e1/d0: dropped",
                                        WARN)
    older = scene_msg(planner, 0, 3 * 10**9)
    assert planner.take(older) == Problem(
        "out_of_order_label", "scene e0/d0 after e1/d0: dropped")
    later = scene_msg(planner, 1, 10**9)
    later.decision = 1
    refused = planner.take(later)
    assert isinstance(refused, Problem) and refused.kind == "out_of_order_stamp"
    fast = scene_msg(planner, 2, 4 * 10**9)
    fast.ego_speed_mps = 1e6
    refused = planner.take(fast)
    assert isinstance(refused, Problem) and refused.kind == "bad_scene"
    assert refused.text.startswith("scene e2/d0: speeds outside")
    assert planner.episode == 1


def test_observations_are_checked_against_their_scene(planner: ScenePlanner) -> None:
    scene = planner.take(scene_msg(planner, 0, 10**9))
    assert isinstance(scene, Scene)
    implied = planner.perception.observation(scene.scene)[0]
    assert planner.on_observation(observation_msg(implied, scene.label)) == []
    planner.plan(scene, 0.0, [], DEADLINE_S)
    assert planner.observations.check(scene.label) is True
    assert planner.on_observation(observation_msg(implied, scene.label)) == [
        Problem("duplicate_label", "observation e0/d0 received twice")]
    wrong = implied.copy()
    wrong[0] += 1.0
    label = Label(0, 1)
    assert planner.on_observation(observation_msg(wrong, label)) == []
    msg = scene_msg(planner, 0, 2 * 10**9)
    msg.decision = label.decision
    scene = planner.take(msg)
    assert isinstance(scene, Scene) and scene.label == label
    _, problems = planner.plan(scene, 0.0, [], DEADLINE_S)
    assert problems[0] == Problem("observation_mismatch", "observation e0/d1 differs from the "
                                  "one its scene implies; served actions for it are not trusted")
    short = observation_msg(implied[:3], Label(0, 2))
    (bad,) = planner.on_observation(short)
    assert bad.kind == "bad_observation"
