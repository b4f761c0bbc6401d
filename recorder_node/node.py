"""recorder_node: every episode of the stack to its own rosbag2-compatible MCAP file.

It subscribes raw (serialized bytes, never decoded) to every topic in the graph (or to the
``topics`` parameter's list) as topics appear, with the QoS their publishers offer (reliable
unless one is best effort, transient_local if all are), and hands the bytes to
``contingency_ros.bag.writer.BagWriter``. The ``/sim/episode`` events split the recording:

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
from rclpy.topic_endpoint_info import TopicEndpointInfo

from contingency_ros.bag import naming
from contingency_ros.bag.errors import BagError
from contingency_ros.bag.labels import LabelReader, label_reader
from contingency_ros.bag.msgdefs import MessageDefinitions
from contingency_ros.bag.qos import INFINITE_NS, QosProfile
from contingency_ros.bag.replay import message_class
from contingency_ros.bag.writer import COMPRESSIONS, BagWriter
from contingency_ros.ros.diagnostics import OK, WARN, Diagnostics
from contingency_ros.ros.runtime import ParameterError, declare, describe

EPISODE_TOPIC = "/sim/episode"
DEFAULT_EXCLUDE = r"^/(rosout|parameter_events)$"
PENDING_LIMIT = 10000       # messages held for one episode that has not started
# How long a labelled message waits for its episode's start event: a start event in the latched
# history of /sim/episode can take seconds to arrive after the live messages (discovery).
PENDING_HOLD_S = 10.0
# Start events this soon after subscribing to /sim/episode may come from its latched history.
HISTORY_WINDOW_S = 5.0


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
    last_label: tuple[int, int] | None = None
    label_gaps: int = 0
    subscription: Any = None


@dataclass
class EpisodeFile:
    episode: int | None
    seed: int | None
    base: str
    writer: BagWriter
    live: int = 0                 # messages of volatile (not latched) topics
    ended_at: float | None = None     # monotonic time of the end event
    outcome: str | None = None
    chunk_open_since: float | None = None
    maybe_history: bool = False    # its start event may have come from the latched history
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
        self.files: dict[int | None, EpisodeFile] = {}
        self.current: EpisodeFile | None = None
        self.closed_files: list[Path] = []
        self.outside_episode = 0
        self.dropped = 0
        self.messages_written = 0
        self.history_episodes = 0
        # Labelled messages of an episode whose start event has not arrived yet.
        self.pending: dict[int, list[tuple[TopicState, bytes, int]]] = {}
        self.pending_since: dict[int, float] = {}
        self.pending_hold_s = max(self.close_grace_s, PENDING_HOLD_S)
        self.episode_subscribed_at: float | None = None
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
            self.episode_subscribed_at = time.monotonic()
        else:
            callback = self._message_callback(st)
        st.subscription = self.create_subscription(msg_type, topic, callback, qos, raw=True)
        self.topics[topic] = st
        self.get_logger().info(f"recording {topic} [{type_name}] "
                               f"({'latched, ' if latched else ''}"
                               f"{'reliable' if reliable else 'best effort'}, "
                               f"{len(offered)} publisher(s))")

    # -------------------------------------------------------------------------- messages
    def _message_callback(self, st: TopicState) -> Any:
        def on_message(data: bytes) -> None:
            now = time.time_ns()
            st.received += 1
            if st.latched:
                st.last_data = data
            f = None
            if st.labeler is not None:
                label = st.labeler(data)
                if label is not None:
                    if label[1] is not None:
                        self._check_gap(st, (label[0], label[1]))
                    f = self.files.get(label[0])
                    if f is None and self._ahead(label[0]):
                        # Another topic than the start event: it can arrive first.
                        self.pending.setdefault(label[0], []).append((st, data, now))
                        self.pending_since.setdefault(label[0], time.monotonic())
                        return
            if f is None:
                f = self.current
                if f is None:
                    if not st.latched:
                        self.outside_episode += 1
                    return
            self._write(f, st, data, now)
            if not st.latched:
                f.live += 1
        return on_message

    def _ahead(self, episode: int) -> bool:
        """Whether a message of ``episode`` belongs to an episode not started yet."""
        cur = self.current
        return self.split_episodes and (cur is None or cur.episode is None
                                        or episode > cur.episode)

    def _flush_pending(self, now: float, everything: bool = False) -> None:
        """Messages that waited for their episode's start longer than the grace go to the
        current file (or count as outside any episode)."""
        for k in list(self.pending):
            items = self.pending[k]
            if not everything and (now - self.pending_since.get(k, now) < self.pending_hold_s
                                   and len(items) < PENDING_LIMIT):
                continue
            del self.pending[k]
            self.pending_since.pop(k, None)
            f = self.files.get(k) or self.current
            for st, data, t_ns in items:
                if f is None:
                    self.outside_episode += 1
                else:
                    self._write(f, st, data, t_ns)
                    if not st.latched:
                        f.live += 1

    def _check_gap(self, st: TopicState, label: tuple[int, int]) -> None:
        last = st.last_label
        if last is not None and label[0] == last[0] and label[1] > last[1] + 1:
            missing = label[1] - last[1] - 1
            st.label_gaps += missing
            target = self.files.get(label[0]) or self.current
            if target is not None:
                target.label_gaps += missing
            self.diag.problem("label_gap", f"{st.name}: {missing} decision(s) missing between "
                              f"e{last[0]}/d{last[1]} and e{label[0]}/d{label[1]}",
                              values={"topic": st.name})
        if last is None or label > last:
            st.last_label = label

    def _write(self, f: EpisodeFile, st: TopicState, data: bytes, now_ns: int) -> None:
        w = f.writer
        try:
            if not w.has_topic(st.name):
                w.add_topic(st.name, st.type, st.offered, st.type_hash)
                f.topics.add(st.name)
            w.write(st.name, data, now_ns)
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
        def on_event(data: bytes) -> None:
            now = time.time_ns()
            st.received += 1
            try:
                event = json.loads(data[8:].rstrip(b"\x00").decode("utf-8"))
                kind, k = event["event"], int(event["episode"])
            except (ValueError, KeyError, TypeError, UnicodeDecodeError):
                self.diag.problem("bad_episode_event", f"{EPISODE_TOPIC}: not an episode event "
                                  f"({data[8:80]!r}); written to the current file")
                if self.current is not None:
                    self._write(self.current, st, data, now)
                return
            seed = event.get("seed") if isinstance(event.get("seed"), int) else None
            if kind == "start":
                self._on_start(k, seed, st, data, now)
            elif kind == "end":
                self._on_end(k, str(event.get("outcome", "ended")), st, data, now)
            elif self.current is not None:
                self._write(self.current, st, data, now)
        return on_event

    def _on_start(self, k: int, seed: int | None, st: TopicState, data: bytes,
                  now_ns: int) -> None:
        if k in self.files:
            self._write(self.files[k], st, data, now_ns)     # a repeated start
            return
        if self.current is not None and self.current.ended_at is None:
            self._close(self.current, "incomplete")
        f = self._open(k, seed, now_ns / 1e9)
        f.maybe_history = (self.episode_subscribed_at is not None and
                           time.monotonic() - self.episode_subscribed_at < HISTORY_WINDOW_S)
        if self.repeat_latched:
            for other in self.topics.values():
                if (other.latched and other.last_data is not None and other is not st
                        and (other.labeler is None or other.labeler(other.last_data) is None)):
                    self._write(f, other, other.last_data, now_ns)
        self._write(f, st, data, now_ns)
        self.pending_since.pop(k, None)
        for other, raw, t_ns in self.pending.pop(k, []):
            self._write(f, other, raw, t_ns)
            if not other.latched:
                f.live += 1

    def _on_end(self, k: int, outcome: str, st: TopicState, data: bytes, now_ns: int) -> None:
        f = self.files.get(k)
        if f is None:
            self.outside_episode += 1
            return
        self._write(f, st, data, now_ns)
        f.ended_at = time.monotonic()
        f.outcome = outcome if re.fullmatch(r"[a-z]+", outcome) else "ended"
        if f.live == 0 and f.maybe_history and any(not t.latched for t in self.topics.values()):
            # Nothing but events between a start and an end that arrived just after the
            # recorder subscribed, while other topics are recorded: /sim/episode's latched
            # history, not a live episode.
            self._discard(f)

    def _open(self, episode: int | None, seed: int | None, wall_s: float) -> EpisodeFile:
        base = naming.base_name(self.file_prefix, wall_s, episode, seed)
        path = naming.recording_path(self.output_dir, base)
        writer = BagWriter(path, definitions=self.definitions, chunk_size=self.chunk_size_bytes,
                           compression=self.compression)
        f = EpisodeFile(episode, seed, base, writer)
        self.files[episode] = f
        self.current = f
        return f

    def _close(self, f: EpisodeFile, state: str | None) -> Path:
        self.files.pop(f.episode, None)
        if self.current is f:
            self.current = None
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
        self.files.pop(f.episode, None)
        if self.current is f:
            self.current = None
        f.writer.abandon()
        f.writer.path.unlink(missing_ok=True)
        self.history_episodes += 1

    # -------------------------------------------------------------------------- the loop
    def wake_timeout_s(self) -> float:
        now = time.monotonic()
        wake = min(self.next_discovery, self.next_summary)
        for since in self.pending_since.values():
            wake = min(wake, since + self.pending_hold_s)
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
        if self.pending:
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
            "outside_episode": self.outside_episode, "files_closed": len(self.closed_files),
            "history_episodes_skipped": self.history_episodes,
        }

    def _summary(self) -> None:
        values = self.counters()
        level = WARN if self.dropped else OK
        text = (f"recording {values['file']}" if self.current else
                "waiting for an episode" if self.split_episodes else "idle")
        self.diag.summary(level, text, values)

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
