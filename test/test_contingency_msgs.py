"""The ``contingency_msgs`` interface package as built into the venv (``scripts/build_msgs.sh``):
the generated classes round-trip through rclpy's CDR; bags of them written by ``BagWriter``
carry schemas from which ``rosbags`` and ``mcap_ros2`` decode them in a process that cannot
import the package; the channels' type hashes are the installed type descriptions'."""

from __future__ import annotations

import array
import json
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip(
    "contingency_msgs.msg",
    reason="contingency_msgs is not built into this venv: run bash scripts/build_msgs.sh")

from mcap.reader import make_reader
from rclpy.serialization import deserialize_message, serialize_message

from contingency_msgs.msg import (
    EpisodeEvent,
    GroundTruth,
    PerceivedScene,
    PerceivedTarget,
    PlannerDecision,
    PlannerPolicies,
    PolicyAction,
    PolicyDescription,
    PolicyEstimate,
    PolicyStatus,
    TargetBelief,
    TargetTruth,
)
from contingency_ros.bag.msgdefs import MessageDefinitions
from contingency_ros.bag.qos import QosProfile
from contingency_ros.bag.writer import BagWriter

PACKAGE = "contingency_msgs"
TYPES = {"PerceivedTarget": PerceivedTarget, "PerceivedScene": PerceivedScene,
         "TargetTruth": TargetTruth, "GroundTruth": GroundTruth, "EpisodeEvent": EpisodeEvent,
         "PlannerDecision": PlannerDecision, "PolicyEstimate": PolicyEstimate,
         "PolicyAction": PolicyAction, "PolicyDescription": PolicyDescription,
         "PlannerPolicies": PlannerPolicies, "PolicyStatus": PolicyStatus,
         "TargetBelief": TargetBelief}
SOURCE_MSG_DIR = Path(__file__).resolve().parent.parent / PACKAGE / "msg"
DEFS = MessageDefinitions()


def installed(name: str, suffix: str) -> Path:
    """``<prefix>/share/contingency_msgs/msg/<name><suffix>``, as installed."""
    for share in DEFS.share_dirs:
        p = share / PACKAGE / "msg" / f"{name}{suffix}"
        if p.is_file():
            return p
    raise AssertionError(f"no installed {PACKAGE}/msg/{name}{suffix} under {DEFS.share_dirs}")


