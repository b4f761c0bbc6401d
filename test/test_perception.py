"""The perception boundary (``perception.Perception``): what it reports, what it never reports,
its noise statistics, the sensing range, and its refusals of malformed scenes and configs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.typing import NDArray

from contingency_ros.perception import PerceivedScene, Perception, PerceptionError
from contingency_ros.scenario import Scenario, ScenarioError, load_scenario
from contingency_ros.simulator import AGGRESSIVE, COOPERATIVE, SimState, Simulator


def noisy_sim(position_std_m: float = 0.0, speed_std_mps: float = 0.0,
              sensing_range_m: float | None = None) -> Simulator:
    return Simulator(load_scenario().replace(**{
        "perception.position_noise_std_m": position_std_m,
        "perception.speed_noise_std_mps": speed_std_mps,
        "perception.sensing_range_m": sensing_range_m}))


def mid_episode_states(sim: Simulator, seed: int, count: int) -> list[SimState]:
    """``count`` single-environment states of mixed behaviours, each advanced 0-9 decisions by
    random actions (so that the ego sits anywhere along its approach)."""
    rng = np.random.default_rng(seed)
    out: list[SimState] = []
    while len(out) < count:
        state = sim.sample_initial_state(rng, 1, p_aggressive=0.5)
        for _ in range(int(rng.integers(0, 10))):
            done = sim.step(state, rng.integers(0, sim.n_actions, 1))
            if done.terminated[0] or done.truncated[0]:
                break
        else:
            out.append(state)
    return out


def scenes_equal(a: PerceivedScene, b: PerceivedScene) -> None:
    """Bit-for-bit equality of two scenes (NaN never appears in a valid one)."""
    for f in dataclasses.fields(PerceivedScene):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype, f.name
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert x == y, f.name


# ------------------------------------------------------------------ what is never reported
def test_a_perceived_scene_has_no_hidden_field() -> None:
    names = {f.name for f in dataclasses.fields(PerceivedScene)}
    assert names == {"episode", "decision", "ego_s_m", "ego_v_mps", "applied_accel_mps2",
                     "target_id", "target_d_m", "target_v_mps", "target_d_var_m2",
                     "target_v_var_m2ps2"}
    hidden = {f.name for f in dataclasses.fields(SimState)} - {
        "ego_s_m", "ego_v_mps", "target_d_m", "target_v_mps"}
    assert hidden == {"target_desired_v_mps", "behaviour", "decision_index", "score"}
    for word in ("behaviour", "desired", "aggressive", "cooperative", "score"):
        assert not any(word in n for n in names), word
        assert not any(word in n for n in dir(PerceivedScene)), word


@pytest.mark.parametrize("noise", [(0.0, 0.0), (1.0, 0.5)])
def test_behaviour_and_desired_speeds_do_not_change_what_is_sensed(noise: tuple[float, float],
                                                                  ) -> None:
    sim = noisy_sim(*noise, sensing_range_m=60.0)
    perception = Perception(sim)
    for k, state in enumerate(mid_episode_states(sim, 3, 20)):
        other = state.copy()
        other.behaviour[:] = np.where(state.behaviour == AGGRESSIVE, COOPERATIVE, AGGRESSIVE)
        other.target_desired_v_mps[:] = 1.0 + 3.0 * np.arange(state.target_count)
        other.score[:] = -123.0
        a = perception.sense(state, np.random.default_rng(k), episode=k, applied_accel_mps2=1.0)
        b = perception.sense(other, np.random.default_rng(k), episode=k, applied_accel_mps2=1.0)
        scenes_equal(a, b)
        rows = [np.random.default_rng([k, 1])]
        np.testing.assert_array_equal(
            perception.sense_batch(state, rows),
            perception.sense_batch(other, [np.random.default_rng([k, 1])]))


# ------------------------------------------------------------------------ exact perception
def test_without_noise_the_scene_is_the_state(sim: Simulator) -> None:
    perception = Perception(sim)
    assert not perception.noisy and sim.scenario.perception.sensing_range_m is None
    states = mid_episode_states(sim, 0, 30)
    for state in states:
        scene = perception.sense(state, None, episode=7, applied_accel_mps2=-2.0)
        n = state.target_count
        # Lane order is front to back, so nearest first is the lane index.
        np.testing.assert_array_equal(scene.target_id, np.arange(n))
        assert (np.diff(scene.target_d_m) >= 0.0).all()
        np.testing.assert_array_equal(scene.target_d_m, state.target_d_m[0])
        np.testing.assert_array_equal(scene.target_v_mps, state.target_v_mps[0])
        np.testing.assert_array_equal(scene.target_d_var_m2, np.zeros(n))
        np.testing.assert_array_equal(scene.target_v_var_m2ps2, np.zeros(n))
        assert scene.ego_s_m == state.ego_s_m[0] and scene.ego_v_mps == state.ego_v_mps[0]
        assert (scene.episode, scene.decision) == (7, int(state.decision_index[0]))
        assert scene.applied_accel_mps2 == -2.0 and scene.target_count == n
        # The policies' observation of the scene is the simulator's, bit for bit.
        np.testing.assert_array_equal(perception.observation(scene), sim.observation(state))
        # A copy, not a view of the state.
        scene.target_d_m[:] = -1.0
        assert (state.target_d_m != -1.0).all()
    assert len({int(s.decision_index[0]) for s in states}) > 5


def test_noise_needs_an_rng_and_exact_perception_does_not() -> None:
    state = mid_episode_states(noisy_sim(), 1, 1)[0]
    with pytest.raises(ValueError, match="rng"):
        Perception(noisy_sim(speed_std_mps=0.5)).sense(state, None)
    with pytest.raises(ValueError, match="rng"):
        Perception(noisy_sim(position_std_m=1.0)).sense_batch(state, None)
    with pytest.raises(ValueError, match="one environment"):
        Perception(noisy_sim()).sense(SimState.concatenate([state, state]), None)


# ------------------------------------------------------------------------- noise statistics
def noise_samples(sim: Simulator, draws: int) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                        PerceivedScene]:
    """Reading minus truth of (d, v), over ``draws`` sensings of one state (8 targets each)."""
    state = mid_episode_states(sim, 2, 1)[0]
    perception = Perception(sim)
    rng = np.random.default_rng(99)
    e_d, e_v = [], []
    for _ in range(draws):
        scene = perception.sense(state, rng)
        e_d.append(scene.target_d_m - state.target_d_m[0, scene.target_id])
        e_v.append(scene.target_v_mps - state.target_v_mps[0, scene.target_id])
    assert (state.target_v_mps > 5.0).all(), "fast targets: the clip at 0 plays no part"
    return np.concatenate(e_d), np.concatenate(e_v), scene


@pytest.mark.parametrize(("sigma_d", "sigma_v"), [(1.0, 0.0), (0.0, 0.5), (2.0, 0.3)])
def test_noise_statistics_match_the_configuration(sigma_d: float, sigma_v: float) -> None:
    draws = 5000                      # 40,000 readings of each kind
    e_d, e_v, scene = noise_samples(noisy_sim(sigma_d, sigma_v), draws)
    n = e_d.size
    for err, sigma in ((e_d, sigma_d), (e_v, sigma_v)):
        if sigma == 0.0:
            np.testing.assert_array_equal(err, np.zeros(n))    # that reading stays exact
            continue
        # Mean within 4 standard errors of 0; std within 2 % (its standard error is 0.35 %).
        assert abs(err.mean()) < 4.0 * sigma / math.sqrt(n)
        assert err.std() == pytest.approx(sigma, rel=0.02)
        # Gaussian tails: about 4.55 % beyond 2 sigma.
        assert (np.abs(err) > 2.0 * sigma).mean() == pytest.approx(0.0455, abs=0.006)
    # Position and speed noise are independent draws.
    if sigma_d > 0.0 and sigma_v > 0.0:
        assert abs(np.corrcoef(e_d, e_v)[0, 1]) < 0.03
    # The scene reports the variances it was sensed with.
    np.testing.assert_array_equal(scene.target_d_var_m2, np.full(scene.target_count,
                                                                   sigma_d ** 2))
    np.testing.assert_array_equal(scene.target_v_var_m2ps2, np.full(scene.target_count,
                                                                    sigma_v ** 2))


def test_sensing_leaves_the_state_untouched_and_noise_reaches_only_its_features() -> None:
    sim = noisy_sim(speed_std_mps=0.5)
    perception = Perception(sim)
    states = mid_episode_states(sim, 11, 50)
    batch = SimState.concatenate(states)
    before = batch.copy()
    obs = perception.sense_batch(batch, [np.random.default_rng([11, b])
                                         for b in range(batch.batch_size)])
    for f in dataclasses.fields(SimState):
        np.testing.assert_array_equal(getattr(batch, f.name), getattr(before, f.name))
    for state in states:
        s0 = state.copy()
        perception.sense(state, np.random.default_rng(0))
        for f in dataclasses.fields(SimState):
            np.testing.assert_array_equal(getattr(state, f.name), getattr(s0, f.name))
    # Speed noise changes the speed features only: ego features and distances stay exact.
    diff = obs != sim.observation(batch)
    assert diff[:, 3::2].any()
    assert not diff[:, 0::2].any() and not diff[:, 1].any()


def test_speed_readings_are_never_negative() -> None:
    """Slow targets (0.2 m/s) under 0.5 m/s noise: the reading is max(0, v + e), so about
    Phi(-0.4) = 34.5 % of readings are exactly 0 and none is below."""
    sim = noisy_sim(speed_std_mps=0.5)
    state = mid_episode_states(sim, 4, 1)[0]
    state.target_v_mps[:] = 0.2
    perception = Perception(sim)
    rng = np.random.default_rng(5)
    speeds = np.concatenate([perception.sense(state, rng).target_v_mps for _ in range(3000)])
    assert speeds.min() == 0.0
    assert (speeds == 0.0).mean() == pytest.approx(0.3446, abs=0.015)
    assert (speeds[speeds > 0.0] > 0.0).all()


def test_the_noise_stream_does_not_depend_on_which_noise_is_zero() -> None:
    """One draw of each kind per target, always: turning speed noise on or off leaves the
    position readings of the same seed unchanged, and vice versa."""
    state = mid_episode_states(noisy_sim(), 6, 1)[0]
    both = Perception(noisy_sim(1.0, 0.5)).sense(state, np.random.default_rng(3))
    d_only = Perception(noisy_sim(1.0, 0.0)).sense(state, np.random.default_rng(3))
    v_only = Perception(noisy_sim(0.0, 0.5)).sense(state, np.random.default_rng(3))
    np.testing.assert_array_equal(both.target_id, d_only.target_id)
    np.testing.assert_array_equal(both.target_d_m, d_only.target_d_m)
    order = np.argsort(both.target_id)
    np.testing.assert_array_equal(both.target_v_mps[order],
                                  v_only.target_v_mps[np.argsort(v_only.target_id)])


def test_noisy_targets_are_reported_nearest_first_by_their_reading() -> None:
    sim = noisy_sim(position_std_m=8.0)
    perception = Perception(sim)
    reordered = 0
    for k, state in enumerate(mid_episode_states(sim, 7, 40)):
        scene = perception.sense(state, np.random.default_rng(k))
        assert (np.diff(scene.target_d_m) >= 0.0).all()
        assert sorted(scene.target_id.tolist()) == list(range(state.target_count))
        reordered += int(not np.array_equal(scene.target_id, np.arange(state.target_count)))
    assert reordered > 0, "8 m of noise should swap some close targets"


# ----------------------------------------------------------------------------- sensing range
def distances_to_ego(sim: Simulator, state: SimState) -> NDArray[np.float64]:
    """Euclidean distance [N], ego centre to each target centre, from the true positions."""
    ex, ey, _ = sim.path.pose(state.ego_s_m)
    tx, ty = sim.path.target_centre(state.target_d_m[0])
    return np.hypot(tx - ex[0], ty - ey[0])


@pytest.mark.parametrize("noise", [(0.0, 0.0), (1.0, 0.5)])
def test_the_sensing_range_drops_exactly_the_farther_targets(noise: tuple[float, float]) -> None:
    sensing_range = 45.0
    limited = Perception(noisy_sim(*noise, sensing_range_m=sensing_range))
    unlimited = Perception(noisy_sim(*noise))
    exact = noisy_sim()
    dropped = kept = 0
    for k, state in enumerate(mid_episode_states(exact, 8, 60)):
        dist = distances_to_ego(exact, state)
        a = limited.sense(state, np.random.default_rng(k))
        b = unlimited.sense(state, np.random.default_rng(k))
        assert set(a.target_id.tolist()) == set(np.flatnonzero(dist <= sensing_range).tolist())
        # The reported targets' readings are those of the unlimited sensor on the same seed:
        # the range changes what is reported, never the other readings.
        keep = np.isin(b.target_id, a.target_id)
        np.testing.assert_array_equal(a.target_id, b.target_id[keep])
        np.testing.assert_array_equal(a.target_d_m, b.target_d_m[keep])
        np.testing.assert_array_equal(a.target_v_mps, b.target_v_mps[keep])
        dropped += int((~keep).sum())
        kept += a.target_count
    assert dropped > 50 and kept > 50, (dropped, kept)


def test_the_sensing_range_boundary_is_inclusive() -> None:
    """A target a hair inside the range is reported, one a hair outside is not."""
    sensing_range = 40.0
    sim = noisy_sim(sensing_range_m=sensing_range)
    state = mid_episode_states(noisy_sim(), 9, 1)[0]
    ex, ey, _ = sim.path.pose(state.ego_s_m)
    tx, _ = sim.path.target_centre(np.zeros(1))
    _, cy = sim.path.conflict_point
    # Target centre at (tx, cy + d): ahead of the ego (north) at exactly the range for d_edge.
    d_edge = float(ey[0] - cy + math.sqrt(sensing_range ** 2 - (tx[0] - ex[0]) ** 2))
    n = state.target_count
    state.target_d_m[0] = np.linspace(d_edge - 30.0, d_edge + 30.0, n)
    state.target_d_m[0, 3] = d_edge - 1e-6
    state.target_d_m[0, 4] = d_edge + 1e-6
    state.target_d_m[0] = np.sort(state.target_d_m[0])
    dist = distances_to_ego(sim, state)
    assert dist[3] < sensing_range < dist[4]
    scene = Perception(sim).sense(state, None)
    np.testing.assert_array_equal(scene.target_id, np.arange(4))


# ------------------------------------------------------------------------------ sense_batch
@pytest.mark.parametrize("noise", [(0.0, 0.0, None), (1.0, 0.5, None), (1.0, 0.5, 45.0)])
def test_sense_batch_row_b_is_the_observation_of_sense_on_b(
        noise: tuple[float, float, float | None]) -> None:
    sim = noisy_sim(*noise)
    perception = Perception(sim)
    states = mid_episode_states(sim, 10, 16)
    batch = SimState.concatenate(states)
    noisy = noise[:2] != (0.0, 0.0)
    rngs = [np.random.default_rng([4, b]) for b in range(len(states))] if noisy else None
    obs = perception.sense_batch(batch, rngs)
    assert obs.shape == (len(states), sim.observation_size) and obs.dtype == np.float32
    for b, state in enumerate(states):
        scene = perception.sense(state, np.random.default_rng([4, b]) if noisy else None)
        np.testing.assert_array_equal(obs[b:b + 1], perception.observation(scene))
    if not noisy:
        np.testing.assert_array_equal(obs, sim.observation(batch))


# --------------------------------------------------------------------- malformed scenes
def good_scene(**changes: object) -> PerceivedScene:
    base: dict[str, object] = dict(
        episode=0, decision=3, ego_s_m=10.0, ego_v_mps=5.0, applied_accel_mps2=0.0,
        target_id=np.array([0, 1, 2]), target_d_m=np.array([5.0, 20.0, 40.0]),
        target_v_mps=np.array([9.0, 8.5, 9.5]), target_d_var_m2=np.ones(3),
        target_v_var_m2ps2=np.full(3, 0.25))
    base.update(changes)
    return PerceivedScene(**base)  # type: ignore[arg-type]


def test_a_well_formed_scene_is_accepted() -> None:
    scene = good_scene()
    assert scene.target_count == 3 and scene.target_id.dtype == np.int64
    assert good_scene(target_id=np.zeros(0, dtype=np.int64), target_d_m=[], target_v_mps=[],
                      target_d_var_m2=[], target_v_var_m2ps2=[]).target_count == 0


@pytest.mark.parametrize(("changes", "match"), [
    ({"target_d_m": np.array([5.0, np.nan, 40.0])}, "target_d_m holds NaN"),
    ({"target_v_mps": np.array([9.0, np.inf, 9.0])}, "target_v_mps holds NaN or inf"),
    ({"target_v_var_m2ps2": np.array([0.25, np.nan, 0.25])}, "NaN"),
    ({"ego_v_mps": float("nan")}, "ego_v_mps"),
    ({"ego_s_m": float("inf")}, "ego_s_m"),
    ({"applied_accel_mps2": float("nan")}, "applied_accel_mps2"),
    ({"target_d_var_m2": np.array([1.0, -0.1, 1.0])}, "variance is negative"),
    ({"target_v_var_m2ps2": np.array([-1e-9, 0.0, 0.0])}, "variance is negative"),
    ({"target_id": np.array([0, 2, 2])}, "distinct"),
    ({"target_id": np.array([-1, 1, 2])}, ">= 0"),
    ({"target_d_m": np.array([5.0, 20.0])}, "target_d_m has 2 values, target_id has 3"),
    ({"target_v_var_m2ps2": np.ones(4)}, "has 4 values"),
    ({"target_d_m": np.ones((3, 1))}, "one-dimensional"),
    ({"target_v_mps": np.array([9.0, -0.5, 9.0])}, "speed is negative"),
    ({"ego_v_mps": -1.0}, "speed is negative"),
    ({"decision": -1}, "must be >= 0"),
    ({"episode": -2}, "must be >= 0"),
])
def test_a_malformed_scene_is_refused(changes: dict[str, object], match: str) -> None:
    with pytest.raises(PerceptionError, match=match):
        good_scene(**changes)
    assert issubclass(PerceptionError, ValueError)


# ---------------------------------------------------------------------------- bad config
@pytest.mark.parametrize(("assignment", "named"), [
    ("perception.speed_noise_std_mps=-0.1",
     "'perception.speed_noise_std_mps' = -0.1: must be >= 0.0"),
    ("perception.position_noise_std_m=-1",
     "'perception.position_noise_std_m' = -1.0: must be >= 0.0"),
    ("perception.sensing_range_m=far",
     "'perception.sensing_range_m' = 'far': expected a number"),
    ("perception.sensing_range_m=0", "'perception.sensing_range_m' = 0.0: must be > 0.0"),
    ("perception.sensing_range_m=-30", "'perception.sensing_range_m' = -30.0: must be > 0.0"),
])
def test_a_bad_perception_config_is_refused_at_load(assignment: str, named: str) -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario(None, [assignment])
    assert named in str(info.value)


def test_the_sensing_range_is_optional(scenario: Scenario) -> None:
    assert scenario.perception.sensing_range_m is None
    assert load_scenario(None, ["perception.sensing_range_m=40"]).perception.sensing_range_m \
        == 40.0
    assert load_scenario(None, ["perception.sensing_range_m=40",
                                "perception.sensing_range_m=null"]) == scenario
    p = Perception(noisy_sim(0.0, 0.0, 40.0))
    assert not p.noisy and p.sensing_range_m == 40.0
    assert Perception(noisy_sim(0.0, 1e-3)).noisy and Perception(noisy_sim(1e-3, 0.0)).noisy
