"""recorder_node as a real process over DDS: a publisher process plays the stack's topics, the
recorder splits them into one file per episode (the latched, labelled ground truth of each
episode in its own file only); SIGKILL mid-episode, then ``recover`` gets back every message of
the complete chunks; a topic list and a single file.

Each test has its own ROS_DOMAIN_ID, localhost discovery and a temporary ROS_LOG_DIR; processes
start in their own session and are stopped with SIGINT, then SIGKILL after a deadline. Waits are
on counts (subscriptions, files, chunks) with deadlines, never fixed sleeps.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader

from contingency_ros.bag.episode import load_episodes
from contingency_ros.bag.errors import BagError
from contingency_ros.bag.reader import Scanner, inspect, iter_messages
from contingency_ros.bag.recover import recover
from contingency_ros.ros.processes import stop_popen

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow

PUBLISHER = textwrap.dedent(r"""
    import json, os, sys, time
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, DurabilityPolicy
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float32MultiArray, MultiArrayDimension, String
    from contingency_msgs.msg import (EpisodeEvent, GroundTruth, PerceivedScene, PerceivedTarget,
                                      PlannerDecision, PolicyEstimate, TargetBelief, TargetTruth)

    mode, log_path = sys.argv[1], sys.argv[2]
    rclpy.init()
    node = rclpy.create_node("bag_test_publisher")
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pubs = {
        "/sim/episode": node.create_publisher(EpisodeEvent, "/sim/episode", QoSProfile(
            depth=50, durability=DurabilityPolicy.TRANSIENT_LOCAL)),
        "/clock": node.create_publisher(Clock, "/clock", 10),
        "/sim/scene": node.create_publisher(PerceivedScene, "/sim/scene", 100),
        "/sim/ground_truth": node.create_publisher(GroundTruth, "/sim/ground_truth", QoSProfile(
            depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)),     # as the sim's
        "/sim/observation": node.create_publisher(Float32MultiArray, "/sim/observation", 100),
        "/planner/decision": node.create_publisher(PlannerDecision, "/planner/decision", 100),
        "/policy/pi_star/description": node.create_publisher(
            String, "/policy/pi_star/description", latched),
        "/unrecorded": node.create_publisher(String, "/unrecorded", 10),
    }
    log = open(log_path, "w")

    def publish(topic, msg):
        pubs[topic].publish(msg)
        log.write(json.dumps({"topic": topic, "data": serialize_message(msg).hex()}) + "\n")

    def scene(k, d):
        m = PerceivedScene(episode=k, decision=d, ego_progress_m=d * 1.0, ego_speed_mps=d * 0.5)
        m.header.frame_id = "map"
        m.header.stamp.sec, m.header.stamp.nanosec = 1 + d // 2, (d % 2) * 500_000_000
        m.targets = [PerceivedTarget(id=0, distance_m=40.0 - d, speed_mps=8.0),
                     PerceivedTarget(id=1, distance_m=60.0 - d, speed_mps=9.0)]
        return m

    def truth(k, d):
        m = GroundTruth(episode=k, decision=d, seed=11, ego_progress_m=d * 1.0)
        m.header.frame_id = "map"
        m.targets = [TargetTruth(id=i, behaviour=(k + i) % 2, desired_speed_mps=10.0 + k,
                                 distance_m=40.0 - d, speed_mps=8.0, perceived=True)
                     for i in range(2)]
        return m

    def observation(k, d):
        m = Float32MultiArray()
        m.layout.dim = [MultiArrayDimension(label=f"e{k}/d{d}", size=4, stride=4)]
        m.data = [float(k), float(d), 0.5, -1.0]
        return m

    def decision(k, d):
        m = PlannerDecision(episode=k, decision=d, chosen="pi_star",
                            targets=[TargetBelief(id=i, p_aggressive=0.5) for i in range(2)],
                            policies=[PolicyEstimate(name="pi_star", collision_rate=0.0)])
        m.header.frame_id = f"e{k}/d{d}"
        return m

    def event(kind, k, **kw):
        m = EpisodeEvent(event=kind, episode=k, seed=11, **kw)
        m.header.frame_id = "map"
        return m

    publish("/policy/pi_star/description", String(data='{"name": "pi_star", "role": "optimal"}'))
    if mode == "late":          # history in the latched queues before anyone listens
        for k in (0, 1):
            publish("/sim/episode", event("start", k))
            publish("/sim/ground_truth", truth(k, 0))
            publish("/sim/episode", event("end", k, outcome="success", steps=0, score=0.0))
        publish("/sim/episode", event("start", 2))
        publish("/sim/ground_truth", truth(2, 0))
    wanted = [t for t in pubs if t != "/unrecorded"] if mode != "list" else ["/sim/scene", "/clock"]
    deadline = time.monotonic() + 30.0
    while any(pubs[t].get_subscription_count() < 1 for t in wanted):
        if time.monotonic() > deadline:
            sys.exit("recorder never subscribed to " + str(
                [t for t in wanted if pubs[t].get_subscription_count() < 1]))
        rclpy.spin_once(node, timeout_sec=0.01)
    # A match seen by the publisher is not yet one seen by the recorder, and a volatile
    # reader misses what was sent before it matched: a warm-up message per topic, acknowledged,
    # proves the recorder's side matched. (Latched topics reach late joiners anyway.)
    # The warm-up scene and ground truth are of no episode that starts (episode 2**32 - 1):
    # they wait for its start, then go where pending messages go.
    warmup = {"/clock": Clock(), "/sim/scene": PerceivedScene(episode=2**32 - 1),
              "/sim/observation": Float32MultiArray(),
              "/planner/decision": PlannerDecision(episode=2**32 - 1, chosen="warmup")}
    if mode != "late":      # (in "late", the ground truth's history is what is tested)
        warmup["/sim/ground_truth"] = GroundTruth(episode=2**32 - 1)
        warmup["/sim/ground_truth"].header.frame_id = "warmup"
    warmup["/clock"].clock.sec = 999999
    warmup["/sim/scene"].header.frame_id = "warmup"
    warmup["/sim/observation"].layout.dim = [MultiArrayDimension(label="warmup", size=0, stride=0)]
    for t in wanted:
        if t in warmup:
            pubs[t].publish(warmup[t])
    # The latched description must have reached the recorder too before episode 0 starts,
    # or (under load) it may land in a later episode's file only.
    acked = set(warmup) | {"/policy/pi_star/description"}
    for t in wanted:          # each ack can take a heartbeat period (3 s): all in parallel
        if t in acked and not pubs[t].wait_for_all_acked(Duration(seconds=20)):
            sys.exit("warm-up never acknowledged on " + t)
    print("subscribed", flush=True)

    if mode == "episodes":
        outcomes = ["success", "collision", "timeout"]
        late = None
        for k in range(3):
            if k > 0:
                publish("/sim/scene", scene(k, 0))       # before its start event
                publish("/sim/ground_truth", truth(k, 0))
            publish("/sim/episode", event("start", k))
            if late is not None:
                publish("/planner/decision", late)      # the previous episode's last one
            for d in range(5):
                publish("/clock", Clock())
                if not (k > 0 and d == 0):
                    publish("/sim/scene", scene(k, d))
                    publish("/sim/ground_truth", truth(k, d))
                if not (k == 1 and d == 2):     # a decision missing: one label gap
                    publish("/sim/observation", observation(k, d))
                if d < 4:
                    publish("/planner/decision", decision(k, d))
            publish("/sim/episode", event("end", k, outcome=outcomes[k], steps=5, score=-0.5))
            late = decision(k, 4)                       # after its episode's end event
        publish("/planner/decision", late)
    elif mode == "stream":
        publish("/sim/episode", event("start", 0))
        for d in range(int(sys.argv[3])):
            if d % 50 == 0 and os.path.exists(log_path + ".stop"):
                break
            publish("/sim/scene", scene(0, d))
            publish("/sim/observation", observation(0, d))
            log.flush()
            time.sleep(0.004)
    elif mode == "late":
        for d in range(10):
            publish("/sim/scene", scene(2, d))
            if d:
                publish("/sim/ground_truth", truth(2, d))
        publish("/sim/episode", event("end", 2, outcome="success", steps=10, score=-1.0))
    elif mode == "list":
        for d in range(50):
            publish("/sim/scene", scene(0, d))
            publish("/clock", Clock())
            publish("/unrecorded", String(data="x"))
    log.close()
    print("done", flush=True)
    # Stay until told to go, so that reliable messages are all delivered.
    while not os.path.exists(log_path + ".stop"):
        rclpy.spin_once(node, timeout_sec=0.02)
    node.destroy_node()
    rclpy.shutdown()