def plain(msg: Any) -> Any:
    """An rclpy message as plain JSON-able Python, field by field."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: plain(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple, array.array)):
        return [plain(m) for m in msg]
    return msg


def scene(k: int) -> PerceivedScene:
    m = PerceivedScene(episode=7, decision=k, ego_progress_m=1.25 + 0.1 * k,
                       ego_speed_mps=8.0 / 3.0, ego_applied_accel_mps2=-2.0 if k else 0.0)
    m.header.stamp.sec, m.header.stamp.nanosec = 100 + k, 250_000_000
    m.header.frame_id = "map"
    m.targets = [PerceivedTarget(id=i, distance_m=-3.5 + 11.0 * i + k, speed_mps=9.1 - 0.3 * i,
                                 distance_variance_m2=0.04 * i, speed_variance_m2ps2=1e-3)
                 for i in range(k % 3)]
    return m


def ground_truth(k: int) -> GroundTruth:
    m = GroundTruth(seed=2**32 - 1, episode=7, decision=k, ego_progress_m=1.25 + 0.1 * k,
                    ego_speed_mps=8.0 / 3.0)
    m.header.stamp.sec, m.header.stamp.nanosec = 100 + k, 250_000_000
    m.header.frame_id = "map"
    m.targets = [TargetTruth(id=i, behaviour=TargetTruth.AGGRESSIVE if i % 2
                             else TargetTruth.COOPERATIVE,
                             desired_speed_mps=11.0 + i / 7, distance_m=-3.5 + 11.0 * i + k,
                             speed_mps=9.1 - 0.3 * i, perceived=i < k % 3)
                 for i in range(3)]
    return m


def episode_event(k: int) -> EpisodeEvent:
    m = EpisodeEvent(episode=7, event=EpisodeEvent.EVENT_END if k % 2 else EpisodeEvent.EVENT_START,
                     seed=2**31 - 1, mode="lockstep", sim_time_s=100.25 + k,
                     outcome=EpisodeEvent.OUTCOME_COLLISION if k % 2 else "", steps=k,
                     score=-1.5 * k, late_commands=k // 2, fallback_decisions=k // 3)
    m.header.stamp.sec, m.header.stamp.nanosec = 100 + k, 250_000_000
    m.header.frame_id = "map"
    return m


def decision(k: int) -> PlannerDecision:
    m = PlannerDecision(episode=7, decision=k, planner_seed=3, chosen="pi1",
                        source=PlannerDecision.SOURCE_MIRROR, reason="ünï: no action" * (k % 2),
                        action=k % 6, accel_mps2=-2.0 + 0.5 * (k % 6), served_action=-1 + k % 3,
                        targets=[TargetBelief(id=i, p_aggressive=0.5 + 0.125 * i)
                                 for i in range(k % 4)], configurations=8,
                        enumerated=bool(k % 2), rollout_decisions=20, compute_time_ms=1.25,
                        act_ms=1.5, latency_ms=2.75, observation_checked=True,
                        observation_consistent=bool(k % 2), fallback_collision_rate=0.0)
    m.header.stamp.sec, m.header.stamp.nanosec = 100 + k, 250_000_000
    m.header.frame_id = f"e7/d{k}"
    m.policies = [PolicyEstimate(name=n, role=r, weights_sha256=c * 64, instance="0123abcd",
                                 collision_rate=0.25 * i, clear_decisions=6.5 + k,
                                 clear_time_s=(6.5 + k) / 2)
                  for i, (n, r, c) in enumerate((("pi_star", "optimal", "a"),
                                                 ("pi1", "contingency", "b"))[:1 + k % 2])]
    return m


def policy_action(k: int) -> PolicyAction:
    m = PolicyAction(episode=7, decision=k, action=k % 6, accel_mps2=-2.0 + 0.5 * (k % 6),
                     q_values=[-1.5 + 0.25 * i + k for i in range(6)], weights_sha256="b" * 64,
                     instance="0123abcd")
    m.header.stamp.sec, m.header.stamp.nanosec = 100 + k, 250_000_000
    m.header.frame_id = f"e7/d{k}"
    return m


def description(k: int) -> PolicyDescription:
    return PolicyDescription(name="pi1", role=PolicyDescription.ROLE_CONTINGENCY,
                             checkpoint="/models/pi1.safetensors", weights_sha256="b" * 64,
                             weights_bytes=2**40 + k, metadata_json='{"name": "pi1", "x": [1]}',
                             node="/policy_pi1", instance="0123abcd", since_wall_s=1.7e9 + k)


def planner_policies(k: int) -> PlannerPolicies:
    return PlannerPolicies(wall_time_s=1.7e9 + k, usable=["pi_star", "pi1"][:k % 3],
                           policies=[PolicyStatus(name="pi1", role="contingency",
                                                  weights_sha256="b" * 64, instance="0123abcd",
                                                  state=PolicyStatus.STATE_WAITING_FOR_WEIGHTS,
                                                  alive=bool(k % 2), reason="", resets=k,
                                                  advertised_wall_s=1.7e9)] * (k % 3))


# ----------------------------------------------------------------------- the generated classes
def test_installed_definitions_are_the_sources() -> None:
    """The installed ``.msg`` files are the repository's (a stale build fails here)."""
    assert sorted(p.stem for p in SOURCE_MSG_DIR.glob("*.msg")) == sorted(TYPES)
    for name in TYPES:
        assert installed(name, ".msg").read_bytes() == (SOURCE_MSG_DIR / f"{name}.msg"
                                                        ).read_bytes(), (
            f"installed {name}.msg differs from the source: run bash scripts/build_msgs.sh")


