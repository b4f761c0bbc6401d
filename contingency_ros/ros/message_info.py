"""Subscriptions whose callback also gets the message info (the publisher's source timestamp,
the receive time, sequence numbers), under every executor the stack uses.

rclpy gives ``callback(msg, info)`` to a callback that takes two arguments
(``Subscription.CallbackType.WithMessageInfo``, chosen from its signature). The Jazzy
``EventsExecutor`` (rclpy 7.1, C++) calls such a callback with the ``(msg, info)`` tuple as its
one argument instead, so a two-argument callback fails there ("SystemError: null argument to
internal routine" out of ``spin_once``). ``subscribe_with_info`` registers a variadic receiver
marked WithMessageInfo that accepts both call forms and hands ``(msg, info)`` on.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.subscription import Subscription

InfoCallback = Callable[[Any, dict[str, Any]], None]


def source_timestamp_ns(info: dict[str, Any] | None, default_ns: int) -> int:
    """The publisher's source timestamp (ns, its system clock) from a message info, or
    ``default_ns`` without one (no info, or the RMW gives 0)."""
    stamp = info.get("source_timestamp") if isinstance(info, dict) else None
    return int(stamp) if isinstance(stamp, int) and stamp > 0 else default_ns


def split_call(args: tuple[Any, ...]) -> tuple[Any, dict[str, Any]]:
    """``(msg, info)`` from either call form: ``(msg, info)`` (rclpy's executors) or
    ``((msg, info),)`` (EventsExecutor)."""
    if len(args) == 2:
        return args[0], args[1]
    if len(args) == 1 and isinstance(args[0], tuple) and len(args[0]) == 2:
        return args[0][0], args[0][1]
    raise TypeError(f"a subscription callback got {len(args)} argument(s), expected the "
                    "message and its info")


def subscribe_with_info(node: Node, msg_type: Any, topic: str, callback: InfoCallback,
                        qos: QoSProfile | int, *, raw: bool = False) -> Subscription:
    """``node.create_subscription`` whose ``callback(msg, info)`` gets the message info
    (``info["source_timestamp"]``: ns) under SingleThreadedExecutor and EventsExecutor alike."""

    def receive(*args: Any) -> None:
        msg, info = split_call(args)
        callback(msg, info)

    sub = node.create_subscription(msg_type, topic, receive, qos, raw=raw)
    # The signature of `receive` reads as message-only to rclpy; both executors then pass the
    # info only when this says so.
    sub._callback_type = Subscription.CallbackType.WithMessageInfo
    return sub
