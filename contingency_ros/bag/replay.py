"""``replay``: republish a bag's messages on their topics, at the recorded pace scaled by
``rate``, like ``ros2 bag play``. The only part of the bag library that needs rclpy; it is
imported when ``replay`` runs, never at import time.

Each topic gets a publisher of its recorded type, offering what the recording's publishers
offered (reliable unless one was best effort; transient_local if all were, so latched topics
stay latched). Messages go out as recorded bytes (no decoding). ``/clock``:

* ``recorded`` (the default when the bag has ``/clock``): republished as recorded. The stack's
  ``/clock`` is sim time, the time its messages are stamped with, so nodes with
  ``use_sim_time`` follow the replay as they followed the run.
* ``bag``: like ``ros2 bag play --clock``: ``/clock`` carries the bag's log (receive) time,
  published at ``clock_hz``; a recorded ``/clock`` is not republished.
* ``none``: no ``/clock`` at all.
"""

from __future__ import annotations

import heapq
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import BagError
from .msgdefs import message_class
from .reader import ChannelInfo, RawMessage, inspect, iter_messages

CLOCK_TOPIC = "/clock"
CLOCK_MODES = ("auto", "recorded", "bag", "none")


@dataclass(frozen=True)
class ReplayReport:
    messages: int
    topics: dict[str, int]
    clock_messages: int
    wall_s: float
    bag_span_s: float


def _merged(paths: Sequence[Path], topics: set[str] | None) -> Iterator[RawMessage]:
    streams = [iter_messages(p, topics & {c.topic for c in inspect(p).channels.values()}
                             if topics is not None else None) for p in paths]
    return heapq.merge(*streams, key=lambda m: m.log_time_ns)


def publisher_qos(ch: ChannelInfo) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    offered = ch.qos_profiles()
    reliable = all(p.reliability != "best_effort" for p in offered)
    latched = bool(offered) and all(p.durability == "transient_local" for p in offered)
    depth = max([p.depth for p in offered if p.history == "keep_last"] + [1 if latched else 100])
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


def replay(paths: Sequence[str | Path], *, rate: float = 1.0,
           topics: Sequence[str] | None = None, clock: str = "auto", clock_hz: float = 40.0,
           delay_s: float = 0.5, wait_subscribers_s: float = 0.0,
           node_name: str = "contingency_bag_replay",
           stop: Callable[[], bool] = lambda: False,
           progress: Callable[[str], None] | None = None) -> ReplayReport:
    """Republish ``paths`` (merged in log-time order) from a node in a context of its own,
    created and shut down here; ``stop()`` is polled to end early. With
    ``wait_subscribers_s``, first wait (up to that long) until every topic has a subscriber;
    then ``delay_s`` more."""
    if not rate > 0:
        raise BagError(f"--rate must be > 0, got {rate}")
    if clock not in CLOCK_MODES:
        raise BagError(f"--clock must be one of {CLOCK_MODES}, got {clock!r}")
    files = [Path(p) for p in paths]
    channels: dict[str, ChannelInfo] = {}
    for p in files:
        for ch in inspect(p).channels.values():
            channels.setdefault(ch.topic, ch)
    wanted = set(topics) if topics else None
    if wanted is not None and not wanted <= set(channels):
        raise BagError(f"no topic {', '.join(sorted(wanted - set(channels)))} in the bag "
                       f"(topics: {', '.join(sorted(channels))})")
    if clock == "auto":
        clock = "recorded" if CLOCK_TOPIC in channels else "bag"
    selected = {t for t in channels if wanted is None or t in wanted}
    if clock != "recorded":
        selected.discard(CLOCK_TOPIC)
    if not selected and clock != "bag":
        raise BagError("nothing to replay")

    import rclpy
    from rclpy.duration import Duration
    from rclpy.experimental import EventsExecutor
    from rosgraph_msgs.msg import Clock

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(node_name, context=context)
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    counts = dict.fromkeys(sorted(selected), 0)
    clock_count = 0
    t_wall0 = time.monotonic()
    span = 0.0
    try:
        pubs = {t: node.create_publisher(message_class(channels[t].type), t,
                                         publisher_qos(channels[t])) for t in selected}
        clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, 10) if clock == "bag" else None
        period = 1.0 / clock_hz if clock_hz > 0 else 0.0
        if wait_subscribers_s > 0:
            give_up = time.monotonic() + wait_subscribers_s
            while (any(p.get_subscription_count() < 1 for p in pubs.values())
                   and time.monotonic() < give_up and not stop()):
                executor.spin_once(timeout_sec=0.02)
            lonely = sorted(t for t, p in pubs.items() if p.get_subscription_count() < 1)
            if lonely and progress is not None:
                progress(f"no subscriber after {wait_subscribers_s:g} s on {', '.join(lonely)}")
        deadline = time.monotonic() + delay_s
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=max(0.0, min(0.05, deadline - time.monotonic())))
        t_wall0 = time.monotonic()
        t_bag0: int | None = None
        next_clock = t_wall0
        clock_msg = Clock()
        for msg in _merged(files, selected):
            if stop():
                break
            if t_bag0 is None:
                t_bag0 = msg.log_time_ns
            target = t_wall0 + (msg.log_time_ns - t_bag0) / 1e9 / rate
            while True:
                now = time.monotonic()
                if clock_pub is not None and period and now >= next_clock:
                    bag_ns = t_bag0 + int((now - t_wall0) * rate * 1e9)
                    clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(bag_ns, 1_000_000_000)
                    clock_pub.publish(clock_msg)
                    clock_count += 1
                    next_clock += period
                wait = target - now
                if wait <= 0 or stop():
                    break
                nxt = min(target, next_clock) if clock_pub is not None and period else target
                time.sleep(max(0.0, min(0.05, nxt - now)))
            pubs[msg.topic].publish(msg.data)
            counts[msg.topic] += 1
            span = (msg.log_time_ns - t_bag0) / 1e9
            if progress is not None and sum(counts.values()) % 1000 == 0:
                progress(f"{sum(counts.values())} messages, bag time +{span:.1f} s")
        # Let reliable subscribers take the last messages before the publishers go.
        for pub in pubs.values():
            pub.wait_for_all_acked(Duration(seconds=2.0))
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return ReplayReport(messages=sum(counts.values()), topics=counts,
                        clock_messages=clock_count, wall_s=time.monotonic() - t_wall0,
                        bag_span_s=span)
