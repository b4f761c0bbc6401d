"""Bags complete from decision 0: with ``wait_for_recorder`` the sim starts no episode before the
recorder subscribes to every per-decision topic. Under ``ros2 launch`` the recorder used to
subscribe seconds after the episodes began, and the first bags lacked the scene, the
observation, /clock, the odometry, the decisions and the policies' actions.

A ``ros2 run``-like set of processes (sim with autostart, planner, two policies) comes up; the
recorder is started last, well after the policies are usable: the sim must still be waiting
then, and the first episode's bag must hold every topic from its decision 0, every decision of
it on every labelled topic. Own ROS_DOMAIN_ID, localhost discovery, temporary ROS_LOG_DIR;
SIGINT, then SIGKILL.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

from rclpy.serialization import deserialize_message

from contingency_ros.bag import naming
from contingency_ros.bag.reader import iter_messages
from contingency_ros.bag.replay import message_class
from contingency_ros.ros import topics
from contingency_ros.ros.convert import parse_episode_event, time_ns
from contingency_ros.ros.testing import NodeSet, Probe, write_checkpoints
from contingency_ros.ros.topics import Label

DOMAIN = 193
HOLD_S = 2.0                 # the recorder starts this long after the policies are usable
SIM_START_NS = 1_000_000_000     # sim time of decision 0 of the first episode
ACTIONS = [topics.policy_topic(n, "action") for n in ("pi_star", "pi1")]
LABELLED = [topics.SCENE, topics.OBSERVATION, topics.GROUND_TRUTH, topics.COMMAND,
            topics.DECISION, *ACTIONS]
STAMPED = [topics.CLOCK, topics.EGO_ODOM, topics.MARKERS]     # no label: decision 0's stamp


def _label(topic: str, msg: Any) -> Label | None:
    if topic in (topics.SCENE, topics.GROUND_TRUTH, topics.DECISION, *ACTIONS):
        return Label(int(msg.episode), int(msg.decision))
    if topic == topics.COMMAND:
        return Label.parse(msg.header.frame_id)
    if topic == topics.OBSERVATION:
        return Label.parse(msg.layout.dim[0].label)
    return None


def _stamp_ns(topic: str, msg: Any) -> int:
    if topic == topics.CLOCK:
        return time_ns(msg.clock)
    if topic == topics.MARKERS:
        return time_ns(msg.markers[0].header.stamp)
    return time_ns(msg.header.stamp)


def test_first_bag_holds_every_topic_from_decision_zero(tmp_path: Path) -> None:
    models = write_checkpoints(tmp_path / "models", [("pi_star", "optimal", 0),
                                                     ("pi1_rbinit", "contingency", 1)])
    bags = tmp_path / "bags"
    nodes = NodeSet(DOMAIN, tmp_path / "logs")
    probe = Probe(DOMAIN)
    m = probe.monitor

    def check() -> None:
        for p in nodes.procs:
            if p.poll() is not None and not p.stopping:
                raise AssertionError(f"{p.name} died ({p.poll()}):\n{nodes.logs()}")

    try:
        nodes.start("sim_node", "sim_node", {"episodes": 2, "seed": 6, "min_usable_policies": 2,
                                             "wait_for_recorder": "recorder_node"})
        nodes.start("planner_node", "planner_node")
        nodes.start("policy_node", "policy_pi_star", {
            "policy_name": "pi_star", "role": "optimal", "checkpoint": str(models / "pi_star")})
        nodes.start("policy_node", "policy_pi1", {
            "policy_name": "pi1", "role": "contingency",
            "checkpoint": str(models / "pi1_rbinit")})
        assert probe.wait(lambda: m.usable_policies() == ["pi_star", "pi1"], 90.0, check), \
            nodes.logs()
        m.spin_for(HOLD_S)
        assert not m.episodes and m.decision_count == 0, nodes.logs()   # waits for the recorder
        nodes.start("recorder_node", "recorder_node", {"output_dir": str(bags)})

        def closed() -> list[Path]:
            return [p for p in bags.glob("*.mcap") if not p.name.endswith(".recording.mcap")]

        assert probe.wait(lambda: len(closed()) >= 2, 120.0, check), (closed(), nodes.logs())
    finally:
        probe.close()
        codes = nodes.stop()
        assert not [p.name for p in nodes.procs if p.running], codes

    files = {}
    for path in closed():
        parsed = naming.parse_name(path.name)
        assert parsed is not None and parsed.episode is not None, path.name
        files[parsed.episode] = path
    assert set(files) == {0, 1}, files
    first = files[0]
    labels: dict[str, set[int]] = defaultdict(set)
    stamps: dict[str, list[int]] = defaultdict(list)
    events = []
    for raw in iter_messages(first):
        if raw.topic not in (*LABELLED, *STAMPED, topics.EPISODE):
            continue
        msg = deserialize_message(raw.data, message_class(raw.channel.type))
        if raw.topic == topics.EPISODE:
            events.append(parse_episode_event(msg))
        elif raw.topic in STAMPED:
            stamps[raw.topic].append(_stamp_ns(raw.topic, msg))
        else:
            label = _label(raw.topic, msg)
            assert label is not None and label.episode == 0, (raw.topic, label)
            labels[raw.topic].add(label.decision)
    kinds = [(e["event"], e["episode"]) for e in events]
    assert kinds == [("start", 0), ("end", 0)], kinds
    steps = int(events[-1]["steps"])
    assert steps >= 1
    for topic in LABELLED:
        # Decision 0 and every later one: nothing of the episode was missed.
        assert labels[topic] == set(range(steps)), (topic, sorted(labels[topic])[:5], steps)
    for topic in STAMPED:
        assert stamps[topic] and min(stamps[topic]) == SIM_START_NS, (topic, stamps[topic][:3])
