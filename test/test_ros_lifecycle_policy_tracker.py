"""The planner's handling of policy nodes' lifecycle (``PolicyTracker`` and ``PolicyRecord``)
without ROS, on a real checkpoint and messages: the node publishing a description is watched;
a transition whose goal is not active makes the policy ``inactive`` at once, one whose goal is
active (or a newer description) makes it usable again; a get_state answer of a node found
inactive makes it inactive."""

from __future__ import annotations

from pathlib import Path

import pytest
from builders import PI1_LISTED

from contingency_ros.checkpoint import load_checkpoint
from contingency_ros.ros import topics
from contingency_ros.ros.convert import description_msg, weights_msg
from contingency_ros.ros.planner_policies import (
    ACTIVE_STATE,
    GraphView,
    Listing,
    PolicyTracker,
    Watch,
    checkpoint_decoder,
)
from contingency_ros.ros.registry import (
    INACTIVE,
    USABLE,
    PolicyList,
    PolicyRecord,
    PolicyRegistry,
)
from contingency_ros.scenario import Scenario
from contingency_testing.stack import write_checkpoints

DEACTIVATING, INACTIVE_ID, ACTIVATING = 14, 2, 13    # lifecycle_msgs/State ids


@pytest.fixture
def tracker(scenario: Scenario) -> PolicyTracker:
    registry = PolicyRegistry(0.75, checkpoint_decoder(scenario, False),
                              PolicyList.parse(PI1_LISTED))
    return PolicyTracker(registry, 1 << 20, len(scenario.ego.accelerations_mps2))


def graph(nodes: list[str]) -> GraphView:
    topic = topics.policy_topic("pi1", "description")
    return GraphView([(topic, [topics.DESCRIPTION_TYPE])], {topic: 1},
                     {topics.policy_topic("pi1", "action"): [b"g1"]}, {topic: nodes})


def usable_pi1(tracker: PolicyTracker, models: Path, scenario: Scenario, since: float
               ) -> tuple[PolicyRecord, object]:
    out = tracker.poll(graph(["/policy_pi1"]), 1.0)
    rec = tracker.registry.records["pi1"]
    assert Watch(rec, "/policy_pi1") in out
    ckpt = load_checkpoint(models / "pi1", scenario)
    weights = (models / "pi1.safetensors").read_bytes()

    def desc(wall_s: float) -> object:
        return description_msg("pi1", "contingency", str(models / "pi1"), ckpt.digest,
                               len(weights), ckpt.metadata, "/policy_pi1", "a1", wall_s)

    tracker.on_description(rec, desc(since), 1.1)
    tracker.on_weights(rec, weights_msg(weights, ckpt.digest), 1.2)
    rec.on_liveliness(1, 0, 1)
    assert tracker.usable(1.3) == [rec]
    return rec, desc


def state(out: list[object]) -> tuple[str, str | None]:
    listing = next(e for e in out if isinstance(e, Listing)).listing
    entry = next(p for p in listing["policies"] if p["name"] == "pi1")
    return entry["state"], entry["reason"]


def test_transition_events_drop_and_restore_a_policy(tracker: PolicyTracker, tmp_path: Path,
                                                     scenario: Scenario) -> None:
    models = write_checkpoints(tmp_path, [("pi1", "contingency", 0)])
    rec, _ = usable_pi1(tracker, models, scenario, 10.0)
    # The same node in the next poll is not watched twice; a second node is watched too.
    assert not [e for e in tracker.poll(graph(["/policy_pi1"]), 1.4) if isinstance(e, Watch)]
    assert [e for e in tracker.poll(graph(["/policy_pi1", "/other"]), 1.5)
            if isinstance(e, Watch)] == [Watch(rec, "/other")]
    out = tracker.on_transition(rec, "/policy_pi1", "", "active", "deactivating",
                                DEACTIVATING, 2.0)
    assert state(out) == (INACTIVE, "node /policy_pi1: lifecycle transition active -> "
                          "deactivating; not usable until it is active again")
    assert tracker.usable(2.0) == []
    # The rest of the same transition changes nothing more.
    assert tracker.on_transition(rec, "/policy_pi1", "", "deactivating", "inactive",
                                 INACTIVE_ID, 2.1) == []
    assert tracker.on_transition(rec, "/policy_pi1", "", "inactive", "activating",
                                 ACTIVATING, 3.0) == []
    out = tracker.on_transition(rec, "/policy_pi1", "", "activating", "active", ACTIVE_STATE,
                                3.1)
    assert state(out) == (USABLE, None)
    assert tracker.usable(3.1) == [rec]


def test_a_newer_description_makes_it_active_again(tracker: PolicyTracker, tmp_path: Path,
                                                   scenario: Scenario) -> None:
    models = write_checkpoints(tmp_path, [("pi1", "contingency", 0)])
    rec, desc = usable_pi1(tracker, models, scenario, 10.0)
    tracker.on_transition(rec, "/policy_pi1", "", "active", "deactivating", DEACTIVATING, 2.0)
    # The same latched description again (a resubscription): still inactive.
    tracker.on_description(rec, desc(10.0), 2.1)
    assert rec.state(2.1) == INACTIVE
    # A node advertises only once active: a newer description means it is.
    tracker.on_description(rec, desc(20.0), 2.2)
    assert rec.state(2.2) == USABLE


def test_a_node_found_inactive_is_not_usable(tracker: PolicyTracker, tmp_path: Path,
                                             scenario: Scenario) -> None:
    models = write_checkpoints(tmp_path, [("pi1", "contingency", 0)])
    rec, _ = usable_pi1(tracker, models, scenario, 10.0)
    assert tracker.on_state(rec, "/policy_pi1", ACTIVE_STATE, "active", 2.0) == []
    out = tracker.on_state(rec, "/policy_pi1", INACTIVE_ID, "inactive", 2.1)
    assert state(out) == (INACTIVE, "node /policy_pi1: lifecycle state inactive; not usable "
                          "until it is active")
    assert tracker.usable(2.1) == []


def test_an_active_answer_makes_a_node_found_inactive_usable(
        tracker: PolicyTracker, tmp_path: Path, scenario: Scenario) -> None:
    # Found inactive, then its activation event was missed (published before the planner's
    # subscription matched): the next get_state answer says active.
    models = write_checkpoints(tmp_path, [("pi1", "contingency", 0)])
    rec, _ = usable_pi1(tracker, models, scenario, 10.0)
    tracker.on_state(rec, "/policy_pi1", INACTIVE_ID, "inactive", 2.0)
    assert rec.state(2.0) == INACTIVE
    out = tracker.on_state(rec, "/policy_pi1", ACTIVE_STATE, "active", 2.5)
    assert rec.state(2.5) == USABLE
    assert [e.listing["usable"] for e in out if isinstance(e, Listing)] == [["pi1"]]
