"""Policies swapped while episodes run, through real processes over DDS (realtime sim, 10 Hz).

One stack for the module (sim, planner, pi_star, pi1), then, in order: SIGKILL pi1 and start
another pi1 with other weights; reload pi_star through its ``checkpoint`` parameter (a good file,
then a tampered one that must be refused while the old weights keep serving); start a third
policy; SIGKILL every policy node (the planner's fallback drives); stop the planner (the sim's
fallback drives and marks the episode). ``test_ros_restart.py`` restarts a policy in a lockstep
stack, where a window of milliseconds holds many decisions.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from contingency_ros.ros.processes import NodeProcess
from contingency_ros.ros.topics import Label
from contingency_testing.stack import NodeSet, Probe, write_checkpoints

DOMAIN = 121
# The DDS participant lease after SIGKILL is 20 s; liveliness must beat it by far. The design
# target is 0.75 s (the planner's requested lease); this bound only guards against regressions
# to the lease without making the test depend on machine load.
NOTICE_BOUND_S = 5.0


class Stack:
    def __init__(self, nodes: NodeSet, probe: Probe, models: Path) -> None:
        self.nodes, self.probe, self.models = nodes, probe, models
        self.policy: dict[str, NodeProcess] = {}

    def start_policy(self, node: str, name: str, checkpoint: str, role: str) -> NodeProcess:
        p = self.nodes.start("policy_node", node, {
            "policy_name": name, "role": role, "checkpoint": str(self.models / checkpoint)})
        self.policy[node] = p
        return p

    def check(self) -> None:
        for p in self.nodes.procs:
            if p.poll() is not None and not p.stopping:
                raise AssertionError(f"{p.name} died ({p.poll()}):\n{self.nodes.logs()}")

    def wait_usable(self, names: list[str], timeout_s: float = 90.0) -> float:
        """Wall seconds until the planner's usable set is exactly ``names``, in order."""
        t0 = time.monotonic()
        ok = self.probe.wait(lambda: self.probe.monitor.usable_policies() == names, timeout_s,
                             self.check)
        assert ok, (f"usable {self.probe.monitor.usable_policies()} != {names}:\n"
                    f"{self.probe.monitor.policies}\n{self.nodes.logs()}")
        return time.monotonic() - t0

    def decisions(self, count: int, since: float, timeout_s: float = 30.0) -> list[dict]:
        """``count`` decisions planned after ``since``. The first one received after it is
        skipped: it may have been planned before a change the test just saw on
        /planner/policies (two topics, no order between them)."""
        def after() -> list[dict]:
            return self.probe.decisions_since(since)[1:]

        ok = self.probe.wait(lambda: len(after()) >= count, timeout_s, self.check)
        assert ok, f"fewer than {count} decisions within {timeout_s} s:\n{self.nodes.logs()}"
        return after()

    def digest(self, name: str) -> str | None:
        for p in (self.probe.monitor.policies or {}).get("policies", []):
            if p["name"] == name:
                return p["weights_sha256"]
        return None


def _digest_of(models: Path, name: str) -> str:
    return json.loads((models / f"{name}.json").read_text())["weights_sha256"]


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    tmp = tmp_path_factory.mktemp("swap")
    models = write_checkpoints(tmp / "models", [
        ("pi_star", "optimal", 0), ("pi1_rbinit", "contingency", 1),
        ("pi1_other", "contingency", 2), ("pi_star_v2", "optimal", 3), ("third", "other", 4)])
    # A tampered checkpoint: weights of one, metadata (and digest) of another.
    shutil.copy(models / "pi_star_v2.json", models / "tampered.json")
    shutil.copy(models / "pi1_other.safetensors", models / "tampered.safetensors")
    nodes = NodeSet(DOMAIN, tmp / "logs")
    probe = Probe(DOMAIN)
    s = Stack(nodes, probe, models)
    try:
        # The sim's command timeout is the stack's default (1 s): a stall of a few ticks on a
        # loaded 2-core machine is not a stopped planner. The last test shortens it.
        nodes.start("sim_node", "sim_node", {"mode": "realtime", "realtime_rate_hz": 10.0,
                                             "command_timeout_s": 1.0, "seed": 7})
        nodes.start("planner_node", "planner_node", {
            "policies": ["pi_star:optimal", "pi1:contingency", "third:other"]})
        s.start_policy("policy_pi_star", "pi_star", "pi_star", "optimal")
        s.start_policy("policy_pi1", "pi1", "pi1_rbinit", "contingency")
        s.wait_usable(["pi_star", "pi1"])
        yield s
    finally:
        probe.close()
        codes = nodes.stop()
        assert not [p.name for p in nodes.procs if p.running], codes


