"""Diagnostics of a node on /diagnostics: problems published as they happen, plus a periodic
summary with counters. Each problem is also logged (throttled per kind).

Two kinds of trouble, kept apart: a *problem* is expected, handled bad input (a malformed
message from another node, refused: WARN, or a fault the node copes with); an exception caught
in a callback is a bug (``exception``: ERROR status ``"<node>: callback_exception"`` naming the
callback, counted per callback). Tests and ``contingency-stack`` treat any of the latter as a
failure."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Mapping

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from . import qos
from .topics import DIAGNOSTICS

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
CALLBACK_EXCEPTION = "callback_exception"     # the kind of an unexpected exception's status


class Diagnostics:
    """``problem(kind, text)`` reports one bad input or fault; ``summary(...)`` the node's state.

    Status names are ``"<node>: <kind>"``; ``kind`` is a short token (``bad_observation``,
    ``refused_weights``...) that tests and tools can match on.
    """

    LOG_EVERY_S = 2.0

    def __init__(self, node: Node, stamp: Callable[[], Time] | None = None) -> None:
        self._node = node
        # The sim, which is the clock, stamps with its own simulated time.
        self._stamp = stamp or (lambda: node.get_clock().now().to_msg())
        self._name = node.get_name()
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, qos.DIAGNOSTICS)
        self.counts: Counter[str] = Counter()
        self.exceptions: Counter[str] = Counter()     # callback name -> exceptions caught
        self._last_log: dict[str, float] = {}

    def _publish(self, statuses: list[DiagnosticStatus]) -> None:
        msg = DiagnosticArray(status=statuses)
        msg.header.stamp = self._stamp()
        self._pub.publish(msg)

    def status(self, level: int, kind: str, text: str,
               values: Mapping[str, object] | None = None) -> DiagnosticStatus:
        return DiagnosticStatus(
            level=level, name=f"{self._name}: {kind}", message=text[:500],
            hardware_id=self._node.get_fully_qualified_name(),
            values=[KeyValue(key=str(k), value=str(v)) for k, v in (values or {}).items()])

    def problem(self, kind: str, text: str, level: int = WARN,
                values: Mapping[str, object] | None = None) -> None:
        """Count, log (at most every LOG_EVERY_S per kind) and publish one problem."""
        self.counts[kind] += 1
        now = time.monotonic()
        if now - self._last_log.get(kind, -1e9) >= self.LOG_EVERY_S:
            self._last_log[kind] = now
            logger = self._node.get_logger()
            suffix = f" ({self.counts[kind]} so far)" if self.counts[kind] > 1 else ""
            # One call site per severity: rclpy refuses a call site that changes severity.
            if level == ERROR:
                logger.error(f"{kind}: {text}{suffix}")
            else:
                logger.warning(f"{kind}: {text}{suffix}")
        self._publish([self.status(level, kind, text, {"count": self.counts[kind],
                                                        **(values or {})})])

    def exception(self, callback: str, exc: BaseException, trace: str) -> None:
        """Count, log (the traceback at most every LOG_EVERY_S per callback) and publish one
        unexpected exception caught in ``callback``."""
        self.exceptions[callback] += 1
        n = self.exceptions[callback]
        now = time.monotonic()
        key = f"{CALLBACK_EXCEPTION}:{callback}"
        if now - self._last_log.get(key, -1e9) >= self.LOG_EVERY_S:
            self._last_log[key] = now
            self._node.get_logger().error(f"unexpected exception #{n} in {callback}:\n{trace}")
        self._publish([self.status(ERROR, CALLBACK_EXCEPTION,
                                   f"{callback}: {type(exc).__name__}: {exc}",
                                   {"callback": callback, "count": n,
                                    "exception": type(exc).__name__})])

    def summary(self, level: int, text: str, values: Mapping[str, object]) -> None:
        dropped = {f"problems.{k}": n for k, n in sorted(self.counts.items())}
        failed = {f"exceptions.{k}": n for k, n in sorted(self.exceptions.items())}
        if failed:
            level = max(level, ERROR)
            text = f"{text}; {sum(self.exceptions.values())} unexpected exception(s) in callbacks"
        self._publish([self.status(level, "status", text, {**values, **dropped, **failed})])
