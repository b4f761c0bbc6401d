"""Offline == ROS: the stack in lockstep, through real processes and DDS, reproduces offline
H-control (``contingency_ros.episodes.run_hcontrol``) episode by episode: same outcome, number
of decisions, score, and the same policy chosen at every decision. Once with exact perception
(the policy nodes' served actions drive) and once under sensor noise (every node on the same
noisy scenario: the sim perceives with ``perception_rng(seed, k)`` as offline evaluation does,
and the command is the mirror's action on the planner's estimate), and once in the SUMO world
(sim_node with ``world: sumo`` against offline H-control in ``worlds.sumo.SumoWorld``)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from contingency_ros.checkpoint import load_policy
from contingency_ros.episodes import run_hcontrol, sample_initial_configurations
from contingency_ros.ros.processes import node_environment
from contingency_ros.scenario import DEFAULT_SCENARIO_PATH, Scenario, load_scenario
from contingency_ros.simulator import Simulator
from contingency_ros.worlds import make_world
from contingency_testing.stack import stack_checkpoints, stack_policies, write_checkpoints

DOMAIN = 111
NOISY_DOMAIN = 112
SUMO_DOMAIN = 113
SUMO_EPISODES = 12
EPISODES = 24
NOISY_EPISODES = 24
SEED = 5
NOISE = {"position_noise_std_m": 0.5, "speed_noise_std_mps": 0.5}
# The default stack's policies (config/stack.yaml): H-control + init. over pi*, pi1 + init. and
# pi2 + init., offline hcontrol_rbinit_pi1_pi2.
STACK = stack_policies()
# Every node that loads the scenario: the sim, the planner and every policy node.
SCENARIO_NODES = ("sim_node", "planner_node", *(f"policy_{name}" for name, _, _ in STACK))


def _run_stack(tmp_path: Path, domain: int, models: Path, episodes: int,
               extra: list[str]) -> list[dict[str, Any]]:
    out = tmp_path / "run.json"
    proc = subprocess.run(
        [sys.executable, "-m", "contingency_ros.cli.stack", "--models", str(models),
         "--episodes", str(episodes), "--seed", str(SEED), "--mode", "lockstep",
         "--domain-id", str(domain), "--log-dir", str(tmp_path / "logs"), "--json", str(out),
         "--quiet", "--startup-timeout", "150", *extra],
        capture_output=True, text=True, timeout=600, env=node_environment(domain))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    ros: list[dict[str, Any]] = json.loads(out.read_text())["episodes"]
    assert [e["episode"] for e in ros] == list(range(episodes))
    return ros


def _compare(ros: list[dict[str, Any]], scenario: Scenario, models: Path,
             world: str = "packaged") -> None:
    sim = Simulator(scenario)
    policies = [load_policy(models / f"{ckpt}.safetensors", sim.scenario)
                for _, ckpt, _ in STACK]
    the_world = make_world(world, scenario)
    try:
        offline = run_hcontrol(the_world, policies,
                               sample_initial_configurations(sim, len(ros), SEED), SEED,
                               model=sim)
    finally:
        the_world.close()
    names = [name for name, _, _ in STACK]      # the stack's names, in planning order
    for k, (off, on) in enumerate(zip(offline, ros, strict=True)):
        outcome = "collision" if off.collided else "success" if off.success else "timeout"
        assert on["seed"] == SEED
        assert (on["outcome"], on["steps"]) == (outcome, off.decisions), f"episode {k}"
        assert on["score"] == off.score, f"episode {k}"
        assert on["chosen"] == [names[i] for i in off.chosen], f"episode {k}"
        assert on["policy_switches"] == off.policy_switches
        # A served action later than the deadline is replaced by its mirror's (equal) action.
        assert on["fallback_decisions"] == 0 and set(on["sources"]) <= {"policy_node", "mirror"}
    # Not a degenerate run: two outcomes at least, and more than one policy drives.
    assert len({e["outcome"] for e in ros}) >= 2
    assert len({n for e in ros for n in e["chosen"]}) >= 2


def test_lockstep_stack_reproduces_offline_hcontrol(tmp_path: Path) -> None:
    models = write_checkpoints(tmp_path / "models", stack_checkpoints())
    ros = _run_stack(tmp_path, DOMAIN, models, EPISODES, [])
    _compare(ros, load_scenario(), models)
    # Exact perception: the estimate is the reading, so the policy nodes' actions drive.
    assert sum(e["sources"].get("policy_node", 0) for e in ros) > 0


def test_lockstep_stack_reproduces_offline_hcontrol_under_sensor_noise(tmp_path: Path) -> None:
    data = yaml.safe_load(DEFAULT_SCENARIO_PATH.read_text())
    data["perception"].update(NOISE)
    path = tmp_path / "noisy.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    scenario = load_scenario(path)
    assert scenario.perception.position_noise_std_m == 0.5
    assert scenario.perception.speed_noise_std_mps == 0.5
    assert scenario.digest() != load_scenario().digest()
    models = write_checkpoints(tmp_path / "models", stack_checkpoints(), scenario=scenario)
    extra = [a for node in SCENARIO_NODES for a in ("--set", f"{node}.scenario={path}")]
    ros = _run_stack(tmp_path, NOISY_DOMAIN, models, NOISY_EPISODES, extra)
    _compare(ros, scenario, models)
    # Under noise the planner's estimate differs from the raw reading the policy nodes act
    # on: the command is its mirror's action on the estimate.
    assert sum(e["sources"].get("mirror", 0) for e in ros) > 0


def test_lockstep_stack_reproduces_offline_hcontrol_in_sumo(tmp_path: Path) -> None:
    pytest.importorskip("libsumo", reason="SUMO is not installed: pip install "
                        "'contingency_ros[sumo]'")
    models = write_checkpoints(tmp_path / "models", stack_checkpoints())
    ros = _run_stack(tmp_path, SUMO_DOMAIN, models, SUMO_EPISODES, ["--world", "sumo"])
    _compare(ros, load_scenario(), models, world="sumo")
