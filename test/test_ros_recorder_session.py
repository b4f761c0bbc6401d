"""RecorderSession driven in-process with a given clock: real serialized messages written by real
BagWriters into a temporary folder, read back. Which file each message goes to, the events'
start/end/repeat handling, latched repeats, label gaps, drops, flush and close times, the log
lines and the diagnostics counters."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import Float32, String

from contingency_msgs.msg import EpisodeEvent, PerceivedScene
from contingency_ros.bag.labels import header_episode_label, label_reader
from contingency_ros.bag.msgdefs import MessageDefinitions
from contingency_ros.bag.qos import QosProfile
from contingency_ros.bag.reader import inspect, iter_messages
from contingency_ros.ros.recorder_files import RecordingFolder
from contingency_ros.ros.recorder_session import RecorderSession
from contingency_ros.ros.recorder_topics import TopicState

DEFS = MessageDefinitions()
T0 = 1_700_000_000_000_000_000          # wall clock of the first message, ns


def topic(name: str, type_name: str, latched: bool) -> TopicState:
    return TopicState(name, type_name, [QosProfile(
        durability="transient_local" if latched else "volatile")], DEFS.type_hash(type_name),
        label_reader(type_name, DEFS.schema_text(type_name)), latched)


def scene(k: int, d: int) -> bytes:
    m = PerceivedScene(episode=k, decision=d, ego_progress_m=float(d))
    m.header.frame_id = "map"
    return bytes(serialize_message(m))


def event(kind: str, k: int, outcome: str = "") -> bytes:
    return bytes(serialize_message(EpisodeEvent(event=kind, episode=k, seed=11,
                                                outcome=outcome)))


class Recorder:
    """A session over a temporary folder, with its problems and log lines kept."""

    def __init__(self, folder: Path, split: bool = True) -> None:
        self.problems: list[tuple[str, str, Any]] = []
        self.lines: list[str] = []
        self.session = RecorderSession(
            RecordingFolder(folder, "t_", DEFS, 1024, "zstd", "/recorder_node"),
            split_episodes=split, close_grace_s=1.0, flush_period_s=0.5, repeat_latched=True,
            problem=self.problem, log=self.lines.append)
        self.events = topic("/sim/episode", "contingency_msgs/msg/EpisodeEvent", True)
        self.desc = topic("/policy/description", "std_msgs/msg/Float32", True)
        self.scene = topic("/sim/scene", "contingency_msgs/msg/PerceivedScene", False)
        self.session.topics.update({t.name: t for t in (self.events, self.desc, self.scene)})

    def problem(self, kind: str, text: str, values: Any = None) -> None:
        self.problems.append((kind, text, values))

    def send(self, st: TopicState, data: bytes, now: float) -> None:
        ns = T0 + int(now * 1e9)
        if st is self.events:
            self.session.event(st, data, ns, ns - 1000, now)
        else:
            self.session.message(st, data, ns, ns - 1000, now)


def files(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.mcap"))


def test_an_episode_file_its_messages_and_log_line(tmp_path: Path) -> None:
    r = Recorder(tmp_path)
    s = r.session
    desc = bytes(serialize_message(Float32(data=2.5)))
    r.send(r.desc, desc, 0.0)             # latched, before any episode: kept, not counted
    r.send(r.scene, scene(0, 0), 0.1)     # episode 0 not started: waits for its start
    assert s.router.pending and s.counters()["outside_episode"] == 0
    r.send(r.events, event("start", 0), 0.2)
    assert not s.router.pending
    f = s.current
    assert f is not None and f.episode == 0 and f.seed == 11
    assert f.writer.path.name.startswith("t_") and f.writer.path.name.endswith(
        "_e0000_s11.recording.mcap")
    assert f.chunk_open_since == 0.2 and s.wake_at() == pytest.approx(0.7)
    r.send(r.scene, scene(0, 1), 0.3)
    r.send(r.scene, scene(0, 4), 0.4)     # decisions 2 and 3 missing
    assert r.scene.label_gaps == 2 and f.label_gaps == 2
    assert r.problems == [("label_gap", "/sim/scene: 2 decision(s) missing between e0/d1 and "
                           "e0/d4", {"topic": "/sim/scene"})]
    s.on_wake(0.7)                        # the chunk open since 0.2: flushed
    assert f.chunk_open_since is None and s.wake_at() == float("inf")
    r.send(r.events, event("end", 0, "success"), 2.0)
    assert f.ended_at == 2.0 and f.outcome == "success"
    assert s.wake_at() == pytest.approx(2.5)      # its chunk, then its close at 3.0
    s.on_wake(2.9)
    assert s.files and not r.lines
    s.on_wake(3.0)
    assert not s.files and s.current is None
    [path] = files(tmp_path)
    assert path.name.endswith("_e0000_s11_success.mcap")
    assert r.lines == [f"episode 0 (seed 11, success): 6 messages on 3 topics -> {path} "
                       "(0 dropped, 2 label gaps)"]
    got = list(iter_messages(path, log_time_order=False))
    # In file order: the latched description (stamped with the start), the start, the scene
    # that waited for it (its own receive time), the later scenes, the end.
    assert [m.topic for m in got] == ["/policy/description", "/sim/episode", "/sim/scene",
                                      "/sim/scene", "/sim/scene", "/sim/episode"]
    assert got[0].data == desc and got[0].log_time_ns == T0 + 200_000_000
    assert got[0].publish_time_ns == T0 - 1000                  # its own publisher's stamp
    assert got[2].log_time_ns == T0 + 100_000_000               # its receive time
    assert [header_episode_label(m.data) for m in got if m.topic == "/sim/scene"] == [
        (0, 0), (0, 1), (0, 4)]
    meta = inspect(path).metadata
    assert meta is not None and meta.custom_data == {
        "recorder": "/recorder_node", "dropped": "0", "label_gaps": "2", "episode": "0",
        "seed": "11", "outcome": "success"}
    assert s.counters() == {
        "file": "", "episode": "", "topics": 3, "messages_received": 6,
        "messages_written": 6, "dropped": 0, "label_gaps": 2, "outside_episode": 0,
        "files_closed": 1, "history_episodes_skipped": 0}
    assert s.status_text() == "waiting for an episode"


def test_restart_repeat_and_stop(tmp_path: Path) -> None:
    """A second start of the running episode goes into its file; the start of the next one
    closes it ``incomplete``; ``close_all`` closes the last ``incomplete`` and logs the totals."""
    r = Recorder(tmp_path)
    s = r.session
    r.send(r.events, event("start", 3), 0.0)
    r.send(r.events, event("start", 3), 0.1)      # repeated: same file
    assert len(s.files) == 1
    r.send(r.scene, scene(3, 0), 0.2)
    assert s.status_text().startswith("recording t_") and s.counters()["episode"] == 3
    r.send(r.events, event("start", 4), 0.3)
    assert list(s.files) == [4]
    r.send(r.scene, scene(3, 1), 0.4)     # its episode's file is closed: to the current one
    s.close_all(0.5)
    e3, e4 = files(tmp_path)
    assert e3.name.endswith("_e0003_s11_incomplete.mcap")
    assert e4.name.endswith("_e0004_s11_incomplete.mcap")
    assert [m.topic for m in iter_messages(e3)] == ["/sim/episode"] * 2 + ["/sim/scene"]
    assert [header_episode_label(m.data) for m in iter_messages(e4, ["/sim/scene"])] == [(3, 1)]
    assert r.lines == [
        f"episode 3 (seed 11, incomplete): 3 messages on 2 topics -> {e3} (0 dropped, "
        "0 label gaps)",
        f"episode 4 (seed 11, incomplete): 2 messages on 2 topics -> {e4} (0 dropped, "
        "0 label gaps)",
        "stopped: 5 messages written to 2 files, 0 dropped, 0 label gaps, 0 outside any "
        "episode"]


def test_history_episode_leaves_no_file(tmp_path: Path) -> None:
    """Start and end just after subscribing to the events, with no volatile message between:
    /sim/episode's latched history, discarded; a later live episode is kept."""
    r = Recorder(tmp_path)
    s = r.session
    s.router.subscribed_to_events(0.0)
    r.send(r.events, event("start", 0), 0.1)
    r.send(r.events, event("end", 0, "collision"), 0.2)
    assert not s.files and files(tmp_path) == []
    assert s.counters()["history_episodes_skipped"] == 1
    r.send(r.events, event("start", 1), 0.3)      # within the window, but a live scene follows
    r.send(r.scene, scene(1, 0), 0.4)
    r.send(r.events, event("end", 1, "Crash!"), 0.5)   # not a lower-case word: "ended"
    s.on_wake(1.5)
    [path] = files(tmp_path)
    assert path.name.endswith("_e0001_s11_ended.mcap")


