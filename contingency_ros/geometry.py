"""Road geometry, vehicle footprints and the conflict table of the left turn.

The ego's reference point (centre of its footprint) follows a fixed path parameterised by arc
length ``s``: straight north in the northbound lane, a circular left arc across the southbound
lane, straight west in the westbound lane. Targets drive south along the centre of the southbound
lane; a target is located by ``d``, the distance of its centre before the conflict point (where
the two centre lines cross), positive while approaching.

Collision is the overlap of the two 5 x 2 m rectangles. Because a target moves on a straight line,
the set of target positions ``d`` whose footprint overlaps the ego's footprint at a given ``s`` is
one interval (both shapes are convex). ``ConflictTable`` samples that interval exactly (polygon
clipping) on a fine grid of ``s`` and keeps, per grid cell, the union of the intervals at its two
ends, so the look-up used by the simulator never misses an overlap that exact geometry has at a
grid point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .scenario import Scenario

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class EgoPath:
    """The ego's left-turn path. Units: metres, radians (heading 0 = east, pi/2 = north)."""

    lane_width_m: float
    turn_radius_m: float
    approach_length_m: float
    exit_length_m: float

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> EgoPath:
        g = scenario.geometry
        return cls(g.lane_width_m, g.turn_radius_m, g.approach_length_m, g.exit_length_m)

    @property
    def lane_x_m(self) -> float:
        """x of the ego's (northbound) lane centre."""
        return self.lane_width_m / 2.0

    @property
    def target_lane_x_m(self) -> float:
        """x of the oncoming (southbound) lane centre."""
        return -self.lane_width_m / 2.0

    @property
    def arc_start_y_m(self) -> float:
        # The arc ends in the westbound lane, y = +lane_width/2, heading west.
        return self.lane_width_m / 2.0 - self.turn_radius_m

    @property
    def arc_centre(self) -> tuple[float, float]:
        return (self.lane_x_m - self.turn_radius_m, self.arc_start_y_m)

    @property
    def arc_length_m(self) -> float:
        return self.turn_radius_m * math.pi / 2.0

    @property
    def goal_s_m(self) -> float:
        """Arc length at which the ego has left the intersection (success)."""
        return self.approach_length_m + self.arc_length_m + self.exit_length_m

    @property
    def conflict_s_m(self) -> float:
        """Arc length at which the ego's centre crosses the oncoming lane's centre line."""
        cos_theta = (self.turn_radius_m - self.lane_width_m) / self.turn_radius_m
        return self.approach_length_m + self.turn_radius_m * math.acos(cos_theta)

    @property
    def conflict_point(self) -> tuple[float, float]:
        x, y, _ = self.pose(np.array([self.conflict_s_m]))
        return (float(x[0]), float(y[0]))

    def pose(self, s_m: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Centre (x, y) and heading of the ego at arc length ``s_m`` (any shape)."""
        s = np.asarray(s_m, dtype=np.float64)
        cx, cy = self.arc_centre
        r = self.turn_radius_m
        start_y = self.arc_start_y_m - self.approach_length_m
        theta = np.clip((s - self.approach_length_m) / r, 0.0, math.pi / 2.0)
        on_approach = s < self.approach_length_m
        after_arc = s > self.approach_length_m + self.arc_length_m
        x = np.where(on_approach, self.lane_x_m, cx + r * np.cos(theta))
        y = np.where(on_approach, start_y + s, cy + r * np.sin(theta))
        beyond = s - self.approach_length_m - self.arc_length_m
        x = np.where(after_arc, cx - beyond, x)
        y = np.where(after_arc, cy + r, y)
        heading = math.pi / 2.0 + theta
        return x, y, heading

    def target_centre(self, d_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Centre of a target at distance ``d_m`` before the conflict point (heading south)."""
        _, cy = self.conflict_point
        d = np.asarray(d_m, dtype=np.float64)
        return np.full_like(d, self.target_lane_x_m), cy + d


def rectangle_corners(x: float, y: float, heading: float, length: float,
                      width: float) -> FloatArray:
    """The four corners (4, 2), counter-clockwise, of a rectangle centred at (x, y)."""
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = length / 2.0, width / 2.0
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([x, y])


def rectangles_overlap(a: FloatArray, b: FloatArray) -> bool:
    """Separating-axis test for two convex quadrilaterals given as (4, 2) corner arrays.

    Touching edges count as overlap (closed sets), as the conflict table does.
    """
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for ex, ey in edges:
            axis = np.array([-ey, ex])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def _clip_polygon_x(poly: list[tuple[float, float]], x_bound: float,
                    keep_greater: bool) -> list[tuple[float, float]]:
    """Sutherland-Hodgman clip of a polygon by the half-plane x >= bound (or x <= bound)."""
    def inside(p: tuple[float, float]) -> bool:
        return p[0] >= x_bound if keep_greater else p[0] <= x_bound

    out: list[tuple[float, float]] = []
    for i, cur in enumerate(poly):
        prev = poly[i - 1]
        if inside(cur):
            if not inside(prev):
                out.append(_cross_x(prev, cur, x_bound))
            out.append(cur)
        elif inside(prev):
            out.append(_cross_x(prev, cur, x_bound))
    return out


def _cross_x(p: tuple[float, float], q: tuple[float, float], x_bound: float) -> tuple[float, float]:
    t = (x_bound - p[0]) / (q[0] - p[0])
    return (x_bound, p[1] + t * (q[1] - p[1]))


def overlap_interval(path: EgoPath, s_m: float, length_m: float,
                     width_m: float) -> tuple[float, float] | None:
    """Exact interval of target positions ``d`` whose footprint overlaps the ego's at ``s_m``.

    The target footprint is the axis-aligned box x in [lane_x - w/2, lane_x + w/2], y in
    [cy + d - l/2, cy + d + l/2]. It meets the ego polygon iff the part of the ego polygon inside
    that vertical strip has a y-range reaching [y_lo, y_hi]; so d in [y_lo - cy - l/2,
    y_hi - cy + l/2]. None when the ego polygon never enters the strip.
    """
    x, y, h = path.pose(np.array([s_m]))
    corners = rectangle_corners(float(x[0]), float(y[0]), float(h[0]), length_m, width_m)
    poly = [(float(px), float(py)) for px, py in corners]
    x_lo = path.target_lane_x_m - width_m / 2.0
    x_hi = path.target_lane_x_m + width_m / 2.0
    poly = _clip_polygon_x(poly, x_lo, keep_greater=True)
    if poly:
        poly = _clip_polygon_x(poly, x_hi, keep_greater=False)
    if not poly:
        return None
    ys = [p[1] for p in poly]
    _, cy = path.conflict_point
    return (min(ys) - cy - length_m / 2.0, max(ys) - cy + length_m / 2.0)


@dataclass(frozen=True)
class ConflictTable:
    """Per-cell interval [d_lo, d_hi] of colliding target positions over a grid of ego ``s``.

    Cell k covers s in [k * ds, (k + 1) * ds); empty cells hold d_lo = +inf, d_hi = -inf.
    """

    ds_m: float
    d_lo_m: FloatArray
    d_hi_m: FloatArray
    zone_enter_s_m: float   # first s at which any overlap is possible
    zone_exit_s_m: float    # past this s the ego can no longer be hit
    clear_d_m: float        # a target with d below this can no longer hit the ego anywhere

    @classmethod
    def build(cls, scenario: Scenario, ds_m: float = 0.02) -> ConflictTable:
        path = EgoPath.from_scenario(scenario)
        length, width = scenario.vehicles.length_m, scenario.vehicles.width_m
        n_points = math.ceil(path.goal_s_m / ds_m) + 2
        lo = np.full(n_points, np.inf)
        hi = np.full(n_points, -np.inf)
        for k in range(n_points):
            interval = overlap_interval(path, k * ds_m, length, width)
            if interval is not None:
                lo[k], hi[k] = interval
        # Union of the exact intervals at both ends of each cell.
        cell_lo = np.minimum(lo[:-1], lo[1:])
        cell_hi = np.maximum(hi[:-1], hi[1:])
        occupied = np.flatnonzero(np.isfinite(cell_lo))
        if occupied.size == 0:
            raise ValueError("the ego path never crosses the oncoming lane: check the geometry")
        return cls(
            ds_m=ds_m,
            d_lo_m=cell_lo,
            d_hi_m=cell_hi,
            zone_enter_s_m=float(occupied[0] * ds_m),
            zone_exit_s_m=float((occupied[-1] + 1) * ds_m),
            clear_d_m=float(cell_lo[occupied].min()),
        )

    def collides(self, ego_s_m: FloatArray, target_d_m: FloatArray) -> NDArray[np.bool_]:
        """Overlap of the ego at ``ego_s_m`` [B] with targets at ``target_d_m`` [B, N]."""
        k = np.clip((ego_s_m / self.ds_m).astype(np.int64), 0, self.d_lo_m.size - 1)
        lo = self.d_lo_m[k][:, None]
        hi = self.d_hi_m[k][:, None]
        return (target_d_m >= lo) & (target_d_m <= hi)
