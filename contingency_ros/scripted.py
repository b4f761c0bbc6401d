"""Hand-written policies over the observation vector: references for tests and benchmarks.

Each is a ``Policy``: observations [B, obs] -> action indices [B]. They read only what a learned
policy reads (the observation), decoded by the ``ObservationCodec``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .observation import ObservationCodec
from .simulator import Simulator


class ConstantPolicy:
    """Always the same action (e.g. full throttle: "go")."""

    def __init__(self, action_index: int) -> None:
        self.action_index = int(action_index)

    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.int64]:
        return np.full(obs.shape[0], self.action_index, dtype=np.int64)


def go_policy(sim: Simulator) -> ConstantPolicy:
    """Full acceleration whatever the traffic: collides whenever a target is in the way."""
    return ConstantPolicy(int(np.argmax(sim.accelerations_mps2)))


class StopBeforeConflictPolicy:
    """Brakes so as to stand still before the conflict zone, and stays there: never collides
    (targets keep to their lane), never succeeds."""

    def __init__(self, sim: Simulator, margin_m: float = 0.5) -> None:
        self._codec = ObservationCodec.from_simulator(sim)
        self._accels = sim.accelerations_mps2
        self._stop_s = sim.table.zone_enter_s_m - margin_m
        self._dt = sim.scenario.timing.decision_dt_s

    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.int64]:
        s, v = self._codec.ego_s_m(obs), self._codec.ego_speed_mps(obs)
        return _brake_to_stop_before(s, v, self._stop_s, self._accels, self._dt)


def _brake_to_stop_before(s: NDArray[np.float64], v: NDArray[np.float64], stop_s: float,
                          accels: NDArray[np.float64], dt: float) -> NDArray[np.int64]:
    """The gentlest action after which full braking still stops before ``stop_s``."""
    hardest = float(accels.min())
    room = stop_s - s                                                       # [B]
    v1 = np.maximum(v[:, None] + accels[None, :] * dt, 0.0)                 # [B, A]
    travelled = 0.5 * (v[:, None] + v1) * dt
    stopping = v1 ** 2 / (2.0 * -hardest)
    ok = travelled + stopping <= room[:, None]
    # Among admissible actions, the largest acceleration; none admissible -> hardest braking.
    score = np.where(ok, accels[None, :], -np.inf)
    best = np.argmax(score, axis=1)
    return np.where(ok.any(axis=1), best, int(np.argmin(accels))).astype(np.int64)


class GapAcceptancePolicy:
    """Goes when every observed target either clears the conflict zone before the ego enters it
    or reaches it at least ``gap_s`` after the ego has left it (at constant speeds); otherwise
    brakes to wait before the zone. Once inside the zone it commits at full acceleration."""

    def __init__(self, sim: Simulator, gap_s: float) -> None:
        self._codec = ObservationCodec.from_simulator(sim)
        self._accels = sim.accelerations_mps2
        self._dt = sim.scenario.timing.decision_dt_s
        self._enter_s = sim.table.zone_enter_s_m
        self._exit_s = sim.table.zone_exit_s_m
        self._front_d = float(np.max(sim.table.d_hi_m[np.isfinite(sim.table.d_hi_m)]))
        self._clear_d = sim.table.clear_d_m
        self._go = int(np.argmax(self._accels))
        self.gap_s = float(gap_s)

    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.int64]:
        seen = self._codec.decode(obs)
        # Empty slots count too, as the far, fast target their filler describes.
        s, v, d = seen.ego_s_m, seen.ego_speed_mps, seen.target_distance_m
        vt = np.maximum(seen.target_speed_mps, 0.1)
        v_ego = np.maximum(v, 1.0)[:, None]
        t_ego_enter = np.maximum(self._enter_s - s, 0.0)[:, None] / v_ego
        t_ego_exit = np.maximum(self._exit_s - s, 0.0)[:, None] / v_ego
        t_target_arrive = (d - self._front_d) / vt
        t_target_gone = (d - self._clear_d) / vt
        safe = (t_target_gone < t_ego_enter) | (t_target_arrive > t_ego_exit + self.gap_s)
        go = safe.all(axis=1) | (s >= self._enter_s)
        wait = _brake_to_stop_before(s, v, self._enter_s - 0.5, self._accels, self._dt)
        return np.where(go, self._go, wait).astype(np.int64)


class SafeFallbackPolicy:
    """The documented safe behaviour used when no trusted command exists: by the planner node
    when no policy is usable, by the sim node when no command arrives in time.

    If the ego can still stop before the conflict zone (position plus braking distance at the
    hardest deceleration before ``zone_enter_s_m``) it brakes to stand still before it (as
    ``StopBeforeConflictPolicy``); otherwise it is committed and clears the zone at full
    acceleration, since standing in the oncoming lane is the one unsafe place. It never succeeds
    on its own and never stops inside the zone. Reads only the ego's progress and speed."""

    def __init__(self, sim: Simulator) -> None:
        self._codec = ObservationCodec.from_simulator(sim)
        self._zone_enter_s_m = sim.table.zone_enter_s_m
        self._hardest_mps2 = float(sim.accelerations_mps2.min())
        self._go = int(np.argmax(sim.accelerations_mps2))
        self._stop = StopBeforeConflictPolicy(sim)

    def committed(self, obs: NDArray[np.float32]) -> NDArray[np.bool_]:
        """[B] the ego can no longer stop before the conflict zone."""
        s, v = self._codec.ego_s_m(obs), self._codec.ego_speed_mps(obs)
        braking_m = v ** 2 / (2.0 * -self._hardest_mps2)
        return s + braking_m >= self._zone_enter_s_m

    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.int64]:
        return np.where(self.committed(obs), self._go, self._stop(obs)).astype(np.int64)
