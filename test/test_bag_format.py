"""The bag format: schema texts in rosbag2's layout, QoS and metadata YAML, and a round trip
through ``BagWriter`` read back by two independent readers (``rosbags`` with the types taken
from the bag, and ``mcap_ros2``), message by message equal to what rclpy serialised."""

from __future__ import annotations

import array
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, Point, TransformStamped
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.interfaces import ConnectionExtRosbag2
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import (
    ColorRGBA,
    Float32MultiArray,
    MultiArrayDimension,
    String,
    UInt8MultiArray,
)
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import Marker, MarkerArray

from contingency_msgs.msg import GroundTruth, PerceivedScene, PerceivedTarget, TargetTruth
from contingency_ros.bag import labels
from contingency_ros.bag.metadata import parse_metadata_yaml
from contingency_ros.bag.msgdefs import SEPARATOR, MessageDefinitions, split_schema
from contingency_ros.bag.qos import INFINITE_NS, QosProfile, parse_qos_yaml, qos_yaml
from contingency_ros.bag.reader import inspect, iter_messages
from contingency_ros.bag.writer import BagWriter

DEFS = MessageDefinitions()

# The dependency blocks rosbag2 writes after the root definition, in order: each type's
# non-primitive field types sorted, each followed by its own (depth first), none twice.
EXPECTED_DEPENDENCIES = {
    "std_msgs/msg/String": [],
    "geometry_msgs/msg/AccelStamped": [
        "geometry_msgs/Accel", "geometry_msgs/Vector3", "std_msgs/Header",
        "builtin_interfaces/Time"],
    "sensor_msgs/msg/JointState": ["std_msgs/Header", "builtin_interfaces/Time"],
    "contingency_msgs/msg/PerceivedScene": [
        "contingency_msgs/PerceivedTarget", "std_msgs/Header", "builtin_interfaces/Time"],
    "contingency_msgs/msg/GroundTruth": [
        "contingency_msgs/TargetTruth", "std_msgs/Header", "builtin_interfaces/Time"],
    "tf2_msgs/msg/TFMessage": [
        "geometry_msgs/TransformStamped", "geometry_msgs/Transform", "geometry_msgs/Quaternion",
        "geometry_msgs/Vector3", "std_msgs/Header", "builtin_interfaces/Time"],
    "visualization_msgs/msg/MarkerArray": [
        "visualization_msgs/Marker", "builtin_interfaces/Duration", "geometry_msgs/Point",
        "geometry_msgs/Pose", "geometry_msgs/Quaternion", "geometry_msgs/Vector3",
        "sensor_msgs/CompressedImage", "std_msgs/Header", "builtin_interfaces/Time",
        "std_msgs/ColorRGBA", "visualization_msgs/MeshFile", "visualization_msgs/UVCoordinate"],
}


def msg_file(name: str) -> str:
    """The installed .msg of ``pkg/Type`` or ``pkg/msg/Type``, read directly."""
    parts = name.split("/")
    pkg, typ = parts[0], parts[-1]
    for share in DEFS.share_dirs:
        p = share / pkg / "msg" / f"{typ}.msg"
        if p.is_file():
            return p.read_text()
    raise AssertionError(f"no .msg for {name}")


@pytest.mark.parametrize("type_name", sorted(EXPECTED_DEPENDENCIES))
def test_schema_text_has_rosbag2_layout(type_name: str) -> None:
    text = DEFS.schema_text(type_name)
    expected = EXPECTED_DEPENDENCIES[type_name]
    # Built by hand from the layout rule: root .msg, then "\n" + 80 '=' + "\nMSG: X\n" + X.msg.
    by_hand = msg_file(type_name) + "".join(
        "\n" + "=" * 80 + "\nMSG: " + dep + "\n" + msg_file(dep) for dep in expected)
    assert text == by_hand
    blocks = split_schema(text)
    assert [name for name, _ in blocks] == ["", *expected]
    assert text.count(SEPARATOR) == len(expected)


