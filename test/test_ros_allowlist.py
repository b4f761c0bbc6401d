"""Only listed policies may drive, through real processes over DDS (lockstep, autostart).

The planner's ``policies`` parameter lists pi_star (optimal) and pi1 (contingency), and
``impostor`` as ``other``. Besides the two stack policies, two more policy nodes serve:

- ``rogue``, not listed, declaring itself ``optimal`` (the role planned first, which wins ties):
  it must be ignored with a WARN diagnostic naming it, never subscribed to, never planned with
  and never chosen, although it serves actions for every observation;
- ``impostor``, listed as ``other`` but declaring ``optimal``: refused (ERROR diagnostic, state
  ``refused`` in /planner/policies), never mirrored or planned with.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from contingency_ros.bag.replay import message_class
from contingency_ros.ros import qos, topics
from contingency_testing.stack import NodeSet, Probe, write_checkpoints

DOMAIN = 151
LISTED = ["pi_star:optimal", "pi1:contingency", "impostor:other"]
DECISIONS = 300


@dataclass
class Env:
    nodes: NodeSet
    probe: Probe
    rogue_actions: list[int]

    def check(self) -> None:
        for p in self.nodes.procs:
            if p.poll() is not None and not p.stopping:
                raise AssertionError(f"{p.name} died ({p.poll()}):\n{self.nodes.logs()}")

    def problems(self, kind: str, policy: str) -> list[DiagnosticStatus]:
        return [s for s in self.probe.monitor.problems(kind)
                if s.name == f"planner_node: {kind}"
                and any(kv.key == "policy" and kv.value == policy for kv in s.values)]


@pytest.fixture(scope="module")
def env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Env]:
    tmp = tmp_path_factory.mktemp("allowlist")
    models = write_checkpoints(tmp / "models", [
        ("pi_star", "optimal", 0), ("pi1_rbinit", "contingency", 1), ("rogue", "optimal", 2),
        ("impostor", "optimal", 3)])
    nodes = NodeSet(DOMAIN, tmp / "logs")
    probe = Probe(DOMAIN)
    count = [0]
    probe.monitor.create_subscription(
        message_class(topics.POLICY_TYPES["action"]), topics.policy_topic("rogue", "action"),
        lambda msg: count.__setitem__(0, count[0] + 1), qos.action_subscription(0.75))
    e = Env(nodes, probe, count)
    try:
        nodes.start("planner_node", "planner_node", {"policies": LISTED})
        # The planner's /diagnostics reach the probe (its first summary) before the intruders
        # come: the diagnostics are volatile, and their reports are what is tested. The
        # intruders are then in the graph before the stack's own policies.
        assert probe.wait(lambda: bool(probe.monitor.problems("status")), 120.0, e.check), \
            nodes.logs()
        for name in ("rogue", "impostor"):
            nodes.start("policy_node", f"policy_{name}", {
                "policy_name": name, "role": "optimal", "checkpoint": str(models / name)})
        nodes.start("sim_node", "sim_node", {"seed": 5, "command_timeout_s": 5.0,
                                             "min_usable_policies": 2})
        nodes.start("policy_node", "policy_pi_star", {
            "policy_name": "pi_star", "role": "optimal", "checkpoint": str(models / "pi_star")})
        nodes.start("policy_node", "policy_pi1", {
            "policy_name": "pi1", "role": "contingency",
            "checkpoint": str(models / "pi1_rbinit")})
        assert probe.wait(lambda: probe.monitor.decision_count >= DECISIONS
                          and bool(e.problems("unlisted_policy", "rogue"))
                          and bool(e.problems("refused_policy", "impostor"))
                          and count[0] > 0, 120.0, e.check), (
            probe.monitor.decision_count, probe.monitor.policies, nodes.logs())
        yield e
    finally:
        probe.close()
        nodes.stop()
        assert not [p.name for p in nodes.procs if p.running]


def test_unlisted_optimal_policy_never_gets_control(env: Env) -> None:
    m = env.probe.monitor
    decisions = [d for _, d in m.decisions]
    assert len(decisions) >= DECISIONS
    # rogue served actions all along (it saw every observation), and claimed the optimal role.
    assert env.rogue_actions[0] > 0
    planned = {p["name"] for d in decisions for p in d["policies"]}
    assert planned == {"pi_star", "pi1"}, planned
    assert {d["chosen"] for d in decisions} <= {"pi_star", "pi1"}
    assert all([p["name"] for p in d["policies"]] == ["pi_star", "pi1"] for d in decisions)
    # Never in the planner's table, never even subscribed to by the planner.
    assert all(p["name"] != "rogue" for _, listing in m.policy_history
               for p in listing.get("policies", []))
    for leaf in ("description", "weights", "action"):
        readers = {i.node_name for i in
                   m.get_subscriptions_info_by_topic(topics.policy_topic("rogue", leaf))}
        assert "planner_node" not in readers, (leaf, readers)
    warn = env.problems("unlisted_policy", "rogue")
    assert len(warn) == 1 and warn[0].level == DiagnosticStatus.WARN   # once, while it stays
    assert "rogue" in warn[0].message and "policies parameter" in warn[0].message


def test_listed_policy_declaring_another_role_is_refused(env: Env) -> None:
    m = env.probe.monitor
    refused = env.problems("refused_policy", "impostor")
    assert refused and refused[0].level == DiagnosticStatus.ERROR
    assert "'optimal'" in refused[0].message and "'other'" in refused[0].message
    entry = next(p for p in (m.policies or {})["policies"] if p["name"] == "impostor")
    assert entry["state"] == "refused" and "lists it as 'other'" in entry["reason"]
    assert all(p["name"] != "impostor" for _, d in m.decisions for p in d["policies"])
    # The planner's summary names what it ignores.
    summaries = [s for _, s in m.diagnostics if s.name == "planner_node: status"]
    deadline = time.monotonic() + 10.0
    while not summaries and time.monotonic() < deadline:
        env.probe.wait(lambda: False, 0.2)
        summaries = [s for _, s in m.diagnostics if s.name == "planner_node: status"]
    values = {kv.key: kv.value for kv in summaries[-1].values}
    assert values["ignored_policies"] == "rogue"


def test_no_decision_needed_the_fallback(env: Env) -> None:
    decisions = [d for _, d in env.probe.monitor.decisions]
    assert not [d["label"] for d in decisions if d["source"] == "fallback"]