""")


def ros_env(tmp: Path, domain: int) -> dict[str, str]:
    env = dict(os.environ)
    for k in ("RMW_IMPLEMENTATION", "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS"):
        env.pop(k, None)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(tmp / "ros_logs"), AMENT_PREFIX_PATH=sys.prefix,
               PYTHONUNBUFFERED="1")
    return env


class Procs:
    """Processes of one test, each in its own session; ``stop`` is SIGINT then SIGKILL."""

    def __init__(self, tmp: Path, env: dict[str, str]) -> None:
        self.tmp, self.env = tmp, env
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, name: str, argv: list[str]) -> subprocess.Popen[bytes]:
        with open(self.tmp / f"{name}.log", "wb") as log:
            p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                 cwd=REPO, start_new_session=True)
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def stop(self, name: str, deadline_s: float = 15.0) -> int:
        return stop_popen(self.procs[name], deadline_s)

    def finish(self, name: str, deadline_s: float = 15.0) -> int:
        """Wait for a process that was told to go; stop it if it does not."""
        try:
            return self.procs[name].wait(timeout=deadline_s)
        except subprocess.TimeoutExpired:
            return self.stop(name)

    def stop_all(self) -> None:
        for name in self.procs:
            self.stop(name, 5.0)


@pytest.fixture
def make_procs(tmp_path: Path) -> Iterator[Callable[[int], Procs]]:
    made: list[Procs] = []

    def make(domain: int) -> Procs:
        made.append(Procs(tmp_path, ros_env(tmp_path, domain)))
        return made[-1]

    yield make
    for ps in made:
        ps.stop_all()


def wait_for(what: str, cond: Callable[[], bool], deadline_s: float, procs: Procs) -> None:
    end = time.monotonic() + deadline_s
    while not cond():
        for name, p in procs.procs.items():
            if p.poll() is not None and name == "recorder":
                raise AssertionError(f"recorder exited ({p.returncode}) while waiting for "
                                     f"{what}:\n{procs.log('recorder')[-3000:]}")
        if time.monotonic() > end:
            logs = "\n".join(f"--- {n}:\n{procs.log(n)[-2000:]}" for n in procs.procs)
            raise AssertionError(f"timed out after {deadline_s} s waiting for {what}\n{logs}")
        time.sleep(0.05)


def recorder_argv(out: Path, *params: str) -> list[str]:
    argv = [sys.executable, "-m", "recorder_node.main", "--ros-args",
            "-p", f"output_dir:={out}"]
    for p in params:
        argv += ["-p", p]
    return argv


def published(log: Path) -> list[tuple[str, str, str]]:
    """(topic, label, decoded message) of everything the publisher sent, in order."""
    out = []
    for r in map(json.loads, log.read_text().splitlines()):
        if r["topic"] in TYPES:
            data = bytes.fromhex(r["data"])
            out.append((r["topic"], label_of(r["topic"], data), canon(r["topic"], data)))
    return out


TYPES = {"/sim/episode": "contingency_msgs/msg/EpisodeEvent", "/clock": "rosgraph_msgs/msg/Clock",
         "/sim/scene": "contingency_msgs/msg/PerceivedScene",
         "/sim/ground_truth": "contingency_msgs/msg/GroundTruth",
         "/sim/observation": "std_msgs/msg/Float32MultiArray",
         "/planner/decision": "contingency_msgs/msg/PlannerDecision",
         "/policy/pi_star/description": "std_msgs/msg/String"}


def canon(topic: str, data: bytes) -> str:
    """A message as rclpy decodes it (its repr names every field and value). Recorded bytes
    are DDS's payload: padded to a multiple of 4 and with alignment padding bytes that need not
    be the ones ``serialize_message`` left, so messages are compared decoded, not as bytes."""
    from rclpy.serialization import deserialize_message

    from contingency_ros.bag.replay import message_class

    return repr(deserialize_message(data, message_class(TYPES[topic])))


def is_warmup(decoded: str) -> bool:
    """The publisher's warm-up messages (sent before anything it logs)."""
    return "warmup" in decoded or "sec=999999" in decoded


