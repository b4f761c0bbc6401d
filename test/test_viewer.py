"""viewer_node: the stack served over the Foxglove WebSocket protocol, checked with a client
written to the published protocol (``contingency_testing.ws_client``, on the ``websockets``
package), not with foxglove-sdk: connect, list the advertised channels, subscribe, decode each
message with the schema its channel advertised (CDR by ``mcap_ros2`` from the ``ros2msg`` text;
JSON for /view/belief)."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from viewer_node.belief import BELIEF_SCHEMA, BELIEF_TOPIC, belief_message

_MISSING = [m for m in ("foxglove", "websockets") if importlib.util.find_spec(m) is None]
_SKIP_REASON = (f"viewer tests need {' and '.join(_MISSING)} (pip install "
                "'contingency_ros[view]')" if _MISSING else "")
if _MISSING:
    print(f"test_viewer: skipped: {_SKIP_REASON}", file=sys.stderr)
needs_view = pytest.mark.skipif(bool(_MISSING), reason=_SKIP_REASON)

DOMAINS = {"stack": 150, "alone": 153}
FORWARDED = {
    "/sim/markers": "visualization_msgs/msg/MarkerArray",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/sim/ego_odom": "nav_msgs/msg/Odometry",
    "/planner/decision": "contingency_msgs/msg/PlannerDecision",
    "/sim/episode": "contingency_msgs/msg/EpisodeEvent",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _decision(**over: Any) -> dict[str, Any]:
    d: dict[str, Any] = {
        "label": "e2/d5", "episode": 2, "decision": 5, "stamp_s": 12.5, "target_ids": [3, 7],
        "belief": [0.25, 0.9], "chosen": "pi1", "source": "policy_node", "accel_mps2": -1.0,
        "latency_ms": 3.5,
        "policies": [{"name": "pi_star", "collision_rate": 0.125, "clear_time_s": 4.0},
                     {"name": "pi1", "collision_rate": 0.0, "clear_time_s": 6.5}]}
    d.update(over)
    return d


# ------------------------------------------------------------------------- no ROS
def test_belief_message_for_the_plot_panel() -> None:
    m = belief_message(_decision())
    assert m["label"] == "e2/d5" and (m["episode"], m["decision"]) == (2, 5)
    assert m["p_aggressive"] == [0.25, 0.9] and m["target_ids"] == [3, 7]
    assert m["p_aggressive_max"] == 0.9
    assert m["collision_rate"] == {"pi_star": 0.125, "pi1": 0.0}
    assert m["clear_time_s"] == {"pi_star": 4.0, "pi1": 6.5}
    assert m["chosen_collision_rate"] == 0.0
    assert set(BELIEF_SCHEMA["required"]) <= m.keys() <= BELIEF_SCHEMA["properties"].keys()
    # The fallback drove: no policies, its own estimate; no tracks: max 0; NaN is null.
    fb = belief_message(_decision(policies=[], chosen="fallback", source="fallback",
                                  fallback_collision_rate=0.5, belief=[], target_ids=[]))
    assert fb["collision_rate"] == {} and fb["chosen_collision_rate"] == 0.5
    assert fb["p_aggressive_max"] == 0.0
    nan = belief_message(_decision(policies=[{"name": "pi_star", "collision_rate": math.nan,
                                              "clear_time_s": math.inf}], chosen="pi_star"))
    assert nan["collision_rate"] == {"pi_star": None} and nan["chosen_collision_rate"] is None
    json.dumps(nan, allow_nan=False)    # valid JSON: Foxglove's parser has no NaN


def test_stack_and_launch_start_the_viewer_only_when_asked() -> None:
    from contingency_ros.cli.stack import main, read_config, stack_nodes
    from contingency_ros.ros import paths

    config_path = paths.resolve("config/stack.yaml")
    assert config_path is not None
    config = read_config(config_path)
    assert "viewer_node" not in [s.executable for s in stack_nodes(config, record=False)]
    specs = stack_nodes(config, record=True, view=True)
    assert [s.executable for s in specs][-2:] == ["recorder_node", "viewer_node"]
    with pytest.raises(SystemExit) as exc:      # a port without --view is a usage error
        main(["--view-port", "9000"])
    assert exc.value.code == 2
    launch = (Path(__file__).resolve().parents[1] / "launch" / "contingency.launch.py")
    assert 'DeclareLaunchArgument("view"' in launch.read_text()


# ----------------------------------------------------------------- with the stack
_PROCS: list[tuple[subprocess.Popen[str], list[str]]] = []


@pytest.fixture(autouse=True)
def _kill_leftovers() -> Iterator[None]:
    """A failed test leaves nothing running: SIGINT (the stack then stops its nodes), then
    SIGKILL to its group and to each node's (every node runs in its own session)."""
    yield
    while _PROCS:
        p, lines = _PROCS.pop()
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                pass
        m = re.search(r"nodes \((.*?)\), domain", "\n".join(lines))
        nodes = [int(pid) for pid in re.findall(r"\w+ pid (\d+)", m.group(1))] if m else []
        for pid in [p.pid, *nodes]:
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        p.wait(10)