@pytest.mark.parametrize("type_name", [*sorted(EXPECTED_DEPENDENCIES), "nav_msgs/msg/Odometry",
                                       "diagnostic_msgs/msg/DiagnosticArray",
                                       "std_msgs/msg/Float32MultiArray"])
def test_schema_parses_to_the_installed_type_hash(type_name: str) -> None:
    """rosbags parses the schema text on its own and hashes the type it describes (RIHS01):
    the hash must be the one installed with the type, so every field and nested type is in
    the text."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(DEFS.schema_text(type_name), type_name))
    assert store.hash_rihs01(type_name) == DEFS.type_hash(type_name)
    assert DEFS.type_hash(type_name).startswith("RIHS01_")


def test_qos_yaml_round_trip_and_rosbags_reads_it() -> None:
    from rosbags.rosbag2.metadata import parse_qos

    profiles = [QosProfile(history="keep_last", depth=50, durability="transient_local"),
                QosProfile(reliability="best_effort", deadline_ns=1_500_000_000)]
    text = qos_yaml(profiles)
    assert parse_qos_yaml(text) == profiles
    assert qos_yaml([]) == "[]" and parse_qos_yaml("[]") == []
    assert yaml.safe_load(text)[0]["deadline"] == {"sec": 9223372036, "nsec": 854775807}
    assert INFINITE_NS == 9223372036 * 10**9 + 854775807
    theirs = parse_qos(text)
    assert theirs[0].depth == 50 and theirs[0].durability.name == "TRANSIENT_LOCAL"
    assert theirs[1].reliability.name == "BEST_EFFORT"
    assert theirs[1].deadline.sec == 1 and theirs[1].deadline.nsec == 500_000_000


# ------------------------------------------------------------------------------ round trip
def sample_messages(rng: np.random.Generator) -> list[tuple[str, str, Any]]:
    """(topic, type, rclpy message) with values drawn from ``rng``, nested types included."""
    out: list[tuple[str, str, Any]] = []
    for i in range(40):
        t = Time(sec=int(rng.integers(0, 2**31 - 1)), nanosec=int(rng.integers(0, 10**9)))
        out.append(("/clock", "rosgraph_msgs/msg/Clock", Clock(clock=t)))
        label = f"e{i // 10}/d{i % 10}"
        ego = rng.normal(size=3).tolist()
        sc = PerceivedScene(episode=i // 10, decision=i % 10, ego_progress_m=ego[0],
                            ego_speed_mps=ego[1], ego_applied_accel_mps2=ego[2])
        sc.header.stamp, sc.header.frame_id = t, "map"
        ids = sorted(rng.choice(8, size=i % 5, replace=False).tolist())
        sc.targets = [PerceivedTarget(id=k, distance_m=float(rng.normal()),
                                      speed_mps=float(rng.normal()),
                                      distance_variance_m2=float(rng.random()),
                                      speed_variance_m2ps2=float(rng.random())) for k in ids]
        out.append(("/sim/scene", "contingency_msgs/msg/PerceivedScene", sc))
        gt = GroundTruth(episode=i // 10, decision=i % 10, seed=int(rng.integers(0, 2**32)),
                         ego_progress_m=ego[0], ego_speed_mps=ego[1])
        gt.header = sc.header
        gt.targets = [TargetTruth(id=k, behaviour=int(rng.integers(0, 2)),
                                  desired_speed_mps=float(rng.normal()),
                                  distance_m=float(rng.normal()), speed_mps=float(rng.normal()),
                                  perceived=k in ids) for k in range(8)]
        out.append(("/sim/ground_truth", "contingency_msgs/msg/GroundTruth", gt))
        js = JointState()
        js.header.stamp, js.header.frame_id = t, label
        js.name = ["ego"] + [f"target_{k}" for k in range(8)]
        js.position, js.velocity, js.effort = (rng.normal(size=9).tolist() for _ in range(3))
        out.append(("/joint_states", "sensor_msgs/msg/JointState", js))
        obs = Float32MultiArray()
        obs.layout.dim = [MultiArrayDimension(label=label, size=17, stride=17)]
        obs.data = array.array("f", rng.normal(size=17).astype(np.float32).tobytes())
        out.append(("/sim/observation", "std_msgs/msg/Float32MultiArray", obs))
        cmd = AccelStamped()
        cmd.header.stamp, cmd.header.frame_id = t, label
        cmd.accel.linear.x = float(rng.choice([-4.0, -2.0, -1.0, 0.0, 1.0, 2.0]))
        out.append(("/planner/command", "geometry_msgs/msg/AccelStamped", cmd))
        out.append(("/planner/decision", "std_msgs/msg/String",
                    String(data=f'{{"label":"{label}","x":"ünï {i}"}}')))
        od = Odometry()
        od.header.frame_id, od.child_frame_id = "map", "ego"
        od.pose.pose.position.x, od.twist.twist.linear.x = rng.normal(size=2).tolist()
        od.pose.covariance = rng.normal(size=36).tolist()
        out.append(("/sim/ego_odom", "nav_msgs/msg/Odometry", od))
        tf = TFMessage(transforms=[TransformStamped(child_frame_id=c) for c in ("ego", "target_3")])
        for tr in tf.transforms:
            tr.header.stamp, tr.header.frame_id = t, "map"
            v, q = tr.transform.translation, tr.transform.rotation
            v.x, v.y, v.z, q.z, q.w = rng.normal(size=5).tolist()
        out.append(("/tf", "tf2_msgs/msg/TFMessage", tf))
    for i in range(5):
        m = Marker(ns="targets", id=i, type=Marker.CUBE, action=Marker.ADD,
                   color=ColorRGBA(r=1.0, g=0.5, b=0.0, a=1.0), lifetime=Duration(sec=1))
        m.points = [Point(x=float(a), y=float(-a)) for a in range(i)]
        m.texture.data = bytes(rng.integers(0, 256, size=i * 7, dtype=np.uint8))
        m.pose.orientation.w = 1.0
        out.append(("/sim/markers", "visualization_msgs/msg/MarkerArray",
                    MarkerArray(markers=[m, Marker(ns="road")])))
    diag = DiagnosticArray(status=[DiagnosticStatus(level=DiagnosticStatus.WARN, name="n: k",
                                                    message="m", values=[KeyValue(key="a",
                                                                                  value="1")])])
    out.append(("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", diag))
    w = UInt8MultiArray()
    w.data = bytes(rng.integers(0, 256, size=3000, dtype=np.uint8))
    out.append(("/policy/pi_star/weights", "std_msgs/msg/UInt8MultiArray", w))
    return out


def plain(value: Any, like: Any) -> Any:
    """``value`` (a decoded message of another library) as plain Python, shaped by the rclpy
    message ``like``: fields by rclpy's field list, arrays as lists."""
    if hasattr(like, "get_fields_and_field_types"):
        return {f: (_byte(getattr(value, f)) if kind in ("byte", "octet")
                    else plain(getattr(value, f), getattr(like, f)))
                for f, kind in like.get_fields_and_field_types().items()}
    if isinstance(like, (list, tuple, array.array, bytes, np.ndarray)):
        items = list(value.tolist() if hasattr(value, "tolist") else value)
        likes = list(like)
        assert len(items) == len(likes)
        return [plain(v, lk) for v, lk in zip(items, likes, strict=True)]
    if isinstance(like, float):
        return float(value)
    return value


