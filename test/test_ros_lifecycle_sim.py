"""sim_node as a managed node, driven by ``LifecycleManager`` against real node processes:
started with ``activate_on_start: false`` it waits unconfigured (no episode, no decision);
activate runs the episodes by its autostart rules; deactivate stops stepping and reactivate
goes on; cleanup releases the world and the publishers; an invalid transition is refused; a bad
parameter leaves a sim unconfigured, its process running and its log naming the parameter,
while the other nodes keep running."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from contingency_ros.ros import topics
from contingency_ros.ros.lifecycle_manager import LifecycleError, LifecycleManager
from contingency_testing.stack import NodeSet, Probe, write_checkpoints

DOMAIN = 178


class Stack:
    def __init__(self, nodes: NodeSet, probe: Probe, manager: LifecycleManager) -> None:
        self.nodes, self.probe, self.manager = nodes, probe, manager

    def decisions(self) -> int:
        return self.probe.monitor.decision_count

    def wait_decisions(self, more: int, timeout_s: float) -> bool:
        target = self.decisions() + more
        return self.probe.wait(lambda: self.decisions() >= target, timeout_s)


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    models = write_checkpoints(tmp_path_factory.mktemp("models"), [("pi_star", "optimal", 0)])
    nodes = NodeSet(DOMAIN, tmp_path_factory.mktemp("logs"))
    probe = Probe(DOMAIN)
    manager = LifecycleManager(probe.context)
    try:
        nodes.start("sim_node", "sim_node", {"activate_on_start": False})
        nodes.start("planner_node", "planner_node")
        nodes.start("policy_node", "policy_pi_star", {"policy_name": "pi_star",
                                                      "checkpoint": str(models / "pi_star")})
        yield Stack(nodes, probe, manager)
    finally:
        manager.close()
        probe.close()
        nodes.stop()
        assert not [p.name for p in nodes.procs if p.running]


def test_unconfigured_then_up_and_down(stack: Stack) -> None:
    m, probe = stack.manager, stack.probe
    assert m.get_state("sim_node", 60.0) == "unconfigured", stack.nodes.logs()
    # Unconfigured: no sim publisher, no decision, /sim/start refuses.
    assert probe.monitor.count_publishers(topics.SCENE) == 0
    assert not stack.wait_decisions(1, 2.0)
    ok, text = probe.monitor.call_start(30.0)
    assert (ok, text) == (False, "sim_node is unconfigured: activate it"), text

    # activate from unconfigured is not a transition of the state machine.
    with pytest.raises(LifecycleError, match=r"/sim_node: activate failed; the node is "
                                             r"unconfigured"):
        m.change_state("sim_node", "activate")

    taken = m.bring_up(["sim_node"], 60.0)
    assert m.get_state("sim_node") == "active"
    assert taken < 30.0
    assert stack.wait_decisions(20, 60.0), stack.nodes.logs()

    m.change_state("sim_node", "deactivate")
    assert m.get_state("sim_node") == "inactive"
    time.sleep(0.5)     # a decision already on its way still lands
    probe.wait(lambda: False, 0.5)
    before = stack.decisions()
    assert not stack.wait_decisions(1, 2.0), "a decision came from an inactive sim"
    assert stack.decisions() == before
    ok, text = probe.monitor.call_start()
    assert (ok, text) == (False, "sim_node is inactive: activate it")

    m.change_state("sim_node", "activate")
    assert stack.wait_decisions(20, 30.0), stack.nodes.logs()

    m.change_state("sim_node", "deactivate")
    m.change_state("sim_node", "cleanup")
    assert m.get_state("sim_node") == "unconfigured"
    assert probe.wait(lambda: probe.monitor.count_publishers(topics.SCENE) == 0, 10.0)
    # Configured again from scratch: a new session, its episodes from episode 0.
    m.bring_up(["sim_node"], 60.0)
    assert stack.wait_decisions(5, 30.0), stack.nodes.logs()


def test_bad_parameter_stays_unconfigured(tmp_path: Path) -> None:
    """A sim with a bad parameter and activate_on_start false, beside a planner and a policy
    (on a domain of its own: every sim serves /sim/start)."""
    models = write_checkpoints(tmp_path / "models", [("pi_star", "optimal", 0)])
    nodes = NodeSet(DOMAIN + 1, tmp_path / "logs")
    probe = Probe(DOMAIN + 1)
    m = LifecycleManager(probe.context)
    try:
        bad = nodes.start("sim_node", "sim_node", {"activate_on_start": False,
                                                   "scenario": "/nonexistent/scenario.yaml"})
        nodes.start("planner_node", "planner_node")
        nodes.start("policy_node", "policy_pi_star", {"policy_name": "pi_star",
                                                      "checkpoint": str(models / "pi_star")})
        with pytest.raises(LifecycleError, match=r"/sim_node: configure failed; the node is "
                                                 r"unconfigured"):
            m.bring_up(["sim_node"], 60.0)
        assert m.get_state("sim_node") == "unconfigured"
        assert bad.running
        log = bad.log_tail(20)
        assert ("[ERROR]" in log and "configure failed: parameter 'scenario': cannot read "
                "scenario file '/nonexistent/scenario.yaml'" in log), log
        assert "Traceback" not in log, log
        ok, text = probe.monitor.call_start(30.0)
        assert (ok, text) == (False, "sim_node is unconfigured: activate it")
        # The others keep running: the planner lists the policy usable, and every process
        # is still up after the refusal.
        assert probe.wait(lambda: "pi_star" in probe.monitor.usable_policies(), 60.0), \
            nodes.logs()
        assert all(p.running for p in nodes.procs), nodes.logs()
    finally:
        m.close()
        probe.close()
        nodes.stop()
