"""Labels of contingency_msgs' header-first messages (PerceivedScene, GroundTruth): the
``uint32 episode`` and ``uint32 decision`` after the header, read off the CDR bytes that rclpy
serialises, whatever the length of ``header.frame_id`` (CDR alignment); the reader is chosen
from the schema text alone."""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

import pytest

pytest.importorskip(
    "contingency_msgs.msg",
    reason="contingency_msgs is not built into this venv: run bash scripts/build_msgs.sh")

from geometry_msgs.msg import AccelStamped
from rclpy.serialization import serialize_message

from contingency_msgs.msg import GroundTruth, PerceivedScene, PerceivedTarget, TargetTruth
from contingency_ros.bag import labels
from contingency_ros.bag.msgdefs import SEPARATOR, MessageDefinitions

DEFS = MessageDefinitions()
FRAME_IDS = ["", "m", "ma", "map", "mapx", "e1/d2", "abcdefgh", "x" * 63, "y" * 200]


def scene(frame_id: str, episode: int, decision: int) -> PerceivedScene:
    m = PerceivedScene(episode=episode, decision=decision, ego_progress_m=3.5,
                       ego_speed_mps=7.25, ego_applied_accel_mps2=-2.0)
    m.header.frame_id = frame_id
    m.header.stamp.sec, m.header.stamp.nanosec = 2**31 - 1, 999_999_999
    m.targets = [PerceivedTarget(id=i, distance_m=10.0 * i, speed_mps=8.0) for i in range(3)]
    return m


def truth(frame_id: str, episode: int, decision: int) -> GroundTruth:
    m = GroundTruth(episode=episode, decision=decision, seed=2**32 - 1, ego_progress_m=1.0)
    m.header.frame_id = frame_id
    m.targets = [TargetTruth(id=i, behaviour=i % 2, desired_speed_mps=11.0, distance_m=5.0,
                             speed_mps=9.0, perceived=bool(i)) for i in range(2)]
    return m


@pytest.mark.parametrize("frame_id", FRAME_IDS)
@pytest.mark.parametrize("make", [scene, truth])
def test_episode_and_decision_read_off_serialized_messages(
        make: Callable[[str, int, int], Any], frame_id: str) -> None:
    for episode, decision in ((0, 0), (7, 15), (123456, 2**32 - 1), (2**32 - 1, 3)):
        data = serialize_message(make(frame_id, episode, decision))
        assert labels.header_episode_label(data) == (episode, decision)
        assert labels.header_episode_only_label(data) == (episode, None)


def test_big_endian_and_short_or_garbled_bytes() -> None:
    # The same fields as a big-endian CDR body: encapsulation 00 00, stamp, frame_id "map",
    # then episode and decision (no padding: 4 + 8 + 4 + 4 = 20 is a multiple of 4 from 4).
    be = (b"\x00\x00\x00\x00" + struct.pack(">iI", 5, 6) + struct.pack(">I", 4) + b"map\x00"
          + struct.pack(">II", 42, 9) + bytes(8))
    assert labels.header_episode_label(be) == (42, 9)
    data = serialize_message(scene("map", 3, 4))
    assert labels.header_episode_label(data) == (3, 4)
    for cut in range(len(data)):
        got = labels.header_episode_label(data[:cut])
        assert got is None or got == (3, 4), cut
    assert labels.header_episode_label(data[:24]) is None        # decision cut off
    assert labels.header_episode_label(b"") is None
    assert labels.header_episode_label(b"\x00\x05" + data[2:]) is None      # not CDR LE/BE
    huge = data[:12] + struct.pack("<I", 10**6) + data[16:]
    assert labels.header_episode_label(huge) is None


def test_reader_is_chosen_from_the_schema_text() -> None:
    for type_name in ("contingency_msgs/msg/PerceivedScene", "contingency_msgs/msg/GroundTruth"):
        text = DEFS.schema_text(type_name)
        assert labels.label_reader(type_name, text) is labels.header_episode_label
        # Any name: the schema decides (a perception stack's own package, say).
        assert labels.label_reader("other_pkg/msg/Scene", text) is labels.header_episode_label
    base = "std_msgs/Header header\n"
    tail = f"\n{SEPARATOR}\nMSG: std_msgs/Header\n" + DEFS.msg_text("std_msgs/msg/Header")
    cases = {
        "uint8 A = 1\nuint8 B=2\n# a comment\n" + base + "uint32 episode  # k\n"
        "uint32 decision\nfloat64 x\n": labels.header_episode_label,
        base + "uint32 episode\nfloat64 x\n": labels.header_episode_only_label,
        base + "uint32 decision\nuint32 episode\n": labels.header_label,
        base + "int32 episode\nint32 decision\n": labels.header_label,
        base + "float64 x\nuint32 episode\nuint32 decision\n": labels.header_label,
        "uint32 episode\nuint32 decision\n": None,
    }
    for text, reader in cases.items():
        assert labels.label_reader("p/msg/T", text + tail) is reader, text
    # Other header-first types keep the frame_id label.
    text = DEFS.schema_text("geometry_msgs/msg/AccelStamped")
    assert labels.label_reader("geometry_msgs/msg/AccelStamped", text) is labels.header_label
    cmd = AccelStamped()
    cmd.header.frame_id = "e4/d2"
    assert labels.header_label(serialize_message(cmd)) == (4, 2)


def test_map_frame_is_not_a_label() -> None:
    """The frame_id of a scene is the map frame: the old frame_id reader finds no label."""
    assert labels.header_label(serialize_message(scene("map", 1, 2))) is None
