"""A policy node SIGKILLed and restarted with another checkpoint: no decision after the restart
may use the dead process's weights (real processes over DDS, lockstep: hundreds of decisions a
second, so that a window of a few tens of milliseconds holds many of them).

The window checked is the one between the new process's first liveliness assertion and the
arrival of its latched description (about 145 ms, some 21 decisions): the restarted policy must
not be usable there, since the planner still mirrors the old weights. The stack drives with one
policy only, so that it is chosen whenever it is usable: each decision's ``action`` is then the
mirror's, and the test recomputes what the old and the new weights would have chosen on that
decision's observation. (``test_ros_swap.py`` swaps policies in a realtime stack.)

Own ROS_DOMAIN_ID, localhost discovery, temporary ROS_LOG_DIR; SIGINT, then SIGKILL.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float32MultiArray

from contingency_ros.checkpoint import load_policy
from contingency_ros.ros import topics
from contingency_ros.ros.convert import parse_observation
from contingency_ros.ros.topics import Label
from contingency_ros.scenario import load_scenario
from contingency_testing.stack import NodeSet, Probe, write_checkpoints

DOMAIN = 194
AFTER_S = 2.0       # decisions collected once the new weights are in use


def _digest(models: Path, name: str) -> str:
    return str(json.loads((models / f"{name}.json").read_text())["weights_sha256"])


def test_restarted_policy_never_drives_with_the_dead_process_weights(tmp_path: Path) -> None:
    scenario = load_scenario()
    models = write_checkpoints(tmp_path / "models", [("pi_old", "optimal", 10),
                                                     ("pi_new", "optimal", 11)])
    old, new = _digest(models, "pi_old"), _digest(models, "pi_new")
    assert old != new
    old_policy = load_policy(models / "pi_old", scenario)
    new_policy = load_policy(models / "pi_new", scenario)

    nodes = NodeSet(DOMAIN, tmp_path / "logs")
    probe = Probe(DOMAIN)
    m = probe.monitor
    observations: dict[Label, NDArray[np.float32]] = {}

    def on_observation(msg: Float32MultiArray) -> None:
        label, obs = parse_observation(msg, scenario.observation.size)
        observations[label] = obs.copy()

    # A deep queue: the test process must not lose observations while it starts a node.
    m.create_subscription(Float32MultiArray, topics.OBSERVATION, on_observation,
                          QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))

    def check() -> None:
        for p in nodes.procs:
            if p.poll() is not None and not p.stopping:
                raise AssertionError(f"{p.name} died ({p.poll()}):\n{nodes.logs()}")

    def policy(name: str, checkpoint: str) -> Any:
        return nodes.start("policy_node", name, {"policy_name": "pi", "role": "optimal",
                                                 "checkpoint": str(models / checkpoint)})

    def listed_digest() -> str | None:
        for p in (m.policies or {}).get("policies", []):
            if p["name"] == "pi":
                return p["weights_sha256"]
        return None

    try:
        nodes.start("sim_node", "sim_node", {"seed": 3, "command_timeout_s": 2.0})
        nodes.start("planner_node", "planner_node", {"policies": ["pi:optimal"]})
        first = policy("policy_pi", "pi_old")
        assert probe.wait(lambda: m.usable_policies() == ["pi"] and m.decision_count > 50,
                          90.0, check), nodes.logs()
        killed = time.monotonic()
        os.kill(first.pid, signal.SIGKILL)
        first.stopping = True
        assert probe.wait(lambda: m.usable_policies() == [], 30.0, check), nodes.logs()
        policy("policy_pi_2", "pi_new")
        assert probe.wait(lambda: m.usable_policies() == ["pi"] and listed_digest() == new,
                          60.0, check), (m.policies, nodes.logs())
        in_use = time.monotonic()
        m.spin_for(AFTER_S)
    finally:
        probe.close()
        nodes.stop()
        assert not [p.name for p in nodes.procs if p.running]

    # From the first fallback on (by label: decisions and the policy list travel on two topics),
    # the dead process was noticed: whatever drives afterwards is the fallback or the new one.
    noticed = min(Label.parse(d["label"]) for t, d in m.decisions
                  if t >= killed and d["source"] == "fallback")
    after = [d for _, d in m.decisions if Label.parse(d["label"]) > noticed]
    assert sum(1 for t, _ in m.decisions if t >= in_use) >= 100, len(after)
    # No decision after the restart planned with (or reported) the dead process's weights.
    used = [(d["label"], p["weights_sha256"]) for d in after for p in d["policies"]]
    assert all(digest == new for _, digest in used), [u for u in used if u[1] != new][:5]
    # Every command of the policy is the new weights' action on that decision's observation,
    # and the check can tell the two apart: on some of them the old weights chose otherwise.
    checked = differ = 0
    for d in after:
        if d["chosen"] != "pi":
            assert d["source"] == "fallback" and d["policies"] == [], d
            continue
        obs = observations.get(Label.parse(d["label"]))
        if obs is None:
            continue
        new_action, old_action = int(new_policy(obs)[0]), int(old_policy(obs)[0])
        assert d["action"] == new_action, (d["label"], d["action"], new_action, old_action)
        checked += 1
        differ += new_action != old_action
    assert checked >= 100, checked
    assert differ >= 1, "the two checkpoints agree on every observation: the test proves nothing"
    # Served actions were used only when computed by the new weights.
    assert any(d["source"] == "policy_node" for d in after)