def _byte(value: Any) -> int:
    """A scalar ``byte`` field: rclpy gives b'\\x01', the bag readers an int."""
    return value[0] if isinstance(value, bytes) else int(value)


def write_sample(path: Path, messages: list[tuple[str, str, Any]], chunk_size: int = 4096,
                 ) -> list[tuple[str, int, bytes]]:
    written = []
    with BagWriter(path, chunk_size=chunk_size) as w:
        for k, (topic, type_name, msg) in enumerate(messages):
            if not w.has_topic(topic):
                w.add_topic(topic, type_name, [QosProfile(history="keep_last", depth=10)])
            data = serialize_message(msg)
            w.write(topic, data, 1_000_000_000 + 1000 * k)
            written.append((topic, 1_000_000_000 + 1000 * k, data))
    return written


def test_round_trip_rosbags_and_mcap_ros2(tmp_path: Path) -> None:
    messages = sample_messages(np.random.default_rng(7))
    path = tmp_path / "rt.mcap"
    written = write_sample(path, messages)

    with AnyReader([path]) as reader:       # no default typestore: types from the bag only
        got = [(c.topic, t, raw, reader.deserialize(raw, c.msgtype))
               for c, t, raw in reader.messages()]
        assert {c.topic: c.msgtype for c in reader.connections} == {
            t: ty for t, ty, _ in messages}
        for c in reader.connections:
            assert isinstance(c.ext, ConnectionExtRosbag2)
            assert c.ext.offered_qos_profiles[0].depth == 10
    assert [(t, ts, raw) for t, ts, raw, _ in got] == written
    for (_, _, original), (_, _, _, theirs) in zip(messages, got, strict=True):
        assert plain(theirs, original) == plain(original, original)

    ours = list(read_ros2_messages(str(path)))
    assert len(ours) == len(messages)
    for (topic, type_name, original), m in zip(messages, ours, strict=True):
        assert m.channel.topic == topic and m.schema.name == type_name
        assert plain(m.ros_msg, original) == plain(original, original)


