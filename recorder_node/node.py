"""recorder_node: every episode of the stack to its own rosbag2-compatible MCAP file.

It subscribes raw (serialized bytes, never decoded) to every topic in the graph (or to the
``topics`` parameter's list) as topics appear, with the QoS their publishers offer (reliable
unless one is best effort, transient_local if all are), and hands the bytes to
``contingency_ros.bag.writer.BagWriter``. The ``/sim/episode`` events split the recording (the
rules are ``contingency_ros.ros.episode_routing.EpisodeRouter``'s; this node does the writing):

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

import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.topic_endpoint_info import TopicEndpointInfo

from contingency_ros.bag import naming
from contingency_ros.bag.errors import BagError
from contingency_ros.bag.labels import LabelReader, label_reader
from contingency_ros.bag.msgdefs import MessageDefinitions, message_class
from contingency_ros.bag.qos import INFINITE_NS, QosProfile
from contingency_ros.bag.writer import COMPRESSIONS, BagWriter
from contingency_ros.ros.diagnostics import OK, WARN, Diagnostics
from contingency_ros.ros.episode_routing import PENDING_HOLD_S, EpisodeEntry, EpisodeRouter
from contingency_ros.ros.message_info import source_timestamp_ns, subscribe_with_info
from contingency_ros.ros.runtime import ParameterError, declare, describe, guarded

EPISODE_TOPIC = "/sim/episode"
DEFAULT_EXCLUDE = r"^/(rosout|parameter_events)$"


def episode_event_fields(type_name: str, data: bytes) -> tuple[str, int, int | None, str]:
    """(event, episode, seed or None, outcome or "ended") of a serialized /sim/episode message:
    a contingency_msgs/EpisodeEvent, or the JSON in a std_msgs/String that older stacks sent.
    Raises ValueError (or KeyError, TypeError, RuntimeError...) when it is neither."""
    if type_name == "std_msgs/msg/String":
        event = json.loads(data[8:].rstrip(b"\x00").decode("utf-8"))
        seed = event.get("seed")
        return (str(event["event"]), int(event["episode"]),
                seed if isinstance(seed, int) else None, str(event.get("outcome", "ended")))
    msg = deserialize_message(data, message_class(type_name))
    return str(msg.event), int(msg.episode), int(msg.seed), str(msg.outcome) or "ended"


def _ns(d: Duration) -> int:
    return min(max(int(d.nanoseconds), 0), INFINITE_NS)


def offered_profile(info: TopicEndpointInfo) -> QosProfile:
    """A publisher's QoS from the graph, in the bag's terms."""
    q = info.qos_profile

    def name(policy: Any, default: str) -> str:
        text = getattr(policy, "name", str(policy)).lower()
        return text if text else default

    history = name(q.history, "unknown")
    return QosProfile(
        history=history if history in ("keep_last", "keep_all", "system_default") else "unknown",
        depth=int(q.depth), reliability=name(q.reliability, "unknown"),
        durability=name(q.durability, "unknown"), deadline_ns=_ns(q.deadline),
        lifespan_ns=_ns(q.lifespan), liveliness=name(q.liveliness, "unknown"),
        liveliness_lease_duration_ns=_ns(q.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions))


@dataclass
class TopicState:
    name: str
    type: str
    offered: list[QosProfile]
    type_hash: str
    labeler: LabelReader | None
    latched: bool
    received: int = 0
    last_data: bytes | None = None          # latest message of a latched topic
    last_publish_ns: int | None = None      # ... and its publisher's source timestamp
    last_label: tuple[int, int] | None = None
    label_gaps: int = 0
    subscription: Any = None


@dataclass
class EpisodeFile(EpisodeEntry):
    """One episode's file: its routing state (``EpisodeEntry``: messages of volatile topics,
    end time and outcome, whether it may be latched history) and its writer."""

    base: str
    writer: BagWriter
    chunk_open_since: float | None = None
    dropped: int = 0
    label_gaps: int = 0
    topics: set[str] = field(default_factory=set)


class RecorderNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("recorder_node", **kwargs)
        self._declare_parameters()
        self.output_dir.mkdir(parents=True, exist_ok=True)
        self.definitions = MessageDefinitions()
        self.diag = Diagnostics(self)
        self.topics: dict[str, TopicState] = {}
        self.skipped: dict[str, str] = {}       # topic -> why it is not recorded
        # Which file each message goes to; messages waiting for their episode's start are
        # (topic, bytes, receive time, publisher's source timestamp), in ns.
        self.router: EpisodeRouter[EpisodeFile, tuple[TopicState, bytes, int, int]] = \
            EpisodeRouter(self.split_episodes, max(self.close_grace_s, PENDING_HOLD_S))
        self.closed_files: list[Path] = []
        self.dropped = 0
        self.messages_written = 0
        now = time.monotonic()
        self.next_discovery = now
        self.next_summary = now + self.diagnostics_period_s
        if not self.split_episodes:
            self._open(None, None, time.time())
        self._discover()
        what = "every topic" if not self.topic_list else ", ".join(self.topic_list)
        split = "one file per episode" if self.split_episodes else "one file"
        self.get_logger().info(
            f"recording {what} into {self.output_dir} ({split}, {self.compression} chunks of "
            f"{self.chunk_size_bytes} B, flushed every {self.flush_period_s:g} s)")

    # ------------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        self.output_dir = Path(declare(self, "output_dir", "bags", describe(
            "Folder the .mcap files are written to (created if missing).",
            read_only=True))).expanduser()
        topics = self.declare_parameter("topics", Parameter.Type.STRING_ARRAY, describe(
            "Topics to record; unset or empty = every topic in the graph except those matching "
            "exclude_regex.", read_only=True)).value
        self.topic_list: list[str] = [t for t in (topics or []) if t]
        exclude = declare(self, "exclude_regex", DEFAULT_EXCLUDE, describe(
            "Topics not recorded when recording every topic (Python regex, searched).",
            read_only=True))
        try:
            self.exclude = re.compile(exclude) if exclude else None
        except re.error as exc:
            raise ParameterError(f"parameter 'exclude_regex' = {exclude!r}: {exc}") from None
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
    def _wanted(self, topic: str) -> bool:
        if self.topic_list:
            return topic in self.topic_list
        return self.exclude is None or not self.exclude.search(topic)

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.topics or topic in self.skipped or not self._wanted(topic):
                continue
            if len(types) != 1:
                self._skip(topic, f"published with several types {types}")
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue        # only subscribers so far: wait for a publisher's QoS
            self._subscribe(topic, types[0], infos)

    def _skip(self, topic: str, why: str) -> None:
        self.skipped[topic] = why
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
        latched = all(p.durability == "transient_local" for p in offered)
        reliable = all(p.reliability != "best_effort" for p in offered)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.queue_depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                        else DurabilityPolicy.VOLATILE))
        st = TopicState(topic, type_name, offered, type_hash,
                        label_reader(type_name, schema), latched)
        if topic == EPISODE_TOPIC and self.split_episodes:
            callback = self._episode_callback(st)
            self.router.subscribed_to_events(time.monotonic())
        else:
            callback = self._message_callback(st)
        # With the message info: a bag's publish_time is the publisher's source timestamp,
        # as rosbag2 writes it (log_time is the receive time).
        st.subscription = subscribe_with_info(
            self, msg_type, topic, guarded(self, callback, f"{callback.__name__}({topic})"), qos,
            raw=True)
        self.topics[topic] = st
        self.get_logger().info(f"recording {topic} [{type_name}] "
                               f"({'latched, ' if latched else ''}"
                               f"{'reliable' if reliable else 'best effort'}, "
                               f"{len(offered)} publisher(s))")

    # -------------------------------------------------------------------------- messages
    def _message_callback(self, st: TopicState) -> Any:
        def on_message(data: bytes, info: dict[str, Any] | None = None) -> None:
            now = time.time_ns()
            published = source_timestamp_ns(info, now)
            st.received += 1
            if st.latched:
                st.last_data, st.last_publish_ns = data, published
            episode = None
            if st.labeler is not None:
                label = st.labeler(data)
                if label is not None:
                    if label[1] is not None:
                        self._check_gap(st, (label[0], label[1]))
                    episode = label[0]
            f = self.router.route(episode, st.latched, (st, data, now, published),
                                  time.monotonic())
            if f is not None:
                self._write(f, st, data, now, published)
                self.router.written(f, st.latched)
        return on_message

    def _flush_pending(self, now: float, everything: bool = False) -> None:
        """Messages that waited for their episode's start longer than the grace go to the
        current file (or count as outside any episode)."""
        for f, (st, data, t_ns, published_ns) in self.router.due_pending(now, everything):
            if f is not None:
                self._write(f, st, data, t_ns, published_ns)
                self.router.written(f, st.latched)

    def _check_gap(self, st: TopicState, label: tuple[int, int]) -> None:
        last = st.last_label
        if last is not None and label[0] == last[0] and label[1] > last[1] + 1:
            missing = label[1] - last[1] - 1
            st.label_gaps += missing
            target = self.router.file_of_label(label[0])
            if target is not None:
                target.label_gaps += missing
            self.diag.problem("label_gap", f"{st.name}: {missing} decision(s) missing between "
                              f"e{last[0]}/d{last[1]} and e{label[0]}/d{label[1]}",
                              values={"topic": st.name})
        if last is None or label > last:
            st.last_label = label

    def _write(self, f: EpisodeFile, st: TopicState, data: bytes, now_ns: int,
               published_ns: int | None = None) -> None:
        w = f.writer
        try:
            if not w.has_topic(st.name):
                w.add_topic(st.name, st.type, st.offered, st.type_hash)
                f.topics.add(st.name)
            w.write(st.name, data, now_ns, published_ns)
        except (BagError, OSError) as exc:
            f.dropped += 1
            self.dropped += 1
            self.diag.problem("write_failed", f"{st.name} -> {w.path.name}: {exc}", WARN)
            return
        self.messages_written += 1
        if f.chunk_open_since is None:
            f.chunk_open_since = time.monotonic()

    # -------------------------------------------------------------------------- episodes
    def _episode_callback(self, st: TopicState) -> Any:
        def on_event(data: bytes, info: dict[str, Any] | None = None) -> None:
            now = time.time_ns()
            published = source_timestamp_ns(info, now)
            st.received += 1
            try:
                kind, k, seed, outcome = episode_event_fields(st.type, data)
            except (ValueError, KeyError, TypeError, AttributeError, RuntimeError, BagError):
                self.diag.problem("bad_episode_event", f"{EPISODE_TOPIC}: not an episode event "
                                  f"({data[8:80]!r}); written to the current file")
                if self.current is not None:
                    self._write(self.current, st, data, now, published)
                return
            if kind == "start":
                self._on_start(k, seed, st, data, now, published)
            elif kind == "end":
                self._on_end(k, outcome, st, data, now, published)
            elif self.current is not None:
                self._write(self.current, st, data, now, published)
        return on_event

    def _on_start(self, k: int, seed: int | None, st: TopicState, data: bytes,
                  now_ns: int, published_ns: int | None = None) -> None:
        repeated = self.router.repeated_start(k)
        if repeated is not None:
            self._write(repeated, st, data, now_ns, published_ns)
            return
        unfinished = self.router.to_close_before(k)
        if unfinished is not None:
            self._close(unfinished, "incomplete")
        f, waiting = self._open(k, seed, now_ns / 1e9)
        if self.repeat_latched:
            for other in self.topics.values():
                if (other.latched and other.last_data is not None and other is not st
                        and (other.labeler is None or other.labeler(other.last_data) is None)):
                    self._write(f, other, other.last_data, now_ns, other.last_publish_ns)
        self._write(f, st, data, now_ns, published_ns)
        for other, raw, t_ns, other_published_ns in waiting:
            self._write(f, other, raw, t_ns, other_published_ns)
            self.router.written(f, other.latched)

    def _on_end(self, k: int, outcome: str, st: TopicState, data: bytes, now_ns: int,
                published_ns: int | None = None) -> None:
        f = self.router.end(k, outcome, time.monotonic())
        if f is None:
            return
        self._write(f, st, data, now_ns, published_ns)
        if self.router.from_history(f, any(not t.latched for t in self.topics.values())):
            self._discard(f)

    def _open(self, episode: int | None, seed: int | None, wall_s: float
              ) -> tuple[EpisodeFile, list[tuple[TopicState, bytes, int, int]]]:
        """Open the file of ``episode`` (None: the run's); it and the messages that waited for
        it."""
        base = naming.base_name(self.file_prefix, wall_s, episode, seed)
        path = naming.recording_path(self.output_dir, base)
        writer = BagWriter(path, definitions=self.definitions, chunk_size=self.chunk_size_bytes,
                           compression=self.compression)
        f = EpisodeFile(episode, seed, base, writer)
        return f, self.router.opened(f, time.monotonic(), from_event=episode is not None)

    def _close(self, f: EpisodeFile, state: str | None) -> Path:
        self.router.forget(f)
        final = naming.final_path(self.output_dir, f.base, state)
        custom = {"recorder": self.get_fully_qualified_name(), "dropped": str(f.dropped),
                  "label_gaps": str(f.label_gaps)}
        if f.episode is not None:
            custom.update(episode=str(f.episode), seed=str(f.seed), outcome=state or "")
        try:
            path = f.writer.close(rename_to=final, custom_data=custom)
        except (BagError, OSError) as exc:
            self.diag.problem("close_failed", f"{f.writer.path.name}: {exc}")
            return f.writer.path
        self.closed_files.append(path)
        what = (f"episode {f.episode} (seed {f.seed}, {state})" if f.episode is not None
                else "the run")
        self.get_logger().info(f"{what}: {f.writer.message_count} messages on "
                               f"{len(f.writer.topics)} topics -> {path} ({f.dropped} dropped, "
                               f"{f.label_gaps} label gaps)")
        return path

    def _discard(self, f: EpisodeFile) -> None:
        self.router.forget(f, history=True)
        f.writer.abandon()
        f.writer.path.unlink(missing_ok=True)

    # -------------------------------------------------------------------------- the loop
    def wake_timeout_s(self) -> float:
        now = time.monotonic()
        wake = min(self.next_discovery, self.next_summary, self.router.next_pending_due())
        for f in self.files.values():
            if f.chunk_open_since is not None:
                wake = min(wake, f.chunk_open_since + self.flush_period_s)
            if f.ended_at is not None:
                wake = min(wake, f.ended_at + self.close_grace_s)
        return wake - now

    def on_wake(self) -> None:
        now = time.monotonic()
        for f in list(self.files.values()):
            if f.ended_at is not None and now >= f.ended_at + self.close_grace_s:
                self._close(f, f.outcome)
            elif f.chunk_open_since is not None and now >= f.chunk_open_since + \
                    self.flush_period_s:
                try:
                    f.writer.flush()
                except (BagError, OSError) as exc:
                    self.diag.problem("flush_failed", f"{f.writer.path.name}: {exc}")
                f.chunk_open_since = None
        if self.router.pending:
            self._flush_pending(now)
        if now >= self.next_discovery:
            self.next_discovery = now + self.discovery_period_s
            self._discover()
        if now >= self.next_summary:
            self.next_summary = now + self.diagnostics_period_s
            self._summary()

    def counters(self) -> dict[str, object]:
        return {
            "file": self.current.writer.path.name if self.current else "",
            "episode": (self.current.episode if self.current and
                        self.current.episode is not None else ""),
            "topics": len(self.topics), "messages_received": sum(
                t.received for t in self.topics.values()),
            "messages_written": self.messages_written, "dropped": self.dropped,
            "label_gaps": sum(t.label_gaps for t in self.topics.values()),
            "outside_episode": self.router.outside_episode,
            "files_closed": len(self.closed_files),
            "history_episodes_skipped": self.router.history_episodes,
        }

    def _summary(self) -> None:
        values = self.counters()
        level = WARN if self.dropped else OK
        text = (f"recording {values['file']}" if self.current else
                "waiting for an episode" if self.split_episodes else "idle")
        self.diag.summary(level, text, values)

    @property
    def files(self) -> dict[int | None, EpisodeFile]:
        """The open files, by episode."""
        return self.router.files

    @property
    def current(self) -> EpisodeFile | None:
        """The file of the latest episode started (or the run's)."""
        return self.router.current

    @property
    def episode_subscribed_at(self) -> float | None:
        return self.router.events_subscribed_at

    @episode_subscribed_at.setter
    def episode_subscribed_at(self, now: float) -> None:
        self.router.subscribed_to_events(now)

    def destroy_node(self) -> None:
        """Close every open file (SIGINT/SIGTERM path): an episode that ended gets its outcome,
        one still running ``incomplete``."""
        self._flush_pending(time.monotonic(), everything=True)
        for f in list(self.files.values()):
            if f.episode is None:
                self._close(f, None)
            else:
                self._close(f, f.outcome if f.ended_at is not None else "incomplete")
        c = self.counters()
        self.get_logger().info(
            f"stopped: {c['messages_written']} messages written to {c['files_closed']} files, "
            f"{c['dropped']} dropped, {c['label_gaps']} label gaps, "
            f"{c['outside_episode']} outside any episode")
        super().destroy_node()
