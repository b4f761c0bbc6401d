"""The tamper test: the planner's decisions do not depend on /sim/ground_truth.

The same lockstep stack (real processes over DDS, same sim and planner seeds, random-weight
checkpoints) runs three times, each on its own ROS domain:

* ``truth``: the sim publishes the ground truth (and a recorder, where installed, records it);
* ``garbage``: the sim's ``ground_truth`` parameter is false and the test process floods
  /sim/ground_truth with random GroundTruth messages (random behaviours, desired speeds and
  states, episode numbers of the run and others) from before the first episode to the end;
* ``none``: ``ground_truth`` false and no publisher at all.

Every /planner/decision (label, chosen policy, action, each policy's estimated collision rate,
the belief, ...) must be the same in the three runs, and the graph must show no subscription of
the planner on /sim/ground_truth while the evaluation side (the monitor, the recorder) has one.
"""

from __future__ import annotations

import random
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from contingency_msgs.msg import GroundTruth, TargetTruth
from contingency_ros.cli.stack import recorder_available
from contingency_ros.ros import qos, topics
from contingency_ros.ros.paths import SOURCE_ROOT
from contingency_ros.scenario import load_scenario
from contingency_testing.stack import NodeSet, Probe, write_checkpoints

DOMAINS = {"truth": 161, "garbage": 162, "none": 163}
EPISODES = 8
SEED = 13
CONFIG = SOURCE_ROOT / "config" / "stack.yaml"
POLICIES = (("policy_pi_star", "pi_star", "optimal", "pi_star"),
            ("policy_pi1_rbinit", "pi1_rbinit", "contingency", "pi1_rbinit"))
FLOOD_PERIOD_S = 0.002
# What a decision is: everything the planner decided and why, but not how long it took, nor
# what depends on arrival order (whether the policy node's answer beat the deadline, whether
# the wire observation had arrived to be compared): wall-clock timing.
DECISION_KEYS = ("label", "episode", "decision", "planner_seed", "chosen", "action",
                 "accel_mps2", "belief", "target_ids", "configurations", "enumerated",
                 "rollout_decisions")


@dataclass
class Run:
    decisions: dict[str, dict[str, Any]]           # label -> /planner/decision payload
    ends: dict[int, dict[str, Any]]                 # episode -> the sim's end event
    truth_subscribers: set[str]                     # nodes subscribed to /sim/ground_truth
    truth_publishers: set[str]
    planner_topics: set[str]                        # every topic the planner subscribes to
    mu: dict[int, list[int] | None]                 # episode -> mu the monitor recorded
    flooded: int = 0                                # garbage messages the probe published
    logs: str = field(default="", repr=False)


def _garbage(rng: random.Random) -> GroundTruth:
    """A well-formed GroundTruth with random content; half of them name an episode of the
    run (and a plausible decision), the others any episode."""
    msg = GroundTruth()
    msg.header.frame_id = topics.MAP_FRAME
    msg.header.stamp.sec = rng.randrange(0, 1000)
    msg.episode = rng.randrange(EPISODES + 1) if rng.random() < 0.5 else rng.randrange(2**32)
    msg.decision = rng.randrange(60)
    msg.seed = rng.randrange(2**32)
    msg.ego_progress_m = rng.uniform(-50.0, 100.0)
    msg.ego_speed_mps = rng.uniform(0.0, 20.0)
    msg.targets = [TargetTruth(id=i, behaviour=rng.randrange(2),
                               desired_speed_mps=rng.uniform(0.0, 40.0),
                               distance_m=rng.uniform(-60.0, 200.0),
                               speed_mps=rng.uniform(0.0, 40.0), perceived=rng.random() < 0.5)
                   for i in range(rng.randrange(13))]
    return msg


def _node_names(infos: list[Any]) -> set[str]:
    return {str(i.node_name) for i in infos}


