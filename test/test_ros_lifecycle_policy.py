"""policy_node as a managed node, through real processes over DDS: started unconfigured
(``activate_on_start`` false) and driven with lifecycle_msgs/ChangeState calls from the test's
probe; a bad checkpoint fails configure and leaves the process running; a transition the
current state does not offer is refused with ``success = false``.

The probe plays the sim: it publishes /sim/observation and counts the actions on
/policy/pi_star/action.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from lifecycle_msgs.msg import Transition
from std_msgs.msg import Float32MultiArray

from contingency_msgs.msg import PolicyAction
from contingency_ros.ros import managed, qos, topics
from contingency_ros.ros.convert import observation_msg
from contingency_ros.ros.topics import Label
from contingency_ros.scenario import load_scenario
from contingency_testing.stack import NodeSet, Probe, write_checkpoints

DOMAIN = 146
NODE = "/policy_lc"
ACTION = topics.policy_topic("pi_star", "action")
DESCRIPTION = topics.policy_topic("pi_star", "description")


class Harness:
    def __init__(self, nodes: NodeSet, probe: Probe, models: Path) -> None:
        self.nodes, self.probe, self.models = nodes, probe, models
        self.actions: list[Label] = []
        probe.monitor.create_subscription(
            PolicyAction, ACTION,
            lambda m: self.actions.append(Label(int(m.episode), int(m.decision))), 100)
        self.obs_size = load_scenario().observation.size
        self.next_decision = 0

    def wait(self, done: Callable[[], bool], timeout_s: float = 20.0) -> bool:
        return self.probe.wait(done, timeout_s, self.check)

    def check(self) -> None:
        for p in self.nodes.procs:
            if p.poll() is not None and not p.stopping:
                raise AssertionError(f"{p.name} died ({p.poll()}):\n{self.nodes.logs()}")

    def state(self, node: str = NODE) -> str:
        return managed.get_state(self.probe.monitor, node, lambda d: self.wait(d))

    def change(self, transition: int, node: str = NODE) -> bool:
        return managed.change_state(self.probe.monitor, node, transition,
                                    lambda d: self.wait(d))

    def publishers(self, topic: str) -> int:
        return self.probe.monitor.count_publishers(topic)

    def observe(self, count: int) -> int:
        """Publish ``count`` observations (one per 50 ms); the actions that answered them."""
        before = len(self.actions)
        pub = self.probe.publisher(Float32MultiArray, topics.OBSERVATION, qos.STATE)
        for _ in range(count):
            pub.publish(observation_msg(np.zeros(self.obs_size, np.float32),
                                        Label(0, self.next_decision)))
            self.next_decision += 1
            self.probe.monitor.spin_for(0.05)
        self.probe.monitor.spin_for(0.5)
        return len(self.actions) - before


@pytest.fixture
def harness(tmp_path: Path) -> Iterator[Harness]:
    models = write_checkpoints(tmp_path / "models", [("pi_star", "optimal", 0)])
    nodes = NodeSet(DOMAIN, tmp_path / "logs")
    probe = Probe(DOMAIN)
    h = Harness(nodes, probe, models)
    try:
        nodes.start("policy_node", NODE[1:], {
            "policy_name": "pi_star", "role": "optimal",
            "checkpoint": str(models / "pi_star"), "activate_on_start": False})
        yield h
    finally:
        probe.close()
        nodes.stop()
        assert not [p.name for p in nodes.procs if p.running]


def test_policy_node_walks_the_lifecycle(harness: Harness) -> None:
    h = harness
    assert h.state() == "unconfigured"
    # Unconfigured: none of its policy topics has a publisher, and it answers nothing.
    assert h.publishers(ACTION) == 0 and h.publishers(DESCRIPTION) == 0
    assert h.change(Transition.TRANSITION_CONFIGURE)
    assert h.state() == "inactive"
    assert h.wait(lambda: h.publishers(ACTION) == 1)
    assert h.observe(10) == 0, "an inactive policy node answered observations"
    assert h.change(Transition.TRANSITION_ACTIVATE)
    assert h.state() == "active"
    assert h.wait(lambda: h.probe.monitor.count_subscribers(topics.OBSERVATION) >= 1)
    assert h.observe(20) >= 15, h.nodes.logs()
    assert h.change(Transition.TRANSITION_DEACTIVATE)
    assert h.state() == "inactive"
    assert h.observe(10) == 0, "a deactivated policy node kept acting"
    assert h.change(Transition.TRANSITION_CLEANUP)
    assert h.state() == "unconfigured"
    assert h.wait(lambda: h.publishers(ACTION) == 0 and h.publishers(DESCRIPTION) == 0)
    # Configured and activated again, it serves again.
    assert h.change(Transition.TRANSITION_CONFIGURE)
    assert h.change(Transition.TRANSITION_ACTIVATE)
    assert h.wait(lambda: h.publishers(ACTION) == 1)
    assert h.observe(20) >= 15, h.nodes.logs()


def test_bad_checkpoint_fails_configure_and_the_process_keeps_running(harness: Harness
                                                                      ) -> None:
    h = harness
    bad = str(h.models / "missing")
    proc = h.nodes.start("policy_node", "policy_bad", {
        "policy_name": "bad", "role": "optimal", "checkpoint": bad,
        "activate_on_start": False})
    assert h.state("/policy_bad") == "unconfigured"
    assert not h.change(Transition.TRANSITION_CONFIGURE, "/policy_bad")
    assert h.state("/policy_bad") == "unconfigured"
    assert h.wait(lambda: "configure failed: parameter 'checkpoint'" in proc.log_tail(50)), \
        proc.log_tail(50)
    line = next(t for t in proc.log_tail(50).splitlines() if "configure failed" in t)
    assert "ERROR" in line and repr(bad) in line, line
    h.probe.monitor.spin_for(1.0)
    assert proc.poll() is None, proc.log_tail(50)
    # The other node is unaffected: it configures, activates and serves.
    assert h.change(Transition.TRANSITION_CONFIGURE)
    assert h.change(Transition.TRANSITION_ACTIVATE)
    assert h.wait(lambda: h.probe.monitor.count_subscribers(topics.OBSERVATION) >= 1)
    assert h.observe(20) >= 15, h.nodes.logs()
    assert proc.poll() is None and h.state("/policy_bad") == "unconfigured"


def test_a_transition_the_state_does_not_offer_is_refused(harness: Harness) -> None:
    h = harness
    since = time.monotonic()
    for transition in (Transition.TRANSITION_ACTIVATE, Transition.TRANSITION_DEACTIVATE,
                       Transition.TRANSITION_CLEANUP):
        assert not h.change(transition), transition
        assert h.state() == "unconfigured"
    assert h.change(Transition.TRANSITION_CONFIGURE)
    assert not h.change(Transition.TRANSITION_CONFIGURE)
    assert not h.change(Transition.TRANSITION_DEACTIVATE)
    assert h.state() == "inactive"
    assert h.change(Transition.TRANSITION_ACTIVATE)
    assert not h.change(Transition.TRANSITION_CLEANUP)
    assert h.state() == "active"
    # Refusals are no exceptions in the node.
    assert not h.probe.monitor.problems("callback_exception", since)
    assert h.nodes.procs[0].poll() is None


def test_a_planner_started_after_the_deactivation_finds_it_inactive(harness: Harness
                                                                    ) -> None:
    """No transition event reaches a planner that starts after the node left the active state,
    while its latched description does: the planner asks the node for its state."""
    h = harness
    assert h.change(Transition.TRANSITION_CONFIGURE)
    assert h.change(Transition.TRANSITION_ACTIVATE)
    assert h.change(Transition.TRANSITION_DEACTIVATE)
    h.nodes.start("planner_node", "planner_node", {"policies": ["pi_star:optimal"]})
    m = h.probe.monitor

    def entry() -> dict:
        return next((p for p in (m.policies or {}).get("policies", [])
                     if p["name"] == "pi_star"), {})

    assert h.wait(lambda: entry().get("state") == "inactive", 60.0), (m.policies,
                                                                      h.nodes.logs())
    assert "lifecycle state inactive" in entry()["reason"], entry()
    assert m.usable_policies() == []
    assert h.change(Transition.TRANSITION_ACTIVATE)
    assert h.wait(lambda: m.usable_policies() == ["pi_star"], 30.0), (m.policies,
                                                                      h.nodes.logs())
