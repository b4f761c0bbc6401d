"""The vectorised simulator: safety of waiting, collisions, target behaviours, determinism,
rewards and episode ends, observations and perception."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import pytest
from numpy.typing import NDArray

from contingency_ros.geometry import rectangle_corners, rectangles_overlap
from contingency_ros.scenario import Scenario
from contingency_ros.simulator import AGGRESSIVE, COOPERATIVE, SimState, Simulator

BRAKE = 0   # index of -4 m/s^2


def initial(sim: Simulator, seed: int, batch: int, p_aggressive: float = 1.0) -> SimState:
    return sim.sample_initial_state(np.random.default_rng(seed), batch, p_aggressive=p_aggressive)


def held_at(state: SimState, s_m: float) -> SimState:
    """A copy with the ego standing at arc length ``s_m``."""
    out = state.copy()
    out.ego_s_m[:] = s_m
    out.ego_v_mps[:] = 0.0
    return out


def full_throttle(sim: Simulator) -> int:
    return int(np.argmax(sim.accelerations_mps2))


@dataclass
class Run:
    """Everything recorded by ``rollout``, stacked over decisions: [T, B, ...]."""

    target_d: NDArray[np.float64]
    target_v: NDArray[np.float64]
    ego_s: NDArray[np.float64]
    reward: NDArray[np.float64]
    collided: NDArray[np.bool_]
    success: NDArray[np.bool_]
    terminated: NDArray[np.bool_]
    truncated: NDArray[np.bool_]


def rollout(sim: Simulator, state: SimState, action: int | NDArray[np.int64] = BRAKE,
            until_done: bool = True) -> Run:
    """Step ``state`` (in place) for ``max_decisions`` decisions, freezing finished episodes."""
    b = state.batch_size
    active = np.ones(b, dtype=bool)
    rec: dict[str, list[NDArray[np.generic]]] = {f.name: [] for f in fields(Run)}
    for t in range(sim.scenario.timing.max_decisions):
        act = np.full(b, action) if np.ndim(action) == 0 else np.asarray(action)[t]
        out = sim.step(state, act, active if until_done else None)
        for name, value in (("target_d", state.target_d_m), ("target_v", state.target_v_mps),
                            ("ego_s", state.ego_s_m), ("reward", out.reward),
                            ("collided", out.collided), ("success", out.success),
                            ("terminated", out.terminated), ("truncated", out.truncated)):
            rec[name].append(value.copy())
        if until_done:
            active &= ~(out.terminated | out.truncated)
    return Run(**{k: np.array(v) for k, v in rec.items()})


def assert_states_equal(a: SimState, b: SimState) -> None:
    for f in fields(SimState):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), err_msg=f.name)


# --------------------------------------------------------------------- (a) waiting is safe
@pytest.mark.parametrize("p_aggressive", [1.0, 0.0, 0.5])
def test_ego_held_before_the_zone_never_collides(sim: Simulator, p_aggressive: float) -> None:
    s_hold = sim.table.zone_enter_s_m - 2.0
    coop = sim.scenario.targets.cooperative
    assert sim.path.conflict_s_m - s_hold < coop.ego_trigger_distance_m   # cooperatives yield
    max_decisions = sim.scenario.timing.max_decisions
    for seed in range(8):
        state = held_at(initial(sim, seed, 100, p_aggressive), s_hold)
        run = rollout(sim, state)
        assert not run.collided.any()
        assert not run.terminated.any()
        # Every episode runs to the limit, the ego never moves, the stream really went by.
        assert run.truncated[-1].all() and not run.truncated[:-1].any()
        np.testing.assert_array_equal(state.ego_s_m, s_hold)
        np.testing.assert_array_equal(state.ego_v_mps, 0.0)
        np.testing.assert_array_equal(state.decision_index, max_decisions)
        assert (state.target_d_m[:, 0] < sim.table.clear_d_m).all()
        np.testing.assert_allclose(state.score, max_decisions * sim.scenario.reward.step)


# -------------------------------------------------------------- (b) standing in the zone
def frozen_state_overlaps(sim: Simulator, state: SimState, env: int) -> bool:
    """Exact geometry (SAT) of the ego against every target of ``env``, with the table's
    millimetre slack allowed for."""
    sc = sim.scenario
    length, width = sc.vehicles.length_m, sc.vehicles.width_m
    x, y, h = sim.path.pose(state.ego_s_m[env:env + 1])
    ego = rectangle_corners(float(x[0]), float(y[0]), float(h[0]), length, width)
    for d in state.target_d_m[env]:
        for slack in (0.0, 0.005, -0.005):
            tx, ty = sim.path.target_centre(np.array([d + slack]))
            target = rectangle_corners(float(tx[0]), float(ty[0]), -np.pi / 2, length, width)
            if rectangles_overlap(ego, target):
                return True
    return False


def test_ego_standing_in_the_zone_is_hit_by_aggressive_traffic(sim: Simulator) -> None:
    sc = sim.scenario
    state = held_at(initial(sim, 7, 200, p_aggressive=1.0), sim.path.conflict_s_m)
    run = rollout(sim, state)
    hit = run.collided.any(axis=0)
    assert hit.all()
    assert not run.truncated.any() and not run.success.any()
    step_of_hit = run.collided.argmax(axis=0)
    for env in range(state.batch_size):
        k = step_of_hit[env]
        assert run.collided[k, env] and run.terminated[k, env]
        assert run.reward[k, env] == sc.reward.collision
        np.testing.assert_array_equal(run.reward[:k, env], sc.reward.step)
        assert state.score[env] == pytest.approx(k * sc.reward.step + sc.reward.collision)
        assert state.decision_index[env] == k + 1
    # The episode is frozen at the collision instant, and that instant really is an overlap.
    assert sim.table.collides(state.ego_s_m, state.target_d_m).any(axis=1).all()
    for env in range(0, state.batch_size, 10):
        assert frozen_state_overlaps(sim, state, env)


def test_collision_is_detected_at_the_first_overlapping_substep(sim: Simulator) -> None:
    """One target coming at the standing ego: the reported instant is the first sub-step whose
    position lies in the table interval, found here by stepping the physics by hand."""
    sc = sim.scenario
    state = held_at(initial(sim, 0, 1), sim.path.conflict_s_m)
    state.target_d_m[0] = 40.0 + 60.0 * np.arange(state.target_count)   # one at a time
    v0 = float(state.target_v_mps[0, 0])
    k = min(int(sim.path.conflict_s_m / sim.table.ds_m), sim.table.d_hi_m.size - 1)
    d_hi = sim.table.d_hi_m[k]
    # Free road at its desired speed: the front target keeps v0 exactly.
    dt = sc.timing.physics_dt_s
    substeps_to_hit = int(np.ceil((40.0 - d_hi) / (v0 * dt) - 1e-12))
    decisions = int(np.ceil(substeps_to_hit / sc.timing.substeps))
    run = rollout(sim, state)
    assert run.collided[decisions - 1, 0] and not run.collided[:decisions - 1].any()
    assert state.target_d_m[0, 0] == pytest.approx(40.0 - substeps_to_hit * v0 * dt, abs=1e-9)


@pytest.fixture(scope="module")
def sim_halted_ego_triggers(scenario: Scenario) -> Simulator:
    """The scenario with ``ego_min_speed_mps = 0``: a standing ego triggers yielding too, so the
    yield mechanics can be tested with an ego held still; and a trigger distance shorter than
    the approach (the packaged one covers all of it), so that an ego held at the start is far."""
    return Simulator(scenario.replace(**{"targets.cooperative.ego_min_speed_mps": 0.0,
                                         "targets.cooperative.ego_trigger_distance_m": 15.0}))


# ------------------------------------------------------------------ (c) cooperative targets
def test_cooperative_targets_ignore_a_waiting_ego_but_yield_to_a_moving_one(
        sim: Simulator) -> None:
    coop = sim.scenario.targets.cooperative
    state = initial(sim, 0, 2, p_aggressive=0.0)
    state.ego_s_m[:] = sim.path.conflict_s_m - coop.ego_trigger_distance_m / 2
    state.ego_v_mps[0] = 0.0
    state.ego_v_mps[1] = coop.ego_min_speed_mps + 1.0
    state.target_d_m[:] = np.linspace(coop.commit_distance_m + 1.0, coop.yield_range_m - 1.0,
                                      state.target_count)
    flags = sim.cooperative_yielding(state)
    assert not flags[0].any()
    assert flags[1].all()

def test_cooperative_targets_slow_for_an_approaching_ego_but_never_stop(
        sim_halted_ego_triggers: Simulator) -> None:
    sim = sim_halted_ego_triggers
    coop = sim.scenario.targets.cooperative
    base = initial(sim, 3, 600, p_aggressive=0.0)
    near = rollout(sim, held_at(base, sim.table.zone_enter_s_m - 2.0))
    far = rollout(sim, held_at(base, 0.0))
    assert not near.collided.any()
    assert near.target_v.min() >= coop.yield_speed_mps            # never below: never stops
    # Targets that enter the yield range from outside slow down to the yield speed.
    entering = base.target_d_m >= coop.yield_range_m
    passed = near.target_d[-1] < 0.0
    chosen = entering & passed
    assert chosen.sum() > 300
    min_speed = near.target_v.min(axis=0)
    np.testing.assert_array_less(min_speed[chosen], coop.yield_speed_mps + 0.25)
    # With the ego far from the conflict point nobody yields.
    assert far.target_v.min() > coop.yield_speed_mps + 2.0


def test_cooperative_targets_drive_on_into_an_ego_halted_in_the_road(sim: Simulator) -> None:
    coop = sim.scenario.targets.cooperative
    state = held_at(initial(sim, 5, 200, p_aggressive=0.0), sim.path.conflict_s_m)
    run = rollout(sim, state)
    assert run.collided.any(axis=0).all()
    assert run.target_v.min() >= coop.yield_speed_mps
    # Each is still moving at the collision instant.
    assert (state.target_v_mps >= coop.yield_speed_mps).all()


def test_cooperative_yielding_flags(sim_halted_ego_triggers: Simulator) -> None:
    sim = sim_halted_ego_triggers
    coop = sim.scenario.targets.cooperative
    state = held_at(initial(sim, 0, 3), sim.path.conflict_s_m - coop.ego_trigger_distance_m / 2)
    state.ego_s_m[1] = sim.path.conflict_s_m - coop.ego_trigger_distance_m - 1.0   # too far
    state.ego_s_m[2] = sim.table.zone_exit_s_m + 0.1                              # gone
    n = state.target_count
    state.target_d_m[:] = np.linspace(coop.commit_distance_m - 1.0, coop.yield_range_m + 20, n)
    state.behaviour[:] = COOPERATIVE
    state.behaviour[0, -1] = AGGRESSIVE
    flags = sim.cooperative_yielding(state)
    d = state.target_d_m[0]
    expected = (d > coop.commit_distance_m) & (d < coop.yield_range_m)
    expected[-1] = False
    np.testing.assert_array_equal(flags[0], expected)
    assert flags[0].any()
    assert not flags[1].any() and not flags[2].any()


def test_cooperative_targets_match_aggressive_ones_when_the_ego_is_far(sim: Simulator) -> None:
    base = initial(sim, 11, 100, p_aggressive=0.0)
    aggressive = base.copy()
    aggressive.behaviour[:] = AGGRESSIVE
    coop_run = rollout(sim, held_at(base, 0.0))
    aggr_run = rollout(sim, held_at(aggressive, 0.0))
    np.testing.assert_array_equal(coop_run.target_d, aggr_run.target_d)
    np.testing.assert_array_equal(coop_run.target_v, aggr_run.target_v)


# ------------------------------------------------------------------- (d) aggressive targets
def test_aggressive_targets_ignore_the_ego(sim_halted_ego_triggers: Simulator) -> None:
    sim = sim_halted_ego_triggers
    base = initial(sim, 13, 100, p_aggressive=1.0)
    near = rollout(sim, held_at(base, sim.table.zone_enter_s_m - 2.0), until_done=False)
    far = rollout(sim, held_at(base, 0.0), until_done=False)
    gone_state = held_at(base, sim.table.zone_exit_s_m + 1.0)
    gone = rollout(sim, gone_state, action=full_throttle(sim), until_done=False)
    assert not near.collided.any() and not far.collided.any() and not gone.collided.any()
    for other in (far, gone):
        np.testing.assert_array_equal(near.target_d, other.target_d)
        np.testing.assert_array_equal(near.target_v, other.target_v)
    # The same comparison does see the ego when the traffic is cooperative.
    coop = base.copy()
    coop.behaviour[:] = COOPERATIVE
    coop_near = rollout(sim, held_at(coop, sim.table.zone_enter_s_m - 2.0), until_done=False)
    coop_far = rollout(sim, held_at(coop, 0.0), until_done=False)
    assert not np.array_equal(coop_near.target_v, coop_far.target_v)


def test_targets_keep_their_order_and_spacing(sim: Simulator) -> None:
    length = sim.scenario.vehicles.length_m
    for p in (0.0, 0.5, 1.0):
        run = rollout(sim, held_at(initial(sim, 17, 200, p), sim.table.zone_enter_s_m - 2.0))
        gaps = np.diff(run.target_d, axis=2) - length
        assert gaps.min() > 0.0
        assert (run.target_v >= 0.0).all()
        assert (np.diff(run.target_d, axis=0) <= 0.0).all()      # never reverse


# -------------------------------------------------------------------- (e) determinism
def test_same_seed_gives_identical_trajectories(sim: Simulator) -> None:
    actions = np.random.default_rng(1).integers(0, sim.n_actions,
                                                (sim.scenario.timing.max_decisions, 50))
    a = initial(sim, 21, 50, 0.5)
    b = initial(sim, 21, 50, 0.5)
    assert_states_equal(a, b)
    run_a, run_b = rollout(sim, a, actions), rollout(sim, b, actions)
    assert_states_equal(a, b)
    for f in fields(Run):
        np.testing.assert_array_equal(getattr(run_a, f.name), getattr(run_b, f.name))
    assert not np.array_equal(initial(sim, 22, 50, 0.5).target_d_m, a.target_d_m)


def test_batched_stepping_equals_stepping_each_alone(sim: Simulator) -> None:
    b = 24
    rng = np.random.default_rng(4)
    batch = initial(sim, 23, b, 0.5)
    # A mix of starting points so that collisions, successes and truncations all happen.
    batch.ego_s_m[:] = rng.uniform(0.0, sim.table.zone_enter_s_m, b)
    batch.ego_s_m[:3] = 0.0
    singles = [batch.take(np.array([i])) for i in range(b)]
    actions = rng.integers(0, sim.n_actions, (sim.scenario.timing.max_decisions, b))
    actions[:, :3] = BRAKE              # these wait before the zone until the episode limit
    active = np.ones(b, dtype=bool)
    single_active = [True] * b
    outcomes = set()
    for t in range(sim.scenario.timing.max_decisions):
        out = sim.step(batch, actions[t], active)
        for i in range(b):
            if not single_active[i]:
                continue
            one = sim.step(singles[i], actions[t, i:i + 1])
            for name in ("reward", "collided", "success", "terminated", "truncated"):
                assert getattr(one, name)[0] == getattr(out, name)[i], (t, i, name)
            if one.terminated[0] or one.truncated[0]:
                single_active[i] = False
                outcomes.add("collided" if one.collided[0] else
                             "success" if one.success[0] else "truncated")
        active &= ~(out.terminated | out.truncated)
    assert not active.any()
    assert outcomes == {"collided", "success", "truncated"}
    assert_states_equal(batch, SimState.concatenate(singles))


# ------------------------------------------------------------------ (f) rewards and ends
def test_step_reward_and_truncation_at_the_limit(sim: Simulator) -> None:
    sc = sim.scenario
    state = held_at(initial(sim, 2, 5), 0.0)
    limit = sc.timing.max_decisions
    for t in range(limit):
        out = sim.step(state, np.full(5, BRAKE))
        np.testing.assert_array_equal(out.reward, sc.reward.step)
        assert not out.terminated.any()
        assert out.truncated.all() == (t == limit - 1)
        np.testing.assert_array_equal(state.decision_index, t + 1)
    np.testing.assert_allclose(state.score, limit * sc.reward.step)


def clear_road(state: SimState, sim: Simulator) -> SimState:
    """All targets long past the conflict point (in order, well spaced)."""
    out = state.copy()
    out.target_d_m[:] = -500.0 + 20.0 * np.arange(out.target_count)
    assert (out.target_d_m < sim.table.clear_d_m).all()
    return out


def test_success_when_the_path_is_driven_to_its_end(sim: Simulator) -> None:
    sc = sim.scenario
    state = clear_road(initial(sim, 0, 1), sim)
    a = float(sim.accelerations_mps2[full_throttle(sim)])
    # The ego's kinematics by hand: constant acceleration per sub-step, speed clipped.
    s, v, expected = 0.0, sc.ego.initial_speed_mps, []
    while s < sim.path.goal_s_m:
        for _ in range(sc.timing.substeps):
            v1 = min(max(v + a * sc.timing.physics_dt_s, 0.0), sc.ego.max_speed_mps)
            s += 0.5 * (v + v1) * sc.timing.physics_dt_s
            v = v1
        expected.append((s, v))
    for k, (s_k, v_k) in enumerate(expected):
        out = sim.step(state, np.array([full_throttle(sim)]))
        assert state.ego_s_m[0] == pytest.approx(s_k, abs=1e-9)
        assert state.ego_v_mps[0] == pytest.approx(v_k, abs=1e-12)
        last = k == len(expected) - 1
        assert out.success[0] == last and out.terminated[0] == last
        assert not out.collided[0] and not out.truncated[0]
        assert out.reward[0] == sc.reward.step
    assert state.ego_v_mps[0] == sc.ego.max_speed_mps
    assert sim.passed_intersection(state)[0]
    assert state.score[0] == pytest.approx(len(expected) * sc.reward.step)


def test_success_on_the_last_decision_is_not_a_truncation(sim: Simulator) -> None:
    state = clear_road(held_at(initial(sim, 0, 1), sim.path.goal_s_m - 0.01), sim)
    state.decision_index[:] = sim.scenario.timing.max_decisions - 1
    out = sim.step(state, np.array([full_throttle(sim)]))
    assert out.success[0] and out.terminated[0] and not out.truncated[0]


def test_braking_stops_the_ego_and_never_reverses(sim: Simulator) -> None:
    state = clear_road(initial(sim, 0, 1), sim)
    v0, a = sim.scenario.ego.initial_speed_mps, float(sim.accelerations_mps2[BRAKE])
    for _ in range(6):
        sim.step(state, np.array([BRAKE]))
    assert state.ego_v_mps[0] == 0.0
    assert state.ego_s_m[0] == pytest.approx(v0 * v0 / (2 * -a), abs=1e-9)


def test_inactive_environments_are_left_untouched(sim: Simulator) -> None:
    state = initial(sim, 9, 4, 0.5)
    # Env 1 would collide at once if stepped: ego on the conflict point, a target on it.
    state.ego_s_m[1] = sim.path.conflict_s_m
    state.target_d_m[1] = 1.0 + 10.0 * np.arange(state.target_count)
    before = state.copy()
    active = np.array([True, False, True, False])
    out = sim.step(state, np.array([5, 5, 5, 5]), active)
    for f in fields(SimState):
        now, was = getattr(state, f.name), getattr(before, f.name)
        np.testing.assert_array_equal(now[~active], was[~active], err_msg=f.name)
    assert (state.ego_s_m[active] > before.ego_s_m[active]).all()
    np.testing.assert_array_equal(state.decision_index, [1, 0, 1, 0])
    np.testing.assert_array_equal(out.reward[~active], 0.0)
    for name in ("collided", "success", "terminated", "truncated"):
        assert not getattr(out, name)[~active].any()
    assert sim.step(state.copy(), np.array([5, 5, 5, 5])).collided[1]   # active, it does collide


@pytest.mark.parametrize("action", [
    np.array([0, 1]),             # wrong length
    np.array([[0, 1, 2]]),        # wrong shape
    np.array(0),                  # scalar
    np.array([0, -1, 2]),         # negative index
    np.array([0, 6, 2]),          # == n_actions
])
def test_bad_actions_are_refused_before_anything_moves(sim: Simulator,
                                                       action: NDArray[np.int64]) -> None:
    assert sim.n_actions == 6
    state = initial(sim, 0, 3)
    before = state.copy()
    with pytest.raises(ValueError, match="action"):
        sim.step(state, action)
    assert_states_equal(state, before)


# -------------------------------------------------------------------- (g) observations
def expected_observation(sim: Simulator, state: SimState) -> NDArray[np.float32]:
    """The observation written out in numpy, independently of the compiled kernel."""
    o = sim.scenario.observation
    out = np.empty((state.batch_size, o.size), dtype=np.float32)
    for b in range(state.batch_size):
        out[b, 0] = (state.ego_s_m[b] - sim.path.conflict_s_m) / o.ego_progress_scale_m
        out[b, 1] = state.ego_v_mps[b] / o.speed_scale_mps
        live = np.flatnonzero(state.target_d_m[b] >= sim.table.clear_d_m)
        live = live[np.argsort(state.target_d_m[b, live], kind="stable")][:o.targets_observed]
        for k in range(o.targets_observed):
            if k < live.size:
                d, v = state.target_d_m[b, live[k]], state.target_v_mps[b, live[k]]
            else:
                d, v = o.absent_target_distance_m, sim.scenario.targets.desired_speed_max_mps
            out[b, 2 + 2 * k] = d / o.target_distance_scale_m
            out[b, 3 + 2 * k] = v / o.speed_scale_mps
    return out


def test_observation_layout_nearest_uncleared_first(sim: Simulator, scenario: Scenario) -> None:
    o = scenario.observation
    k = o.targets_observed
    n = scenario.targets.count
    state = initial(sim, 0, 1)
    state.ego_s_m[:] = 12.5
    state.ego_v_mps[:] = 4.0
    clear = sim.table.clear_d_m
    d = np.concatenate([[clear - 8.0, clear - 1.0], 3.0 + 9.0 * np.arange(n - 2)])
    state.target_d_m[0] = d
    state.target_v_mps[0] = 5.0 + np.arange(n)
    obs = sim.observation(state)
    assert obs.shape == (1, o.size) and obs.dtype == np.float32
    assert obs[0, 0] == np.float32((12.5 - sim.path.conflict_s_m) / o.ego_progress_scale_m)
    assert obs[0, 1] == np.float32(4.0 / o.speed_scale_mps)
    np.testing.assert_array_equal(obs[0, 2::2], (d[2:2 + k] / o.target_distance_scale_m)
                                  .astype(np.float32))
    np.testing.assert_array_equal(obs[0, 3::2], ((5.0 + np.arange(2, 2 + k)) / o.speed_scale_mps)
                                  .astype(np.float32))
    # A target exactly at clear_d is still observed; just below it, it is not.
    state.target_d_m[0, 1] = clear
    assert sim.observation(state)[0, 2] == np.float32(clear / o.target_distance_scale_m)


def test_observation_pads_when_fewer_targets_remain(sim: Simulator, scenario: Scenario) -> None:
    o = scenario.observation
    n = scenario.targets.count
    assert o.targets_observed >= 3
    state = initial(sim, 0, 2)
    state.target_d_m[0] = np.concatenate([-100.0 + 10.0 * np.arange(n - 2), [2.0, 20.0]])
    state.target_d_m[1] = -300.0 + 10.0 * np.arange(n)        # all gone
    obs = sim.observation(state)
    pad_d = np.float32(o.absent_target_distance_m / o.target_distance_scale_m)
    pad_v = np.float32(scenario.targets.desired_speed_max_mps / o.speed_scale_mps)
    assert obs[0, 2] == np.float32(2.0 / o.target_distance_scale_m)
    assert obs[0, 4] == np.float32(20.0 / o.target_distance_scale_m)
    np.testing.assert_array_equal(obs[0, 6::2], pad_d)
    np.testing.assert_array_equal(obs[0, 7::2], pad_v)
    np.testing.assert_array_equal(obs[1, 2::2], pad_d)
    np.testing.assert_array_equal(obs[1, 3::2], pad_v)


def test_observation_matches_reference_over_episodes(sim: Simulator) -> None:
    rng = np.random.default_rng(8)
    state = initial(sim, 31, 64, 0.5)
    active = np.ones(64, dtype=bool)
    checked = 0
    while active.any():
        obs = sim.observation(state)
        np.testing.assert_array_equal(obs, expected_observation(sim, state))
        # Nearest first among the real targets (padding is a sentinel, not a distance order:
        # absent_target_distance_m may be nearer than a real far target).
        live = (state.target_d_m >= sim.table.clear_d_m).sum(axis=1)
        real = obs[:, 2::2].astype(np.float64)
        for b in np.flatnonzero(active):
            n_real = min(int(live[b]), real.shape[1])
            assert (np.diff(real[b, :n_real]) >= 0.0).all()
        checked += int(active.sum())
        out = sim.step(state, rng.integers(0, sim.n_actions, 64), active)
        active &= ~(out.terminated | out.truncated)
    assert checked > 300


def test_observation_hides_the_behaviour(sim: Simulator) -> None:
    a = initial(sim, 4, 10, 1.0)
    b = a.copy()
    b.behaviour[:] = COOPERATIVE
    np.testing.assert_array_equal(sim.observation(a), sim.observation(b))


# ------------------------------------------------------------------------- state helpers
def test_state_take_repeat_assign_concatenate(sim: Simulator) -> None:
    state = initial(sim, 1, 3, 0.5)
    picked = state.take(np.array([2, 0]))
    np.testing.assert_array_equal(picked.target_d_m, state.target_d_m[[2, 0]])
    picked.ego_s_m[:] = 99.0
    assert (state.ego_s_m != 99.0).all()
    rep = state.repeat(2)
    assert rep.batch_size == 6
    np.testing.assert_array_equal(rep.target_d_m[[0, 1]], state.target_d_m[[0, 0]])
    rep.assign(np.array([5]), picked.take(np.array([0])))
    assert rep.ego_s_m[5] == 99.0
    both = SimState.concatenate([state, picked])
    assert both.batch_size == 5 and both.target_count == state.target_count
