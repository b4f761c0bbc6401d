"""Road geometry and the conflict table against exact rectangle geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from contingency_ros.geometry import (
    ConflictTable,
    EgoPath,
    overlap_interval,
    rectangle_corners,
    rectangles_overlap,
)
from contingency_ros.scenario import Scenario
from contingency_ros.simulator import Simulator

TARGET_HEADING = -math.pi / 2.0


def sat_overlap(path: EgoPath, scenario: Scenario, s: float, d: float) -> bool:
    """Exact separating-axis test of the ego at ``s`` against a target at ``d``."""
    length, width = scenario.vehicles.length_m, scenario.vehicles.width_m
    x, y, h = path.pose(np.array([s]))
    tx, ty = path.target_centre(np.array([d]))
    ego = rectangle_corners(float(x[0]), float(y[0]), float(h[0]), length, width)
    target = rectangle_corners(float(tx[0]), float(ty[0]), TARGET_HEADING, length, width)
    return rectangles_overlap(ego, target)


def table_hit(table: ConflictTable, s: float, d: float) -> bool:
    return bool(table.collides(np.array([s]), np.array([[d]]))[0, 0])


# ------------------------------------------------------------------------ exact primitives
def test_rectangles_overlap_basic_cases() -> None:
    a = rectangle_corners(0.0, 0.0, 0.0, 4.0, 2.0)
    assert rectangles_overlap(a, a)
    assert rectangles_overlap(a, rectangle_corners(3.9, 0.0, 0.0, 4.0, 2.0))
    assert rectangles_overlap(a, rectangle_corners(4.0, 0.0, 0.0, 4.0, 2.0))   # touching
    assert not rectangles_overlap(a, rectangle_corners(4.01, 0.0, 0.0, 4.0, 2.0))
    assert not rectangles_overlap(a, rectangle_corners(0.0, 2.01, 0.0, 4.0, 2.0))
    # A rotated square whose corners poke past the other box's bounding extents.
    diamond = rectangle_corners(2.0 + math.sqrt(2.0) - 0.01, 0.0, math.pi / 4, 2.0, 2.0)
    assert rectangles_overlap(a, diamond)
    diamond = rectangle_corners(2.0 + math.sqrt(2.0) + 0.01, 0.0, math.pi / 4, 2.0, 2.0)
    assert not rectangles_overlap(a, diamond)
    # A thin bar at 135 deg off a's corner: the bounding boxes overlap and a's own axes do not
    # separate, only the bar's normal (1, 1)/sqrt(2) does, where a reaches 3/sqrt(2).
    def bar(gap: float) -> np.ndarray:
        c = (3.0 / math.sqrt(2.0) + 0.25 + gap) / math.sqrt(2.0)
        return rectangle_corners(c, c, 3 * math.pi / 4, 4.0, 0.5)

    assert bar(0.05)[:, 0].min() < 2.0 and bar(0.05)[:, 1].min() < 1.0   # AABBs overlap
    assert not rectangles_overlap(a, bar(0.05))
    assert not rectangles_overlap(bar(0.05), a)
    assert rectangles_overlap(a, bar(-0.05))


def test_rectangle_corners_are_counter_clockwise_and_sized() -> None:
    c = rectangle_corners(1.0, 2.0, math.pi / 2, 5.0, 2.0)
    assert c.shape == (4, 2)
    np.testing.assert_allclose(c.mean(axis=0), [1.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(c[0], [0.0, 4.5], atol=1e-12)   # front-left when heading north
    x, y = c[:, 0], c[:, 1]
    signed_area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert signed_area == pytest.approx(10.0)


# ------------------------------------------------------------------------------- the path
def test_conflict_point_lies_on_both_centre_lines(sim: Simulator) -> None:
    path = sim.path
    cx, cy = path.conflict_point
    assert cx == pytest.approx(path.target_lane_x_m, abs=1e-9)     # oncoming lane centre line
    ax, ay = path.arc_centre
    assert math.hypot(cx - ax, cy - ay) == pytest.approx(path.turn_radius_m, abs=1e-9)
    assert path.approach_length_m < path.conflict_s_m < path.approach_length_m + \
        path.arc_length_m
    tx, ty = path.target_centre(np.array([0.0]))
    assert (float(tx[0]), float(ty[0])) == pytest.approx((cx, cy), abs=1e-12)
    # d is the distance before the conflict point along a southbound lane: larger d is north.
    _, ty = path.target_centre(np.array([10.0]))
    assert float(ty[0]) == pytest.approx(cy + 10.0)


def test_conflict_zone_brackets_the_conflict_point(sim: Simulator) -> None:
    table, path = sim.table, sim.path
    assert 0.0 < table.zone_enter_s_m < path.conflict_s_m < table.zone_exit_s_m < path.goal_s_m
    assert table.clear_d_m < 0.0
    # Standing at the conflict point, a target right on it collides; one far away does not.
    assert table_hit(table, path.conflict_s_m, 0.0)
    assert not table_hit(table, path.conflict_s_m, 50.0)
    assert not table_hit(table, table.zone_enter_s_m - 0.5, 0.0)
    assert not table_hit(table, table.zone_exit_s_m + 0.5, 0.0)


def test_zone_edges_match_exact_geometry(sim: Simulator, scenario: Scenario) -> None:
    """The zone is where some target position overlaps: none before enter, none after exit."""
    path, table = sim.path, sim.table
    length, width = scenario.vehicles.length_m, scenario.vehicles.width_m
    before = np.arange(0.0, table.zone_enter_s_m - 1e-6, 0.05)
    after = np.arange(table.zone_exit_s_m + 1e-6, path.goal_s_m + 2.0, 0.05)
    assert all(overlap_interval(path, float(s), length, width) is None for s in before)
    assert all(overlap_interval(path, float(s), length, width) is None for s in after)
    assert overlap_interval(path, table.zone_enter_s_m + table.ds_m, length, width) is not None
    assert overlap_interval(path, table.zone_exit_s_m - 2 * table.ds_m, length, width) is not None


def test_pose_endpoints_and_headings(sim: Simulator) -> None:
    path = sim.path
    x, y, h = path.pose(np.array([0.0, path.goal_s_m]))
    assert (x[0], h[0]) == pytest.approx((path.lane_x_m, math.pi / 2))       # northbound
    assert y[0] == pytest.approx(path.arc_start_y_m - path.approach_length_m)
    assert (y[1], h[1]) == pytest.approx((path.lane_width_m / 2, math.pi))   # westbound lane
    ax, _ = path.arc_centre
    assert x[1] == pytest.approx(ax - path.exit_length_m)


@pytest.mark.parametrize("which", ["arc_start", "arc_end"])
def test_pose_is_continuous_at_the_arc_ends(sim: Simulator, which: str) -> None:
    path = sim.path
    s0 = path.approach_length_m if which == "arc_start" else (path.approach_length_m
                                                              + path.arc_length_m)
    eps = 1e-7
    x, y, h = path.pose(np.array([s0 - eps, s0, s0 + eps]))
    assert np.ptp(x) < 1e-6 and np.ptp(y) < 1e-6 and np.ptp(h) < 1e-6


def test_path_is_unit_speed_and_heading_follows_it(sim: Simulator) -> None:
    path = sim.path
    s = np.linspace(0.0, path.goal_s_m, 4001)
    x, y, h = path.pose(s)
    step = np.hypot(np.diff(x), np.diff(y))
    np.testing.assert_allclose(step, s[1] - s[0], rtol=1e-4)
    direction = np.arctan2(np.diff(y), np.diff(x))
    mid_heading = 0.5 * (h[:-1] + h[1:])
    np.testing.assert_allclose(np.angle(np.exp(1j * (direction - mid_heading))), 0.0, atol=1e-3)
    assert np.all(np.diff(h) >= 0.0)        # a left turn: heading never decreases


# ---------------------------------------------------------------------- the conflict table
def test_overlap_interval_matches_sat_at_its_ends(sim: Simulator, scenario: Scenario) -> None:
    path, table = sim.path, sim.table
    length, width = scenario.vehicles.length_m, scenario.vehicles.width_m
    tested = 0
    for s in np.linspace(table.zone_enter_s_m, table.zone_exit_s_m, 60):
        interval = overlap_interval(path, float(s), length, width)
        if interval is None:
            continue
        lo, hi = interval
        tested += 1
        eps = 1e-6
        assert sat_overlap(path, scenario, s, lo + eps) and sat_overlap(path, scenario, s, hi - eps)
        assert sat_overlap(path, scenario, s, 0.5 * (lo + hi))
        assert not sat_overlap(path, scenario, s, lo - eps)
        assert not sat_overlap(path, scenario, s, hi + eps)
    assert tested >= 55


def test_table_agrees_with_separating_axis_test_on_random_pairs(
        sim: Simulator, scenario: Scenario) -> None:
    """Every exact overlap is reported; table-only hits are within a grid cell of an overlap."""
    path, table = sim.path, sim.table
    rng = np.random.default_rng(2024)
    n = 4000
    finite_hi = table.d_hi_m[np.isfinite(table.d_hi_m)]
    s_samples = rng.uniform(table.zone_enter_s_m - 1.0, table.zone_exit_s_m + 1.0, n)
    d_samples = rng.uniform(table.clear_d_m - 1.0, float(finite_hi.max()) + 1.0, n)
    hits = table.collides(s_samples, d_samples[:, None])[:, 0]
    sat = np.array([sat_overlap(path, scenario, s, d) for s, d in zip(s_samples, d_samples,
                                                                       strict=True)])
    assert sat.sum() > 1000                           # the sample really exercises the zone
    missed = np.flatnonzero(sat & ~hits)
    assert missed.size == 0, f"table misses exact overlaps at (s, d) = " \
        f"{list(zip(s_samples[missed], d_samples[missed], strict=True))[:5]}"
    extra = np.flatnonzero(hits & ~sat)
    assert extra.size < 0.05 * sat.sum()              # conservative, but only slightly
    for i in extra:
        s, d = float(s_samples[i]), float(d_samples[i])
        k = int(s / table.ds_m)
        near = (sat_overlap(path, scenario, k * table.ds_m, d)
                or sat_overlap(path, scenario, (k + 1) * table.ds_m, d)
                or sat_overlap(path, scenario, s, d + 0.05)
                or sat_overlap(path, scenario, s, d - 0.05))
        assert near, f"table-only hit at s={s}, d={d} is not near a true overlap"


def test_table_holds_the_exact_interval_at_every_grid_point(sim: Simulator,
                                                            scenario: Scenario) -> None:
    path, table = sim.path, sim.table
    length, width = scenario.vehicles.length_m, scenario.vehicles.width_m
    k0 = int(table.zone_enter_s_m / table.ds_m) - 3
    k1 = int(table.zone_exit_s_m / table.ds_m) + 3
    for k in range(max(k0, 1), k1):
        interval = overlap_interval(path, k * table.ds_m, length, width)
        if interval is None:
            continue
        for cell in (k - 1, k):        # the grid point ends cell k - 1 and starts cell k
            assert table.d_lo_m[cell] <= interval[0] and interval[1] <= table.d_hi_m[cell]


def test_table_slack_inside_cells_is_millimetres(sim: Simulator, scenario: Scenario) -> None:
    """Between grid points the exact interval may poke out of the cell's union of its ends
    (the table is exact at grid points only); with ds = 2 cm that slack stays below 5 mm."""
    path, table = sim.path, sim.table
    length, width = scenario.vehicles.length_m, scenario.vehicles.width_m
    worst = 0.0
    k0 = int(table.zone_enter_s_m / table.ds_m) - 1
    k1 = int(table.zone_exit_s_m / table.ds_m) + 1
    for k in range(k0, k1):
        for frac in (0.25, 0.5, 0.75):
            interval = overlap_interval(path, (k + frac) * table.ds_m, length, width)
            if interval is None:
                continue
            worst = max(worst, table.d_lo_m[k] - interval[0], interval[1] - table.d_hi_m[k])
    assert worst < 0.005


def test_collides_broadcasts_batch_and_targets(sim: Simulator) -> None:
    table, path = sim.table, sim.path
    s = np.array([path.conflict_s_m, 0.0, path.conflict_s_m])
    d = np.array([[0.0, 40.0], [0.0, 0.0], [table.clear_d_m - 0.01, 1.0]])
    out = table.collides(s, d)
    assert out.dtype == np.bool_ and out.shape == (3, 2)
    assert out.tolist() == [[True, False], [False, False], [False, True]]
    # Beyond the table the last (empty) cell is used: no collision, no index error.
    assert not table.collides(np.array([path.goal_s_m + 50.0]), np.array([[0.0]])).any()


def test_build_with_finer_grid_is_nearly_identical(scenario: Scenario, sim: Simulator) -> None:
    fine = ConflictTable.build(scenario, ds_m=0.01)
    assert fine.zone_enter_s_m == pytest.approx(sim.table.zone_enter_s_m, abs=0.021)
    assert fine.zone_exit_s_m == pytest.approx(sim.table.zone_exit_s_m, abs=0.021)
    assert fine.clear_d_m == pytest.approx(sim.table.clear_d_m, abs=1e-3)