def recorded(path: Path) -> list[Any]:
    """The file's messages without the warm-ups."""
    return [m for m in iter_messages(path)
            if m.topic not in TYPES or not is_warmup(canon(m.topic, m.data))]


def label_of(topic: str, data: bytes) -> str:
    from contingency_ros.bag import labels

    reader = {"/sim/scene": labels.header_episode_label,
              "/sim/ground_truth": labels.header_episode_label,
              "/sim/observation": labels.multiarray_label,
              "/planner/decision": labels.header_episode_label,
              "/sim/episode": labels.header_episode_only_label}
    lab = reader[topic](data) if topic in reader else None
    if lab is None:
        return ""
    return f"e{lab[0]}" + ("" if lab[1] is None else f"/d{lab[1]}")


def test_one_file_per_episode(make_procs: Callable[[int], Procs], tmp_path: Path) -> None:
    procs = make_procs(171)
    out = tmp_path / "bags"
    procs.start("recorder", recorder_argv(out, "close_grace_s:=0.5", "exclude_regex:=^/(rosout|"
                                          "parameter_events|unrecorded|diagnostics)$"))
    log = tmp_path / "published.jsonl"
    procs.start("publisher", [sys.executable, "-c", PUBLISHER, "episodes", str(log)])
    wait_for("three finished episode files",
             lambda: len([p for p in out.glob("*.mcap") if "recording" not in p.name]) >= 3,
             60.0, procs)
    wait_for("the publisher to finish", lambda: "done" in procs.log("publisher"), 30, procs)
    assert procs.stop("recorder") == 0, procs.log("recorder")
    (tmp_path / "published.jsonl.stop").touch()
    assert procs.finish("publisher") == 0, procs.log("publisher")

    files = sorted(out.glob("*.mcap"))
    names = [f.name for f in files]
    assert len(files) == 3, names
    for k, outcome in enumerate(["success", "collision", "timeout"]):
        assert names[k].endswith(f"_e{k:04d}_s11_{outcome}.mcap"), names
        assert names[k][:15].replace("-", "").isdigit()

    pub = published(log)
    latched = [m for t, _, m in pub if t == "/policy/pi_star/description"]
    seen: dict[str, list[str]] = {}
    described: set[int] = set()      # publish times of the latched description, in every file
    for k, f in enumerate(files):
        info = inspect(f)
        assert info.complete, info.problem
        assert info.metadata is not None
        assert info.metadata.custom_data["episode"] == str(k)
        assert info.metadata.custom_data["dropped"] == "0"
        msgs = recorded(f)
        # publish_time is the publisher's source timestamp, as rosbag2 writes it: before the
        # receive time in log_time (same clock here), never equal to it; a latched message
        # repeated at a file's start keeps its own.
        assert msgs and all(0 < m.publish_time_ns < m.log_time_ns for m in msgs)
        described.update(m.publish_time_ns for m in msgs
                         if m.topic == "/policy/pi_star/description")
        by_topic: dict[str, list[tuple[str, str]]] = {}
        for m in msgs:
            entry = (label_of(m.topic, m.data), canon(m.topic, m.data))
            by_topic.setdefault(m.topic, []).append(entry)
            seen.setdefault(m.topic, []).append(entry[1])
        # The episode's own events, and nothing of another episode on a labelled topic.
        assert by_topic["/sim/episode"] == [(lab, m) for t, lab, m in pub
                                            if t == "/sim/episode" and lab == f"e{k}"]
        assert len(by_topic["/sim/episode"]) == 2
        # The latched ground truth too: episode k's, each once, none of the episode before
        # (the recorder does not repeat a labelled latched message at a file's start).
        for topic in ("/sim/scene", "/sim/ground_truth", "/sim/observation",
                      "/planner/decision"):
            want = sorted((lab, m) for t, lab, m in pub
                          if t == topic and lab.startswith(f"e{k}/"))
            assert sorted(by_topic[topic]) == want, (k, topic)
            assert len(want) == (4 if (k, topic) == (1, "/sim/observation") else 5)
        assert info.metadata.custom_data["label_gaps"] == ("1" if k == 1 else "0")
        assert [m for _, m in by_topic["/policy/pi_star/description"]] == latched
        assert "/unrecorded" not in by_topic
        # Two independent readers give the same messages, and decode them as rclpy does.
        with AnyReader([f]) as r:
            raw = [(c.topic, data) for c, _, data in r.messages()]
            assert raw == [(m.topic, m.data) for m in iter_messages(f)]
            theirs: list[Any] = [r.deserialize(data, c.msgtype) for c, _, data in r.messages()
                                 if c.topic == "/sim/scene"]
        decoded = [m.ros_msg for m in read_ros2_messages(str(f))
                   if m.channel.topic == "/sim/scene"]
        theirs = [x for x in theirs if x.header.frame_id != "warmup"]      # (in some file)
        decoded = [x for x in decoded if x.header.frame_id != "warmup"]
        ours = [deserialize(m.data, "/sim/scene") for m in msgs if m.topic == "/sim/scene"]
        for a, b, c in zip(theirs, decoded, ours, strict=True):
            for x in (a, b):
                assert (x.episode, x.decision) == (c.episode, c.decision)
                assert x.ego_progress_m == c.ego_progress_m
                assert [(t.id, t.distance_m) for t in x.targets] == [
                    (t.id, t.distance_m) for t in c.targets]
        assert {(m.episode, m.decision) for m in ours} == {(k, d) for d in range(5)}
        # The summary's true mu is this episode's.
        [tr] = load_episodes([f])
        assert tr.episode == k and tr.mu == [k % 2, (k + 1) % 2]
    # Every published message recorded exactly once (the latched one once per file).
    for topic in ("/sim/scene", "/sim/ground_truth", "/sim/observation", "/planner/decision",
                  "/sim/episode", "/clock"):
        assert sorted(seen[topic]) == sorted(m for t, _, m in pub if t == topic), topic
    assert "0 dropped, 1 label gaps" in procs.log("recorder")
    assert len(described) == 1           # published once, repeated with its own publish time


