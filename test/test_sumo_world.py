"""The SUMO world (``worlds.sumo``): its network against the scenario's geometry, SUMO's
cooperative and aggressive drivers, collisions (SUMO's and the footprints'), reproducible
episodes, the ego's kinematics against the packaged simulator, and its errors.

Skipped, with the reason, where the ``sumo`` extra (libsumo) is not installed. One SumoWorld
serves the module (libsumo runs one simulation per process); the network is built into a
temporary cache.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from contingency_ros.episodes import episode_initial_state
from contingency_ros.scenario import Scenario, load_scenario
from contingency_ros.scripted import StopBeforeConflictPolicy
from contingency_ros.simulator import AGGRESSIVE, COOPERATIVE, SimState
from contingency_ros.worlds import PackagedWorld, WorldError, make_world
from contingency_ros.worlds.sumo import (
    SumoDrivers,
    SumoWorld,
    build_network,
    geometry_report,
    sumo_conflict_area,
)
from contingency_ros.worlds.sumo import network as network_module

# The package imports without SUMO; every test here needs it.
pytest.importorskip("libsumo", reason="the sumo extra is not installed: "
                    "pip install 'contingency_ros[sumo]'")

REPO = Path(__file__).resolve().parents[1]
GEOMETRY_TOLERANCE_M = 0.01     # SUMO's lanes and lengths against the scenario's
BRAKE, HOLD = 0, 3              # action indices of -4 and 0 m/s^2
HALT_BRAKING_S_M = 25.0         # cruising at 6 m/s, braking from here stops the ego at 31.5 m


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    path = tmp_path_factory.mktemp("sumo-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(network_module.CACHE_ENV, str(path))
        yield path


@pytest.fixture(scope="module")
def world(cache: Path) -> Iterator[SumoWorld]:
    with SumoWorld(load_scenario()) as w:
        yield w


def make_initial(scenario: Scenario, d_m: list[float], behaviour: list[int],
                 v_mps: float = 9.0, ego_s_m: float = 0.0) -> SimState:
    n = len(d_m)
    return SimState(np.array([ego_s_m]), np.array([scenario.ego.initial_speed_mps]),
                    np.array([d_m], dtype=float), np.full((1, n), v_mps),
                    np.full((1, n), v_mps), np.array([behaviour], dtype=np.int8),
                    np.zeros(1, dtype=np.int64), np.zeros(1))


def halt_in_the_oncoming_lane(world: SumoWorld, decisions: int) -> list[SimState]:
    """Cruise, then brake to a stop with the ego's footprint across the oncoming lane."""
    states = []
    for _ in range(decisions):
        out = world.step(HOLD if world.state.ego_s_m[0] < HALT_BRAKING_S_M else BRAKE)
        states.append(world.state.copy())
        if out.terminated[0] or out.truncated[0]:
            break
    return states


# ------------------------------------------------------------------------------- network
@pytest.mark.parametrize("overrides", [{}, {"geometry.turn_radius_m": 12.0,
                                            "geometry.lane_width_m": 3.5,
                                            "geometry.approach_length_m": 25.0}])
def test_the_sumo_network_matches_the_scenarios_geometry(cache: Path, overrides: dict) -> None:
    scenario = load_scenario().replace(**overrides)
    report = geometry_report(scenario)
    assert report.max_error_m < GEOMETRY_TOLERANCE_M, report.markdown()
    assert {"approach_m", "turn_m", "exit_m", "conflict_s_m"} <= {
        r.name.split()[0] for r in report.rows}


def test_sumos_conflict_area_holds_the_scenarios_conflict_point(world: SumoWorld) -> None:
    area = sumo_conflict_area(world)
    path = world.sim.path
    assert area.ego_from_s_m < path.conflict_s_m < area.ego_to_s_m
    assert area.target_from_d_m > 0.0 > area.target_to_d_m
    # Both lie within the scenario's footprint zone along the ego's path.
    assert world.sim.table.zone_enter_s_m < area.ego_from_s_m
    assert area.ego_to_s_m < world.sim.table.zone_exit_s_m


