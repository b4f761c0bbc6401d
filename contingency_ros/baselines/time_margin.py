"""The time-margin baseline: gap acceptance at the conflict zone, as an intersection module
(Autoware's, for one) drives an unprotected turn.

At each decision every perceived target not yet past the conflict zone is predicted at its
perceived speed, constant: it occupies the zone from when its front reaches the zone's far
edge in target distance (the largest colliding ``d``) until its rear leaves it (``clear_d``).
The ego's own occupancy interval is predicted under its accelerating action (the largest
acceleration, up to ``ego.max_speed_mps``): from reaching ``zone_enter_s_m`` to reaching
``zone_exit_s_m``. The ego commits (accelerates) when, for every target, its interval ends
``margin_s`` before the target's starts or starts ``margin_s`` after it ends. Otherwise it
keeps its speed while it can still stop before the zone at ``comfort_decel_mps2`` after one
more decision, brakes (at the comfortable deceleration, harder only where stopping before the
zone needs more) and waits at standstill. Inside the zone (ego past ``zone_enter_s_m``), or
past the point where even the hardest braking no longer stops it before the zone, it
accelerates whatever it sees: stopping there would block the oncoming lane.

No belief, no behaviours: the rule sees each target's perceived distance and speed only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..perception import PerceivedScene
from ..simulator import Simulator

# The defaults, chosen with scripts/tune_time_margin.py on validation seeds 10-13 x 200
# (docs/baselines.md: no collision there, then the highest success; success falls as the margin
# grows, so the sweep's smallest margin won). Every other default of the rule reads these.
DEFAULT_MARGIN_S = 0.05
DEFAULT_COMFORT_DECEL_MPS2 = 1.0

_STOPPED_MPS = 1e-3     # an ego slower than this is at standstill


@dataclass(frozen=True)
class TimeMarginParams:
    """The rule's two parameters, both positive and finite."""

    margin_s: float = DEFAULT_MARGIN_S                      # required gap to every target
    comfort_decel_mps2: float = DEFAULT_COMFORT_DECEL_MPS2  # braking to stop before the zone

    def __post_init__(self) -> None:
        for name in ("margin_s", "comfort_decel_mps2"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) \
                    or not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"time-margin {name} must be a positive number, got {value!r}")


def time_to_cover_s(distance_m: float, speed_mps: float, accel_mps2: float,
                    max_speed_mps: float) -> float:
    """Time to travel ``distance_m`` from ``speed_mps`` accelerating at ``accel_mps2`` (> 0)
    until ``max_speed_mps``, then at that speed. 0 for a distance already covered."""
    if distance_m <= 0.0:
        return 0.0
    v0 = min(speed_mps, max_speed_mps)
    t_cap = max(0.0, (max_speed_mps - v0) / accel_mps2)
    d_cap = v0 * t_cap + 0.5 * accel_mps2 * t_cap ** 2
    if distance_m <= d_cap:
        return (-v0 + math.sqrt(v0 * v0 + 2.0 * accel_mps2 * distance_m)) / accel_mps2
    return t_cap + (distance_m - d_cap) / max_speed_mps


class TimeMarginRule:
    """The rule over one episode: ``reset`` at its start, ``act`` on each perceived scene."""

    def __init__(self, sim: Simulator, params: TimeMarginParams | None = None) -> None:
        self.params = TimeMarginParams() if params is None else params
        table = sim.table
        self.zone_enter_s_m = table.zone_enter_s_m
        self.zone_exit_s_m = table.zone_exit_s_m
        finite = table.d_hi_m[np.isfinite(table.d_hi_m)]
        self.target_enter_d_m = float(finite.max())   # a target's front reaches the zone
        self.target_exit_d_m = table.clear_d_m         # ... and its rear has left it
        acc = sim.accelerations_mps2
        self.accelerations_mps2 = acc
        self.go_action = int(np.argmax(acc))
        self.go_accel_mps2 = float(acc[self.go_action])
        if self.go_accel_mps2 <= 0.0:
            raise ValueError("the time-margin rule needs an accelerating action")
        self.hold_action = int(np.argmin(np.abs(acc)))
        self.max_speed_mps = sim.scenario.ego.max_speed_mps
        self.decision_dt_s = sim.scenario.timing.decision_dt_s

    def reset(self) -> None:
        """Nothing carries over between episodes."""

    def ego_interval_s(self, s_m: float, v_mps: float) -> tuple[float, float]:
        """When the ego, accelerating from (s, v), enters and leaves the conflict zone."""
        return (time_to_cover_s(self.zone_enter_s_m - s_m, v_mps, self.go_accel_mps2,
                                self.max_speed_mps),
                time_to_cover_s(self.zone_exit_s_m - s_m, v_mps, self.go_accel_mps2,
                                self.max_speed_mps))

    def target_intervals_s(self, d_m: np.ndarray, v_mps: np.ndarray,
                           ) -> tuple[np.ndarray, np.ndarray]:
        """When each target not yet past the zone enters and leaves it at constant speed
        (inf for a target at standstill outside it; a standing one inside it never leaves)."""
        live = d_m >= self.target_exit_d_m
        d, v = d_m[live], v_mps[live]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_in = np.where(d > self.target_enter_d_m,
                            np.where(v > 0.0, (d - self.target_enter_d_m) / v, np.inf), 0.0)
            t_out = np.where(v > 0.0, (d - self.target_exit_d_m) / v, np.inf)
        return t_in, t_out

    def gap_accepted(self, scene: PerceivedScene) -> bool:
        """Every target's interval clears the ego's by ``margin_s``."""
        enter_s, exit_s = self.ego_interval_s(scene.ego_s_m, scene.ego_v_mps)
        t_in, t_out = self.target_intervals_s(scene.target_d_m, scene.target_v_mps)
        m = self.params.margin_s
        return bool(np.all((exit_s + m <= t_in) | (enter_s >= t_out + m)))

    def brake_action(self, s_m: float, v_mps: float) -> int:
        """Keep the speed while one more decision still leaves room to stop before the zone
        at the comfortable deceleration; then brake with the gentlest action that both reaches
        that deceleration and stops before the zone (the hardest if none does)."""
        if v_mps <= _STOPPED_MPS:
            return self.hold_action
        room_m = self.zone_enter_s_m - s_m
        comfort = self.params.comfort_decel_mps2
        if room_m - v_mps * self.decision_dt_s > v_mps * v_mps / (2.0 * comfort):
            return self.hold_action
        needed = max(comfort, v_mps * v_mps / (2.0 * room_m) if room_m > 0.0 else math.inf)
        decel = -self.accelerations_mps2
        ok = np.flatnonzero(decel >= needed - 1e-9)
        if ok.size == 0:
            return int(np.argmax(decel))
        return int(ok[np.argmin(decel[ok])])

    def past_stopping_point(self, s_m: float, v_mps: float) -> bool:
        """In the zone, or too close and fast to stop before it with the hardest braking."""
        room_m = self.zone_enter_s_m - s_m
        hardest = float(-self.accelerations_mps2.min())
        return room_m <= 0.0 or (hardest > 0.0 and v_mps * v_mps / (2.0 * hardest) > room_m)

    def act(self, scene: PerceivedScene) -> int:
        """The action index for this decision."""
        if self.past_stopping_point(scene.ego_s_m, scene.ego_v_mps) \
                or self.gap_accepted(scene):
            return self.go_action
        return self.brake_action(scene.ego_s_m, scene.ego_v_mps)
