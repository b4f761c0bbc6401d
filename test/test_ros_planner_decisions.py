"""The planner's finished decisions (``contingency_ros.ros.planner_decisions.DecisionBook``)
without ROS: the command and the /planner/decision message of a verdict, read back with
``convert.parse_decision``, the problems they raise, the counts and the status summary."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from contingency_ros.episodes import episode_initial_state
from contingency_ros.ros.arbitration import Pending, Planned, Verdict
from contingency_ros.ros.convert import Scene, ServedAction, parse_command, parse_decision
from contingency_ros.ros.diagnostics import OK, WARN
from contingency_ros.ros.effects import Problem
from contingency_ros.ros.planner_decisions import DecisionBook
from contingency_ros.ros.planner_scenes import ScenePlanner
from contingency_ros.ros.registry import PolicyRecord
from contingency_ros.scenario import Scenario

SEED, DEADLINE_S, STAMP_NS = 7, 0.05, 12_345_000_000
DIGEST, INSTANCE = "c" * 64, "proc-A"


@pytest.fixture
def planner(scenario: Scenario) -> ScenePlanner:
    return ScenePlanner(scenario, 8, SEED)


@pytest.fixture
def book(planner: ScenePlanner) -> DecisionBook:
    return DecisionBook(planner.sim.accelerations_mps2, SEED,
                        planner.sim.scenario.timing.decision_dt_s)


def fallback_pending(planner: ScenePlanner, received: float) -> Pending:
    state = episode_initial_state(planner.sim, SEED, 2)
    scene = planner.take(planner.codec.message(planner.perception.sense(state, None, 2),
                                               STAMP_NS))
    assert isinstance(scene, Scene)
    pending, _ = planner.plan(scene, received, [], DEADLINE_S)
    return pending


def test_fallback_decision_numbers(planner: ScenePlanner, book: DecisionBook) -> None:
    p = fallback_pending(planner, 100.0)
    p.planned = 100.004
    verdict = planner.arbiter.open(p)
    assert verdict is not None
    assert book.served_problems(verdict) == []
    accel = float(planner.sim.accelerations_mps2[p.step.action])
    command = book.command(verdict)
    assert command.accel.linear.x == accel
    assert parse_command(command, planner.sim.accelerations_mps2) == (p.scene.label,
                                                                     p.step.action)
    msg, problems = book.record(verdict, 100.0125)
    assert problems == []
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345_000_000)
    d = p.step.decision
    got = parse_decision(msg)
    assert got["label"] == "e2/d0" and (got["episode"], got["decision"]) == (2, 0)
    assert got["planner_seed"] == SEED and got["stamp_s"] == 12.345
    assert got["policies"] == [] and got["chosen"] == "fallback" and got["source"] == "fallback"
    assert got["action"] == p.step.action and got["accel_mps2"] == accel
    assert got["served_action"] is None and "reason" not in got
    assert got["fallback_collision_rate"] == float(d.collision_rate[0])
    assert got["target_ids"] == p.step.estimate.target_id.tolist()
    assert got["belief"] == pytest.approx([round(float(x), 6) for x in d.belief.p_aggressive()])
    assert got["configurations"] == d.configurations
    assert got["rollout_decisions"] == d.rollout_decisions
    assert got["act_ms"] == pytest.approx(4.0) and got["latency_ms"] == pytest.approx(12.5)
    assert got["observation_consistent"] is None and got["model_error"] is False
    assert book.decisions == 1 and dict(book.sources) == {"fallback": 1}
    level, text, values = book.summary([], 2, ["rogue", "extra"])
    assert (level, text) == (WARN, "usable policies: none (fallback)")
    assert values == {"decisions": 1, "source.fallback": 1, "episode": 2,
                      "planner_seed": SEED, "ignored_policies": "extra,rogue"}


def test_mismatched_served_action_and_model_error(planner: ScenePlanner,
                                                  book: DecisionBook) -> None:
    p = fallback_pending(planner, 50.0)
    chosen = Planned(PolicyRecord("pi1", 0.75), "pi1", "contingency", DIGEST, INSTANCE)
    decision = dataclasses.replace(p.step.decision, model_error=True,
                                   model_error_score=2.3456789)
    p = dataclasses.replace(p, used=[chosen], chosen=chosen,
                            step=dataclasses.replace(p.step, decision=decision))
    other = (p.step.action + 1) % planner.sim.n_actions
    served = ServedAction(p.scene.label, other, np.zeros(planner.sim.n_actions, np.float32),
                          DIGEST, INSTANCE)
    reason = f"pi1 served action {other}, its mirror chose {p.step.action}"
    verdict = Verdict(p, served, "mirror", reason, True, served_mismatch=True)
    assert book.served_problems(verdict) == [
        Problem("served_action_mismatch", f"decision e2/d0: {reason}")]
    msg, problems = book.record(verdict, 50.25)
    assert problems == [Problem("model_error", "decision e2/d0: a target's readings leave the "
                                "model (score 2.35); planned for conservatively")]
    got = parse_decision(msg)
    dt = planner.sim.scenario.timing.decision_dt_s
    clear = round(float(decision.clear_decisions[0]), 3)
    assert got["policies"] == [{
        "name": "pi1", "role": "contingency", "weights_sha256": DIGEST, "instance": INSTANCE,
        "collision_rate": float(decision.collision_rate[0]), "clear_decisions": clear,
        "clear_time_s": pytest.approx(clear * dt)}]
    assert got["chosen"] == "pi1" and got["source"] == "mirror" and got["reason"] == reason
    assert got["served_action"] == other and got["observation_consistent"] is True
    assert got["model_error"] is True and got["model_error_score"] == pytest.approx(2.345679)
    assert got["latency_ms"] == pytest.approx(250.0) and "fallback_collision_rate" not in got
    book.record(Verdict(p, None, "policy_node", None, True), 50.3)
    assert book.decisions == 2 and dict(book.sources) == {"mirror": 1, "policy_node": 1}
    level, text, values = book.summary(["pi_star", "pi1"], None, [])
    assert (level, text) == (OK, "usable policies: pi_star, pi1")
    assert values["episode"] == "" and values["ignored_policies"] == ""
    assert list(values)[:3] == ["decisions", "source.mirror", "source.policy_node"]
