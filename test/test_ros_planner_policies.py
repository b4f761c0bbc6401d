"""The planner's policy handling (``contingency_ros.ros.planner_policies.PolicyTracker``)
without ROS, on real checkpoints and messages: discovery in graph polls, mirroring from
weights, refusals, resets by actions, the /planner/policies listing and its log lines, in the
order the node carries them out."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from builders import PI1_LISTED

from contingency_ros.checkpoint import load_checkpoint
from contingency_ros.ros import topics
from contingency_ros.ros.convert import action_msg, description_msg, weights_msg
from contingency_ros.ros.diagnostics import ERROR, WARN
from contingency_ros.ros.effects import Log, Problem
from contingency_ros.ros.planner_policies import (
    GraphView,
    Listing,
    PolicyTracker,
    Subscribe,
    Unsubscribe,
    checkpoint_decoder,
)
from contingency_ros.ros.registry import (
    NO_DESCRIPTION,
    USABLE,
    PolicyList,
    PolicyRegistry,
)
from contingency_ros.ros.topics import Label
from contingency_ros.scenario import Scenario
from contingency_testing.stack import write_checkpoints

LEASE_S = 0.75
A, B = "0123456789abcdef", "fedcba9876543210"


@pytest.fixture
def tracker(scenario: Scenario) -> PolicyTracker:
    registry = PolicyRegistry(LEASE_S, checkpoint_decoder(scenario, False),
                              PolicyList.parse(PI1_LISTED))
    return PolicyTracker(registry, 1 << 20, len(scenario.ego.accelerations_mps2))


@pytest.fixture(scope="module")
def pi1(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_checkpoints(tmp_path_factory.mktemp("models"), [("pi1", "contingency", 0)])


def graph(*names: str, gids: dict[str, list[bytes]] | None = None) -> GraphView:
    listed = [(topics.policy_topic(n, "description"), [topics.DESCRIPTION_TYPE]) for n in names]
    action = {topics.policy_topic(n, "action"): g for n, g in (gids or {}).items()}
    return GraphView(listed, {t: 1 for t, _ in listed}, action)


def test_discovery_mirroring_and_leaving(tracker: PolicyTracker, pi1: Path,
                                         scenario: Scenario) -> None:
    out = tracker.poll(graph("pi1", "rogue", gids={"pi1": [b"g1"]}), 1.0)
    rec = tracker.registry.records["pi1"]
    assert out[:2] == [Subscribe(rec), Log("discovered policy pi1")]
    assert out[2] == Problem(
        "unlisted_policy", "policy rogue publishes /policy/rogue/description but is not in the "
        "planner's policies parameter (pi_star:optimal, pi1:contingency): ignored. Add "
        "'rogue:<role>' to it, or set allow_unlisted_policies for experiments", WARN,
        {"policy": "rogue"})
    assert isinstance(out[3], Listing) and out[4] == Log("usable policies: none (fallback)")
    assert out[3].listing["policies"][0]["state"] == NO_DESCRIPTION
    assert len(out) == 5
    # Nothing changed: the unlisted one is not reported again, the listing not republished.
    assert tracker.poll(graph("pi1", "rogue", gids={"pi1": [b"g1"]}), 1.1) == []
    ckpt = load_checkpoint(pi1 / "pi1", scenario)
    weights = (pi1 / "pi1.safetensors").read_bytes()
    desc = description_msg("pi1", "contingency", str(pi1 / "pi1"), ckpt.digest, len(weights),
                           ckpt.metadata, "/policy_pi1", A, 12.5)
    out = tracker.on_description(rec, desc, 1.2)
    assert [type(e) for e in out] == [Listing]           # waiting for weights now
    out = tracker.on_weights(rec, weights_msg(weights, ckpt.digest), 1.3)
    assert out[0] == Log(f"mirrored policy pi1 (contingency), weights {ckpt.digest[:12]}..., "
                         f"instance {A}")
    assert isinstance(out[1], Listing) and out[2] == Log("usable policies: ['pi1']")
    entry = out[1].listing["policies"][0]
    assert (entry["state"], entry["weights_sha256"], entry["instance"]) == (USABLE,
                                                                            ckpt.digest, A)
    assert entry["advertised_wall_s"] == 12.5
    assert tracker.usable(1.3) == [rec]
    obs = np.zeros((1, scenario.observation.size), np.float32)
    np.testing.assert_array_equal(rec.mirror.q_values(obs), ckpt.policy().q_values(obs))
    # Both its topics lose their publishers: dropped.
    out = tracker.poll(GraphView([]), 2.0)
    assert out[:2] == [Unsubscribe("pi1"), Log("policy pi1 left the graph")]
    assert "pi1" not in tracker.registry
    assert out[-1] == Log("usable policies: none (fallback)")


def test_refusals_and_a_reset_by_another_process(tracker: PolicyTracker, pi1: Path,
                                                 scenario: Scenario) -> None:
    tracker.poll(graph("pi1", gids={"pi1": [b"g1"]}), 1.0)
    rec = tracker.registry.records["pi1"]
    ckpt = load_checkpoint(pi1 / "pi1", scenario)
    weights = (pi1 / "pi1.safetensors").read_bytes()
    desc = description_msg("pi1", "optimal", "x", ckpt.digest, len(weights), ckpt.metadata,
                           "/policy_pi1", A, 12.5)
    (problem, listing) = tracker.on_description(rec, desc, 1.1)
    assert problem == Problem("refused_policy", str(rec.disallowed), ERROR, {"policy": "pi1"})
    assert isinstance(listing, Listing)
    bad = description_msg("pi1", "contingency", "x", ckpt.digest, 1, {}, "n", A, 0.0)
    bad.metadata_json = "[1]"
    (problem,) = tracker.on_description(rec, bad, 1.2)
    assert problem.kind == "bad_description" and "metadata_json is a list" in problem.text
    desc.role = "contingency"
    tracker.on_description(rec, desc, 1.3)
    out = tracker.on_weights(rec, weights_msg(b"", ckpt.digest), 1.4)
    assert out[0] == Problem("refused_weights", "policy pi1: weights: empty", ERROR,
                             {"policy": "pi1"})
    tampered = bytearray(weights)
    tampered[-1] ^= 1
    (problem, _) = tracker.on_weights(rec, weights_msg(bytes(tampered), ckpt.digest), 1.5)
    assert problem.kind == "refused_weights" and problem.level == ERROR
    tracker.on_weights(rec, weights_msg(weights, ckpt.digest), 1.6)
    assert tracker.usable(1.6) == [rec]
    q = np.zeros(tracker.n_actions, np.float32)
    served, out = tracker.on_action(rec, action_msg(Label(0, 3), 1, q, ckpt.digest, A), 1.7)
    assert served is not None and served.action == 1 and out == []
    assert rec.actions[Label(0, 3)] is served
    served, out = tracker.on_action(rec, action_msg(Label(0, 4), 1, q, ckpt.digest, B), 1.8)
    assert served is not None and rec.resets == 1
    assert out[0] == Log(f"policy pi1: actions from another process (instance {B}) than the "
                         f"described {A}; not usable until its current description arrives")
    assert isinstance(out[1], Listing) and out[2] == Log("usable policies: none (fallback)")
    assert tracker.resyncs() == [rec] and tracker.resyncs() == []
    served, out = tracker.on_action(rec, action_msg(Label(0, 5), 99, q, ckpt.digest, B), 1.9)
    assert served is None and out == [Problem(
        "bad_action", f"policy pi1: action e0/d5: action index 99 is not one of "
        f"0..{tracker.n_actions - 1}", WARN, {"policy": "pi1"})]


def test_a_policy_alive_by_liveliness_then_lost(tracker: PolicyTracker, pi1: Path,
                                                scenario: Scenario) -> None:
    tracker.poll(graph("pi1"), 1.0)
    rec = tracker.registry.records["pi1"]
    ckpt = load_checkpoint(pi1 / "pi1", scenario)
    weights = (pi1 / "pi1.safetensors").read_bytes()
    tracker.on_liveliness(rec, 1, 0, 1, 1.0)
    tracker.on_description(rec, description_msg("pi1", "contingency", "x", ckpt.digest,
                                                len(weights), ckpt.metadata, "n", A, 1.0), 1.1)
    tracker.on_weights(rec, weights_msg(weights, ckpt.digest), 1.2)
    assert tracker.refresh(1.3) == []
    out = tracker.on_liveliness(rec, 0, 1, -1, 1.4)
    assert out[0] == Problem("policy_lost", "policy pi1: action publisher lost liveliness and "
                             "no action since; dropped", WARN, {"policy": "pi1"})
    assert isinstance(out[1], Listing) and out[1].listing["usable"] == []
