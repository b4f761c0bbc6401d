"""The documented safe behaviour used when no trusted command exists (no rclpy here).

Used by the planner when no policy is usable, and by the sim when no command arrives in time:

- if the ego can still stop before the conflict zone (its position plus its braking distance at
  the hardest deceleration lies before ``zone_enter_s_m``), brake so as to stand still before it
  (``StopBeforeConflictPolicy``: the gentlest action after which full braking still stops there);
- otherwise it is already committed (inside the zone, or too fast to stop before it): clear the
  zone at full acceleration, since standing in the oncoming lane is the one unsafe place.

It never succeeds on its own (it waits before the zone), and it never stops inside the zone.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..scripted import StopBeforeConflictPolicy
from ..simulator import Simulator


class SafeFallbackPolicy:
    """A ``Policy`` (observations [B, obs] -> action indices [B]) reading only the ego's
    progress and speed from the observation."""

    def __init__(self, sim: Simulator) -> None:
        o = sim.scenario.observation
        self._progress_scale_m = o.ego_progress_scale_m
        self._speed_scale_mps = o.speed_scale_mps
        self._conflict_s_m = sim.path.conflict_s_m
        self._zone_enter_s_m = sim.table.zone_enter_s_m
        self._hardest_mps2 = float(sim.accelerations_mps2.min())
        self._go = int(np.argmax(sim.accelerations_mps2))
        self._stop = StopBeforeConflictPolicy(sim)

    def committed(self, obs: NDArray[np.float32]) -> NDArray[np.bool_]:
        """[B] the ego can no longer stop before the conflict zone."""
        s = obs[:, 0].astype(np.float64) * self._progress_scale_m + self._conflict_s_m
        v = obs[:, 1].astype(np.float64) * self._speed_scale_mps
        braking_m = v ** 2 / (2.0 * -self._hardest_mps2)
        return s + braking_m >= self._zone_enter_s_m

    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.int64]:
        return np.where(self.committed(obs), self._go, self._stop(obs)).astype(np.int64)