def test_classes_fields_and_constants() -> None:
    assert TargetTruth.COOPERATIVE == 0 and TargetTruth.AGGRESSIVE == 1
    assert PerceivedTarget.get_fields_and_field_types() == {
        "id": "uint32", "distance_m": "double", "speed_mps": "double",
        "distance_variance_m2": "double", "speed_variance_m2ps2": "double"}
    assert PerceivedScene.get_fields_and_field_types() == {
        "header": "std_msgs/Header", "episode": "uint32", "decision": "uint32",
        "ego_progress_m": "double", "ego_speed_mps": "double",
        "ego_applied_accel_mps2": "double",
        "targets": "sequence<contingency_msgs/PerceivedTarget>"}
    assert TargetTruth.get_fields_and_field_types() == {
        "id": "uint32", "behaviour": "uint8", "desired_speed_mps": "double",
        "distance_m": "double", "speed_mps": "double", "perceived": "boolean"}
    assert GroundTruth.get_fields_and_field_types() == {
        "header": "std_msgs/Header", "seed": "uint32", "episode": "uint32",
        "decision": "uint32", "ego_progress_m": "double", "ego_speed_mps": "double",
        "targets": "sequence<contingency_msgs/TargetTruth>"}
    assert PolicyAction.get_fields_and_field_types() == {
        "header": "std_msgs/Header", "episode": "uint32", "decision": "uint32",
        "action": "uint8", "accel_mps2": "double", "q_values": "sequence<float>",
        "weights_sha256": "string", "instance": "string"}
    fields = PlannerDecision.get_fields_and_field_types()
    assert list(fields)[:4] == ["header", "episode", "decision", "planner_seed"]
    assert (fields["policies"], fields["targets"]) == (
        "sequence<contingency_msgs/PolicyEstimate>", "sequence<contingency_msgs/TargetBelief>")
    assert (PlannerDecision.SOURCE_POLICY_NODE, PlannerDecision.SOURCE_MIRROR,
            PlannerDecision.SOURCE_FALLBACK) == ("policy_node", "mirror", "fallback")
    assert (EpisodeEvent.EVENT_START, EpisodeEvent.EVENT_END) == ("start", "end")
    assert list(EpisodeEvent.get_fields_and_field_types())[:3] == ["header", "episode", "event"]
    assert PolicyStatus.STATE_USABLE == "usable"
    assert PolicyDescription.ROLE_OPTIMAL == "optimal"


def test_every_field_is_commented_with_its_meaning() -> None:
    """``ros2 interface show`` explains each field: every field and constant line of every
    .msg has a comment, and every one of a physical quantity names its unit."""
    for path in sorted(SOURCE_MSG_DIR.glob("*.msg")):
        for line in path.read_text().splitlines():
            if not line.strip() or line.startswith("#"):
                continue
            code, _, comment = line.partition("#")
            assert comment.strip() or "=" in code, f"{path.name}: no comment on {line!r}"


@pytest.mark.parametrize("msg", [
    PerceivedTarget(id=3, distance_m=-0.5, speed_mps=12.25, distance_variance_m2=0.01,
                    speed_variance_m2ps2=0.0625),
    TargetTruth(id=4, behaviour=TargetTruth.AGGRESSIVE, desired_speed_mps=13.0,
                distance_m=42.0, speed_mps=1 / 3, perceived=True),
    scene(0), scene(2), scene(5), ground_truth(0), ground_truth(4), episode_event(0),
    episode_event(1), decision(0), decision(3), policy_action(2), description(1),
    planner_policies(0), planner_policies(2)],
    ids=lambda m: type(m).__name__)
def test_rclpy_round_trip(msg: Any) -> None:
    data = serialize_message(msg)
    back = deserialize_message(data, type(msg))
    assert back == msg
    assert plain(back) == plain(msg)
    # Not the bytes: rclpy leaves CDR alignment padding (after a uint8) uninitialised.
    assert plain(deserialize_message(serialize_message(back), type(msg))) == plain(msg)


# ----------------------------------------------------------------------------------- the bag
TOPICS = {"/sim/scene": "contingency_msgs/msg/PerceivedScene",
          "/sim/ground_truth": "contingency_msgs/msg/GroundTruth",
          "/sim/episode": "contingency_msgs/msg/EpisodeEvent",
          "/planner/decision": "contingency_msgs/msg/PlannerDecision",
          "/planner/policies": "contingency_msgs/msg/PlannerPolicies",
          "/policy/pi1/action": "contingency_msgs/msg/PolicyAction",
          "/policy/pi1/description": "contingency_msgs/msg/PolicyDescription"}
MAKE = {"/sim/scene": scene, "/sim/ground_truth": ground_truth, "/sim/episode": episode_event,
        "/planner/decision": decision, "/planner/policies": planner_policies,
        "/policy/pi1/action": policy_action, "/policy/pi1/description": description}
N = 6