def _start(argv: list[str], domain: int, log_dir: Path) -> tuple[subprocess.Popen[str],
                                                                  list[str]]:
    from contingency_ros.ros.processes import node_environment

    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=node_environment(domain, log_dir), start_new_session=True)
    lines: list[str] = []
    _PROCS.append((proc, lines))

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line.rstrip("\n"))

    threading.Thread(target=read, daemon=True).start()
    return proc, lines


def _stop(proc: subprocess.Popen[str], timeout_s: float = 30.0) -> int:
    """SIGINT to the process group (Ctrl-C), SIGKILL after ``timeout_s``."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
        raise AssertionError("did not stop within 30 s of SIGINT") from None


def _connect(port: int, proc: subprocess.Popen[str], lines: list[str],
             timeout_s: float) -> Any:
    from contingency_testing.ws_client import FoxgloveClient

    end = time.monotonic() + timeout_s
    while True:
        try:
            return FoxgloveClient(f"ws://127.0.0.1:{port}", open_timeout_s=5.0)
        except OSError as exc:
            if proc.poll() is not None or time.monotonic() > end:
                raise AssertionError(f"no viewer on port {port} ({exc}):\n"
                                     + "\n".join(lines)) from None
            time.sleep(0.3)


def _decoders(channels: dict[str, Any]) -> dict[int, Any]:
    from contingency_testing.ws_client import cdr_decoder

    return {ch.id: (cdr_decoder(ch) if ch.encoding == "cdr" else json.loads)
            for ch in channels.values()}


@needs_view
def test_stack_in_foxglove(tmp_path: Path) -> None:
    """`contingency-stack --mode realtime --view` at 10 Hz: every forwarded topic advertised
    with its ros2msg schema, messages that decode with it, a belief per decision that equals
    the decision's, and the viewer's own status reporting the client."""
    from contingency_ros.bag.msgdefs import MessageDefinitions
    from contingency_testing.stack import stack_checkpoints, write_checkpoints

    models = write_checkpoints(tmp_path / "models", stack_checkpoints())
    port = free_port()
    proc, lines = _start([
        sys.executable, "-m", "contingency_ros.cli.stack", "--models", str(models),
        "--mode", "realtime", "--view", "--view-port", str(port), "--episodes", "0",
        "--domain-id", str(DOMAINS["stack"]), "--log-dir", str(tmp_path / "logs"),
        "--startup-timeout", "150", "--set", "sim_node.realtime_rate_hz=10.0",
        "--set", "viewer_node.summary_period_s=1.0"], DOMAINS["stack"], tmp_path / "logs")
    client = _connect(port, proc, lines, 150.0)
    with client:
        channels = client.wait_for_topics({*FORWARDED, BELIEF_TOPIC}, 20.0)
        assert client.server_info is not None and client.server_info["name"] == "contingency_ros"
        defs = MessageDefinitions()
        for topic, type_name in FORWARDED.items():
            ch = channels[topic]
            assert (ch.encoding, ch.schema_encoding, ch.schema_name) == (
                "cdr", "ros2msg", type_name), ch
            assert ch.schema == defs.schema_text(type_name)
        belief_ch = channels[BELIEF_TOPIC]
        assert (belief_ch.encoding, belief_ch.schema_encoding) == ("json", "jsonschema")
        assert json.loads(belief_ch.schema)["properties"].keys() == BELIEF_SCHEMA[
            "properties"].keys()

        decode = _decoders(channels)
        client.subscribe([channels[t] for t in (*FORWARDED, BELIEF_TOPIC)])
        got: dict[str, list[tuple[int, Any]]] = {}
        wanted = {"/sim/markers": 3, "/tf": 10, "/tf_static": 1, "/sim/ego_odom": 10,
                  "/planner/decision": 10, "/sim/episode": 1, BELIEF_TOPIC: 10}

        def viewer_status() -> dict[str, str] | None:
            for _, arr in reversed(got.get("/diagnostics", [])):
                for s in arr.status:
                    if s.name == "viewer_node: status":
                        return {kv.key: kv.value for kv in s.values}
            return None

        end = time.monotonic() + 60.0
        while time.monotonic() < end and proc.poll() is None:
            m = client.receive(0.5)
            if m is not None:
                got.setdefault(m.channel.topic, []).append(
                    (m.receive_time_ns, decode[m.channel.id](m.payload)))
            status = viewer_status()
            if (all(len(got.get(t, [])) >= n for t, n in wanted.items()) and status
                    and int(status["clients"]) >= 1 and int(status["beliefs"]) >= 10):
                break
        counts = {t: len(v) for t, v in got.items()}
        assert proc.poll() is None, "\n".join(lines)
        assert all(counts.get(t, 0) >= n for t, n in wanted.items()), counts
        assert client.unknown_subscription_frames == 0

    now_ns = time.time_ns()
    for topic, msgs in got.items():
        stamps = [t for t, _ in msgs]
        # Receive times are the viewer's wall clock: recent, and in order per channel.
        assert all(abs(now_ns - t) < 120e9 for t in stamps), topic
        assert stamps == sorted(stamps), topic

    odom = [m for _, m in got["/sim/ego_odom"]]
    assert {(o.header.frame_id, o.child_frame_id) for o in odom} == {("map", "ego")}
    assert all(math.isfinite(o.pose.pose.position.x) and math.isfinite(o.twist.twist.linear.x)
               for o in odom)
    markers = [m for _, m in got["/sim/markers"]]
    assert all(len(a.markers) > 0 for a in markers)
    # The road in map, each box in its vehicle's frame, which /tf of the same stamp places.
    def stamp_ns(t: Any) -> int:
        return int(t.sec) * 1_000_000_000 + int(t.nanosec)

    tf = {}
    for _, msg in got["/tf"]:
        assert {t.header.frame_id for t in msg.transforms} == {"map"}
        tf[stamp_ns(msg.transforms[0].header.stamp)] = {t.child_frame_id for t in msg.transforms}
    placed = 0
    for a in markers:
        frames = {mk.header.frame_id for mk in a.markers}
        assert "map" in frames and "ego" in frames, frames
        stamp = stamp_ns(a.markers[0].header.stamp)
        if stamp in tf:
            placed += 1
            assert frames - {"map"} <= tf[stamp], (frames, tf[stamp])
    assert placed >= 1, (len(markers), sorted(tf)[:5])
    assert {t.child_frame_id for _, m in got["/tf_static"] for t in m.transforms} == {
        "conflict_point"}
    events = [m for _, m in got["/sim/episode"]]
    assert {e.event for e in events} <= {"start", "end"} and events[0].mode == "realtime"

    decisions = {(d.episode, d.decision): d for _, d in got["/planner/decision"]}
    beliefs = {(b["episode"], b["decision"]): b for _, b in got[BELIEF_TOPIC]}
    common = sorted(decisions.keys() & beliefs.keys())
    assert len(common) >= 5, (sorted(decisions), sorted(beliefs))
    for key in common:
        d, b = decisions[key], beliefs[key]
        assert d.header.frame_id == b["label"] == f"e{key[0]}/d{key[1]}"
        assert b["p_aggressive"] == pytest.approx([t.p_aggressive for t in d.targets])
        assert b["target_ids"] == [t.id for t in d.targets]
        assert all(0.0 <= p <= 1.0 for p in b["p_aggressive"])
        assert b["collision_rate"] == pytest.approx({p.name: p.collision_rate
                                                     for p in d.policies})
        assert set(b["collision_rate"]) <= {"pi_star", "pi1_rbinit", "pi2_rbinit"}
        assert b["chosen"] == d.chosen and d.chosen in ("pi_star", "pi1_rbinit", "pi2_rbinit",
                                                        "fallback")
        assert all(0.0 <= r <= 1.0 for r in b["collision_rate"].values())
    status = viewer_status()
    assert status is not None and int(status["port"]) == port and int(status["clients"]) >= 1
    assert int(status["forwarded./planner/decision"]) >= 10 and int(status["beliefs"]) >= 10
    assert not any(k.startswith("exceptions.") for k in status), status

    code = _stop(proc)
    text = "\n".join(lines)
    assert code == 130, text                            # Ctrl-C: stopped as asked
    assert "unexpected exceptions in node callbacks: 0" in text, text
    assert "nodes that did not stop cleanly" not in text, text


@needs_view
def test_viewer_survives_malformed_decisions(tmp_path: Path) -> None:
    """Bytes that are no PlannerDecision on /planner/decision: forwarded as they came, refused
    for the belief with a WARN problem (not an exception); a good decision after them still
    makes a belief, NaN estimates as null."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from contingency_msgs.msg import PlannerDecision, PolicyEstimate, TargetBelief
    from contingency_ros.ros import qos
    from contingency_ros.ros.runtime_env import prepare_environment

    port = free_port()
    domain = DOMAINS["alone"]
    proc, lines = _start([sys.executable, "-m", "viewer_node.main", "--ros-args",
                          "-p", f"port:={port}", "-p", "summary_period_s:=0.5"],
                         domain, tmp_path / "logs")
    client = _connect(port, proc, lines, 60.0)
    prepare_environment()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("test_viewer_probe", context=context)
    try:
        pub = node.create_publisher(PlannerDecision, "/planner/decision", qos.DECISION)
        end = time.monotonic() + 20.0
        while pub.get_subscription_count() < 1 and time.monotonic() < end:
            time.sleep(0.05)
        assert pub.get_subscription_count() >= 1, "\n".join(lines)
        with client:
            channels = client.wait_for_topics({"/planner/decision", "/diagnostics",
                                               BELIEF_TOPIC}, 20.0)
            decode = _decoders(channels)
            client.subscribe([channels[t] for t in ("/planner/decision", "/diagnostics",
                                                    BELIEF_TOPIC)])
            time.sleep(0.5)     # the subscriptions reach the server
            # CDR header, then bytes that are no PlannerDecision (whole 4-byte words: DDS pads
            # a serialized message to them).
            garbage = [b"\x00\x01\x00\x00" + b"\xff" * 40,
                       b"\x00\x01\x00\x00\x01\x00\x00\x00"]
            for g in garbage:
                pub.publish(g)
            good = PlannerDecision(episode=4, decision=2, chosen="pi_star", source="mirror")
            good.header.frame_id = "e4/d2"
            good.policies = [PolicyEstimate(name="pi_star", collision_rate=math.nan)]
            good.targets = [TargetBelief(id=1, p_aggressive=0.75)]
            pub.publish(good)
            raw: list[bytes] = []
            beliefs: list[dict[str, Any]] = []
            problems: dict[str, int] = {}
            exceptions: list[str] = []
            end = time.monotonic() + 30.0
            while time.monotonic() < end and not (beliefs and problems.get("bad_decision", 0)
                                                  >= len(garbage)):
                m = client.receive(0.5)
                if m is None:
                    continue
                if m.channel.topic == "/planner/decision":
                    raw.append(m.payload)
                elif m.channel.topic == BELIEF_TOPIC:
                    beliefs.append(decode[m.channel.id](m.payload))
                else:
                    for s in decode[m.channel.id](m.payload).status:
                        values = {kv.key: kv.value for kv in s.values}
                        if s.name == "viewer_node: bad_decision":
                            assert s.level == 1     # WARN
                            problems["bad_decision"] = int(values["count"])
                        elif s.name == "viewer_node: callback_exception":
                            exceptions.append(s.message)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert proc.poll() is None, "\n".join(lines)
    assert raw[:2] == garbage, raw[:2]       # forwarded byte for byte
    assert problems.get("bad_decision") == len(garbage), (problems, "\n".join(lines))
    assert len(beliefs) == 1 and beliefs[0]["label"] == "e4/d2"
    assert beliefs[0]["collision_rate"] == {"pi_star": None}
    assert beliefs[0]["p_aggressive"] == [0.75]
    assert not exceptions, exceptions
    assert _stop(proc) == 0, "\n".join(lines)
