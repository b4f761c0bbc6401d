"""What the SUMO world records of a collision, and how SUMO's detector and the footprints'
compare over many (``docs/sumo.md``, ``bench/sumo.py``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class CollisionRecord:
    """One collided episode: when each detector saw the ego collide (episode time, s; None:
    not within the confirmation window)."""

    seed: int
    episode: int
    decision: int
    sumo_time_s: float | None
    footprint_time_s: float | None
    partner: str                # the target SUMO reports (or the first overlapping footprint)


@dataclass(frozen=True)
class CollisionCounts:
    collided: int               # episodes, either detector
    sumo: int                   # ... that SUMO saw
    footprint: int              # ... that the footprints saw
    both: int
    sumo_later_s_mean: float | None   # where both saw it: SUMO's time minus the footprints'
    sumo_later_s_max: float | None    # ... the largest difference either way

    @classmethod
    def of(cls, records: Sequence[CollisionRecord]) -> CollisionCounts:
        lags = [r.sumo_time_s - r.footprint_time_s for r in records
                if r.sumo_time_s is not None and r.footprint_time_s is not None]
        return cls(
            collided=len(records),
            sumo=sum(r.sumo_time_s is not None for r in records),
            footprint=sum(r.footprint_time_s is not None for r in records),
            both=len(lags),
            sumo_later_s_mean=sum(lags) / len(lags) if lags else None,
            sumo_later_s_max=max(abs(x) for x in lags) if lags else None,
        )