def test_the_network_is_built_once_and_read_from_the_cache(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(network_module.CACHE_ENV, str(tmp_path))
    first = build_network(load_scenario(), SumoDrivers())
    assert first.directory.parent == tmp_path and first.net_file.is_file()

    def no_netconvert(*args: object, **kwargs: object) -> None:
        raise AssertionError("netconvert ran although the network was cached")
    monkeypatch.setattr(network_module.subprocess, "run", no_netconvert)
    again = build_network(load_scenario(), SumoDrivers())
    assert again.digest == first.digest
    other = SumoDrivers(target_sigma=0.2)
    with pytest.raises(AssertionError, match="netconvert ran"):
        build_network(load_scenario(), other)     # another driver: another digest
    first.route_file.write_text("<routes/>")
    with pytest.raises(AssertionError, match="netconvert ran"):
        build_network(load_scenario(), SumoDrivers())     # an altered file: rebuilt


# ------------------------------------------------------------------------------- episodes
def test_reset_places_every_vehicle_where_the_initial_state_says(world: SumoWorld) -> None:
    sc = world.scenario
    # One target inside the junction (placed by moveTo), one on the approach, one far away.
    initial = make_initial(sc, [-3.0, 20.0, 400.0], [AGGRESSIVE, COOPERATIVE, AGGRESSIVE])
    initial.target_v_mps[0] = [8.5, 9.0, 9.5]
    initial.target_desired_v_mps[0] = [8.5, 9.0, 9.5]
    state = world.reset(initial, 0, 0)
    np.testing.assert_allclose(state.target_d_m, initial.target_d_m, atol=1e-6)
    np.testing.assert_allclose(state.target_v_mps, initial.target_v_mps, atol=1e-9)
    assert state.ego_s_m[0] == 0.0 and state.decision_index[0] == 0


def test_the_ego_moves_exactly_as_in_the_packaged_simulator(world: SumoWorld) -> None:
    sc = world.scenario
    initial = make_initial(sc, [300.0, 350.0], [AGGRESSIVE, AGGRESSIVE])
    packaged = PackagedWorld(sc)
    actions = [5, 5, 4, 3, 2, 1, 0, 0, 5, 5, 5, 5, 5, 5, 5]
    world.reset(initial, 1, 0)
    packaged.reset(initial, 1, 0)
    for a in actions:
        ours, theirs = world.step(a), packaged.step(a)
        np.testing.assert_allclose(world.state.ego_s_m, packaged.state.ego_s_m, atol=1e-6)
        np.testing.assert_allclose(world.state.ego_v_mps, packaged.state.ego_v_mps, atol=1e-9)
        for field in ("reward", "collided", "success", "terminated", "truncated"):
            np.testing.assert_array_equal(getattr(ours, field), getattr(theirs, field))
        if ours.terminated[0]:
            break
    assert ours.success[0] and world.state.score[0] == pytest.approx(packaged.state.score[0])


def test_the_same_seed_gives_the_same_trajectory_and_another_seed_another(
        world: SumoWorld) -> None:
    initial = episode_initial_state(world.sim, 3, 7)
    wait = StopBeforeConflictPolicy(world.sim)

    def trajectory(seed: int) -> np.ndarray:
        world.reset(initial, seed, 7)
        rows = []
        for _ in range(20):
            world.step(int(wait(world.sim.observation(world.state))[0]))
            rows.append(np.concatenate([world.state.target_d_m[0], world.state.target_v_mps[0],
                                        world.state.ego_s_m]))
        return np.array(rows)

    a, b, c = trajectory(3), trajectory(3), trajectory(4)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.01       # Krauss' imperfection (sigma) drew otherwise


def test_a_target_that_left_the_network_keeps_moving_at_its_last_speed(
        world: SumoWorld) -> None:
    sc = world.scenario
    world.reset(make_initial(sc, [-4.0, 300.0], [AGGRESSIVE, AGGRESSIVE]), 0, 1)
    d = []
    for _ in range(16):
        world.step(BRAKE)
        d.append(world.state.target_d_m[0, 0])
        assert world.state.target_d_m.shape == (1, 2)
    exit_end_d = -(network_module.JunctionPlan.from_scenario(sc).junction_half_m
                   + network_module.JunctionPlan.from_scenario(sc).approach_lane_m)
    assert d[-1] < exit_end_d                # beyond the end of the oncoming exit
    steps = np.diff(d[-3:])
    np.testing.assert_allclose(steps, steps[0], atol=1e-9)     # constant speed since
    assert steps[0] == pytest.approx(-world.state.target_v_mps[0, 0]
                                     * sc.timing.decision_dt_s)


# ---------------------------------------------------------------------- drivers, collisions
def test_a_cooperative_driver_stops_for_an_ego_halted_in_its_lane(world: SumoWorld) -> None:
    sc = world.scenario
    before = world.collisions
    world.reset(make_initial(sc, [60.0, 400.0], [COOPERATIVE, COOPERATIVE]), 0, 2)
    states = halt_in_the_oncoming_lane(world, 30)
    assert len(states) == 30 and world.collisions == before
    assert states[-1].ego_v_mps[0] == 0.0
    assert world.sim.table.zone_enter_s_m < states[-1].ego_s_m[0] < world.sim.table.zone_exit_s_m
    target_v = np.array([s.target_v_mps[0, 0] for s in states])
    assert target_v.min() == 0.0             # SUMO's cooperative driver stops ...
    front_d = float(np.max(world.sim.table.d_hi_m[np.isfinite(world.sim.table.d_hi_m)]))
    assert states[-1].target_d_m[0, 0] > front_d     # ... before the ego's footprint


def test_an_aggressive_driver_hits_an_ego_halted_in_its_lane_and_both_detectors_see_it(
        world: SumoWorld) -> None:
    sc = world.scenario
    before = (world.collisions, world.collisions_sumo, world.collisions_footprint)
    world.reset(make_initial(sc, [60.0, 400.0], [AGGRESSIVE, COOPERATIVE]), 0, 3)
    states = halt_in_the_oncoming_lane(world, 30)
    assert len(states) < 30
    target_v = np.array([s.target_v_mps[0, 0] for s in states])
    assert target_v.min() > 8.5              # it never brakes for the ego
    assert world.collisions == before[0] + 1
    assert world.collisions_sumo == before[1] + 1
    assert world.collisions_footprint == before[2] + 1
    record = world.collision_log[-1]
    assert record.partner == "target0" and record.episode == 3
    assert record.sumo_time_s is not None and record.footprint_time_s is not None
    assert abs(record.sumo_time_s - record.footprint_time_s) <= 0.2
    last = world.state
    assert last.score[0] == pytest.approx(sc.reward.collision + (len(states) - 1)
                                          * sc.reward.step)
    with pytest.raises(WorldError, match="ended in a collision"):
        world.step(HOLD)


def test_sumos_own_driver_drives_the_ego_without_collisions(world: SumoWorld) -> None:
    before = world.collisions
    for k in range(3):
        world.reset(episode_initial_state(world.sim, 5, k), 5, k)
        s = [0.0]
        while True:
            out = world.step(None if world.state.decision_index[0] != 2 else HOLD)
            s.append(float(world.state.ego_s_m[0]))
            if out.terminated[0] or out.truncated[0]:
                break
        assert not out.collided[0]
        assert np.all(np.diff(s) >= -1e-9)
    assert world.collisions == before


# ---------------------------------------------------------------------------------- errors
def test_a_bad_action_index_is_refused(world: SumoWorld) -> None:
    world.reset(episode_initial_state(world.sim, 0, 0), 0, 0)
    for bad in (world.sim.n_actions, -1):
        with pytest.raises(WorldError, match=r"action index .* out of range \[0, 6\)"):
            world.step(bad)


def test_a_second_sumo_world_in_the_process_is_refused(world: SumoWorld) -> None:
    with pytest.raises(WorldError, match="already open in this process"):
        make_world("sumo", world.scenario)


def test_a_missing_install_says_how_to_install_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "libsumo", None)     # import libsumo now fails
    with pytest.raises(WorldError, match=r"pip install 'contingency_ros\[sumo\]'"):
        SumoWorld(load_scenario())


def test_sumo_failing_to_start_passes_on_sumos_message(tmp_path: Path) -> None:
    """In a process of its own: this module's world holds libsumo's one simulation."""
    script = textwrap.dedent("""
        import sys
        from pathlib import Path
        from contingency_ros.scenario import load_scenario
        from contingency_ros.worlds import WorldError
        from contingency_ros.worlds.sumo import SumoDrivers, SumoWorld
        try:
            SumoWorld(load_scenario(), SumoDrivers(car_follow_model="Nowhere"),
                      cache_dir=Path(sys.argv[1]))
        except WorldError as exc:
            print("WorldError:", exc)
    """)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True,
                          text=True, timeout=120, env=env, check=False)
    assert "WorldError: SUMO failed to start" in done.stdout, done.stdout + done.stderr
    assert "Nowhere" in done.stdout            # SUMO's own words about the bad model