def test_outside_episode_drops_and_bad_events(tmp_path: Path) -> None:
    r = Recorder(tmp_path)
    s = r.session
    r.send(r.events, event("end", 7, "success"), 0.0)     # no file of 7: outside
    r.send(r.events, bytes(serialize_message(String(data="x"))), 0.1)
    assert [p[0] for p in r.problems] == ["bad_episode_event"]
    assert r.problems[0][1].startswith("/sim/episode: not an episode event (")
    assert s.counters()["outside_episode"] == 1 and files(tmp_path) == []
    r.send(r.events, event("start", 8), 0.2)
    f = s.current
    assert f is not None
    f.writer.abandon()                    # a writer that can no longer write
    r.send(r.scene, scene(8, 0), 0.3)
    assert f.dropped == 1 and s.dropped == 1 and s.counters()["dropped"] == 1
    assert r.problems[-1][0] == "write_failed"
    assert r.problems[-1][1].startswith("/sim/scene -> t_")
    assert s.counters()["messages_received"] == 4 and s.counters()["messages_written"] == 1


def test_one_file_for_the_run(tmp_path: Path) -> None:
    r = Recorder(tmp_path, split=False)
    s = r.session
    assert s.status_text() == "idle"
    s.open_run(T0 / 1e9, 0.0)
    r.send(r.scene, scene(5, 0), 0.1)     # a label names no file: to the run's file
    r.send(r.scene, scene(6, 0), 0.2)
    s.close_all(0.3)
    [path] = files(tmp_path)
    assert path.name.startswith("t_") and path.name.endswith("_all.mcap")
    assert len(list(iter_messages(path))) == 2
    meta = inspect(path).metadata
    assert meta is not None and meta.custom_data == {
        "recorder": "/recorder_node", "dropped": "0", "label_gaps": "0"}
    assert r.lines[0] == f"the run: 2 messages on 1 topics -> {path} (0 dropped, 0 label gaps)"


def test_json_string_events(tmp_path: Path) -> None:
    r = Recorder(tmp_path)
    r.events = topic("/sim/episode", "std_msgs/msg/String", True)
    r.session.topics[r.events.name] = r.events
    for kind in ("start", "end"):
        r.send(r.events, bytes(serialize_message(String(data=json.dumps(
            {"event": kind, "episode": 2, "seed": 5, "outcome": "timeout"})))), 0.0)
    r.send(r.scene, scene(2, 0), 0.5)
    r.session.close_all(0.6)
    [path] = files(tmp_path)
    assert path.name.endswith("_e0002_s5_timeout.mcap")
