"""Offline == ROS: the stack in lockstep, through real processes and DDS, reproduces offline
H-control (``contingency_ros.episodes.run_hcontrol``) episode by episode: same outcome, number
of decisions, score, and the same policy chosen at every decision."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from contingency_ros.checkpoint import load_policy
from contingency_ros.episodes import run_hcontrol, sample_initial_configurations
from contingency_ros.ros.processes import node_environment
from contingency_ros.ros.testing import write_checkpoints
from contingency_ros.scenario import load_scenario
from contingency_ros.simulator import Simulator

DOMAIN = 111
EPISODES = 24
SEED = 5


def test_lockstep_stack_reproduces_offline_hcontrol(tmp_path: Path) -> None:
    models = write_checkpoints(tmp_path / "models", [("pi_star", "optimal", 0),
                                                     ("pi1_rbinit", "contingency", 1)])
    out = tmp_path / "run.json"
    proc = subprocess.run(
        [sys.executable, "-m", "contingency_ros.cli.stack", "--models", str(models),
         "--episodes", str(EPISODES), "--seed", str(SEED), "--mode", "lockstep",
         "--domain-id", str(DOMAIN), "--log-dir", str(tmp_path / "logs"), "--json", str(out),
         "--quiet", "--startup-timeout", "150"],
        capture_output=True, text=True, timeout=600, env=node_environment(DOMAIN))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    ros = json.loads(out.read_text())["episodes"]
    assert [e["episode"] for e in ros] == list(range(EPISODES))

    sim = Simulator(load_scenario())
    policies = [load_policy(models / f"{n}.safetensors", sim.scenario)
                for n in ("pi_star", "pi1_rbinit")]
    offline = run_hcontrol(sim, policies, sample_initial_configurations(sim, EPISODES, SEED),
                           SEED)
    names = ("pi_star", "pi1")      # the stack's names for the two policies, in role order
    for k, (off, on) in enumerate(zip(offline, ros, strict=True)):
        outcome = "collision" if off.collided else "success" if off.success else "timeout"
        assert on["seed"] == SEED
        assert (on["outcome"], on["steps"]) == (outcome, off.decisions), f"episode {k}"
        assert on["score"] == off.score, f"episode {k}"
        assert on["chosen"] == [names[i] for i in off.chosen], f"episode {k}"
        assert on["policy_switches"] == off.policy_switches
        # A served action later than the deadline is replaced by its mirror's (equal) action.
        assert on["fallback_decisions"] == 0 and set(on["sources"]) <= {"policy_node", "mirror"}
    # Not a degenerate run: both outcomes and both policies occur.
    assert len({e["outcome"] for e in ros}) >= 2
    assert {n for e in ros for n in e["chosen"]} == set(names)