def deserialize(data: bytes, topic: str) -> Any:
    from rclpy.serialization import deserialize_message

    from contingency_ros.bag.replay import message_class

    return deserialize_message(data, message_class(TYPES[topic]))


def test_sigkill_then_recover(make_procs: Callable[[int], Procs], tmp_path: Path) -> None:
    procs = make_procs(172)
    out = tmp_path / "bags"
    procs.start("recorder", recorder_argv(out, "flush_period_s:=0.2"))
    log = tmp_path / "published.jsonl"
    procs.start("publisher", [sys.executable, "-c", PUBLISHER, "stream", str(log), "100000"])
    recording: list[Path] = []

    def chunks_written() -> int:
        recording[:] = list(out.glob("*.recording.mcap"))
        if not recording:
            return 0
        try:
            sc = Scanner(recording[0])
        except BagError:        # created, the magic not yet written
            return 0
        for _ in sc.records():
            pass
        return sc.chunks

    wait_for("three complete chunks in the episode's file", lambda: chunks_written() >= 3,
             60.0, procs)
    before = inspect(recording[0]).message_count
    procs.procs["recorder"].send_signal(signal.SIGKILL)
    procs.procs["recorder"].wait(timeout=10)
    (tmp_path / "published.jsonl.stop").touch()
    procs.finish("publisher")

    [broken] = list(out.glob("*.mcap"))
    assert broken.name.endswith("_e0000_s11.recording.mcap")
    info = inspect(broken)
    assert not info.complete and "did not finish" in str(info.problem)
    assert info.message_count >= before > 0
    proc = subprocess.run([sys.executable, "-m", "contingency_ros.cli.bag", "info", str(broken)],
                          capture_output=True, text=True, cwd=REPO, timeout=60)
    assert proc.returncode == 1 and "did not finish" in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1

    report = recover(broken, tmp_path / "recovered.mcap")
    assert report.messages == info.message_count
    assert report.chunks == info.chunk_count >= 3
    pub = published(log)
    got = recorded(tmp_path / "recovered.mcap")
    assert len(list(iter_messages(tmp_path / "recovered.mcap"))) == report.messages
    for topic in ("/sim/scene", "/sim/observation"):
        sent = [m for t, _, m in pub if t == topic]
        kept = [canon(topic, m.data) for m in got if m.topic == topic]
        assert kept and kept == sent[:len(kept)], topic     # a prefix: nothing skipped
    assert [canon(m.topic, m.data) for m in got if m.topic == "/sim/episode"] == [
        m for t, _, m in pub if t == "/sim/episode"]
    with AnyReader([tmp_path / "recovered.mcap"]) as r:
        assert sum(1 for _ in r.messages()) == report.messages
    assert sum(1 for _ in read_ros2_messages(str(tmp_path / "recovered.mcap"))) == report.messages


