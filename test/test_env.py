"""The Gymnasium environment: API conformance, seeding, options, and agreement with Simulator."""

from __future__ import annotations

import math
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env

from contingency_ros.env import LeftTurnEnv
from contingency_ros.perception import Perception
from contingency_ros.scenario import Scenario
from contingency_ros.simulator import AGGRESSIVE, COOPERATIVE, Simulator

INFO_KEYS = {"collided", "success", "score", "decision_index"}


@pytest.fixture(scope="module")
def env(scenario: Scenario) -> LeftTurnEnv:
    return LeftTurnEnv(scenario)


@pytest.fixture(scope="module")
def noisy_scenario(scenario: Scenario) -> Scenario:
    return scenario.replace(**{"perception.speed_noise_std_mps": 0.5})


@pytest.fixture(scope="module")
def perceived_scenario(scenario: Scenario) -> Scenario:
    """Every perception effect at once: position and speed noise and a sensing range."""
    return scenario.replace(**{"perception.position_noise_std_m": 1.0,
                               "perception.speed_noise_std_mps": 0.5,
                               "perception.sensing_range_m": 40.0})


def play(env: LeftTurnEnv, actions: Any, seed: int | None = None,
         options: dict[str, Any] | None = None) -> list[tuple[Any, ...]]:
    """Reset, then step until the episode ends; ``actions`` is a callable(t) -> action."""
    obs, info = env.reset(seed=seed, options=options)
    record: list[tuple[Any, ...]] = [(obs, 0.0, False, False, info)]
    t = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(actions(t))
        record.append((obs, reward, terminated, truncated, info))
        t += 1
        if terminated or truncated:
            return record


# ------------------------------------------------------------------------------ the API
@pytest.mark.parametrize("variant", ["training", "mixed", "noisy", "perceived"])
def test_check_env_passes_without_warnings(scenario: Scenario, noisy_scenario: Scenario,
                                           perceived_scenario: Scenario, variant: str) -> None:
    env = {"training": lambda: LeftTurnEnv(scenario),
           "mixed": lambda: LeftTurnEnv(scenario, p_aggressive=0.5),
           "noisy": lambda: LeftTurnEnv(noisy_scenario),
           "perceived": lambda: LeftTurnEnv(perceived_scenario)}[variant]()
    # Rendering is not implemented (render_modes is empty); its check only warns that an
    # unregistered env has no spec, so it is skipped. Every other warning is an error.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)


def test_default_construction_loads_the_packaged_scenario(scenario: Scenario) -> None:
    env = LeftTurnEnv()
    assert env.scenario == scenario
    assert env.p_aggressive == 1.0


def test_spaces(env: LeftTurnEnv, sim: Simulator) -> None:
    assert isinstance(env.action_space, gym.spaces.Discrete)
    assert env.action_space.n == sim.n_actions == 6
    space = env.observation_space
    assert isinstance(space, gym.spaces.Box)
    assert space.shape == (sim.observation_size,) and space.dtype == np.float32
    assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
    assert (space.low < space.high).all()


def test_observations_stay_in_the_declared_bounds(scenario: Scenario,
                                                  noisy_scenario: Scenario,
                                                  perceived_scenario: Scenario) -> None:
    rng = np.random.default_rng(0)
    policies = {
        "random": lambda t: int(rng.integers(0, 6)),
        "throttle": lambda t: 5,      # the largest progress overshoot past the goal
        "brake": lambda t: 0,         # a full episode of the traffic stream going by
    }
    seen = 0
    for sc in (scenario, noisy_scenario, perceived_scenario):
        for p in (1.0, 0.0, 0.5):
            env = LeftTurnEnv(sc, p_aggressive=p)
            space = env.observation_space
            for name, policy in policies.items():
                for episode in range(8 if name == "random" else 3):
                    for obs, *_ in play(env, policy, seed=100 * episode + 7):
                        assert obs in space, (obs, space)
                        seen += 1
    assert seen > 1000


def test_reset_returns_observation_and_info(env: LeftTurnEnv) -> None:
    obs, info = env.reset(seed=3)
    assert isinstance(obs, np.ndarray) and obs.dtype == np.float32
    assert obs.shape == env.observation_space.shape
    assert set(info) == INFO_KEYS
    assert info == {"collided": False, "success": False, "score": 0.0, "decision_index": 0}
    assert env.state.batch_size == 1
    assert env.state.ego_s_m[0] == 0.0


def test_same_seed_same_observation(env: LeftTurnEnv) -> None:
    a, _ = env.reset(seed=42)
    state_a = env.state.copy()
    b, _ = env.reset(seed=42)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(env.state.target_d_m, state_a.target_d_m)
    np.testing.assert_array_equal(env.state.target_desired_v_mps, state_a.target_desired_v_mps)
    c, _ = env.reset(seed=43)
    assert not np.array_equal(a, c)
    # Unseeded resets continue the seeded stream: different episodes, reproducibly.
    env.reset(seed=42)
    d, _ = env.reset()
    env.reset(seed=42)
    e, _ = env.reset()
    np.testing.assert_array_equal(d, e)
    assert not np.array_equal(a, d)