def test_both_policies_drive(stack: Stack) -> None:
    ds = stack.decisions(10, time.monotonic())
    assert all([p["name"] for p in d["policies"]] == ["pi_star", "pi1"] for d in ds)
    assert {d["chosen"] for d in ds} <= {"pi_star", "pi1"}
    assert sum(d["source"] == "policy_node" for d in ds) >= len(ds) // 2
    assert stack.digest("pi1") == _digest_of(stack.models, "pi1_rbinit")


def test_sigkill_pi1_then_start_another_with_other_weights(stack: Stack) -> None:
    old = stack.policy["policy_pi1"]
    os.kill(old.pid, signal.SIGKILL)
    old.stopping = True
    noticed_s = stack.wait_usable(["pi_star"], timeout_s=30.0)
    print(f"planner dropped the SIGKILLed pi1 after {noticed_s:.2f} s")
    assert noticed_s < NOTICE_BOUND_S
    t = time.monotonic()
    ds = stack.decisions(5, t)     # commands keep coming, without pi1
    assert all([p["name"] for p in d["policies"]] == ["pi_star"] for d in ds)
    gone = Label.parse(ds[0]["label"])

    stack.start_policy("policy_pi1b", "pi1", "pi1_other", "contingency")
    stack.wait_usable(["pi_star", "pi1"])
    new = _digest_of(stack.models, "pi1_other")
    assert new != _digest_of(stack.models, "pi1_rbinit")
    # The planner's latched policy list may still be in flight: wait for it, with a deadline.
    assert stack.probe.wait(lambda: stack.digest("pi1") == new, 10.0, stack.check), \
        (stack.digest("pi1"), new)
    def planned_with_new(d: dict) -> bool:
        return {p["name"]: p["weights_sha256"] for p in d["policies"]}.get("pi1") == new

    # Decisions planned before the planner mirrored the new weights may still be in flight:
    # once one planned with them has arrived, every later one must be too.
    t = time.monotonic()
    assert stack.probe.wait(lambda: any(planned_with_new(d)
                                        for d in stack.probe.decisions_since(t)),
                            10.0, stack.check)
    ds = stack.decisions(5, time.monotonic())
    assert all(planned_with_new(d) for d in ds), [d["policies"] for d in ds]
    # Once the dead pi1 was dropped, no decision planned with its weights again (the new
    # process's liveliness comes before its description: it must not revive the old entry).
    old_digest = _digest_of(stack.models, "pi1_rbinit")
    revived = [d["label"] for _, d in stack.probe.monitor.decisions
               if Label.parse(d["label"]) > gone
               and any(p["weights_sha256"] == old_digest for p in d["policies"])]
    assert not revived, revived


