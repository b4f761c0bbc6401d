"""``subscribe_with_info``: a raw subscription's callback gets the publisher's source timestamp
under both executors the stack uses (EventsExecutor passes ``(msg, info)`` as one tuple, which
a plain two-argument callback cannot take), so a recorded bag's publish_time is the publisher's,
as rosbag2 writes it."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from contingency_ros.ros.message_info import source_timestamp_ns, split_call, subscribe_with_info


def test_split_call_and_source_timestamp() -> None:
    info = {"source_timestamp": 123, "received_timestamp": 456}
    assert split_call((b"x", info)) == (b"x", info)
    assert split_call(((b"x", info),)) == (b"x", info)
    with pytest.raises(TypeError, match="expected the message and its info"):
        split_call((b"x",))
    assert source_timestamp_ns(info, 9) == 123
    assert source_timestamp_ns({"source_timestamp": 0}, 9) == 9     # an RMW without it
    assert source_timestamp_ns(None, 9) == 9


@pytest.mark.parametrize(("executor", "domain"), [("events", 207), ("single", 208)])
def test_raw_subscription_gets_the_source_timestamp(executor: str, domain: int, tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "ros_logs"))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    got: list[tuple[Any, dict[str, Any], int]] = []
    try:
        node = rclpy.create_node("message_info_test", context=ctx)
        ex = EventsExecutor(context=ctx) if executor == "events" else SingleThreadedExecutor(
            context=ctx)
        try:
            subscribe_with_info(node, String, "/info_test",
                                lambda m, i: got.append((m, i, time.time_ns())), 10, raw=True)
            pub = node.create_publisher(String, "/info_test", 10)
            ex.add_node(node)
            before = time.time_ns()
            deadline = time.monotonic() + 10.0
            while len(got) < 3 and time.monotonic() < deadline:
                pub.publish(String(data=f"m{len(got)}"))
                ex.spin_once(timeout_sec=0.05)
        finally:
            ex.shutdown()
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert len(got) >= 3, got
    for data, info, received_ns in got:
        assert isinstance(data, bytes)
        assert deserialize_message(data, String).data.startswith("m")
        # The publisher's stamp: after the loop began, before this process took the message.
        assert before <= info["source_timestamp"] <= info["received_timestamp"] <= received_ns
