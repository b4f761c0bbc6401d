"""No silent failures: an exception caught in a callback is counted per callback and published
as an ERROR ``<node>: callback_exception`` diagnostic naming it, apart from the WARN problems
of expected bad input; the system tests' fixture (``contingency_testing.stack.
unexpected_exceptions``, used by test/conftest.py) sees it. In one process, on a private domain:
a node with guarded callbacks, and a Probe listening to /diagnostics."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from std_msgs.msg import String

from contingency_msgs.msg import EpisodeEvent
from contingency_ros.ros import qos, topics
from contingency_ros.ros.diagnostics import CALLBACK_EXCEPTION, Diagnostics
from contingency_ros.ros.processes import node_environment
from contingency_ros.ros.runtime import guarded, report_exception
from contingency_testing.stack import Probe, unexpected_exceptions

DOMAIN = 152
TOPIC = "/failures_test/input"


class Buggy(Node):
    """Refuses "bad" as expected bad input (a WARN problem); raises on "boom" (a bug)."""

    def __init__(self, context: rclpy.context.Context) -> None:
        super().__init__("buggy_node", context=context)
        self.diag = Diagnostics(self)
        self.handled = 0
        self.create_subscription(String, TOPIC, guarded(self, self._on_input), qos.STATE)

    def _on_input(self, msg: String) -> None:
        if msg.data == "bad":
            self.diag.problem("bad_input", "refused 'bad'")
            return
        if msg.data == "boom":
            raise ZeroDivisionError("a bug")
        self.handled += 1


@pytest.fixture
def probe() -> Iterator[Probe]:
    p = Probe(DOMAIN)
    try:
        yield p
    finally:
        p.close()


def test_exception_is_an_error_naming_the_callback_bad_input_a_warning(probe: Probe) -> None:
    node = Buggy(probe.context)
    probe.monitor.executor_.add_node(node)
    try:
        for text in ("ok", "bad", "boom", "boom", "ok"):
            probe.publish(String(data=text), TOPIC, qos.STATE)
        m = probe.monitor
        assert probe.wait(lambda: node.handled == 2 and len(m.exceptions) == 2
                          and bool(m.problems("bad_input")), 15.0)
        assert node.diag.exceptions == {"_on_input": 2}
        assert node.diag.counts == {"bad_input": 1}
        errors = [s for _, s in m.exceptions]
        assert all(s.level == DiagnosticStatus.ERROR
                   and s.name == f"buggy_node: {CALLBACK_EXCEPTION}" for s in errors)
        assert "_on_input: ZeroDivisionError: a bug" in errors[0].message
        assert [{kv.key: kv.value for kv in s.values}["count"] for s in errors] == ["1", "2"]
        assert m.problems("bad_input")[0].level == DiagnosticStatus.WARN
        assert m.exception_counts() == {"buggy_node: _on_input": 2}
        # The summary carries the count per callback and turns ERROR.
        node.diag.summary(DiagnosticStatus.OK, "running", {})
        assert probe.wait(lambda: bool(m.problems("status")), 15.0)
        status = m.problems("status")[-1]
        assert status.level == DiagnosticStatus.ERROR
        assert {kv.key: kv.value for kv in status.values}["exceptions._on_input"] == "2"
        # What the system tests' fixture sees (and then it is reported: this test passes).
        found = unexpected_exceptions()
        assert len(found) == 2 and "ZeroDivisionError" in found[0]
        assert unexpected_exceptions() == []
    finally:
        probe.monitor.executor_.remove_node(node)
        node.destroy_node()


def test_exception_before_diagnostics_is_counted_and_logged(probe: Probe) -> None:
    node = Node("early_node", context=probe.context)
    try:
        try:
            raise KeyError("x")
        except KeyError as exc:
            report_exception(node, "on_wake", exc)
        assert node.__dict__["_early_exceptions"] == {"on_wake": 1}
    finally:
        node.destroy_node()


def test_guard_keeps_the_callback_signature(probe: Probe) -> None:
    """rclpy passes the message info to a callback of two parameters: the guard must not hide
    them (the recorder's raw callbacks rely on it)."""
    import inspect

    node = Node("sig_node", context=probe.context)
    try:
        def two(data: bytes, info: object) -> None: ...

        assert len(inspect.signature(guarded(node, two)).parameters) == 2
    finally:
        node.destroy_node()


def test_stack_summary_exits_1_on_a_reported_exception(probe: Probe, tmp_path: Path) -> None:
    """The launch file's observer (stack_summary) fails the run, as
    contingency-stack does, when a node reported an unexpected exception: after printing the
    summary with its count, it exits 1 (and `ros2 launch` then exits 1 too)."""
    script = Path(__file__).resolve().parents[1] / "scripts" / "nodes" / "stack_summary"
    proc = subprocess.Popen([sys.executable, str(script), "--episodes", "1"],
                            env=node_environment(DOMAIN, tmp_path), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        status = DiagnosticStatus(level=DiagnosticStatus.ERROR,
                                  name=f"buggy_node: {CALLBACK_EXCEPTION}",
                                  message="_on_input: ZeroDivisionError: a bug",
                                  values=[KeyValue(key="callback", value="_on_input"),
                                          KeyValue(key="count", value="1")])
        # Subscribers: this probe's monitor and stack_summary's.
        probe.publish(DiagnosticArray(status=[status]), topics.DIAGNOSTICS, qos.DIAGNOSTICS,
                      subscribers=2)
        probe.wait(lambda: False, 1.0)          # let the report arrive before the episode ends
        probe.publish(EpisodeEvent(episode=0, event=EpisodeEvent.EVENT_END, outcome="success"),
                      topics.EPISODE, qos.EPISODE, subscribers=2)
        out, err = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.communicate(timeout=15.0)
    unexpected_exceptions()                     # the probe saw the fake report too: expected
    assert proc.returncode == 1, (out, err)
    assert "unexpected exceptions in node callbacks: 1" in out
    assert "buggy_node: callback_exception: _on_input: ZeroDivisionError: a bug" in err
