"""SUMO's geometry of the left turn against the scenario's (``EgoPath``).

``geometry_report`` reads the generated network and compares, in metres: the ego's approach
(from its start to the junction), the turn (SUMO's internal lanes against the arc R pi / 2),
the exit up to the goal, the arc length at which the ego's centre line crosses the oncoming
lane's (SUMO's shapes intersected with ``sumolib.geomhelper.intersectsAtLengths2D``) and how
far SUMO's lanes lie from the scenario's lines. ``junction_conflict_area`` asks a running
SUMO where its own junction model puts the conflict area (``vehicle.getJunctionFoes``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ...geometry import EgoPath
from ...scenario import Scenario
from ..base import WorldError
from .backend import _import
from .network import SumoNetwork, build_network
from .vtypes import SumoDrivers

if TYPE_CHECKING:
    from .world import SumoWorld


@dataclass(frozen=True)
class GeometryRow:
    name: str
    sumo: float
    scenario: float

    @property
    def error(self) -> float:
        return abs(self.sumo - self.scenario)


@dataclass(frozen=True)
class GeometryReport:
    rows: tuple[GeometryRow, ...]

    def row(self, name: str) -> GeometryRow:
        for r in self.rows:
            if r.name == name:
                return r
        raise KeyError(name)

    @property
    def max_error_m(self) -> float:
        return max(r.error for r in self.rows)

    def markdown(self) -> str:
        lines = ["| quantity | SUMO | scenario | difference |", "|---|---|---|---|"]
        lines += [f"| {r.name} | {r.sumo:.4f} | {r.scenario:.4f} | {r.error:.4f} |"
                  for r in self.rows]
        return "\n".join(lines)


def geometry_report(scenario: Scenario, network: SumoNetwork | None = None) -> GeometryReport:
    """SUMO's lengths and conflict point against the scenario's (builds the network if not
    given)."""
    geomhelper = _import("sumolib.geomhelper")
    net = build_network(scenario, SumoDrivers()) if network is None else network
    path = EgoPath.from_scenario(scenario)
    ego, target = net.ego_route, net.target_route
    x0, y0, _ = path.pose(np.array([0.0]))
    start = ego.offset_of((float(x0[0]), float(y0[0])))
    turn_begin = ego.start_m[1]
    turn_end = ego.start_m[-1]
    gx, gy, _ = path.pose(np.array([path.goal_s_m]))
    goal = ego.offset_of((float(gx[0]), float(gy[0])))
    ego_shape, target_shape = ego.shape(), target.shape()
    crossings = geomhelper.intersectsAtLengths2D(ego_shape, target_shape)
    if not crossings:
        raise WorldError(f"SUMO's left turn never crosses the oncoming lane ({net.net_file})")
    crossing_on_target = min(geomhelper.intersectsAtLengths2D(target_shape, ego_shape))
    cx, cy = path.arc_centre
    internal = [p for lane in ego.lanes[1:-1] for p in lane.shape]
    arc_off = max(abs(math.hypot(x - cx, y - cy) - path.turn_radius_m) for x, y in internal)
    lane_off = max(max(abs(x - path.lane_x_m) for x, _ in ego.lanes[0].shape),
                   max(abs(x - path.target_lane_x_m) for x, _ in target_shape),
                   max(abs(y - path.lane_width_m / 2.0) for _, y in ego.lanes[-1].shape))
    return GeometryReport((
        GeometryRow("approach_m (ego start to the turn)", turn_begin - start,
                    path.approach_length_m),
        GeometryRow("turn_m (the arc)", turn_end - turn_begin, path.arc_length_m),
        GeometryRow("exit_m (the turn to the goal)", goal - turn_end, path.exit_length_m),
        GeometryRow("goal_s_m", goal - start, path.goal_s_m),
        GeometryRow("conflict_s_m (centre lines cross)", min(crossings) - start,
                    path.conflict_s_m),
        GeometryRow("conflict_d_m (the same, on the oncoming lane)",
                    path.conflict_point[1] - (target_shape[0][1] - crossing_on_target), 0.0),
        GeometryRow("arc_offset_m (SUMO's turn from the arc)", arc_off, 0.0),
        GeometryRow("lane_offset_m (SUMO's lanes from the scenario's)", lane_off, 0.0),
    ))


@dataclass(frozen=True)
class ConflictArea:
    """SUMO's conflict area of the ego's left turn with the oncoming straight lane, as SUMO's
    junction model has it (``vehicle.getJunctionFoes``): where it begins and ends along the
    ego's path (arc length of the path point, the scenario's s) and along the oncoming lane
    (distance of the lane point before the conflict point, the scenario's d)."""

    ego_from_s_m: float
    ego_to_s_m: float
    target_from_d_m: float
    target_to_d_m: float


def sumo_conflict_area(world: SumoWorld, seed: int = 0, max_decisions: int = 20,
                       ) -> ConflictArea:
    """Ask SUMO where the conflict area is: a probe episode (it resets ``world``) in which
    SUMO's own driver brings the ego to its waiting position while one cooperative target
    approaches; the target's junction foes then name the ego with both distances."""
    from ...simulator import SimState

    sc = world.scenario
    half = sc.vehicles.length_m / 2.0
    v = sc.targets.desired_speed_min_mps
    initial = SimState(np.zeros(1), np.full(1, sc.ego.initial_speed_mps),
                       np.array([[6.0 * v]]), np.full((1, 1), v), np.full((1, 1), v),
                       np.zeros((1, 1), dtype=np.int8), np.zeros(1, dtype=np.int64),
                       np.zeros(1))
    world.reset(initial, seed, 0)
    vehicle = world._ls.vehicle
    y_cp = world.sim.path.conflict_point[1]
    for _ in range(max_decisions):
        world.step(None)
        if vehicle.getSpeed("ego") > 0.0:
            continue                        # wait until the ego stands: exact distances
        # (foe id, its distance to the area, the foe's, its distance to the area's end, the
        # foe's, lanes, responses): "its" is the target's here, "the foe's" the ego's.
        for foe_id, dist, foe_dist, exit_dist, foe_exit_dist, *_ in vehicle.getJunctionFoes(
                "target0", 0.0):
            if foe_id != "ego":
                continue
            front_y = vehicle.getPosition("target0")[1]
            ego_front_s = float(world.state.ego_s_m[0]) + half
            return ConflictArea(ego_front_s + foe_dist, ego_front_s + foe_exit_dist,
                                front_y - dist - y_cp, front_y - exit_dist - y_cp)
    raise WorldError("SUMO reported no junction foe for the probe episode's target")
