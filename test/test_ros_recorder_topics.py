"""The recorder's plain parts: topic selection, per-topic label-gap counting and latched
repeats, the subscription QoS matched to the publishers', episode events, and file naming."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import serialize_message
from rclpy.topic_endpoint_info import TopicEndpointInfo
from std_msgs.msg import String

from contingency_msgs.msg import EpisodeEvent
from contingency_ros.bag.labels import header_label, json_label
from contingency_ros.bag.msgdefs import MessageDefinitions
from contingency_ros.bag.qos import INFINITE_NS
from contingency_ros.bag.qos import QosProfile as BagQos
from contingency_ros.ros.recorder_events import NOT_AN_EVENT, episode_event_fields
from contingency_ros.ros.recorder_files import RecordingFolder
from contingency_ros.ros.recorder_qos import RecordingQos, offered_profile
from contingency_ros.ros.recorder_topics import DEFAULT_EXCLUDE, TopicSelection, TopicState
from contingency_ros.ros.runtime import ParameterError


def test_selection_every_topic_but_excluded() -> None:
    sel = TopicSelection(None, DEFAULT_EXCLUDE)
    assert sel.describe() == "every topic"
    assert sel.wanted("/sim/scene") and not sel.wanted("/rosout")
    assert not sel.wanted("/parameter_events") and sel.wanted("/rosout_agg")
    assert TopicSelection([], "").wanted("/rosout")       # empty regex: nothing excluded
    sel.skip("/a", "published with several types ['x', 'y']")
    assert not sel.is_new("/a", {}) and sel.is_new("/b", {}) and not sel.is_new("/rosout", {})


def test_selection_list_and_bad_regex() -> None:
    sel = TopicSelection(["/sim/scene", "", "/clock"], DEFAULT_EXCLUDE)
    assert sel.topic_list == ["/sim/scene", "/clock"]
    assert sel.describe() == "/sim/scene, /clock"
    assert sel.wanted("/clock") and not sel.wanted("/sim/episode")
    assert TopicSelection.type_problem(["std_msgs/msg/String"]) is None
    assert TopicSelection.type_problem(["a/msg/A", "b/msg/B"]) == (
        "published with several types ['a/msg/A', 'b/msg/B']")
    with pytest.raises(ParameterError, match=r"parameter 'exclude_regex' = '\(': "):
        TopicSelection(None, "(")


def test_label_gaps_per_topic() -> None:
    st = TopicState("/sim/scene", "t/msg/T", [], "h", header_label, False)
    assert st.note_decision((0, 0)) == 0
    assert st.note_decision((0, 1)) == 0
    assert st.note_decision((0, 5)) == 3                  # 2, 3, 4 missing
    assert st.note_decision((0, 3)) == 0 and st.last_label == (0, 5)    # older: no gap
    assert st.note_decision((1, 4)) == 0 and st.last_label == (1, 4)    # another episode
    assert st.note_decision((1, 6)) == 1
    assert st.label_gaps == 4


def test_latched_repeat_at_start() -> None:
    plain = TopicState("/policy/description", "std_msgs/msg/String", [], "h", json_label, True)
    assert plain.start_repeat() is None
    desc = bytes(serialize_message(String(data='{"name": "pi1"}')))
    plain.received_message(desc, 42)
    assert plain.start_repeat() == desc and plain.last_publish_ns == 42 and plain.received == 1
    labelled = bytes(serialize_message(String(data='{"label": "e3/d0"}')))
    plain.received_message(labelled, 43)
    assert plain.start_repeat() is None                   # it belongs to episode 3's file
    volatile = TopicState("/sim/scene", "std_msgs/msg/String", [], "h", None, False)
    volatile.received_message(desc, 44)
    assert volatile.last_data is None and volatile.start_repeat() is None


def test_subscription_qos_matches_publishers() -> None:
    latched, volatile = BagQos(durability="transient_local"), BagQos(durability="volatile")
    best_effort = BagQos(reliability="best_effort")
    q = RecordingQos.matching([latched, latched], 1000)
    assert (q.latched, q.reliable, q.publishers) == (True, True, 2)
    assert q.describe() == "latched, reliable, 2 publisher(s)"
    p = q.profile()
    assert (p.history, p.depth, p.reliability, p.durability) == (
        HistoryPolicy.KEEP_LAST, 1000, ReliabilityPolicy.RELIABLE,
        DurabilityPolicy.TRANSIENT_LOCAL)
    q = RecordingQos.matching([latched, volatile, best_effort], 7)
    assert q.describe() == "best effort, 3 publisher(s)"
    p = q.profile()
    assert (p.depth, p.reliability, p.durability) == (
        7, ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)


def test_offered_profile_from_the_graph() -> None:
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                     reliability=ReliabilityPolicy.BEST_EFFORT,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     deadline=Duration(seconds=2), lifespan=Duration(nanoseconds=-5),
                     liveliness=LivelinessPolicy.AUTOMATIC)
    p = offered_profile(TopicEndpointInfo(qos_profile=qos))
    assert p == BagQos(history="keep_last", depth=5, reliability="best_effort",
                       durability="transient_local", deadline_ns=2_000_000_000, lifespan_ns=0,
                       liveliness="automatic", liveliness_lease_duration_ns=0)
    unset = offered_profile(TopicEndpointInfo(qos_profile=QoSProfile(
        depth=1, deadline=Duration(nanoseconds=INFINITE_NS))))
    assert unset.deadline_ns == INFINITE_NS and unset.lifespan_ns == 0
    assert (unset.history, unset.liveliness) == ("keep_last", "system_default")


def test_episode_event_fields() -> None:
    msg = EpisodeEvent(event="end", episode=9, seed=3, outcome="collision")
    assert episode_event_fields("contingency_msgs/msg/EpisodeEvent",
                                bytes(serialize_message(msg))) == ("end", 9, 3, "collision")
    start = EpisodeEvent(event="start", episode=1, seed=0)
    assert episode_event_fields("contingency_msgs/msg/EpisodeEvent",
                                bytes(serialize_message(start))) == ("start", 1, 0, "ended")
    text = bytes(serialize_message(String(data=json.dumps({"event": "start", "episode": 4}))))
    assert episode_event_fields("std_msgs/msg/String", text) == ("start", 4, None, "ended")
    for bad in ("not json", json.dumps({"event": "start"})):
        with pytest.raises(NOT_AN_EVENT):
            episode_event_fields("std_msgs/msg/String", bytes(serialize_message(String(data=bad))))


def test_recording_folder_names(tmp_path: Path) -> None:
    folder = RecordingFolder(tmp_path, "p_", MessageDefinitions(), 4096, "none", "/ns/rec")
    wall = time.mktime((2024, 5, 6, 7, 8, 9, 0, 0, -1))
    f = folder.open(12, 3, wall)
    assert f.writer.path == tmp_path / "p_20240506-070809_e0012_s3.recording.mcap"
    assert f.writer.chunk_size == 4096 and f.writer.compression == "none"
    f.label_gaps, f.dropped = 2, 1
    assert folder.custom_data(f, "timeout") == {
        "recorder": "/ns/rec", "dropped": "1", "label_gaps": "2", "episode": "12", "seed": "3",
        "outcome": "timeout"}
    path = folder.close(f, "timeout")
    assert path == tmp_path / "p_20240506-070809_e0012_s3_timeout.mcap" and path.exists()
    assert f.closed_line("timeout", path) == (
        f"episode 12 (seed 3, timeout): 0 messages on 0 topics -> {path} (1 dropped, "
        "2 label gaps)")
    again = folder.open(12, 3, wall)                       # same name: numbered
    assert folder.close(again, "timeout").name == "p_20240506-070809_e0012_s3_timeout_2.mcap"
    run = folder.open(None, None, wall)
    assert run.writer.path.name == "p_20240506-070809_all.recording.mcap"
    assert folder.custom_data(run, None) == {"recorder": "/ns/rec", "dropped": "0",
                                             "label_gaps": "0"}
    assert run.describe(None) == "the run"
    folder.discard(run)
    assert not run.writer.path.exists()
