"""recorder_node: every episode of the stack to its own rosbag2-compatible MCAP file.

It subscribes raw (serialized bytes, never decoded) to every topic in the graph (or to the
``topics`` parameter's list) as topics appear, with the QoS their publishers offer (reliable
unless one is best effort, transient_local if all are: ``contingency_ros.ros.recorder_qos``),
and hands the bytes to ``contingency_ros.ros.recorder_session.RecorderSession``, which files
each into its episode's file. The ``/sim/episode`` events split the recording (the routing
rules are ``contingency_ros.ros.episode_routing.EpisodeRouter``'s):

* ``start`` k opens ``<date>_e<k>_s<seed>.recording.mcap`` and writes into it the latest message
  of every latched topic seen so far (policy descriptions and weights, the planner's policy
  set), stamped with the start, so that each file stands alone; not a labelled one (the
  latched ``/sim/ground_truth``): that belongs to the episode its label names, and is filed
  by its label when it arrives;
* a message goes to the file of the episode its label (``e<k>/d<j>``, ``contingency_ros.bag.
  labels``) names while that file is open, else to the latest episode's file; before the first
  start it is counted as outside any episode and not written (latched topics are kept);
* ``end`` k writes the event; the file stays open ``close_grace_s`` for the last messages of
  other processes, then is closed and renamed ``..._<outcome>.mcap``. An episode whose events
  came from the latched history (no message of a volatile topic in between) leaves no file.

Every ``flush_period_s`` the chunk being filled is finished and handed to the OS, so a
SIGKILLed recorder loses at most that much; SIGINT/SIGTERM closes every open file cleanly
(``..._incomplete.mcap`` for an episode not ended). Counts (messages, drops: write failures;
label gaps: decisions missing on a labelled per-decision topic) go to /diagnostics and the log.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.topic_endpoint_info import TopicEndpointInfo

from contingency_ros.bag.errors import BagError
from contingency_ros.bag.labels import label_reader
from contingency_ros.bag.msgdefs import MessageDefinitions, message_class
from contingency_ros.bag.writer import COMPRESSIONS
from contingency_ros.ros.diagnostics import OK, WARN, Diagnostics
from contingency_ros.ros.message_info import source_timestamp_ns, subscribe_with_info
from contingency_ros.ros.recorder_events import EPISODE_TOPIC
from contingency_ros.ros.recorder_files import EpisodeFile, RecordingFolder
from contingency_ros.ros.recorder_qos import RecordingQos, offered_profile
from contingency_ros.ros.recorder_session import RecorderSession
from contingency_ros.ros.recorder_topics import DEFAULT_EXCLUDE, TopicSelection, TopicState
from contingency_ros.ros.runtime import declare, describe, guarded

__all__ = ["RecorderNode", "TopicState"]


class RecorderNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("recorder_node", **kwargs)
        self._declare_parameters()
        self.output_dir.mkdir(parents=True, exist_ok=True)
        self.definitions = MessageDefinitions()
        self.diag = Diagnostics(self)
        folder = RecordingFolder(self.output_dir, self.file_prefix, self.definitions,
                                 self.chunk_size_bytes, self.compression,
                                 self.get_fully_qualified_name())
        self.session = RecorderSession(
            folder, split_episodes=self.split_episodes, close_grace_s=self.close_grace_s,
            flush_period_s=self.flush_period_s, repeat_latched=self.repeat_latched,
            problem=self.diag.problem, log=self.get_logger().info)
        now = time.monotonic()
        self.next_discovery = now
        self.next_summary = now + self.diagnostics_period_s
        if not self.split_episodes:
            self.session.open_run(time.time(), time.monotonic())
        self._discover()
        split = "one file per episode" if self.split_episodes else "one file"
        self.get_logger().info(
            f"recording {self.selection.describe()} into {self.output_dir} ({split}, "
            f"{self.compression} chunks of {self.chunk_size_bytes} B, flushed every "
            f"{self.flush_period_s:g} s)")

    # ------------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        self.output_dir = Path(declare(self, "output_dir", "bags", describe(
            "Folder the .mcap files are written to (created if missing).",
            read_only=True))).expanduser()
        topics = self.declare_parameter("topics", Parameter.Type.STRING_ARRAY, describe(
            "Topics to record; unset or empty = every topic in the graph except those matching "
            "exclude_regex.", read_only=True)).value
        exclude = declare(self, "exclude_regex", DEFAULT_EXCLUDE, describe(
            "Topics not recorded when recording every topic (Python regex, searched).",
            read_only=True))
        self.selection = TopicSelection(topics, exclude)
        self.split_episodes: bool = declare(self, "split_episodes", True, describe(
            f"One file per episode, split on {EPISODE_TOPIC}; false = one file for the run.",
            read_only=True))
        self.file_prefix: str = declare(self, "file_prefix", "", describe(
            "Prefix of every file name.", read_only=True))
        self.compression: str = declare(self, "compression", "zstd", describe(
            "Chunk compression.", read_only=True, choices=sorted(COMPRESSIONS)),
            choices=sorted(COMPRESSIONS))
        self.chunk_size_bytes: int = declare(self, "chunk_size_bytes", 1 << 20, describe(
            "Uncompressed bytes per chunk before it is finished.", read_only=True,
            int_range=(1024, 1 << 30)))
        self.flush_period_s: float = declare(self, "flush_period_s", 1.0, describe(
            "Wall seconds a chunk may stay open: what a SIGKILL can lose at most.",
            read_only=True, float_range=(0.01, 3600.0)))
        self.close_grace_s: float = declare(self, "close_grace_s", 1.0, describe(
            "Wall seconds an episode's file stays open after its end event, for the last "
            "messages of other processes.", read_only=True, float_range=(0.0, 60.0)))
        self.queue_depth: int = declare(self, "queue_depth", 1000, describe(
            "History depth of each subscription (messages DDS holds while the recorder is "
            "busy).", read_only=True, int_range=(1, 100000)))
        self.discovery_period_s: float = declare(self, "discovery_period_s", 0.5, describe(
            "Wall seconds between looks for new topics.", read_only=True,
            float_range=(0.01, 60.0)))
        self.diagnostics_period_s: float = declare(self, "diagnostics_period_s", 1.0, describe(
            "Wall seconds between status summaries on /diagnostics.", read_only=True,
            float_range=(0.05, 3600.0)))
        self.repeat_latched: bool = declare(self, "repeat_latched", True, describe(
            "Write the latest message of every latched topic at the start of each episode's "
            "file (not a labelled one: it goes to its episode's file by its label).",
            read_only=True))

    # ------------------------------------------------------------------------- discovery
    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if not self.selection.is_new(topic, self.topics):
                continue
            why = self.selection.type_problem(types)
            if why is not None:
                self._skip(topic, why)
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue        # only subscribers so far: wait for a publisher's QoS
            self._subscribe(topic, types[0], infos)

    def _skip(self, topic: str, why: str) -> None:
        self.selection.skip(topic, why)
        self.diag.problem("topic_skipped", f"not recording {topic}: {why}",
                          values={"topic": topic})

    def _subscribe(self, topic: str, type_name: str, infos: list[TopicEndpointInfo]) -> None:
        try:
            msg_type = message_class(type_name)
            schema = self.definitions.schema_text(type_name)
            type_hash = self.definitions.type_hash(type_name)
        except BagError as exc:
            self._skip(topic, str(exc))
            return
        offered = [offered_profile(i) for i in infos]
        qos = RecordingQos.matching(offered, self.queue_depth)
        st = TopicState(topic, type_name, offered, type_hash,
                        label_reader(type_name, schema), qos.latched)
        if topic == EPISODE_TOPIC and self.split_episodes:
            callback = self._episode_callback(st)
            self.session.router.subscribed_to_events(time.monotonic())
        else:
            callback = self._message_callback(st)
        # With the message info: a bag's publish_time is the publisher's source timestamp,
        # as rosbag2 writes it (log_time is the receive time).
        st.subscription = subscribe_with_info(
            self, msg_type, topic, guarded(self, callback, f"{callback.__name__}({topic})"),
            qos.profile(), raw=True)
        self.topics[topic] = st
        self.get_logger().info(f"recording {topic} [{type_name}] ({qos.describe()})")

    # ------------------------------------------------------------------------- callbacks
    def _message_callback(self, st: TopicState) -> Any:
        def on_message(data: bytes, info: dict[str, Any] | None = None) -> None:
            now = time.time_ns()
            self.session.message(st, data, now, source_timestamp_ns(info, now),
                                 time.monotonic())
        return on_message

    def _episode_callback(self, st: TopicState) -> Any:
        def on_event(data: bytes, info: dict[str, Any] | None = None) -> None:
            now = time.time_ns()
            self.session.event(st, data, now, source_timestamp_ns(info, now), time.monotonic())
        return on_event

    # -------------------------------------------------------------------------- the loop
    def wake_timeout_s(self) -> float:
        return min(self.next_discovery, self.next_summary, self.session.wake_at()) - \
            time.monotonic()

    def on_wake(self) -> None:
        now = time.monotonic()
        self.session.on_wake(now)
        if now >= self.next_discovery:
            self.next_discovery = now + self.discovery_period_s
            self._discover()
        if now >= self.next_summary:
            self.next_summary = now + self.diagnostics_period_s
            self.diag.summary(WARN if self.session.dropped else OK, self.session.status_text(),
                              self.session.counters())

    @property
    def topics(self) -> dict[str, TopicState]:
        """The recorded topics, by name."""
        return self.session.topics

    @property
    def files(self) -> dict[int | None, EpisodeFile]:
        """The open files, by episode."""
        return self.session.files

    @property
    def current(self) -> EpisodeFile | None:
        """The file of the latest episode started (or the run's)."""
        return self.session.current

    def counters(self) -> dict[str, object]:
        return self.session.counters()

    @property
    def episode_subscribed_at(self) -> float | None:
        return self.session.router.events_subscribed_at

    @episode_subscribed_at.setter
    def episode_subscribed_at(self, now: float) -> None:
        self.session.router.subscribed_to_events(now)

    def destroy_node(self) -> None:
        """Close every open file (SIGINT/SIGTERM path): an episode that ended gets its outcome,
        one still running ``incomplete``."""
        self.session.close_all(time.monotonic())
        super().destroy_node()