def test_topic_list_into_one_file(make_procs: Callable[[int], Procs], tmp_path: Path) -> None:
    procs = make_procs(173)
    out = tmp_path / "bags"
    procs.start("recorder", recorder_argv(out, "topics:=[/sim/scene, /clock]",
                                          "split_episodes:=false"))
    log = tmp_path / "published.jsonl"
    procs.start("publisher", [sys.executable, "-c", PUBLISHER, "list", str(log)])
    wait_for("the publisher to finish", lambda: "done" in procs.log("publisher"), 60, procs)
    pub = published(log)
    files: list[Path] = []

    def all_received() -> bool:
        files[:] = list(out.glob("*.mcap"))
        if len(files) != 1:
            return False
        try:
            sc = Scanner(files[0])
        except BagError:        # created, the magic not yet written
            return False
        return sum(type(rec).__name__ == "Message" for rec in sc.records()) >= 100

    # Only the stop closes the file: flush_period_s (1 s) makes the messages readable first.
    wait_for("100 messages in the file", all_received, 60, procs)
    assert procs.stop("recorder") == 0, procs.log("recorder")
    (tmp_path / "published.jsonl.stop").touch()
    assert procs.finish("publisher") == 0, procs.log("publisher")
    [f] = list(out.glob("*.mcap"))
    assert f.name.endswith("_all.mcap")
    got = [(m.topic, canon(m.topic, m.data)) for m in recorded(f)]
    assert {t for t, _ in got} == {"/sim/scene", "/clock"}
    for topic in ("/sim/scene", "/clock"):
        assert [d for t, d in got if t == topic] == [m for t, _, m in pub if t == topic]