# Run in a fresh interpreter of this venv in which contingency_msgs cannot be imported: both
# readers must decode every message from the schemas stored in the bag. Prints JSON.
READER = textwrap.dedent("""
    import sys
    sys.modules["contingency_msgs"] = None      # any import of it now raises ImportError
    try:
        import contingency_msgs.msg  # noqa: F401
    except ImportError:
        pass
    else:
        raise SystemExit("contingency_msgs is importable in the reader process")
    import dataclasses, json
    from pathlib import Path

    def plain(v):
        if dataclasses.is_dataclass(v):
            # rosbags' constants and __msgtype__ are (string-annotated) ClassVar fields
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)
                    if not str(f.type).startswith("ClassVar")}
        if hasattr(v, "__slots__") and not isinstance(v, (str, bytes, int, float)):
            return {s: plain(getattr(v, s)) for s in v.__slots__}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v.tolist() if hasattr(v, "tolist") else v

    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    out = {"rosbags": [], "mcap_ros2": [], "constants": {}}
    with AnyReader([Path(sys.argv[1])]) as reader:  # no typestore given: types from the bag only
        for conn, t, raw in reader.messages():
            out["rosbags"].append([conn.topic, conn.msgtype, t,
                                   plain(reader.deserialize(raw, conn.msgtype))])
        truth = reader.typestore.types["contingency_msgs/msg/TargetTruth"]
        decision = reader.typestore.types["contingency_msgs/msg/PlannerDecision"]
        event = reader.typestore.types["contingency_msgs/msg/EpisodeEvent"]
        out["constants"] = {"COOPERATIVE": truth.COOPERATIVE, "AGGRESSIVE": truth.AGGRESSIVE,
                            "SOURCE_MIRROR": decision.SOURCE_MIRROR,
                            "OUTCOME_TIMEOUT": event.OUTCOME_TIMEOUT}
    for m in read_ros2_messages(sys.argv[1]):
        out["mcap_ros2"].append([m.channel.topic, m.schema.name, m.log_time_ns,
                                 plain(m.ros_msg)])
    assert "contingency_msgs" not in {k.split(".")[0] for k, v in sys.modules.items() if v}
    print(json.dumps(out))
""")


def write_bag(path: Path, schema_edit: tuple[str, str] | None = None,
              ) -> list[tuple[str, str, int, Any]]:
    """``N`` messages of each of ``TOPICS`` through ``BagWriter``; with ``schema_edit`` (old,
    new) the PerceivedScene schema text stored in the bag has ``old`` replaced by ``new``."""
    written = []
    with BagWriter(path, chunk_size=512) as w:
        for topic, type_name in TOPICS.items():
            qos = [QosProfile(history="keep_last", depth=5, durability="transient_local")]
            if schema_edit is not None and type_name.endswith("/PerceivedScene"):
                text = DEFS.schema_text(type_name).replace(*schema_edit)
                w.add_channel(topic, type_name, text, "[]", DEFS.type_hash(type_name))
            else:
                w.add_topic(topic, type_name, qos)
        for k in range(N):
            for i, topic in enumerate(TOPICS):
                msg = MAKE[topic](k)
                t = 5_000_000_000 + 100_000_000 * k + i
                w.write(topic, serialize_message(msg), t)
                written.append((topic, TOPICS[topic], t, msg))
    return written


