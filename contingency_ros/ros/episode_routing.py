"""The recorder's episode routing: which episode's file each recorded message goes to, which
messages wait for their episode's start, and which episodes came only from the latched history.
A plain class (no rclpy, no files) that takes the time as an argument: the recorder's session
(``recorder_session.RecorderSession``) asks it where a message goes and does the writing; a
unit test drives it with given times.

Rules (``/sim/episode`` start and end events split the recording):

- a message labelled with episode k goes to k's file while it is open; one of an episode not
  started yet (a later one than the current file's) waits for k's start (other topics can
  arrive before the start event), at most ``hold_s`` or ``pending_limit`` messages, then goes
  to the current file (or counts as outside any episode);
- an unlabelled message (or one whose episode's file is closed) goes to the current file; with
  none open, a volatile one counts as outside any episode (latched ones are kept by the node);
- ``start`` k: a repeated start goes to k's file; otherwise a current file not ended is closed
  ``incomplete``, k's file is opened, and the messages waiting for k go to it;
- ``end`` k marks k's file ended (closed ``close_grace_s`` later by the node). An episode whose
  start came within ``history_window_s`` of subscribing to the events, with no volatile message
  before its end while volatile topics are recorded, came from the latched history: discarded.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Generic, TypeVar

PENDING_LIMIT = 10000       # messages held for one episode that has not started
# How long a labelled message waits for its episode's start event: a start event in the latched
# history of /sim/episode can take seconds to arrive after the live messages (discovery).
PENDING_HOLD_S = 10.0
# Start events this soon after subscribing to /sim/episode may come from its latched history.
HISTORY_WINDOW_S = 5.0


@dataclass
class EpisodeEntry:
    """The routing state of one episode's file (``episode`` None: the one file of a run that is
    not split). The recorder's own file record extends it."""

    episode: int | None
    seed: int | None
    live: int = field(default=0, kw_only=True)        # messages of volatile topics
    ended_at: float | None = field(default=None, kw_only=True)    # time of the end event
    outcome: str | None = field(default=None, kw_only=True)
    maybe_history: bool = field(default=False, kw_only=True)


E = TypeVar("E", bound=EpisodeEntry)
M = TypeVar("M")        # a message waiting for its episode, as the caller keeps it


class EpisodeRouter(Generic[E, M]):
    """The open episode files and the messages waiting for an episode's start."""

    def __init__(self, split: bool, hold_s: float = PENDING_HOLD_S,
                 pending_limit: int = PENDING_LIMIT,
                 history_window_s: float = HISTORY_WINDOW_S) -> None:
        self.split = split
        self.hold_s = hold_s
        self.pending_limit = pending_limit
        self.history_window_s = history_window_s
        self.files: dict[int | None, E] = {}
        self.current: E | None = None
        self.pending: dict[int, list[M]] = {}
        self.pending_since: dict[int, float] = {}
        self.events_subscribed_at: float | None = None
        self.outside_episode = 0        # messages outside any episode (not written)
        self.history_episodes = 0       # episodes discarded as latched history

    # ------------------------------------------------------------------------- messages
    def ahead(self, episode: int) -> bool:
        """Whether a message of ``episode`` belongs to an episode not started yet."""
        cur = self.current
        return self.split and (cur is None or cur.episode is None or episode > cur.episode)

    def route(self, episode: int | None, latched: bool, item: M, now: float) -> E | None:
        """Where a message goes: the file to write it into (then ``written``), or None: held
        for its episode's start, or outside any episode (counted if volatile)."""
        f = None
        if episode is not None:
            f = self.files.get(episode)
            if f is None and self.ahead(episode):
                self.pending.setdefault(episode, []).append(item)
                self.pending_since.setdefault(episode, now)
                return None
        if f is None:
            f = self.current
            if f is None and not latched:
                self.outside_episode += 1
        return f

    def written(self, f: E, latched: bool) -> None:
        """A message was written into ``f``."""
        if not latched:
            f.live += 1

    def file_of_label(self, episode: int) -> E | None:
        """The file a message of ``episode`` counts for (label gaps): its own, else current."""
        return self.files.get(episode) or self.current

    def due_pending(self, now: float, everything: bool = False) -> Iterator[tuple[E | None, M]]:
        """Messages that waited for their episode's start longer than ``hold_s`` (or beyond
        ``pending_limit``; ``everything``: all of them), each with the file it goes to (None:
        outside any episode, counted)."""
        for k in list(self.pending):
            items = self.pending[k]
            if not everything and (now - self.pending_since.get(k, now) < self.hold_s
                                   and len(items) < self.pending_limit):
                continue
            del self.pending[k]
            self.pending_since.pop(k, None)
            f = self.files.get(k) or self.current
            for item in items:
                if f is None:
                    self.outside_episode += 1
                yield f, item

    def next_pending_due(self) -> float:
        """When the first waiting episode's messages are due (inf: none wait)."""
        return min((t + self.hold_s for t in self.pending_since.values()), default=math.inf)

    # ------------------------------------------------------------------------- episodes
    def subscribed_to_events(self, now: float) -> None:
        self.events_subscribed_at = now

    def repeated_start(self, k: int) -> E | None:
        """The open file of ``k`` if its start event came before (a repeat)."""
        return self.files.get(k)

    def to_close_before(self, k: int) -> E | None:
        """The current file, if it has not ended: closed ``incomplete`` before ``k`` opens."""
        cur = self.current
        return cur if cur is not None and cur.ended_at is None else None

    def opened(self, f: E, now: float, from_event: bool = True) -> list[M]:
        """``f`` was opened for its episode's start at ``now`` (``from_event`` False: the one
        file of an unsplit run); it is the current file. The messages that waited for it,
        to be written into it (then ``written``)."""
        self.files[f.episode] = f
        self.current = f
        if not from_event or f.episode is None:
            return []
        f.maybe_history = (self.events_subscribed_at is not None
                           and now - self.events_subscribed_at < self.history_window_s)
        self.pending_since.pop(f.episode, None)
        return self.pending.pop(f.episode, [])

    def end(self, k: int, outcome: str, now: float) -> E | None:
        """The end event of ``k``: its file, marked ended (None: none open, counted outside)."""
        f = self.files.get(k)
        if f is None:
            self.outside_episode += 1
            return None
        f.ended_at = now
        f.outcome = outcome if re.fullmatch(r"[a-z]+", outcome) else "ended"
        return f

    def from_history(self, f: E, volatile_topics: bool) -> bool:
        """Whether ended ``f`` held nothing but events that arrived just after subscribing,
        while volatile topics are recorded: /sim/episode's latched history, not a live one."""
        return f.live == 0 and f.maybe_history and volatile_topics

    def closing_due(self, now: float, grace_s: float) -> list[E]:
        """Ended files whose grace has passed (to close)."""
        return [f for f in self.files.values()
                if f.ended_at is not None and now >= f.ended_at + grace_s]

    def forget(self, f: E, history: bool = False) -> None:
        """``f`` is closed (or discarded: ``history``)."""
        self.files.pop(f.episode, None)
        if self.current is f:
            self.current = None
        if history:
            self.history_episodes += 1
