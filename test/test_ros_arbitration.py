"""The planner's command arbitration (``contingency_ros.ros.arbitration``) driven by hand with a
fake clock, without ROS: which scenes and observations are taken, the observation check, and
which action becomes the command, when."""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from contingency_ros.ros.arbitration import (
    KEEP_LABELS,
    CommandArbiter,
    ObservationCheck,
    Pending,
    Planned,
    SceneOrder,
    arbitrate,
    bounded_put,
)
from contingency_ros.ros.registry import PolicyRecord
from contingency_ros.ros.topics import Label

DIGEST, OTHER = "a" * 64, "b" * 64
INSTANCE = "proc-A"
OBS = np.arange(4, dtype=np.float32)[None, :]
DEADLINE_S = 0.05


@dataclass(frozen=True)
class Served:
    label: Label
    action: int
    digest: str | None = DIGEST
    instance: str | None = INSTANCE


@dataclass(frozen=True)
class FakeScene:
    label: Label
    stamp_ns: int


class Reports(list[tuple[str, str]]):
    def __call__(self, kind: str, text: str) -> None:
        self.append((kind, text))


def planned(name: str = "pi1") -> Planned:
    rec = PolicyRecord(name, 0.75)
    return Planned(rec, name, "contingency", DIGEST, INSTANCE)


def pending(label: Label, chosen: Planned | None, action: int = 2, received: float = 10.0,
            estimate: Any = OBS) -> Pending:
    step: Any = SimpleNamespace(action=action, observation=estimate)
    return Pending(FakeScene(label, 1000 + label.decision), received, received + DEADLINE_S,
                   step, [chosen] if chosen else [], chosen, received + 0.001, DEADLINE_S)


@pytest.fixture
def reports() -> Reports:
    return Reports()


@pytest.fixture
def arbiter(reports: Reports) -> CommandArbiter:
    return CommandArbiter(ObservationCheck(reports))


def expect(arbiter: CommandArbiter, label: Label) -> None:
    """The scene of ``label`` implies OBS, and OBS is on the wire."""
    arbiter.observations.on_scene(label, OBS)
    assert arbiter.observations.on_wire(label, OBS.copy(), label) is None


# ---------------------------------------------------------------------------- scene order
def test_scene_order_refuses_duplicates_stale_labels_and_stamps() -> None:
    order = SceneOrder()
    first = Label(0, 0)
    assert order.check(first, 100) is None and order.begins_episode(first)
    order.begin_episode(0)
    order.take(first, 100)
    refusal = order.check(first, 100)
    assert refusal is not None and refusal.kind == "duplicate_label"
    refusal = order.check(Label(0, 1), 99)
    assert refusal is not None and refusal.kind == "out_of_order_stamp"
    assert order.check(Label(0, 1), 100) is None and not order.begins_episode(Label(0, 1))
    order.take(Label(0, 1), 100)
    refusal = order.check(Label(0, 0), 200)
    assert refusal is not None and refusal.kind == "out_of_order_label"
    # A later episode begins afresh: its stamps are compared from then on.
    assert order.begins_episode(Label(1, 0))
    order.begin_episode(1)
    assert order.last_label == Label(1, -1) and order.last_stamp_ns == -1
    order.take(Label(1, 0), 50)
    refusal = order.check(Label(0, 5), 60)
    assert refusal is not None and refusal.kind == "out_of_order_label"
    assert order.episode == 1


# ---------------------------------------------------------------------- observation check
def test_observation_check_in_either_order_and_mismatch_reported_once(
        reports: Reports) -> None:
    check = ObservationCheck(reports)
    a, b = Label(0, 0), Label(0, 1)
    assert check.on_wire(a, OBS, None) is None and check.check(a) is None
    check.on_scene(a, OBS.copy())
    assert check.check(a) is True
    check.on_scene(b, OBS)
    assert check.check(b) is None
    assert check.on_wire(b, OBS + 1, a) is None
    assert check.check(b) is False and check.check(b) is False
    assert [k for k, _ in reports] == ["observation_mismatch"]
    refusal = check.on_wire(b, OBS, b)
    assert refusal is not None and refusal.kind == "duplicate_label"
    # Older than the latest scene, and not one the planner has a scene for: dropped.
    refusal = check.on_wire(Label(0, -5), OBS, b)
    assert refusal is not None and refusal.kind == "out_of_order_label"


def test_bounded_put_keeps_the_newest() -> None:
    from collections import OrderedDict

    d: OrderedDict[int, int] = OrderedDict()
    for i in range(KEEP_LABELS + 3):
        bounded_put(d, i, i)
    assert list(d) == list(range(3, KEEP_LABELS + 3))


