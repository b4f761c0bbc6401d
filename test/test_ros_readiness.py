"""When the sim starts its episodes (``contingency_ros.ros.readiness.StartGate``), driven by
hand with a fake clock and graph snapshots."""

from __future__ import annotations

import math

import pytest

from contingency_ros.ros import topics
from contingency_ros.ros.readiness import (
    GraphSnapshot,
    PlannerPoliciesError,
    StartGate,
    node_matches,
    usable_policies,
)

SIM_TOPICS = (topics.CLOCK, topics.SCENE, topics.OBSERVATION, topics.EGO_ODOM, topics.EPISODE,
              topics.GROUND_TRUTH)
SETTLE_S = 0.25
BOTH = ("pi_star", "pi1")


def gate(autostart: bool = True, min_usable: int = 1, recorder: str = "",
         explicit: tuple[str, ...] = ()) -> StartGate:
    return StartGate(autostart, min_usable, recorder, SIM_TOPICS, explicit, settle_s=SETTLE_S)


def snap(planner: bool = True, usable: tuple[str, ...] | None = BOTH,
         observing: tuple[str, ...] = BOTH, recorded: list[str] | tuple[str, ...] = ()
         ) -> GraphSnapshot:
    return GraphSnapshot(planner, usable, frozenset(observing), frozenset(recorded))


def test_autostart_waits_for_a_planner_with_usable_policies_observing() -> None:
    g = gate()
    assert not g.poll(0.0, snap(planner=False, usable=None, observing=()))
    assert "a planner" in g.waiting_for
    assert not g.poll(0.1, snap(usable=None, observing=()))
    assert topics.PLANNER_POLICIES in g.waiting_for
    assert not g.poll(0.2, snap(usable=(), observing=()))     # no usable policy yet
    assert "1 usable policies (the planner lists 0: none)" in g.waiting_for
    assert not g.poll(0.3, snap(usable=("pi_star",), observing=()))
    assert "pi_star" in g.waiting_for and topics.OBSERVATION in g.waiting_for
    assert g.poll(0.4, snap(usable=("pi_star",), observing=("pi_star",)))
    assert g.started and g.waiting_for == ""
    assert not g.poll(0.5, snap())                              # once only


def test_min_usable_policies() -> None:
    g = gate(min_usable=2)
    assert not g.poll(0.0, snap(usable=("pi_star",), observing=("pi_star",)))
    assert "2 usable policies (the planner lists 1: pi_star)" in g.waiting_for
    assert not g.poll(0.1, snap(usable=BOTH, observing=("pi_star",)))
    assert "pi1" in g.waiting_for
    assert g.poll(0.2, snap(usable=BOTH, observing=BOTH))

    zero = gate(min_usable=0)
    assert not zero.poll(0.0, snap(planner=False, usable=None, observing=()))
    assert zero.poll(0.1, snap(usable=None, observing=()))    # just a planner


def test_without_autostart_only_a_request_starts_even_with_no_planner() -> None:
    g = gate(autostart=False)
    assert not g.needs_graph
    assert not g.poll(0.0, snap())
    assert topics.SIM_START in g.waiting_for
    g.request()
    assert g.needs_graph
    assert g.poll(0.1, snap(planner=False, usable=None, observing=()))


def test_a_request_skips_the_policies_but_not_the_recorder() -> None:
    g = gate(recorder="recorder_node")
    g.request()
    empty = snap(usable=(), observing=())
    assert not g.poll(0.0, empty)
    assert "recorder_node to subscribe to" in g.waiting_for
    needed = g.recorder_topics(())
    assert not g.poll(0.1, snap(usable=(), observing=(), recorded=needed))
    assert "settle" in g.waiting_for
    assert g.poll(0.1 + SETTLE_S, snap(usable=(), observing=(), recorded=needed))


def test_recorder_topics_and_settle_time() -> None:
    g = gate(recorder="recorder_node")
    needed = g.recorder_topics(BOTH)
    assert needed == [*SIM_TOPICS, topics.COMMAND, topics.DECISION, "/policy/pi_star/action",
                      "/policy/pi1/action"]
    assert not g.poll(0.0, snap(recorded=needed[:-1]))
    assert g.waiting_for == "recorder_node to subscribe to /policy/pi1/action"
    assert g.next_check(0.0) == math.inf
    assert not g.poll(1.0, snap(recorded=needed))
    assert g.next_check(1.0) == pytest.approx(1.0 + SETTLE_S)
    assert not g.poll(1.0 + SETTLE_S / 2, snap(recorded=needed))
    # A subscription gone again restarts the settle time.
    assert not g.poll(1.2, snap(recorded=needed[1:]))
    assert not g.poll(1.3, snap(recorded=needed))
    assert not g.poll(1.3 + SETTLE_S - 1e-3, snap(recorded=needed))
    assert g.poll(1.3 + SETTLE_S, snap(recorded=needed))


def test_recorder_waits_for_the_policies_listed_later_too() -> None:
    g = gate(recorder="recorder_node")
    before = g.recorder_topics(("pi_star",))
    assert not g.poll(0.0, snap(usable=("pi_star",), observing=("pi_star",), recorded=before))
    # pi1 became usable meanwhile: its actions must be recorded as well before the start.
    assert not g.poll(1.0, snap(recorded=before))
    assert "/policy/pi1/action" in g.waiting_for


def test_explicit_recorder_topics_and_no_recorder() -> None:
    g = gate(recorder="rec", explicit=("/sim/scene", "/clock"))
    assert g.recorder_topics(BOTH) == ["/sim/scene", "/clock"]
    assert not g.poll(0.0, snap(recorded=["/sim/scene", "/clock"]))
    assert g.poll(SETTLE_S, snap(recorded=["/sim/scene", "/clock"]))
    assert gate().recorder_topics(BOTH) == []


def test_bad_configuration_and_payloads() -> None:
    with pytest.raises(ValueError, match="min_usable_policies"):
        gate(min_usable=-1)
    assert usable_policies({"usable": ["pi_star", "pi1"], "policies": []}) == BOTH
    for bad in ({}, {"usable": "pi_star"}, {"usable": [1]}, {"usable": ["no good"]}):
        with pytest.raises(PlannerPoliciesError, match="usable"):
            usable_policies(bad)


def test_node_matches() -> None:
    assert node_matches("recorder_node", "/", "recorder_node")
    assert node_matches("recorder_node", "/robot", "recorder_node")
    assert not node_matches("recorder_node", "/", "recorder_node_2")
    assert node_matches("/robot/recorder_node", "/robot", "recorder_node")
    assert not node_matches("/robot/recorder_node", "/", "recorder_node")
    assert node_matches("/recorder_node", "/", "recorder_node")
