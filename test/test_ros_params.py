"""Parameter validation of the nodes: refused at start-up (the process exits 2 with a reason
naming the parameter) and at run time (SetParameters answers unsuccessful with the reason)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from contingency_ros.ros.processes import NodeProcess
from contingency_testing.stack import NodeSet, Probe, wait_exit, write_checkpoints

DOMAIN = 141


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_checkpoints(tmp_path_factory.mktemp("models"), [("pi_star", "optimal", 0)])


STARTUP_CASES: list[tuple[str, dict[str, object], str]] = [
    ("sim_node", {"mode": "bogus"}, "mode"),
    ("sim_node", {"command_timeout_s": -1.0}, "command_timeout_s"),
    ("sim_node", {"episodes": -3}, "episodes"),
    ("sim_node", {"realtime_rate_hz": 10}, "decimal point"),
    ("sim_node", {"scenario": "/nonexistent/scenario.yaml"}, "cannot read scenario"),
    ("sim_node", {"min_usable_policies": -1}, "min_usable_policies"),
    ("policy_node", {"role": "bogus"}, "role"),
    ("policy_node", {}, "checkpoint"),
    ("policy_node", {"checkpoint": "/nonexistent/ckpt"}, "not found"),
    ("policy_node", {"policy_name": "bad name!"}, "policy_name"),
    ("planner_node", {"action_deadline_s": -0.5}, "action_deadline_s"),
    ("planner_node", {"graph_poll_period_s": 0.0}, "graph_poll_period_s"),
    ("planner_node", {"seed": -1}, "seed"),
    ("planner_node", {"policies": ["pi_star:optimal", "pi1:boss"]}, "role 'boss'"),
]


def test_startup_refusals(tmp_path: Path, models: Path) -> None:
    nodes = NodeSet(DOMAIN, tmp_path)
    started: list[tuple[NodeProcess, str]] = []
    try:
        # All at once: each is a separate process that must exit by itself.
        for i, (exe, params, needle) in enumerate(STARTUP_CASES):
            if exe == "policy_node" and "checkpoint" not in params and needle != "checkpoint":
                params = {"checkpoint": str(models / "pi_star"), **params}
            started.append((nodes.start(exe, f"case{i}", params), needle))
        for proc, needle in started:
            code = wait_exit(proc, 120.0)
            log = proc.log_tail(10)
            assert code == 2, f"{proc.name} {proc.argv[-6:]}: exit {code}\n{log}"
            assert needle in log, f"{proc.name}: reason should mention {needle!r}:\n{log}"
            assert "Traceback" not in log, log
    finally:
        nodes.stop()


@pytest.fixture(scope="module")
def running(tmp_path_factory: pytest.TempPathFactory, models: Path) -> Iterator[Probe]:
    nodes = NodeSet(DOMAIN + 1, tmp_path_factory.mktemp("logs"))
    probe = Probe(DOMAIN + 1)
    try:
        # An idle stack: nothing starts the episodes.
        nodes.start("sim_node", "sim_node", {"autostart": False})
        nodes.start("planner_node", "planner_node")
        nodes.start("policy_node", "policy_pi_star", {"policy_name": "pi_star",
                                                      "checkpoint": str(models / "pi_star")})
        # Each node's service answers only once it spins (after its warm-up, which on a
        # loaded machine or a fresh numba cache takes a while): wait for every node's first
        # /diagnostics summary, which it publishes from its loop.
        spinning = {"/sim_node", "/planner_node", "/policy_pi_star"}
        assert probe.wait(lambda: spinning <= {s.hardware_id for _, s in
                                               probe.monitor.diagnostics}, 120.0), \
            nodes.logs()
        yield probe
    finally:
        probe.close()
        nodes.stop()
        assert not [p.name for p in nodes.procs if p.running]


@pytest.mark.parametrize(("node", "values", "needle"), [
    ("sim_node", {"command_timeout_s": -1.0}, "out of range"),
    ("sim_node", {"mode": "realtime"}, "read-only"),
    ("sim_node", {"seed": 5}, "read-only"),
    ("sim_node", {"ground_truth": False}, "read-only"),
    ("sim_node", {"wait_for_recorder": "recorder_node"}, "read-only"),
    ("sim_node", {"min_usable_policies": 0}, "read-only"),
    ("planner_node", {"seed": 5}, "read-only"),
    ("planner_node", {"action_deadline_s": -0.01}, "out of range"),
    ("planner_node", {"samples": 10}, "read-only"),
    ("planner_node", {"policies": ["rogue:optimal"]}, "read-only"),
    ("policy_pi_star", {"role": "other"}, "read-only"),
    ("policy_pi_star", {"checkpoint": "/nonexistent/ckpt"}, "not found"),
])
def test_runtime_refusals(running: Probe, node: str, values: dict, needle: str) -> None:
    results = running.set_parameters(node, values)
    assert len(results) == 1
    assert not results[0].successful
    assert needle in results[0].reason, results[0].reason


def test_runtime_accepts_valid_changes(running: Probe) -> None:
    assert running.set_parameters("sim_node", {"command_timeout_s": 0.25})[0].successful
    assert running.set_parameters("planner_node", {"action_deadline_s": 0.02})[0].successful