def test_full_episode_terminates_or_truncates(env: LeftTurnEnv, scenario: Scenario) -> None:
    endings = set()
    rng = np.random.default_rng(5)
    for episode in range(30):
        record = play(env, lambda t: int(rng.integers(0, 6)), seed=episode)
        score = 0.0
        for k, (_, reward, terminated, truncated, info) in enumerate(record[1:], start=1):
            assert isinstance(reward, float) and isinstance(terminated, bool)
            assert isinstance(truncated, bool)
            assert set(info) == INFO_KEYS
            assert info["decision_index"] == k
            score += reward
            assert info["score"] == pytest.approx(score)
            assert reward == (scenario.reward.collision if info["collided"] else
                              scenario.reward.step)
            assert terminated == (info["collided"] or info["success"])
            last = k == len(record) - 1
            assert (terminated or truncated) == last
        assert len(record) - 1 <= scenario.timing.max_decisions
        _, _, terminated, truncated, info = record[-1]
        if truncated:
            assert len(record) - 1 == scenario.timing.max_decisions
        endings.add("collided" if info["collided"] else "success" if info["success"]
                    else "truncated")
    assert {"collided", "success"} <= endings
    # Braking all the way from the start never reaches the zone: truncated at the limit.
    record = play(env, lambda t: 0, seed=0)
    assert record[-1][3] and not record[-1][2]
    assert len(record) - 1 == scenario.timing.max_decisions
    assert record[-1][4]["score"] == pytest.approx(scenario.timing.max_decisions
                                                   * scenario.reward.step)


def test_stepping_a_finished_episode_raises(scenario: Scenario) -> None:
    env = LeftTurnEnv(scenario)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    play(env, lambda t: 5, seed=1)
    with pytest.raises(RuntimeError, match="ended"):
        env.step(0)
    env.reset(seed=1)
    env.step(0)              # a new episode steps again
    play(env, lambda t: 0, seed=2)     # truncation also ends it
    with pytest.raises(RuntimeError, match="ended"):
        env.step(0)


@pytest.mark.parametrize("bad", [-1, 6, 100, 1.0, 2.5, True, "1", None, [1],
                                 np.array([1]), np.float32(1.0)])
def test_bad_actions_raise_value_error_naming_them(env: LeftTurnEnv, bad: Any) -> None:
    env.reset(seed=0)
    before = env.state.copy()
    with pytest.raises(ValueError, match="action") as info:
        env.step(bad)
    text = str(bad) if not isinstance(bad, np.ndarray) else "array"
    assert text in str(info.value)
    np.testing.assert_array_equal(env.state.ego_s_m, before.ego_s_m)
    env.step(0)              # the rejected action did not end or corrupt the episode


@pytest.mark.parametrize("good", [0, 5, np.int64(3), np.int32(2), np.uint8(1), np.array(4)])
def test_integer_actions_are_accepted(env: LeftTurnEnv, good: Any) -> None:
    env.reset(seed=0)
    _, _, _, _, info = env.step(good)
    assert info["decision_index"] == 1


# ------------------------------------------------------------------------------ options
def test_behaviour_option_fixes_mu(env: LeftTurnEnv, scenario: Scenario) -> None:
    n = scenario.targets.count
    mu = [i % 2 for i in range(n)]
    env.reset(seed=0, options={"behaviour": mu})
    np.testing.assert_array_equal(env.state.behaviour[0], mu)
    env.reset(seed=0, options={"behaviour": np.zeros(n, dtype=np.int64)})
    assert (env.state.behaviour == COOPERATIVE).all()
    env.reset(seed=0, options={"behaviour": [True] * n})
    assert (env.state.behaviour == AGGRESSIVE).all()
    # The same seed gives the same traffic whatever mu is.
    first = env.state.target_d_m.copy()
    env.reset(seed=0, options={"behaviour": mu})
    np.testing.assert_array_equal(env.state.target_d_m, first)


def test_p_aggressive_option_and_default(scenario: Scenario) -> None:
    env = LeftTurnEnv(scenario)                       # training: all aggressive
    for seed in range(5):
        env.reset(seed=seed)
        assert (env.state.behaviour == AGGRESSIVE).all()
    env.reset(seed=0, options={"p_aggressive": 0.0})
    assert (env.state.behaviour == COOPERATIVE).all()
    env.reset(seed=0)                                 # the option lasts one episode
    assert (env.state.behaviour == AGGRESSIVE).all()
    mixed = LeftTurnEnv(scenario, p_aggressive=0.5)
    counts = []
    for seed in range(40):
        mixed.reset(seed=seed)
        counts.append(int(mixed.state.behaviour.sum()))
    assert 0 < min(counts) and max(counts) < scenario.targets.count
    assert abs(np.mean(counts) / scenario.targets.count - 0.5) < 0.1
    env.reset(seed=0, options={"p_aggressive": 1})
    assert (env.state.behaviour == AGGRESSIVE).all()
    env.reset(seed=0, options={})
    assert (env.state.behaviour == AGGRESSIVE).all()


