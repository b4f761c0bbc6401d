"""Static occluders: the line-of-sight geometry, perception behind an occluder, and the
scenario loader's refusals."""

from __future__ import annotations

import numpy as np
import pytest
from builders import make_state

from contingency_ros.occlusion import inside, line_of_sight, polygon_problem, segments_meet
from contingency_ros.perception import Perception
from contingency_ros.scenario import Scenario, ScenarioError, load_scenario
from contingency_ros.simulator import Simulator
from contingency_ros.world_conditions import OCCLUDED_CORNER_POLYGON_M, by_name

SQUARE = ((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0))


def with_occluders(*polygons: object) -> Scenario:
    items = [{"name": f"o{k}", "polygon_m": [list(v) for v in p]}  # type: ignore[attr-defined]
             for k, p in enumerate(polygons)]
    return load_scenario().replace(**{"perception.occluders": items})


def test_segments_meet_across_and_not_beside() -> None:
    p1, p2 = np.array([-1.0, 1.0]), np.array([3.0, 1.0])
    assert segments_meet(p1, p2, np.array([1.0, 0.0]), np.array([1.0, 2.0]))
    assert not segments_meet(p1, p2, np.array([1.0, 1.5]), np.array([1.0, 2.0]))
    assert not segments_meet(p1, np.array([0.5, 1.0]), np.array([1.0, 0.0]),
                             np.array([1.0, 2.0]))


def test_inside_the_square_and_outside() -> None:
    x, y = np.array([1.0, 3.0, -0.1, 1.9]), np.array([1.0, 1.0, 1.0, 0.1])
    assert inside(x, y, SQUARE).tolist() == [True, False, False, True]


def test_line_of_sight_is_blocked_only_through_the_polygon() -> None:
    ex, ey = np.array([-2.0]), np.array([1.0])
    tx = np.array([[4.0, 4.0, 1.0]])
    ty = np.array([[1.0, 5.0, 1.0]])     # through the square, above it, inside it
    assert line_of_sight(ex, ey, tx, ty, [SQUARE]).tolist() == [[False, True, False]]
    assert line_of_sight(ex, ey, tx, ty, []).all()


@pytest.mark.parametrize(("polygon", "why"), [
    (((0, 0), (1, 0), (1, 1)), "needs at least three vertices"),
    (((0, 0), (1, 0), (1, 1), (0, 1)), "is not closed"),
    (((0, 0), (1, 1), (1, 0), (0, 1), (0, 0)), "intersects itself"),
    (((0, 0), (1, 0), (2, 0), (0, 0)), "has no area"),
    (((0, 0), (1, 0), (1, 0), (0, 1), (0, 0)), "repeats a vertex"),
    (((0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 0, 1)), "pair"),
])
def test_polygon_problems_are_named(polygon: tuple[tuple[float, ...], ...], why: str) -> None:
    problem = polygon_problem(polygon)
    assert problem is not None and why in problem
    assert polygon_problem(SQUARE) is None


@pytest.mark.parametrize(("polygon", "why"), [
    (((5.0, 5.0), (6.0, 6.0), (6.0, 5.0), (5.0, 6.0), (5.0, 5.0)), "intersects itself"),
    (((5.0, 5.0), (6.0, 5.0), (6.0, 6.0)), "needs at least three vertices"),
    (((1.0, -30.0), (3.0, -30.0), (3.0, -26.0), (1.0, -26.0), (1.0, -30.0)),
     "covers the ego's start (2, -28)"),
    (((1.0, -12.0), (3.0, -12.0), (3.0, -10.0), (1.0, -10.0), (1.0, -12.0)),
     "covers the ego's path at s = 16.00 m"),
])
def test_the_loader_refuses_a_bad_occluder_naming_the_field(
        polygon: tuple[tuple[float, ...], ...], why: str) -> None:
    with pytest.raises(ScenarioError, match=r"perception\.occluders\[0\]\.polygon_m") as err:
        with_occluders(polygon)
    assert why in str(err.value)


def test_the_loader_refuses_a_duplicate_name_and_a_non_positive_range() -> None:
    square = [[5.0, 5.0], [6.0, 5.0], [6.0, 6.0], [5.0, 6.0], [5.0, 5.0]]
    with pytest.raises(ScenarioError, match=r"perception\.occluders\[1\]\.name' = 'a'"):
        load_scenario().replace(**{"perception.occluders": [
            {"name": "a", "polygon_m": square}, {"name": "a", "polygon_m": square}]})
    for bad in (0, -5):
        with pytest.raises(ScenarioError, match=rf"perception\.sensing_range_m' = {bad}"):
            load_scenario(None, [f"perception.sensing_range_m={bad}"])


def test_the_occluded_corner_round_trips_through_the_loader() -> None:
    scenario = load_scenario(None, by_name("occluded_corner").world_overrides)
    (truck,) = scenario.perception.occluders
    assert truck.polygon_m == OCCLUDED_CORNER_POLYGON_M
    again = load_scenario().replace(**{"perception": scenario.to_dict()["perception"]})
    assert again.digest() == scenario.digest() != load_scenario().digest()
    assert again.policy_digest() == load_scenario().policy_digest()


def test_a_target_behind_the_truck_is_not_reported_until_the_line_of_sight_clears() -> None:
    scenario = load_scenario(None, by_name("occluded_corner").world_overrides)
    sim = Simulator(scenario)
    perception = Perception(sim)
    # From the start of the turn (s = 20 m) the truck hides the lane beyond d = 25 m; from the
    # ego's start (s = 0) it hides it only beyond 52 m.
    near_the_turn = make_state(20.0, 3.0, [10.0, 40.0], [1, 1])
    assert perception.sense(near_the_turn, None).target_id.tolist() == [0]
    at_start = make_state(0.0, 3.0, [10.0, 40.0], [1, 1])
    assert perception.sense(at_start, None).target_id.tolist() == [0, 1]
    # Or the target comes past the truck: at d = 20 m it is in view from s = 20 m.
    closer = make_state(20.0, 3.0, [10.0, 20.0], [1, 1])
    assert perception.sense(closer, None).target_id.tolist() == [0, 1]
    unoccluded = Perception(Simulator(load_scenario()))
    assert unoccluded.sense(near_the_turn, None).target_id.tolist() == [0, 1]


def test_an_occluder_changes_what_is_reported_never_the_readings() -> None:
    noisy = ["perception.position_noise_std_m=0.5", "perception.speed_noise_std_mps=0.5"]
    clear = Perception(Simulator(load_scenario(None, noisy)))
    corner = Perception(Simulator(load_scenario(
        None, [*noisy, *by_name("occluded_corner").world_overrides])))
    state = make_state(20.0, 3.0, [10.0, 40.0, 60.0], [1, 0, 1])
    a = clear.sense(state, np.random.default_rng(3))
    b = corner.sense(state, np.random.default_rng(3))
    assert b.target_id.tolist() == [0] and a.target_id.tolist() == [0, 1, 2]
    assert b.target_d_m[0] == a.target_d_m[0] and b.target_v_mps[0] == a.target_v_mps[0]