# --------------------------------------------------------------------------- arbitration
@pytest.mark.parametrize(("served", "consistent", "estimate", "source", "needle", "mismatch"), [
    (Served(Label(0, 0), 2), True, OBS, "policy_node", None, False),
    (None, None, OBS, "mirror", "no action from pi1 within 50 ms", False),
    (Served(Label(0, 0), 2, digest=None), True, OBS, "mirror", "without a weights digest",
     False),
    (Served(Label(0, 0), 2, digest=OTHER), True, OBS, "mirror", "not the mirrored", False),
    (Served(Label(0, 0), 2, instance="proc-B"), True, OBS, "mirror", "not the described",
     False),
    (Served(Label(0, 0), 2), False, OBS, "mirror", "acted on a wrong observation", False),
    (Served(Label(0, 0), 2), True, OBS + 0.5, "mirror", "sensor noise", False),
    (Served(Label(0, 0), 4), True, OBS, "mirror", "served action 4, its mirror chose 2", True),
])
def test_arbitrate(served: Served | None, consistent: bool | None, estimate: Any, source: str,
                   needle: str | None, mismatch: bool) -> None:
    p = pending(Label(0, 0), planned(), estimate=estimate)
    got_source, reason, got_mismatch = arbitrate(p, served, consistent, OBS)
    assert got_source == source and got_mismatch == mismatch
    assert (reason is None) if needle is None else (needle in str(reason))


def test_no_usable_policy_is_the_fallback_at_once(arbiter: CommandArbiter) -> None:
    v = arbiter.open(pending(Label(0, 0), None))
    assert v is not None and v.source == "fallback" and v.reason is None
    assert arbiter.pending is None and arbiter.deadline() is None


def test_action_arriving_in_time_is_the_command(arbiter: CommandArbiter) -> None:
    chosen = planned()
    label = Label(0, 0)
    expect(arbiter, label)
    assert arbiter.open(pending(label, chosen)) is None
    assert arbiter.deadline() == pytest.approx(10.0 + DEADLINE_S)
    assert arbiter.expire(10.0 + DEADLINE_S - 1e-6) is None         # not yet
    # Another policy's action, or another label's, finishes nothing.
    assert arbiter.on_served(planned("pi_star").record, Served(label, 2)) is None
    assert arbiter.on_served(chosen.record, Served(Label(0, 1), 2)) is None
    v = arbiter.on_served(chosen.record, Served(label, 2))
    assert v is not None and v.source == "policy_node" and v.consistent is True
    assert arbiter.pending is None


def test_action_served_before_the_scene_is_used_at_once(arbiter: CommandArbiter) -> None:
    chosen = planned()
    label = Label(0, 0)
    expect(arbiter, label)
    chosen.record.actions[label] = Served(label, 2)
    v = arbiter.open(pending(label, chosen))
    assert v is not None and v.source == "policy_node" and v.served == Served(label, 2)


def test_deadline_passing_makes_it_the_mirrors(arbiter: CommandArbiter) -> None:
    chosen = planned()
    expect(arbiter, Label(0, 0))
    arbiter.open(pending(Label(0, 0), chosen))
    v = arbiter.expire(10.0 + DEADLINE_S)
    assert v is not None and v.source == "mirror" and v.served is None
    assert "within 50 ms" in str(v.reason)
    assert arbiter.on_served(chosen.record, Served(Label(0, 0), 2)) is None   # too late


def test_newer_scene_supersedes_the_waiting_decision(arbiter: CommandArbiter) -> None:
    chosen = planned()
    assert arbiter.supersede() is None
    arbiter.open(pending(Label(0, 0), chosen))
    v = arbiter.supersede()
    assert v is not None and v.source == "mirror" and v.pending.scene.label == Label(0, 0)
    with pytest.raises(AssertionError):
        arbiter.open(pending(Label(0, 1), chosen))
        arbiter.open(pending(Label(0, 2), chosen))


def test_the_state_machines_import_no_rclpy() -> None:
    """The rules the nodes wire up are plain Python: importing them loads no ROS."""
    import subprocess
    import sys

    code = ("import sys\n"
            "import contingency_ros.ros.arbitration, contingency_ros.ros.sim_timing\n"
            "import contingency_ros.ros.episode_routing, contingency_ros.ros.registry\n"
            "import contingency_ros.ros.readiness\n"
            "ros = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_parser')"
            " or m.endswith('_msgs') or '_msgs.' in m)\n"
            "assert not ros, ros\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
