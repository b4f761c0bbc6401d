"""File names of recorded episodes, so that a person finds one by date, index, seed and outcome:

    20251214-033212_e0003_s0_collision.mcap     a finished episode (success|collision|timeout)
    20251214-033212_e0003_s0_incomplete.mcap    the recorder stopped before the episode ended
    20251214-033212_e0003_s0.recording.mcap     being written, or left by a killed recorder
    20251214-033212_all.mcap                    everything, when not splitting by episode

The date is local wall time when the episode started (``YYYYmmdd-HHMMSS``).
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from pathlib import Path

RECORDING_SUFFIX = ".recording.mcap"
_NAME = re.compile(r"^(?P<prefix>.*?)(?P<date>\d{8}-\d{6})_(?:e(?P<episode>\d+)_s(?P<seed>-?\d+)"
                   r"|all)(?:_(?P<state>[a-z]+))?(?P<dup>_\d+)?(?P<suffix>\.recording\.mcap|\.mcap)$")


@dataclass(frozen=True)
class EpisodeFileName:
    date: str
    episode: int | None
    seed: int | None
    state: str          # the outcome, "incomplete", or "recording"


def stamp(wall_s: float) -> str:
    return time.strftime("%Y%m%d-%H%M%S", time.localtime(wall_s))


def base_name(prefix: str, wall_s: float, episode: int | None, seed: int | None) -> str:
    """The name without state or suffix: ``<prefix><date>_e<k>_s<seed>`` or ``..._all``."""
    what = "all" if episode is None else f"e{episode:04d}_s{seed if seed is not None else 'x'}"
    return f"{prefix}{stamp(wall_s)}_{what}"


def recording_path(folder: Path, base: str) -> Path:
    return unique(folder / f"{base}{RECORDING_SUFFIX}")


def final_path(folder: Path, base: str, state: str | None) -> Path:
    return unique(folder / (f"{base}_{state}.mcap" if state else f"{base}.mcap"))


def unique(path: Path) -> Path:
    """``path``, or ``<stem>_2``... if a file of that name exists already."""
    if not path.exists():
        return path
    name = path.name
    suffix = RECORDING_SUFFIX if name.endswith(RECORDING_SUFFIX) else ".mcap"
    stem = name[:-len(suffix)]
    k = 2
    while (path.parent / f"{stem}_{k}{suffix}").exists():
        k += 1
    return path.parent / f"{stem}_{k}{suffix}"


def parse_name(name: str) -> EpisodeFileName | None:
    m = _NAME.match(name)
    if m is None:
        return None
    state = m.group("state") or ("recording" if m.group("suffix") == RECORDING_SUFFIX else "")
    return EpisodeFileName(
        date=m.group("date"),
        episode=int(m.group("episode")) if m.group("episode") is not None else None,
        seed=int(m.group("seed")) if m.group("seed") is not None else None, state=state)
