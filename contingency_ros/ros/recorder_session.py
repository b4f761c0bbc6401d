"""What the recorder does with the messages it receives: ``RecorderSession`` files each one into
its episode's file (the rules are ``episode_routing.EpisodeRouter``'s), writes it, handles the
``/sim/episode`` start and end events, flushes chunks, closes ended files after their grace,
and keeps the counts (messages, drops: write failures; label gaps: decisions missing on a
labelled per-decision topic). A plain class: the time is an argument (``now``: monotonic
seconds; ``*_ns``: wall-clock ns), problems go to a ``problem(kind, text, values=...)`` callback
(the node's /diagnostics) and log lines to ``log``.

* ``start`` k opens k's file and writes into it the latest message of every latched topic seen
  so far (``TopicState.start_repeat``, with ``repeat_latched``), stamped with the start,
  then the event, then the messages that waited for k;
* ``end`` k writes the event into k's file, which is closed ``close_grace_s`` later (an episode
  that came from /sim/episode's latched history is discarded instead);
* a chunk stays open at most ``flush_period_s``; ``close_all`` closes every file (an episode not
  ended ``incomplete``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from contingency_ros.bag.errors import BagError

from .episode_routing import PENDING_HOLD_S, EpisodeRouter
from .recorder_events import EPISODE_TOPIC, NOT_AN_EVENT, episode_event_fields
from .recorder_files import EpisodeFile, RecordingFolder
from .recorder_topics import TopicState

# A message waiting for its episode's start: topic, bytes, receive time, publisher's source
# timestamp (ns).
Waiting = tuple[TopicState, bytes, int, int]
Problem = Callable[..., None]       # problem(kind, text, values=None)


class RecorderSession:
    def __init__(self, folder: RecordingFolder, *, split_episodes: bool, close_grace_s: float,
                 flush_period_s: float, repeat_latched: bool, problem: Problem,
                 log: Callable[[str], None]) -> None:
        self.folder = folder
        self.split_episodes = split_episodes
        self.close_grace_s = close_grace_s
        self.flush_period_s = flush_period_s
        self.repeat_latched = repeat_latched
        self.problem = problem
        self.log = log
        self.topics: dict[str, TopicState] = {}
        self.router: EpisodeRouter[EpisodeFile, Waiting] = EpisodeRouter(
            split_episodes, max(close_grace_s, PENDING_HOLD_S))
        self.closed_files: list[Path] = []
        self.dropped = 0
        self.messages_written = 0

    @property
    def files(self) -> dict[int | None, EpisodeFile]:
        """The open files, by episode."""
        return self.router.files

    @property
    def current(self) -> EpisodeFile | None:
        """The file of the latest episode started (or the run's)."""
        return self.router.current

    # -------------------------------------------------------------------------- messages
    def message(self, st: TopicState, data: bytes, now_ns: int, published_ns: int,
                now: float) -> None:
        """A message of a recorded topic other than the episode events."""
        st.received_message(data, published_ns)
        episode = None
        if st.labeler is not None:
            label = st.labeler(data)
            if label is not None:
                if label[1] is not None:
                    self._check_gap(st, (label[0], label[1]))
                episode = label[0]
        f = self.router.route(episode, st.latched, (st, data, now_ns, published_ns), now)
        if f is not None:
            self.write(f, st, data, now_ns, published_ns, now)
            self.router.written(f, st.latched)

    def _check_gap(self, st: TopicState, label: tuple[int, int]) -> None:
        last = st.last_label
        missing = st.note_decision(label)
        if missing and last is not None:
            target = self.router.file_of_label(label[0])
            if target is not None:
                target.label_gaps += missing
            self.problem("label_gap", f"{st.name}: {missing} decision(s) missing between "
                         f"e{last[0]}/d{last[1]} and e{label[0]}/d{label[1]}",
                         values={"topic": st.name})

    def write(self, f: EpisodeFile, st: TopicState, data: bytes, now_ns: int,
              published_ns: int | None, now: float) -> None:
        """Write one message into ``f`` (its channel added first); a failure is a drop."""
        w = f.writer
        try:
            if not w.has_topic(st.name):
                w.add_topic(st.name, st.type, st.offered, st.type_hash)
                f.topics.add(st.name)
            w.write(st.name, data, now_ns, published_ns)
        except (BagError, OSError) as exc:
            f.dropped += 1
            self.dropped += 1
            self.problem("write_failed", f"{st.name} -> {w.path.name}: {exc}")
            return
        self.messages_written += 1
        if f.chunk_open_since is None:
            f.chunk_open_since = now

    def flush_pending(self, now: float, everything: bool = False) -> None:
        """Messages that waited for their episode's start longer than the grace go to the
        current file (or count as outside any episode)."""
        for f, (st, data, t_ns, published_ns) in self.router.due_pending(now, everything):
            if f is not None:
                self.write(f, st, data, t_ns, published_ns, now)
                self.router.written(f, st.latched)

    # -------------------------------------------------------------------------- episodes
    def event(self, st: TopicState, data: bytes, now_ns: int, published_ns: int,
              now: float) -> None:
        """A message of ``/sim/episode`` (when the recording is split on it)."""
        st.received += 1
        try:
            kind, k, seed, outcome = episode_event_fields(st.type, data)
        except NOT_AN_EVENT:
            self.problem("bad_episode_event", f"{EPISODE_TOPIC}: not an episode event "
                         f"({data[8:80]!r}); written to the current file")
            if self.current is not None:
                self.write(self.current, st, data, now_ns, published_ns, now)
            return
        if kind == "start":
            self._start(k, seed, st, data, now_ns, published_ns, now)
        elif kind == "end":
            self._end(k, outcome, st, data, now_ns, published_ns, now)
        elif self.current is not None:
            self.write(self.current, st, data, now_ns, published_ns, now)

    def _start(self, k: int, seed: int | None, st: TopicState, data: bytes, now_ns: int,
               published_ns: int, now: float) -> None:
        repeated = self.router.repeated_start(k)
        if repeated is not None:
            self.write(repeated, st, data, now_ns, published_ns, now)
            return
        unfinished = self.router.to_close_before(k)
        if unfinished is not None:
            self.close(unfinished, "incomplete")
        f = self.folder.open(k, seed, now_ns / 1e9)
        waiting = self.router.opened(f, now, from_event=True)
        if self.repeat_latched:
            for other in self.topics.values():
                repeat = other.start_repeat() if other is not st else None
                if repeat is not None:
                    self.write(f, other, repeat, now_ns, other.last_publish_ns, now)
        self.write(f, st, data, now_ns, published_ns, now)
        for other, raw, t_ns, other_published_ns in waiting:
            self.write(f, other, raw, t_ns, other_published_ns, now)
            self.router.written(f, other.latched)

    def _end(self, k: int, outcome: str, st: TopicState, data: bytes, now_ns: int,
             published_ns: int, now: float) -> None:
        f = self.router.end(k, outcome, now)
        if f is None:
            return
        self.write(f, st, data, now_ns, published_ns, now)
        if self.router.from_history(f, any(not t.latched for t in self.topics.values())):
            self.router.forget(f, history=True)
            self.folder.discard(f)

    # ----------------------------------------------------------------------------- files
    def open_run(self, wall_s: float, now: float) -> EpisodeFile:
        """The one file of a run that is not split on episodes."""
        f = self.folder.open(None, None, wall_s)
        self.router.opened(f, now, from_event=False)
        return f

    def close(self, f: EpisodeFile, state: str | None) -> Path:
        """Close ``f`` as ``state``; its final path (its recording path if closing failed)."""
        self.router.forget(f)
        try:
            path = self.folder.close(f, state)
        except (BagError, OSError) as exc:
            self.problem("close_failed", f"{f.writer.path.name}: {exc}")
            return f.writer.path
        self.closed_files.append(path)
        self.log(f.closed_line(state, path))
        return path

    def wake_at(self) -> float:
        """The next time (monotonic s) a chunk is due to flush, an ended file to close, or
        waiting messages to go to the current file (inf: none)."""
        wake = self.router.next_pending_due()
        for f in self.files.values():
            if f.chunk_open_since is not None:
                wake = min(wake, f.chunk_open_since + self.flush_period_s)
            if f.ended_at is not None:
                wake = min(wake, f.ended_at + self.close_grace_s)
        return wake

    def on_wake(self, now: float) -> None:
        """Close the ended files whose grace passed, flush the chunks open ``flush_period_s``,
        and file the waiting messages that are due."""
        for f in list(self.files.values()):
            if f.ended_at is not None and now >= f.ended_at + self.close_grace_s:
                self.close(f, f.outcome)
            elif f.chunk_open_since is not None and now >= f.chunk_open_since + \
                    self.flush_period_s:
                try:
                    f.writer.flush()
                except (BagError, OSError) as exc:
                    self.problem("flush_failed", f"{f.writer.path.name}: {exc}")
                f.chunk_open_since = None
        if self.router.pending:
            self.flush_pending(now)

    def close_all(self, now: float) -> None:
        """Every waiting message filed, every open file closed: an episode that ended gets its
        outcome, one still running ``incomplete``; then the ``stopped: ...`` line."""
        self.flush_pending(now, everything=True)
        for f in list(self.files.values()):
            if f.episode is None:
                self.close(f, None)
            else:
                self.close(f, f.outcome if f.ended_at is not None else "incomplete")
        c = self.counters()
        self.log(f"stopped: {c['messages_written']} messages written to {c['files_closed']} "
                 f"files, {c['dropped']} dropped, {c['label_gaps']} label gaps, "
                 f"{c['outside_episode']} outside any episode")

    # ---------------------------------------------------------------------------- counts
    def counters(self) -> dict[str, object]:
        """The counts of the /diagnostics summary."""
        cur = self.current
        return {
            "file": cur.writer.path.name if cur else "",
            "episode": cur.episode if cur and cur.episode is not None else "",
            "topics": len(self.topics),
            "messages_received": sum(t.received for t in self.topics.values()),
            "messages_written": self.messages_written, "dropped": self.dropped,
            "label_gaps": sum(t.label_gaps for t in self.topics.values()),
            "outside_episode": self.router.outside_episode,
            "files_closed": len(self.closed_files),
            "history_episodes_skipped": self.router.history_episodes,
        }

    def status_text(self) -> str:
        """The summary's message: the file being recorded, or what the recorder waits for."""
        cur = self.current
        return (f"recording {cur.writer.path.name}" if cur else
                "waiting for an episode" if self.split_episodes else "idle")