def test_file_layout_is_rosbag2s(tmp_path: Path) -> None:
    path = tmp_path / "layout.mcap"
    messages = sample_messages(np.random.default_rng(1))
    write_sample(path, messages)
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        metas = list(reader.iter_metadata())
    assert header.profile == "ros2"
    assert summary is not None and summary.statistics is not None
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "cdr"
        assert ch.metadata["topic_type_hash"] == DEFS.type_hash(schema.name)
        assert parse_qos_yaml(ch.metadata["offered_qos_profiles"])[0].depth == 10
        assert schema.data.decode() == DEFS.schema_text(schema.name)
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    assert len(summary.chunk_indexes) > 1
    [meta] = [m for m in metas if m.name == "rosbag2"]
    bag = parse_metadata_yaml(meta.metadata["serialized_metadata"])
    assert bag.version == 9 and bag.ros_distro == "jazzy"
    assert bag.message_count == len(messages) == summary.statistics.message_count
    assert bag.file_name == "layout.mcap"
    assert bag.duration_ns == 1000 * (len(messages) - 1)
    counts = {t.name: t.message_count for t in bag.topics}
    assert counts["/sim/scene"] == 40 and counts["/sim/ground_truth"] == 40
    assert counts["/sim/markers"] == 5
    raw = yaml.safe_load(meta.metadata["serialized_metadata"])
    assert raw["storage_identifier"] == "mcap"
    assert raw["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"][0][
        "history"] == "keep_last"


