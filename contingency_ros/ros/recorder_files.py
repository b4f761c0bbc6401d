"""The recorder's files: one ``EpisodeFile`` per episode (or one for a run that is not split),
opened in the output folder as ``<prefix><date>_e<k>_s<seed>.recording.mcap`` (``..._all`` for
the run) and, on close, renamed ``..._<state>.mcap`` with the recorder, drop and label-gap
counts (and episode, seed, outcome) in the bag's custom metadata (``RecordingFolder``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from contingency_ros.bag import naming
from contingency_ros.bag.msgdefs import MessageDefinitions
from contingency_ros.bag.writer import BagWriter

from .episode_routing import EpisodeEntry


@dataclass
class EpisodeFile(EpisodeEntry):
    """One episode's file: its routing state (``EpisodeEntry``: messages of volatile topics,
    end time and outcome, whether it may be latched history) and its writer."""

    base: str
    writer: BagWriter
    chunk_open_since: float | None = None   # when the chunk being filled got its first message
    dropped: int = 0                        # messages whose write failed
    label_gaps: int = 0                     # decisions missing on its labelled topics
    topics: set[str] = field(default_factory=set)

    def describe(self, state: str | None) -> str:
        """``episode 3 (seed 0, success)``, or ``the run``."""
        return (f"episode {self.episode} (seed {self.seed}, {state})"
                if self.episode is not None else "the run")

    def closed_line(self, state: str | None, path: Path) -> str:
        """The log line of a closed file: messages, topics, where, drops and label gaps."""
        return (f"{self.describe(state)}: {self.writer.message_count} messages on "
                f"{len(self.writer.topics)} topics -> {path} ({self.dropped} dropped, "
                f"{self.label_gaps} label gaps)")


class RecordingFolder:
    """Where the files are written, how they are named, chunked and compressed."""

    def __init__(self, folder: Path, prefix: str, definitions: MessageDefinitions,
                 chunk_size: int, compression: str, recorder: str) -> None:
        self.folder = folder
        self.prefix = prefix
        self.definitions = definitions
        self.chunk_size = chunk_size
        self.compression = compression
        self.recorder = recorder        # the recorder node's name, in each file's metadata

    def open(self, episode: int | None, seed: int | None, wall_s: float) -> EpisodeFile:
        """A new file for ``episode`` (None: the run's) started at ``wall_s`` (its date)."""
        base = naming.base_name(self.prefix, wall_s, episode, seed)
        path = naming.recording_path(self.folder, base)
        writer = BagWriter(path, definitions=self.definitions, chunk_size=self.chunk_size,
                           compression=self.compression)
        return EpisodeFile(episode, seed, base, writer)

    def custom_data(self, f: EpisodeFile, state: str | None) -> dict[str, str]:
        custom = {"recorder": self.recorder, "dropped": str(f.dropped),
                  "label_gaps": str(f.label_gaps)}
        if f.episode is not None:
            custom.update(episode=str(f.episode), seed=str(f.seed), outcome=state or "")
        return custom

    def close(self, f: EpisodeFile, state: str | None) -> Path:
        """Finish ``f`` and rename it for ``state`` (an outcome, ``incomplete``, or None for the
        run's file); its final path. Raises BagError or OSError when that fails."""
        final = naming.final_path(self.folder, f.base, state)
        return f.writer.close(rename_to=final, custom_data=self.custom_data(f, state))

    @staticmethod
    def discard(f: EpisodeFile) -> None:
        """Drop ``f`` unfinished and delete it."""
        f.writer.abandon()
        f.writer.path.unlink(missing_ok=True)