@pytest.mark.parametrize(("options", "text"), [
    ({"colour": 1}, "'colour'"),
    ({"behaviour": [1] * 8, "seed": 3, "mu": 1}, "'mu', 'seed'"),
    ({"behaviour": [1] * 8, "p_aggressive": 0.5}, "exclusive"),
    ({"behaviour": [1] * 7}, "behaviour"),
    ({"behaviour": [1] * 9}, "behaviour"),
    ({"behaviour": [0, 1, 2, 0, 1, 0, 1, 0]}, "behaviour"),
    ({"behaviour": [0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0]}, "behaviour"),
    ({"behaviour": [[1] * 8]}, "behaviour"),
    ({"behaviour": "aggressive"}, "behaviour"),
    ({"p_aggressive": 1.5}, "1.5"),
    ({"p_aggressive": -0.1}, "-0.1"),
    ({"p_aggressive": math.nan}, "nan"),
    ({"p_aggressive": True}, "True"),
    ({"p_aggressive": "0.5"}, "'0.5'"),
])
def test_bad_options_are_refused(env: LeftTurnEnv, scenario: Scenario, options: dict[str, Any],
                                 text: str) -> None:
    assert scenario.targets.count == 8     # the cases above are written for N = 8
    with pytest.raises(ValueError) as info:
        env.reset(seed=0, options=options)
    assert text in str(info.value)


@pytest.mark.parametrize("bad", [1.5, -0.5, math.inf, "1"])
def test_bad_constructor_probability_is_refused(scenario: Scenario, bad: Any) -> None:
    with pytest.raises(ValueError, match="p_aggressive"):
        LeftTurnEnv(scenario, p_aggressive=bad)


# ------------------------------------------------------------------ agreement with Simulator
@pytest.mark.parametrize("p_aggressive", [1.0, 0.5])
def test_env_matches_the_simulator_stepped_directly(sim: Simulator, scenario: Scenario,
                                                    p_aggressive: float) -> None:
    env = LeftTurnEnv(scenario, p_aggressive=p_aggressive)
    action_rng = np.random.default_rng(77)
    steps = 0
    for seed in range(12):
        actions = action_rng.integers(0, sim.n_actions, scenario.timing.max_decisions)
        record = play(env, lambda t, a=actions: int(a[t]), seed=seed)
        rng, _ = seeding.np_random(seed)
        state = sim.sample_initial_state(rng, 1, p_aggressive=p_aggressive)
        np.testing.assert_array_equal(record[0][0], sim.observation(state)[0])
        for t, (obs, reward, terminated, truncated, info) in enumerate(record[1:]):
            out = sim.step(state, actions[t:t + 1])
            np.testing.assert_array_equal(obs, sim.observation(state)[0])
            assert reward == out.reward[0]
            assert terminated == out.terminated[0] and truncated == out.truncated[0]
            assert info["collided"] == out.collided[0] and info["success"] == out.success[0]
            assert info["score"] == state.score[0]
            assert info["decision_index"] == state.decision_index[0]
            steps += 1
        np.testing.assert_array_equal(env.state.ego_s_m, state.ego_s_m)
        np.testing.assert_array_equal(env.state.target_d_m, state.target_d_m)
        # gymnasium's seeding is numpy's default_rng on the same seed.
        direct = sim.sample_initial_state(np.random.default_rng(seed), 1,
                                          p_aggressive=p_aggressive)
        np.testing.assert_array_equal(record[0][0], sim.observation(direct)[0])
    assert steps > 100


def test_noisy_env_observes_through_perception(noisy_scenario: Scenario) -> None:
    env = LeftTurnEnv(noisy_scenario)
    quiet = Simulator(noisy_scenario.replace(**{"perception.speed_noise_std_mps": 0.0}))
    obs, _ = env.reset(seed=9)
    truth = quiet.observation(env.state)[0]
    assert not np.array_equal(obs[3::2], truth[3::2])         # noisy target speeds
    np.testing.assert_array_equal(obs[0::2], truth[0::2])     # everything else exact
    assert obs[1] == truth[1]
    again, _ = env.reset(seed=9)
    np.testing.assert_array_equal(obs, again)                 # reproducible noise


def test_the_env_perceives_with_its_own_np_random(perceived_scenario: Scenario) -> None:
    """Reset draws the episode, then each observation is ``Perception.sense_batch`` with the
    env's generator, step after step: the same numbers as the library's sensor."""
    env = LeftTurnEnv(perceived_scenario)
    sim = Simulator(perceived_scenario)
    perception = Perception(sim)
    rng, _ = seeding.np_random(21)
    state = sim.sample_initial_state(rng, 1, p_aggressive=1.0)
    obs, _ = env.reset(seed=21)
    np.testing.assert_array_equal(obs, perception.sense_batch(state, [rng])[0])
    for t in range(12):
        obs, _, terminated, truncated, _ = env.step(t % 3)
        sim.step(state, np.array([t % 3]))
        np.testing.assert_array_equal(obs, perception.sense_batch(state, [rng])[0])
        if terminated or truncated:
            break
    assert t == 11
