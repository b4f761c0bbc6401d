"""The recorder's QoS: a publisher's offered QoS in the bag's terms (``offered_profile``), and
the QoS the recorder subscribes with (``RecordingQos``): reliable unless a publisher is best
effort, transient_local if every publisher is (the topic is latched), keep-last ``depth``."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from contingency_ros.bag.qos import INFINITE_NS, QosProfile


def duration_ns(d: Any) -> int:
    """An rclpy Duration's nanoseconds, clamped to [0, INFINITE_NS]."""
    return min(max(int(d.nanoseconds), 0), INFINITE_NS)


def policy_name(policy: Any, default: str) -> str:
    """A QoS policy enum's name in lower case (rmw's ``*_to_str`` spelling), else ``default``."""
    text = getattr(policy, "name", str(policy)).lower()
    return text if text else default


def offered_profile(info: Any) -> QosProfile:
    """A publisher's QoS from the graph (an rclpy ``TopicEndpointInfo``), in the bag's terms."""
    q = info.qos_profile
    history = policy_name(q.history, "unknown")
    return QosProfile(
        history=history if history in ("keep_last", "keep_all", "system_default") else "unknown",
        depth=int(q.depth), reliability=policy_name(q.reliability, "unknown"),
        durability=policy_name(q.durability, "unknown"), deadline_ns=duration_ns(q.deadline),
        lifespan_ns=duration_ns(q.lifespan), liveliness=policy_name(q.liveliness, "unknown"),
        liveliness_lease_duration_ns=duration_ns(q.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions))


@dataclass(frozen=True)
class RecordingQos:
    """The recorder's subscription to one topic, matched to what its publishers offer."""

    latched: bool
    reliable: bool
    depth: int
    publishers: int

    @classmethod
    def matching(cls, offered: Sequence[QosProfile], depth: int) -> RecordingQos:
        return cls(latched=all(p.durability == "transient_local" for p in offered),
                   reliable=all(p.reliability != "best_effort" for p in offered),
                   depth=depth, publishers=len(offered))

    def profile(self) -> QoSProfile:
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.depth,
            reliability=(ReliabilityPolicy.RELIABLE if self.reliable
                         else ReliabilityPolicy.BEST_EFFORT),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if self.latched
                        else DurabilityPolicy.VOLATILE))

    def describe(self) -> str:
        """As the recorder logs it: ``latched, reliable, 2 publisher(s)``."""
        return (f"{'latched, ' if self.latched else ''}"
                f"{'reliable' if self.reliable else 'best effort'}, "
                f"{self.publishers} publisher(s)")