def test_inspect_and_iter_messages(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    messages = sample_messages(np.random.default_rng(3))
    written = write_sample(path, messages)
    info = inspect(path)
    assert info.complete and info.problem is None
    assert info.message_count == len(messages)
    assert info.start_ns == 1_000_000_000
    assert dict((t, n) for t, _, n in info.topic_counts())["/clock"] == 40
    got = [(m.topic, m.log_time_ns, m.data) for m in iter_messages(path)]
    assert got == written
    only = [m.data for m in iter_messages(path, ["/planner/command"])]
    assert only == [d for t, _, d in written if t == "/planner/command"]


# -------------------------------------------------------------------------------- labels
def test_labels_read_off_cdr_bytes() -> None:
    js = JointState()
    js.header.frame_id = "e12/d345"
    assert labels.header_label(serialize_message(js)) == (12, 345)
    cmd = AccelStamped()
    cmd.header.frame_id = "map"
    assert labels.header_label(serialize_message(cmd)) is None
    obs = Float32MultiArray()
    obs.layout.dim = [MultiArrayDimension(label="e3/d0", size=1, stride=1)]
    obs.data = [1.0]
    assert labels.multiarray_label(serialize_message(obs)) == (3, 0)
    assert labels.multiarray_label(serialize_message(Float32MultiArray())) is None
    sc = PerceivedScene(episode=12, decision=345)
    sc.header.frame_id = "map"
    assert labels.header_episode_label(serialize_message(sc)) == (12, 345)
    assert labels.header_label(serialize_message(sc)) is None
    gt = GroundTruth(episode=3, decision=1, seed=9)
    gt.header.frame_id = "map"
    assert labels.header_episode_label(serialize_message(gt)) == (3, 1)
    dec = String(data='{"label":"e7/d9","episode":7}')
    assert labels.json_label(serialize_message(dec)) == (7, 9)
    ev = String(data='{"event":"end","episode":4,"seed":1}')
    assert labels.json_label(serialize_message(ev)) == (4, None)
    assert labels.json_label(serialize_message(String(data="hello"))) is None
    from contingency_msgs.msg import EpisodeEvent, PlannerDecision, PolicyAction

    for typed in (PlannerDecision(episode=7, decision=9, chosen="pi_star"),
                  PolicyAction(episode=7, decision=9, q_values=[1.0] * 6)):
        typed.header.frame_id = "e7/d9"
        assert labels.header_episode_label(serialize_message(typed)) == (7, 9)
    end = EpisodeEvent(episode=4, event="end", seed=1)
    end.header.frame_id = "map"
    assert labels.header_episode_only_label(serialize_message(end)) == (4, None)
    for type_name, reader in (("contingency_msgs/msg/PerceivedScene",
                               labels.header_episode_label),
                              ("contingency_msgs/msg/GroundTruth", labels.header_episode_label),
                              ("contingency_msgs/msg/PlannerDecision",
                               labels.header_episode_label),
                              ("contingency_msgs/msg/PolicyAction", labels.header_episode_label),
                              ("contingency_msgs/msg/EpisodeEvent",
                               labels.header_episode_only_label),
                              ("contingency_msgs/msg/PlannerPolicies", None),
                              ("contingency_msgs/msg/PolicyDescription", None),
                              ("sensor_msgs/msg/JointState", labels.header_label),
                              ("geometry_msgs/msg/AccelStamped", labels.header_label),
                              ("std_msgs/msg/Float32MultiArray", labels.multiarray_label),
                              ("std_msgs/msg/String", labels.json_label),
                              ("visualization_msgs/msg/MarkerArray", None),
                              ("rosgraph_msgs/msg/Clock", None)):
        assert labels.label_reader(type_name, DEFS.schema_text(type_name)) is reader


def test_episode_topic_names_match_the_runtime() -> None:
    from contingency_ros.bag import episode
    from contingency_ros.ros import topics

    assert episode.EPISODE_TOPIC == topics.EPISODE
    assert episode.SCENE_TOPIC == topics.SCENE
    assert episode.GROUND_TRUTH_TOPIC == topics.GROUND_TRUTH
    assert episode.DECISION_TOPIC == topics.DECISION
    assert episode.COMMAND_TOPIC == topics.COMMAND


def test_nan_survives(tmp_path: Path) -> None:
    path = tmp_path / "nan.mcap"
    js = JointState()
    js.position = [math.nan, math.inf, -0.0]
    with BagWriter(path) as w:
        w.add_topic("/j", "sensor_msgs/msg/JointState")
        w.write("/j", serialize_message(js), 5)
    [m] = list(read_ros2_messages(str(path)))
    assert math.isnan(m.ros_msg.position[0]) and m.ros_msg.position[1] == math.inf