def test_checkpoint_parameter_reloads_good_and_refuses_bad(stack: Stack) -> None:
    v2 = _digest_of(stack.models, "pi_star_v2")
    results = stack.probe.set_parameters(
        "policy_pi_star", {"checkpoint": str(stack.models / "pi_star_v2")})
    assert results[0].successful, results[0].reason
    assert stack.probe.wait(lambda: stack.digest("pi_star") == v2, 30.0, stack.check)
    stack.wait_usable(["pi_star", "pi1"])

    since = time.monotonic()
    results = stack.probe.set_parameters(
        "policy_pi_star", {"checkpoint": str(stack.models / "tampered")})
    assert not results[0].successful
    assert "digest" in results[0].reason, results[0].reason
    assert stack.probe.wait(lambda: bool(stack.probe.monitor.problems("refused_checkpoint",
                                                                      since)), 10.0)
    # The old policy keeps serving: later decisions still plan with (and take actions from) v2.
    ds = stack.decisions(10, time.monotonic())
    assert all({p["name"]: p["weights_sha256"] for p in d["policies"]}["pi_star"] == v2
               for d in ds)
    assert any(d["source"] == "policy_node" for d in ds)


def test_third_policy_appears_in_decisions(stack: Stack) -> None:
    stack.start_policy("policy_third", "third", "third", "other")
    stack.wait_usable(["pi_star", "pi1", "third"])
    # From the new node's advertisement (its wall clock) to the planner's listing (the same
    # machine's wall clock): discovery by graph polling, subscription, mirroring.
    listing = stack.probe.monitor.policies or {}
    entry = next(p for p in listing["policies"] if p["name"] == "third")
    noticed_s = listing["wall_time_s"] - entry["advertised_wall_s"]
    print(f"planner mirrored the new policy {noticed_s:.2f} s after it advertised itself")
    assert noticed_s < NOTICE_BOUND_S
    ds = stack.decisions(5, time.monotonic())
    assert all([p["name"] for p in d["policies"]] == ["pi_star", "pi1", "third"] for d in ds)
    assert all(len(d["policies"]) == 3 and all(0.0 <= p["collision_rate"] <= 1.0
                                               for p in d["policies"]) for d in ds)


def test_every_policy_killed_planner_falls_back(stack: Stack) -> None:
    since = time.monotonic()
    for p in stack.policy.values():
        if p.running:
            os.kill(p.pid, signal.SIGKILL)
            p.stopping = True
    stack.wait_usable([], timeout_s=30.0)
    ds = stack.decisions(10, time.monotonic())
    assert all(d["source"] == "fallback" and d["chosen"] == "fallback" and d["policies"] == []
               for d in ds)
    assert all(0.0 <= d["fallback_collision_rate"] <= 1.0 for d in ds)
    assert stack.probe.monitor.problems("no_usable_policy", since)
    # Commands never stopped: the sim applied no fallback of its own meanwhile.
    assert not stack.probe.monitor.problems("command_timeout", since)


def test_planner_gone_sim_applies_its_fallback(stack: Stack) -> None:
    planner = next(p for p in stack.nodes.procs if p.name == "planner_node")
    results = stack.probe.set_parameters("sim_node", {"command_timeout_s": 0.5})
    assert results[0].successful, results[0].reason
    since = time.monotonic()
    planner.stopping = True
    planner.signal(signal.SIGINT)
    assert stack.probe.wait(lambda: bool(stack.probe.monitor.problems("command_timeout",
                                                                      since)), 15.0)

    def fallback_only() -> list[dict]:
        """Ended episodes driven by the sim's fallback from their first decision."""
        return [r.end for r in stack.probe.monitor.episodes.values()
                if r.end and r.end["steps"] > 0 and r.end["fallback_decisions"] == r.end["steps"]]

    # The episode under way when the planner went may end any way: a fallback taking over an
    # ego already committed to the zone clears it at full throttle, into whatever is there.
    # An episode driven by the fallback from its start stops before the conflict zone and
    # waits: it ends as a timeout (60 decisions of at least the 0.5 s command timeout each).
    assert stack.probe.wait(lambda: bool(fallback_only()), 100.0, stack.check), \
        stack.nodes.logs()
    assert fallback_only()[0]["outcome"] == "timeout"