def test_replay_into_the_recorder(make_procs: Callable[[int], Procs], tmp_path: Path) -> None:
    """``contingency-bag replay`` republishes a bag; a recorder records it again, split by
    episode: a finished episode and one the SIGINT cuts short (``_incomplete``, still valid)."""
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from contingency_msgs.msg import EpisodeEvent, PerceivedScene
    from contingency_ros.bag.writer import BagWriter

    procs = make_procs(174)
    source = tmp_path / "source.mcap"
    sent: list[tuple[str, str, bytes]] = []          # (topic, label, bytes)
    with BagWriter(source) as w:
        for topic, type_name in (("/sim/episode", TYPES["/sim/episode"]),
                                 ("/clock", TYPES["/clock"]),
                                 ("/sim/scene", TYPES["/sim/scene"])):
            w.add_topic(topic, type_name)
        t = 10**18

        def put(topic: str, msg: Any) -> None:
            nonlocal t
            data = serialize_message(msg)
            w.write(topic, data, t)
            sent.append((topic, label_of(topic, data), data))
            t += 20_000_000          # 20 ms of bag time apart

        for k in (0, 1):
            put("/sim/episode", EpisodeEvent(event="start", episode=k, seed=5))
            for d in range(8):
                put("/clock", Clock())
                sc = PerceivedScene(episode=k, decision=d, ego_progress_m=float(d))
                sc.header.frame_id = "map"
                put("/sim/scene", sc)
            if k == 0:
                put("/sim/episode", EpisodeEvent(event="end", episode=0, seed=5,
                                                 outcome="success"))
    out = tmp_path / "bags"
    procs.start("recorder", recorder_argv(out, "close_grace_s:=0.3", "flush_period_s:=0.1",
                                          "exclude_regex:=^/(rosout|parameter_events|"
                                          "diagnostics)$"))
    proc = subprocess.run([sys.executable, "-m", "contingency_ros.cli.bag", "replay",
                           str(source), "--rate", "4", "--wait-subscribers", "30", "--quiet"],
                          env=procs.env, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"replayed {len(sent)} messages on 3 topics" in proc.stdout

    def recorded_so_far() -> int:
        n = 0
        for f in out.glob("*.mcap"):
            try:
                n += inspect(f).message_count
            except BagError:
                pass
        return n

    wait_for("every replayed message in complete chunks", lambda: recorded_so_far() >= len(sent),
             60, procs)
    assert procs.stop("recorder") == 0, procs.log("recorder")
    files = sorted(out.glob("*.mcap"))
    assert [f.name[16:] for f in files] == ["e0000_s5_success.mcap", "e0001_s5_incomplete.mcap"]
    clocks = []
    for k, f in enumerate(files):
        assert inspect(f).complete
        got = list(iter_messages(f))
        for topic in ("/sim/episode", "/sim/scene"):
            want = [canon(t, d) for t, lab, d in sent if t == topic and lab.startswith(f"e{k}")]
            assert [canon(m.topic, m.data) for m in got if m.topic == topic] == want, (k, topic)
        clocks += [canon(m.topic, m.data) for m in got if m.topic == "/clock"]
    assert sorted(clocks) == sorted(canon(t, d) for t, _, d in sent if t == "/clock")


def test_late_recorder_skips_the_latched_history(make_procs: Callable[[int], Procs],
                                                 tmp_path: Path) -> None:
    """A recorder that joins after episodes 0 and 1 ended gets their events and ground truths
    from the latched history: they leave no file; the episode that is live when it joins gets
    one, with all of its ground truths, and its summary takes its own truth, not a stray one
    of episode 0 or 1 that the history can put into its file."""
    procs = make_procs(175)
    log = tmp_path / "published.jsonl"
    procs.start("publisher", [sys.executable, "-c", PUBLISHER, "late", str(log)])
    out = tmp_path / "bags"
    procs.start("recorder", recorder_argv(out, "close_grace_s:=0.3"))
    wait_for("the publisher to finish", lambda: "done" in procs.log("publisher"), 60, procs)
    wait_for("episode 2's file", lambda: any(out.glob("*_e0002_s11_success.mcap")), 30, procs)
    assert procs.stop("recorder") == 0, procs.log("recorder")
    (tmp_path / "published.jsonl.stop").touch()
    assert procs.finish("publisher") == 0, procs.log("publisher")
    files = sorted(out.glob("*.mcap"))
    assert len(files) == 1, [p.name for p in files]
    [f] = files
    assert f.name.endswith("_e0002_s11_success.mcap")
    pub = published(log)
    got = [(m.topic, canon(m.topic, m.data)) for m in recorded(f) if m.topic in TYPES]
    assert [m for t, m in got if t == "/sim/scene"] == [m for t, _, m in pub if t == "/sim/scene"]
    assert [m for t, m in got if t == "/sim/episode"] == [
        m for t, lab, m in pub if t == "/sim/episode" and lab == "e2"]
    truths = [(label_of("/sim/ground_truth", m.data), canon(m.topic, m.data))
              for m in recorded(f) if m.topic == "/sim/ground_truth"]
    assert sorted(x for x in truths if x[0].startswith("e2/")) == sorted(
        (lab, m) for t, lab, m in pub if t == "/sim/ground_truth" and lab.startswith("e2/"))
    assert len(truths) <= 12            # at most the two of episodes 0 and 1 besides
    [tr] = load_episodes([f])
    assert tr.episode == 2 and tr.truth is not None and tr.truth.decision == 0
    assert tr.mu == [0, 1] and tr.desired_speed_mps == (12.0, 12.0)


def test_latched_ground_truth_in_process(tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """The recorder's filing, driven in-process (no DDS timing): the latched ground truth's
    history arriving before /sim/episode's history (episodes 0 and 1 ended, 2 live) waits for
    each start, but a latched message is no sign of a live episode, so 0 and 1 leave no file;
    at episode 2's start its pending d0 truth is written once (a labelled latched message is
    not repeated at a file's start), and the file's summary has episode 2's truth."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from contingency_msgs.msg import GroundTruth, PerceivedScene, TargetTruth
    from contingency_ros.bag.labels import label_reader
    from contingency_ros.bag.msgdefs import MessageDefinitions
    from contingency_ros.bag.qos import QosProfile
    from recorder_node.node import RecorderNode, TopicState

    defs = MessageDefinitions()

    def topic(name: str, type_name: str, latched: bool) -> TopicState:
        return TopicState(name, type_name, [QosProfile(
            durability="transient_local" if latched else "volatile")],
            defs.type_hash(type_name), label_reader(type_name, defs.schema_text(type_name)),
            latched)

    def truth(k: int, d: int) -> bytes:
        m = GroundTruth(episode=k, decision=d, seed=11)
        m.header.frame_id = "map"
        m.targets = [TargetTruth(id=i, behaviour=(k + i) % 2, desired_speed_mps=10.0 + k)
                     for i in range(3)]
        return bytes(serialize_message(m))

    def scene(k: int, d: int) -> bytes:
        m = PerceivedScene(episode=k, decision=d, ego_progress_m=float(d))
        m.header.frame_id = "map"
        return bytes(serialize_message(m))

    def event(kind: str, k: int) -> bytes:
        return bytes(serialize_message(String(data=json.dumps(
            {"event": kind, "episode": k, "seed": 11, "outcome": "success"}))))

    out = tmp_path / "bags"
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "ros_logs"))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=176)
    try:
        node = RecorderNode(context=ctx, parameter_overrides=[
            Parameter("output_dir", value=str(out)),
            Parameter("topics", value=["/not/published"])])
        try:
            ev = topic("/sim/episode", "std_msgs/msg/String", True)
            gt = topic("/sim/ground_truth", "contingency_msgs/msg/GroundTruth", True)
            sc = topic("/sim/scene", "contingency_msgs/msg/PerceivedScene", False)
            node.topics.update({t.name: t for t in (ev, gt, sc)})
            on_event, on_truth = node._episode_callback(ev), node._message_callback(gt)
            on_scene = node._message_callback(sc)
            node.episode_subscribed_at = time.monotonic()
            for k in (0, 1, 2):
                on_truth(truth(k, 0))                 # the ground truth's latched history
            for k in (0, 1):
                on_event(event("start", k))
                on_event(event("end", k))
            on_event(event("start", 2))
            on_scene(scene(2, 0))
            on_truth(truth(2, 1))
            on_scene(scene(2, 1))
            on_event(event("end", 2))
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    [f] = list(out.glob("*.mcap"))
    assert f.name.endswith("_e0002_s11_success.mcap"), f.name
    from contingency_ros.bag.labels import header_episode_label

    assert [header_episode_label(m.data) for m in iter_messages(f, ["/sim/ground_truth"])] == [
        (2, 0), (2, 1)]          # (bytes differ: serialize_message leaves padding unset)
    [tr] = load_episodes([f])
    assert tr.episode == 2 and tr.mu == [0, 1, 0] and tr.desired_speed_mps == (12.0,) * 3
