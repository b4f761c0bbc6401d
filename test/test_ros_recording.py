"""Bags complete from decision 0: with ``wait_for_recorder`` the sim starts no episode before the
recorder subscribes to every per-decision topic, so the first bag holds the scene, the
observation, /clock, the odometry, /tf, the decisions and the policies' actions of every
decision, even when the recorder comes up seconds after the other nodes. Its /tf and /tf_static
decode with the independent readers (``mcap_ros2``, ``rosbags``) in a process where no ROS
message package imports (the schema texts in the bag are all they have), and /tf places the ego
where the odometry does and each target where the ground truth's distance does.

A ``ros2 run``-like set of processes (sim with autostart, planner, two policies) comes up; the
recorder is started last, well after the policies are usable: the sim must still be waiting
then, and the first episode's bag must hold every topic from its decision 0, every decision of
it on every labelled topic. Own ROS_DOMAIN_ID, localhost discovery, temporary ROS_LOG_DIR;
SIGINT, then SIGKILL.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest
from builders import PI1_LISTED
from rclpy.serialization import deserialize_message

from contingency_ros.bag import naming
from contingency_ros.bag.reader import iter_messages
from contingency_ros.bag.replay import message_class
from contingency_ros.ros import topics
from contingency_ros.ros.convert import parse_episode_event, time_ns
from contingency_ros.ros.topics import Label
from contingency_testing.stack import NodeSet, Probe, write_checkpoints

DOMAIN = 193
HOLD_S = 2.0                 # the recorder starts this long after the policies are usable
SIM_START_NS = 1_000_000_000     # sim time of decision 0 of the first episode
ACTIONS = [topics.policy_topic(n, "action") for n in ("pi_star", "pi1")]
LABELLED = [topics.SCENE, topics.OBSERVATION, topics.GROUND_TRUTH, topics.COMMAND,
            topics.DECISION, *ACTIONS]
STAMPED = [topics.CLOCK, topics.EGO_ODOM, topics.MARKERS, topics.TF]   # no label: d0's stamp

# Reads the /tf and /tf_static of a bag with mcap_ros2 and with rosbags (types from the bag's
# schemas only), in a process where rclpy and every ROS message package are unimportable.
DECODE_TF = textwrap.dedent(r'''
    import importlib.abc, json, sys

    class BlockRos(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            root = name.split(".")[0]
            if root.startswith(("rclpy", "rosidl", "rmw")) or root.endswith(("_msgs", "_srvs")):
                raise ImportError(f"ROS is blocked here: {name}")
            return None

    sys.meta_path.insert(0, BlockRos())
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader
    from pathlib import Path

    def plain(topic, msg):
        return [topic, [[t.header.frame_id, t.child_frame_id,
                         t.header.stamp.sec * 10**9 + t.header.stamp.nanosec,
                         t.transform.translation.x, t.transform.translation.y,
                         t.transform.translation.z, t.transform.rotation.z,
                         t.transform.rotation.w] for t in msg.transforms]]

    path = sys.argv[1]
    wanted = ("/tf", "/tf_static")
    ours = [plain(m.channel.topic, m.ros_msg)
            for m in read_ros2_messages(path, topics=list(wanted))]
    with AnyReader([Path(path)]) as reader:
        conns = [c for c in reader.connections if c.topic in wanted]
        theirs = [plain(c.topic, reader.deserialize(raw, c.msgtype))
                  for c, _, raw in reader.messages(connections=conns)]
    blocked = sorted(m for m in sys.modules if m.endswith("_msgs") or m.startswith("rclpy"))
    print(json.dumps({"mcap_ros2": ours, "rosbags": theirs, "loaded": blocked}))
''')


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
    if topic == topics.TF:
        return time_ns(msg.transforms[0].header.stamp)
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
        nodes.start("planner_node", "planner_node", {"policies": PI1_LISTED})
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

    check_tf(first)


def check_tf(bag: Path) -> None:
    """/tf and /tf_static of ``bag`` as two independent readers decode them without ROS."""
    from contingency_ros.scenario import load_scenario
    from contingency_ros.simulator import Simulator

    proc = subprocess.run([sys.executable, "-c", DECODE_TF, str(bag)], capture_output=True,
                          text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["loaded"] == [], out["loaded"]
    assert out["mcap_ros2"] == out["rosbags"]
    tf = [frames for topic, frames in out["mcap_ros2"] if topic == topics.TF]
    static = [frames for topic, frames in out["mcap_ros2"] if topic == topics.TF_STATIC]
    assert tf and static
    path = Simulator(load_scenario(None)).path
    cx, cy = path.conflict_point
    for frames in static:
        assert [f[:2] for f in frames] == [["map", "conflict_point"]]
        assert frames[0][3:5] == pytest.approx([cx, cy])

    # The same decisions as the bag's odometry and ground truth say, by stamp.
    odom: dict[int, tuple[float, float]] = {}
    truth: dict[int, dict[int, float]] = {}
    for raw in iter_messages(bag):
        if raw.topic in (topics.EGO_ODOM, topics.GROUND_TRUTH):
            msg = deserialize_message(raw.data, message_class(raw.channel.type))
            stamp = time_ns(msg.header.stamp)
            if raw.topic == topics.EGO_ODOM:
                odom[stamp] = (msg.pose.pose.position.x, msg.pose.pose.position.y)
            else:
                truth[stamp] = {t.id: t.distance_m for t in msg.targets}
    matched = 0
    for frames in tf:
        stamps = {f[2] for f in frames}
        assert len(stamps) == 1 and {f[0] for f in frames} == {"map"}
        stamp = stamps.pop()
        poses = {f[1]: f[3:] for f in frames}
        assert next(iter(poses)) == "ego"
        if stamp in odom and stamp in truth:
            matched += 1
            assert poses["ego"][:3] == pytest.approx([*odom[stamp], 0.0])
            assert set(poses) == {"ego", *(f"target_{i}" for i in truth[stamp])}
            for i, d in truth[stamp].items():
                x, y, z, qz, qw = poses[f"target_{i}"]
                assert [x, y, z] == pytest.approx([-path.lane_width_m / 2, cy + d, 0.0])
                assert [qz, qw] == pytest.approx([-(0.5 ** 0.5), 0.5 ** 0.5])
    assert matched >= len(tf) - 2 and matched >= 1, (matched, len(tf))
