"""The recorder's topics: which topics of the graph it records (``topics`` list or every topic
not matching ``exclude_regex``), which it refuses and why, and the state it keeps per recorded
topic (message count, the latest message of a latched topic, the last decision label seen and
the decisions missing after it). Plain classes: ``recorder_node`` asks the graph and subscribes.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from contingency_ros.bag.labels import LabelReader
from contingency_ros.bag.qos import QosProfile

from .runtime import ParameterError

DEFAULT_EXCLUDE = r"^/(rosout|parameter_events)$"

Label = tuple[int, int]         # (episode, decision)


@dataclass
class TopicState:
    """One recorded topic: its type, the QoS its publishers offered, its label reader (None:
    unlabelled) and whether it is latched (every publisher transient_local)."""

    name: str
    type: str
    offered: list[QosProfile]
    type_hash: str
    labeler: LabelReader | None
    latched: bool
    received: int = 0
    last_data: bytes | None = None          # latest message of a latched topic
    last_publish_ns: int | None = None      # ... and its publisher's source timestamp
    last_label: Label | None = None
    label_gaps: int = 0
    subscription: Any = None

    def received_message(self, data: bytes, published_ns: int) -> None:
        """Count a message; a latched topic keeps it (repeated at each episode's start)."""
        self.received += 1
        if self.latched:
            self.last_data, self.last_publish_ns = data, published_ns

    def note_decision(self, label: Label) -> int:
        """Record decision ``label``; the decisions missing between the last one of the same
        episode and it (counted in ``label_gaps``). A label older than the last is no gap and
        leaves the last one as it is."""
        last = self.last_label
        missing = 0
        if last is not None and label[0] == last[0] and label[1] > last[1] + 1:
            missing = label[1] - last[1] - 1
            self.label_gaps += missing
        if last is None or label > last:
            self.last_label = label
        return missing

    def start_repeat(self) -> bytes | None:
        """The message written at the start of each episode's file: the latest of a latched
        topic, unless it is labelled with an episode (it belongs to that episode's file)."""
        data = self.last_data
        if not self.latched or data is None:
            return None
        return data if self.labeler is None or self.labeler(data) is None else None


class TopicSelection:
    """Which topics are recorded: those of ``topics`` (empty entries ignored) if any, else every
    topic that ``exclude`` (a Python regex, searched; empty: none) does not match. Topics refused
    for good are kept with the reason (``skip``) and not looked at again."""

    def __init__(self, topics: Sequence[str] | None, exclude: str) -> None:
        self.topic_list: list[str] = [t for t in (topics or []) if t]
        try:
            self.exclude = re.compile(exclude) if exclude else None
        except re.error as exc:
            raise ParameterError(f"parameter 'exclude_regex' = {exclude!r}: {exc}") from None
        self.skipped: dict[str, str] = {}       # topic -> why it is not recorded

    def wanted(self, topic: str) -> bool:
        if self.topic_list:
            return topic in self.topic_list
        return self.exclude is None or not self.exclude.search(topic)

    def is_new(self, topic: str, recorded: dict[str, TopicState]) -> bool:
        """Wanted, and neither recorded nor refused yet."""
        return topic not in recorded and topic not in self.skipped and self.wanted(topic)

    @staticmethod
    def type_problem(types: Sequence[str]) -> str | None:
        """Why a topic with these types cannot be recorded (None: it can)."""
        return None if len(types) == 1 else f"published with several types {list(types)}"

    def skip(self, topic: str, why: str) -> None:
        self.skipped[topic] = why

    def describe(self) -> str:
        return "every topic" if not self.topic_list else ", ".join(self.topic_list)