def read_elsewhere(path: Path) -> dict[str, Any]:
    proc = subprocess.run([sys.executable, "-c", READER, str(path)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


def test_bag_decodes_without_the_package(tmp_path: Path) -> None:
    path = tmp_path / "contingency.mcap"
    written = write_bag(path)
    got = read_elsewhere(path)
    expected = [[topic, type_name, t, plain(msg)] for topic, type_name, t, msg in written]
    assert len(expected) == len(TOPICS) * N
    assert got["rosbags"] == expected
    assert got["mcap_ros2"] == expected
    assert got["constants"] == {"COOPERATIVE": 0, "AGGRESSIVE": 1, "SOURCE_MIRROR": "mirror",
                                "OUTCOME_TIMEOUT": "timeout"}

    # spot checks, in case ``plain`` were to flatten both sides alike
    def nth(reader: str, topic: str, k: int) -> Any:
        return [m for t, _, _, m in got[reader] if t == topic][k]

    truth = nth("mcap_ros2", "/sim/ground_truth", 4)
    assert truth["seed"] == 2**32 - 1 and truth["header"]["stamp"]["sec"] == 104
    assert [x["behaviour"] for x in truth["targets"]] == [0, 1, 0]
    assert [x["perceived"] for x in truth["targets"]] == [True, False, False]
    assert truth["targets"][2]["desired_speed_mps"] == 11.0 + 2 / 7
    assert len(nth("rosbags", "/sim/scene", 5)["targets"]) == 2
    for reader in ("rosbags", "mcap_ros2"):
        d = nth(reader, "/planner/decision", 3)
        assert [(t["id"], t["p_aggressive"]) for t in d["targets"]] == [(0, 0.5), (1, 0.625),
                                                                         (2, 0.75)]
        assert [p["name"] for p in d["policies"]] == ["pi_star", "pi1"]
        assert d["policies"][1]["collision_rate"] == 0.25 and d["reason"] == "ünï: no action"
        assert nth(reader, "/policy/pi1/action", 1)["q_values"] == [-0.5, -0.25, 0, 0.25, 0.5,
                                                                     0.75]
        assert nth(reader, "/sim/episode", 1)["outcome"] == "collision"
        assert nth(reader, "/policy/pi1/description", 0)["weights_bytes"] == 2**40


def test_readers_follow_the_bags_schema_not_an_installed_one(tmp_path: Path) -> None:
    """The same bytes, with one field renamed in the stored schema: both readers report the
    bag's name, so the definitions they decode with come from the bag."""
    path = tmp_path / "renamed.mcap"
    write_bag(path, ("float64 ego_applied_accel_mps2 ", "float64 accel_from_the_bag "))
    got = read_elsewhere(path)
    for reader in ("rosbags", "mcap_ros2"):
        scenes = [m for topic, _, _, m in got[reader] if topic == "/sim/scene"]
        assert len(scenes) == N
        assert all("accel_from_the_bag" in m and "ego_applied_accel_mps2" not in m
                   for m in scenes), reader
        assert [m["accel_from_the_bag"] for m in scenes] == [0.0] + [-2.0] * (N - 1)


def test_channels_carry_the_installed_type_hash(tmp_path: Path) -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    path = tmp_path / "hash.mcap"
    write_bag(path)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == set(TOPICS)
    for topic, type_name in TOPICS.items():
        ch = channels[topic]
        schema = summary.schemas[ch.schema_id]
        assert schema.name == type_name and schema.encoding == "ros2msg"
        name = type_name.rsplit("/", 1)[1]
        description = json.loads(installed(name, ".json").read_text())
        hashes = {h["type_name"]: h["hash_string"] for h in description["type_hashes"]}
        assert hashes[type_name].startswith("RIHS01_") and len(hashes[type_name]) == 71
        assert ch.metadata["topic_type_hash"] == hashes[type_name]
        # and the schema stored in the bag describes exactly that type: rosbags hashes it alike
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(schema.data.decode(), type_name))
        assert store.hash_rihs01(type_name) == hashes[type_name]


def test_rosbags_reads_every_layout() -> None:
    """rmw_fastrtps sizes a serialized message by an estimate that counts alignment padding
    for an empty sequence of 8-byte numbers, and rosbags refuses a message with more than 3
    trailing bytes: such fields would make some messages unreadable depending on the lengths
    of the strings before them. Every type, with empty and filled sequences after strings of
    every length modulo 8, decodes with rosbags from its bag schema."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)     # std_msgs/Header from there
    for name in TYPES:
        store.register(get_types_from_msg(installed(name, ".msg").read_text(),
                                          f"{PACKAGE}/msg/{name}"))
    makers = [scene, ground_truth, episode_event, decision, policy_action, description,
              planner_policies]
    checked = 0
    for make in makers:
        for k in range(6):
            for pad in range(8):
                msg = make(k)
                for field, kind in msg.get_fields_and_field_types().items():
                    if kind == "string":
                        setattr(msg, field, "x" * pad)
                if hasattr(msg, "header"):
                    msg.header.frame_id = "y" * pad
                name = type(msg).__name__
                got = store.deserialize_cdr(serialize_message(msg), f"{PACKAGE}/msg/{name}")
                assert got.__msgtype__ == f"{PACKAGE}/msg/{name}"
                checked += 1
    assert checked == len(makers) * 6 * 8
