"""The sim's start in a stack started the way ``ros2 run`` starts it: every node its own process,
in any order, with the sim's ``autostart`` on (lockstep). The sim starts only once the planner
lists ``min_usable_policies`` usable policies, not as soon as a planner publishes
/planner/command, so no first decision is a fallback (``no_usable_policy``); a planner with no
policy still starts deliberately, by /sim/start.

Each test has its own ROS_DOMAIN_ID, localhost discovery and a temporary ROS_LOG_DIR (NodeSet);
nodes are stopped with SIGINT, then SIGKILL after a deadline.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from builders import PI1_LISTED

from contingency_ros.ros import topics
from contingency_testing.stack import NodeSet, Probe, write_checkpoints

DOMAINS = {"late_policies": 191, "no_policy": 192}
# How long the test holds the policies back, once the planner is up: the old sim started within
# a graph poll of seeing the planner; a second is hundreds of lockstep decisions.
DELAY_S = 1.5


def _checker(nodes: NodeSet) -> Callable[[], None]:
    def check() -> None:
        for p in nodes.procs:
            if p.poll() is not None and not p.stopping:
                raise AssertionError(f"{p.name} died ({p.poll()}):\n{nodes.logs()}")
    return check


def _sim_status(probe: Probe) -> str:
    for _, status in reversed(probe.monitor.diagnostics):
        if status.name == "sim_node: status":
            return str(status.message)
    return ""


def test_autostart_waits_until_the_planner_lists_usable_policies(tmp_path: Path) -> None:
    models = write_checkpoints(tmp_path / "models", [("pi_star", "optimal", 0),
                                                     ("pi1_rbinit", "contingency", 1)])
    domain = DOMAINS["late_policies"]
    nodes = NodeSet(domain, tmp_path / "logs")
    probe = Probe(domain)
    check = _checker(nodes)
    m = probe.monitor
    try:
        nodes.start("sim_node", "sim_node", {"episodes": 2, "seed": 4,
                                             "min_usable_policies": 2})
        nodes.start("planner_node", "planner_node", {"policies": PI1_LISTED})
        # The planner is up (it publishes /planner/command and its empty policy list)...
        assert probe.wait(lambda: m.count_publishers(topics.COMMAND) >= 1
                          and m.policies is not None and m.usable_policies() == [], 90.0,
                          check), nodes.logs()
        m.spin_for(DELAY_S)
        # ... and the sim waits, saying for what.
        assert not m.episodes and m.decision_count == 0, nodes.logs()
        assert probe.wait(lambda: "usable policies" in _sim_status(probe), 10.0, check), \
            _sim_status(probe)

        nodes.start("policy_node", "policy_pi_star", {
            "policy_name": "pi_star", "role": "optimal", "checkpoint": str(models / "pi_star")})
        assert probe.wait(lambda: m.usable_policies() == ["pi_star"], 90.0, check), \
            nodes.logs()
        m.spin_for(DELAY_S / 2)
        assert not m.episodes and m.decision_count == 0    # one usable policy of the two asked
        nodes.start("policy_node", "policy_pi1", {
            "policy_name": "pi1", "role": "contingency",
            "checkpoint": str(models / "pi1_rbinit")})

        def done() -> bool:
            return len(m.episodes) >= 2 and all(r.complete for r in m.episodes.values())

        assert probe.wait(done, 120.0, check), (m.episodes, nodes.logs())
        decisions = [d for _, d in m.decisions]
        steps = sum(int(r.end["steps"]) for r in m.episodes.values() if r.end)
        assert len(decisions) == steps
        first = next(d for d in decisions if d["label"] == "e0/d0")
        assert first["source"] in ("policy_node", "mirror"), first
        # Every decision, the first one included, planned with both policies; none a fallback.
        assert {d["source"] for d in decisions} <= {"policy_node", "mirror"}, \
            sorted({(d["label"], d["source"], d.get("reason")) for d in decisions})[:5]
        assert all([p["name"] for p in d["policies"]] == ["pi_star", "pi1"] for d in decisions)
        for rec in m.episodes.values():
            assert rec.end is not None and rec.end["fallback_decisions"] == 0, rec.end
        assert not m.problems("no_usable_policy") and not m.problems("command_timeout")
    finally:
        probe.close()
        nodes.stop()
        assert not [p.name for p in nodes.procs if p.running]


def test_a_planner_without_policies_starts_only_when_asked(tmp_path: Path) -> None:
    domain = DOMAINS["no_policy"]
    nodes = NodeSet(domain, tmp_path / "logs")
    probe = Probe(domain)
    check = _checker(nodes)
    m = probe.monitor
    try:
        nodes.start("sim_node", "sim_node", {"episodes": 1, "seed": 2})
        nodes.start("planner_node", "planner_node")
        assert probe.wait(lambda: m.count_publishers(topics.COMMAND) >= 1
                          and m.usable_policies() == [] and m.policies is not None
                          and m.start_client.service_is_ready(), 90.0, check), nodes.logs()
        m.spin_for(DELAY_S)
        assert not m.episodes and m.decision_count == 0
        ok, text = m.call_start()
        assert ok and text.startswith("started"), text
        assert probe.wait(lambda: m.decision_count >= 10, 30.0, check), nodes.logs()
        decisions = [d for _, d in m.decisions]
        assert decisions[0]["label"] == "e0/d0"
        assert all(d["source"] == "fallback" and d["policies"] == [] for d in decisions)
        ok, text = m.call_start()
        assert not ok and "already running" in text
    finally:
        probe.close()
        nodes.stop()
        assert not [p.name for p in nodes.procs if p.running]