def _run(tmp: Path, models: Path, domain: int, *, ground_truth: bool, flood: bool,
         record: bool) -> Run:
    nodes = NodeSet(domain, tmp / "logs")
    probe = Probe(domain)
    m = probe.monitor
    flooded = 0
    try:
        def check() -> None:
            for p in nodes.procs:
                if p.poll() is not None:
                    raise AssertionError(f"{p.name} died ({p.poll()}):\n{nodes.logs()}")

        if flood:
            pub = probe.publisher(GroundTruth, topics.GROUND_TRUTH, qos.GROUND_TRUTH)
            rng = random.Random(domain)

            def publish_garbage() -> None:
                nonlocal flooded
                pub.publish(_garbage(rng))
                flooded += 1

            m.create_timer(FLOOD_PERIOD_S, publish_garbage)
        nodes.start("sim_node", "sim_node", {
            "use_sim_time": False, "mode": "lockstep", "seed": SEED, "episodes": EPISODES,
            "autostart": False, "ground_truth": ground_truth}, [CONFIG])
        for node, name, role, checkpoint in POLICIES:
            nodes.start("policy_node", node, {"policy_name": name, "role": role,
                                              "checkpoint": str(models / checkpoint)}, [CONFIG])
        nodes.start("planner_node", "planner_node", {"seed": SEED}, [CONFIG])
        if record:
            nodes.start("recorder_node", "recorder_node", {
                "output_dir": str(tmp / "bags"),
                "topics": [topics.GROUND_TRUTH, topics.EPISODE]}, [CONFIG])
        names = [name for _, name, _, _ in POLICIES]

        def graph_up() -> bool:
            return (m.usable_policies() == names
                    and m.count_subscribers(topics.COMMAND) >= 1
                    and m.count_subscribers(topics.SCENE) >= 1
                    and m.count_subscribers(topics.OBSERVATION) >= 1 + len(names)
                    and (not record or "recorder_node" in _node_names(
                        m.get_subscriptions_info_by_topic(topics.GROUND_TRUTH)))
                    and m.start_client.service_is_ready())

        assert probe.wait(graph_up, 150.0, check), nodes.logs()
        ok, text = m.call_start()
        assert ok, text

        def done() -> bool:
            return (len([r for r in m.episodes.values() if r.end is not None]) >= EPISODES
                    and all(m.episodes[k].complete for k in range(EPISODES)))

        assert probe.wait(done, 300.0, check), nodes.logs()
        # The graph while the stack still runs (it idles after its last episode).
        planner_topics = {name for name, _ in m.get_subscriber_names_and_types_by_node(
            "planner_node", "/")}
        run = Run(
            decisions={str(d["label"]): d for _, d in m.decisions},
            ends={k: r.end for k, r in m.episodes.items() if r.end is not None},
            truth_subscribers=_node_names(m.get_subscriptions_info_by_topic(
                topics.GROUND_TRUTH)),
            truth_publishers=_node_names(m.get_publishers_info_by_topic(topics.GROUND_TRUTH)),
            planner_topics=planner_topics,
            mu={k: r.mu for k, r in m.episodes.items()},
            flooded=flooded, logs=nodes.logs())
    finally:
        probe.close()
        nodes.stop()
        assert not [p.name for p in nodes.procs if p.running]
    return run


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Run]]:
    tmp = tmp_path_factory.mktemp("ground_truth")
    models = write_checkpoints(tmp / "models", [("pi_star", "optimal", 0),
                                                ("pi1_rbinit", "contingency", 1)])
    yield {
        "truth": _run(tmp / "truth", models, DOMAINS["truth"], ground_truth=True,
                      flood=False, record=recorder_available()),
        "garbage": _run(tmp / "garbage", models, DOMAINS["garbage"], ground_truth=False,
                        flood=True, record=False),
        "none": _run(tmp / "none", models, DOMAINS["none"], ground_truth=False, flood=False,
                     record=False),
    }


def _decision(d: dict[str, Any]) -> dict[str, Any]:
    out = {k: d[k] for k in DECISION_KEYS}
    out["policies"] = [(p["name"], p["weights_sha256"], p["collision_rate"],
                        p["clear_decisions"]) for p in d["policies"]]
    return out


def test_each_run_had_the_ground_truth_it_was_meant_to(runs: dict[str, Run]) -> None:
    truth, garbage, none = runs["truth"], runs["garbage"], runs["none"]
    count = load_scenario().targets.count
    assert truth.truth_publishers == {"sim_node"}
    assert all(mu is not None and len(mu) == count for k, mu in truth.mu.items()
               if k < EPISODES), truth.mu
    # With ground_truth false the sim has no publisher there at all.
    assert garbage.truth_publishers == {"test_probe"}
    assert garbage.flooded >= 100, garbage.flooded
    # The flood reached the run's own episodes at the monitor (a subscriber that does read it).
    assert any(garbage.mu.get(k) is not None for k in range(EPISODES))
    assert none.truth_publishers == set()
    assert all(mu is None for mu in none.mu.values()), none.mu


def test_the_planner_never_subscribes_to_the_ground_truth(runs: dict[str, Run]) -> None:
    for name, run in runs.items():
        assert "planner_node" not in run.truth_subscribers, (name, run.truth_subscribers)
        assert topics.GROUND_TRUTH not in run.planner_topics, (name, run.planner_topics)
        assert topics.EPISODE not in run.planner_topics, (name, run.planner_topics)
        assert topics.SCENE in run.planner_topics and topics.OBSERVATION in run.planner_topics
        # The evaluation side does subscribe: the monitor always, the recorder where there is.
        assert "test_probe" in run.truth_subscribers, (name, run.truth_subscribers)
    if recorder_available():
        assert "recorder_node" in runs["truth"].truth_subscribers


def test_decisions_are_identical_with_truth_garbage_or_nothing(runs: dict[str, Run]) -> None:
    truth = runs["truth"]
    labels = list(truth.decisions)
    assert len(labels) == sum(int(e["steps"]) for e in truth.ends.values())
    assert {int(d["episode"]) for d in truth.decisions.values()} == set(range(EPISODES))
    for name in ("garbage", "none"):
        other = runs[name]
        assert list(other.decisions) == labels, name
        for label in labels:
            assert _decision(other.decisions[label]) == _decision(truth.decisions[label]), \
                (name, label)
        for k in range(EPISODES):
            a, b = truth.ends[k], other.ends[k]
            assert (a["outcome"], a["steps"], a["score"]) == (b["outcome"], b["steps"],
                                                                b["score"]), (name, k)
    for run in runs.values():
        assert all(int(e["fallback_decisions"]) == 0 for e in run.ends.values())
    # Not a degenerate run: the belief moved and both policies were chosen.
    beliefs = {x for d in truth.decisions.values() for x in d["belief"]}
    assert len(beliefs) > 2
    assert {d["chosen"] for d in truth.decisions.values()} == {"pi_star", "pi1_rbinit"}
