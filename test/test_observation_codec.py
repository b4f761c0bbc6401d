"""The observation codec: ``encode`` is the compiled kernel's observation, bit for bit, from
targets in any order and with unreported ones masked; ``decode`` gives the metres and metres
per second back, and says which slots hold a real target."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from contingency_ros.observation import ABSENT_TOLERANCE_M, ObservationCodec
from contingency_ros.scenario import Scenario
from contingency_ros.simulator import SimState, Simulator

F32_RTOL = 2.0 ** -24 * 1.01     # one float32 rounding, relative


@pytest.fixture(scope="module")
def codec(sim: Simulator) -> ObservationCodec:
    return ObservationCodec.from_simulator(sim)


def state_of(ego_s: NDArray[np.float64], ego_v: NDArray[np.float64],
             d: NDArray[np.float64], v: NDArray[np.float64]) -> SimState:
    b, n = d.shape
    return SimState(ego_s_m=ego_s, ego_v_mps=ego_v, target_d_m=d, target_v_mps=v,
                    target_desired_v_mps=np.full((b, n), 9.0),
                    behaviour=np.zeros((b, n), dtype=np.int8),
                    decision_index=np.zeros(b, dtype=np.int64), score=np.zeros(b))


def random_lane_state(sim: Simulator, rng: np.random.Generator, b: int, n: int) -> SimState:
    """Targets in lane order (front to back, d ascending), some already past the zone, some
    exactly at ``clear_d``, some farther than an empty slot's distance."""
    clear = sim.table.clear_d_m
    d = np.sort(rng.uniform(clear - 40.0, 160.0, (b, n)), axis=1)
    if n:
        d[rng.random(b) < 0.1, 0] = clear
        d[:, 0] = np.where(rng.random(b) < 0.05, clear - 1e-9, d[:, 0])
        d = np.sort(d, axis=1)
    return state_of(rng.uniform(-5.0, 45.0, b), rng.uniform(0.0, 9.0, b), d,
                    rng.uniform(0.0, 12.0, (b, n)))


def assert_bits_equal(a: NDArray[np.float32], b: NDArray[np.float32]) -> None:
    assert a.dtype == b.dtype == np.float32 and a.shape == b.shape
    np.testing.assert_array_equal(a.view(np.uint32), b.view(np.uint32))


def encode_state(codec: ObservationCodec, s: SimState,
                 present: NDArray[np.bool_] | None = None) -> NDArray[np.float32]:
    return codec.encode(s.ego_s_m, s.ego_v_mps, s.target_d_m, s.target_v_mps, present)


# ------------------------------------------------------------------------ the kernel's twin
def test_codec_holds_the_scenario_numbers(sim: Simulator, scenario: Scenario,
                                          codec: ObservationCodec) -> None:
    o = scenario.observation
    assert codec == ObservationCodec(
        targets_observed=o.targets_observed, clear_d_m=sim.table.clear_d_m,
        conflict_s_m=sim.path.conflict_s_m, ego_progress_scale_m=o.ego_progress_scale_m,
        speed_scale_mps=o.speed_scale_mps, target_distance_scale_m=o.target_distance_scale_m,
        absent_distance_m=o.absent_target_distance_m,
        absent_speed_mps=scenario.targets.desired_speed_max_mps)
    assert ObservationCodec.from_scenario(scenario) == codec
    assert codec.size == sim.observation_size


@pytest.mark.parametrize("n", [0, 1, 3, 4, 8, 13])
def test_encode_is_bit_identical_to_the_kernel_on_random_states(
        sim: Simulator, codec: ObservationCodec, n: int) -> None:
    state = random_lane_state(sim, np.random.default_rng(100 + n), 2000, n)
    assert_bits_equal(encode_state(codec, state), sim.observation(state))


def test_encode_is_bit_identical_to_the_kernel_over_simulated_episodes(
        sim: Simulator, codec: ObservationCodec) -> None:
    rng = np.random.default_rng(21)
    state = sim.sample_initial_state(rng, 128, p_aggressive=0.5)
    active = np.ones(128, dtype=bool)
    checked = past = 0
    while active.any():
        assert_bits_equal(encode_state(codec, state), sim.observation(state))
        checked += 1
        past += int((state.target_d_m < sim.table.clear_d_m).sum())
        out = sim.step(state, rng.integers(0, sim.n_actions, 128), active)
        active &= ~(out.terminated | out.truncated)
    assert checked > 20 and past > 1000          # targets did pass the zone on the way


@pytest.mark.parametrize("k", [1, 2, 6, 10])
def test_encode_follows_the_scenarios_slot_count(scenario: Scenario, k: int) -> None:
    sim_k = Simulator(scenario.replace(**{"observation.targets_observed": k,
                                          "targets.count": max(k, scenario.targets.count)}))
    codec_k = ObservationCodec.from_simulator(sim_k)
    state = random_lane_state(sim_k, np.random.default_rng(k), 500, 8)   # 8 < K = 10 too
    obs = encode_state(codec_k, state)
    assert obs.shape == (500, 2 + 2 * k)
    assert_bits_equal(obs, sim_k.observation(state))


# ------------------------------------------------------------------------ order and masking
def test_encode_does_not_depend_on_the_order_of_the_targets(
        sim: Simulator, codec: ObservationCodec) -> None:
    rng = np.random.default_rng(5)
    state = random_lane_state(sim, rng, 1000, 9)
    # Equal distances in a row: their lane order is kept, so the shuffle must not tie.
    shuffle = np.argsort(rng.random((1000, 9)), axis=1)
    d = np.take_along_axis(state.target_d_m, shuffle, axis=1)
    v = np.take_along_axis(state.target_v_mps, shuffle, axis=1)
    assert not np.all(np.diff(d, axis=1) >= 0.0, axis=1).any()
    assert_bits_equal(codec.encode(state.ego_s_m, state.ego_v_mps, d, v),
                      sim.observation(state))


def test_present_masks_targets_as_if_they_did_not_exist(
        sim: Simulator, codec: ObservationCodec) -> None:
    rng = np.random.default_rng(6)
    b, n = 1000, 9
    state = random_lane_state(sim, rng, b, n)
    present = rng.random((b, n)) < 0.6
    # What the kernel sees of a world without the unreported targets: they are moved to the
    # front of the lane, far past the zone, where it skips them.
    kept = state.copy()
    for i in range(b):
        order = np.concatenate([np.flatnonzero(~present[i]), np.flatnonzero(present[i])])
        kept.target_d_m[i] = np.where(present[i][order], state.target_d_m[i][order], -1e6)
        kept.target_v_mps[i] = state.target_v_mps[i][order]
    want = sim.observation(kept)
    assert not np.array_equal(want, sim.observation(state))   # the mask does hide targets
    # Unreported targets may hold anything (their true place, or NaN) and come in any order.
    shuffle = np.argsort(rng.random((b, n)), axis=1)
    for d in (state.target_d_m, np.where(present, state.target_d_m, np.nan)):
        got = codec.encode(state.ego_s_m, state.ego_v_mps,
                           np.take_along_axis(d, shuffle, axis=1),
                           np.take_along_axis(state.target_v_mps, shuffle, axis=1),
                           np.take_along_axis(present, shuffle, axis=1))
        assert_bits_equal(got, want)


def test_absent_slots_hold_the_filler(sim: Simulator, scenario: Scenario,
                                      codec: ObservationCodec) -> None:
    o = scenario.observation
    k = o.targets_observed
    clear = sim.table.clear_d_m
    pad_d = np.float32(o.absent_target_distance_m / o.target_distance_scale_m)
    pad_v = np.float32(scenario.targets.desired_speed_max_mps / o.speed_scale_mps)
    d = np.array([[clear - 5.0, 2.0, 20.0],          # two left in view
                  [clear - 9.0, clear - 5.0, 4.0],   # one
                  [clear - 9.0, clear - 5.0, -300.0]])  # none: all past (any order)
    v = np.full(d.shape, 7.0)
    obs = codec.encode(np.zeros(3), np.zeros(3), d, v)
    for row, live in enumerate([2, 1, 0]):
        np.testing.assert_array_equal(obs[row, 2 + 2 * live::2], pad_d)
        np.testing.assert_array_equal(obs[row, 3 + 2 * live::2], pad_v)
        assert np.all(obs[row, 2:2 + 2 * live:2] != pad_d)
        np.testing.assert_array_equal(codec.decode(obs).target_present[row],
                                      np.arange(k) < live)
    # No targets at all, and fewer targets than slots.
    empty = codec.encode(np.zeros(2), np.zeros(2), np.zeros((2, 0)), np.zeros((2, 0)))
    np.testing.assert_array_equal(empty[:, 2::2], pad_d)
    np.testing.assert_array_equal(empty[:, 3::2], pad_v)
    assert not codec.decode(empty).target_present.any()


# ------------------------------------------------------------------------------ round trip
def test_decode_gives_back_the_k_nearest_present_targets(
        sim: Simulator, codec: ObservationCodec) -> None:
    rng = np.random.default_rng(8)
    b, n = 3000, 9
    k = codec.targets_observed
    state = random_lane_state(sim, rng, b, n)
    state.target_d_m[::50] -= 250.0              # every target past the zone: no slot filled
    # Keep real targets clear of the filler's distance, where a slot reads as empty.
    near = np.abs(state.target_d_m - codec.absent_distance_m) <= 10 * ABSENT_TOLERANCE_M
    state.target_d_m[near] += 1.0
    present = rng.random((b, n)) < 0.7
    shuffle = np.argsort(rng.random((b, n)), axis=1)
    d = np.take_along_axis(state.target_d_m, shuffle, axis=1)
    v = np.take_along_axis(state.target_v_mps, shuffle, axis=1)
    p = np.take_along_axis(present, shuffle, axis=1)
    obs = codec.encode(state.ego_s_m, state.ego_v_mps, d, v, p)
    seen = codec.decode(obs)

    np.testing.assert_allclose(seen.ego_to_conflict_m, state.ego_s_m - codec.conflict_s_m,
                               rtol=F32_RTOL, atol=1e-12)
    np.testing.assert_array_equal(seen.ego_s_m, seen.ego_to_conflict_m + codec.conflict_s_m)
    np.testing.assert_allclose(seen.ego_speed_mps, state.ego_v_mps, rtol=F32_RTOL, atol=1e-12)
    counts = np.zeros(k + 1, dtype=int)
    for i in range(b):
        live = np.flatnonzero(p[i] & (d[i] >= codec.clear_d_m))
        live = live[np.argsort(d[i, live], kind="stable")][:k]
        m = live.size
        counts[m] += 1
        np.testing.assert_array_equal(seen.target_present[i], np.arange(k) < m)
        np.testing.assert_allclose(seen.target_distance_m[i, :m], d[i, live], rtol=F32_RTOL,
                                   atol=1e-12)
        np.testing.assert_allclose(seen.target_speed_mps[i, :m], v[i, live], rtol=F32_RTOL,
                                   atol=1e-12)
        np.testing.assert_allclose(seen.target_distance_m[i, m:], codec.absent_distance_m,
                                   rtol=F32_RTOL)
        np.testing.assert_allclose(seen.target_speed_mps[i, m:], codec.absent_speed_mps,
                                   rtol=F32_RTOL)
    assert counts.min() > 0, counts              # every number of real targets, 0 to K
    far = seen.target_present & (seen.target_distance_m > codec.absent_distance_m)
    assert far.any()                             # a target beyond the filler is still real


def test_decode_is_the_exact_product_of_feature_and_scale(codec: ObservationCodec) -> None:
    obs = np.random.default_rng(9).uniform(-2.0, 5.0, (50, codec.size)).astype(np.float32)
    seen = codec.decode(obs)
    wide = obs.astype(np.float64)
    np.testing.assert_array_equal(seen.ego_to_conflict_m, wide[:, 0] * codec.ego_progress_scale_m)
    np.testing.assert_array_equal(seen.ego_speed_mps, wide[:, 1] * codec.speed_scale_mps)
    np.testing.assert_array_equal(seen.target_distance_m,
                                  wide[:, 2::2] * codec.target_distance_scale_m)
    np.testing.assert_array_equal(seen.target_speed_mps, wide[:, 3::2] * codec.speed_scale_mps)
    np.testing.assert_array_equal(codec.ego_s_m(obs), seen.ego_s_m)
    np.testing.assert_array_equal(codec.ego_speed_mps(obs), seen.ego_speed_mps)
    np.testing.assert_array_equal(codec.ego_to_conflict_m(obs), seen.ego_to_conflict_m)


def test_a_slot_within_the_tolerance_of_the_filler_reads_as_empty(
        codec: ObservationCodec) -> None:
    offsets = np.array([-2.0, -0.5, 0.0, 0.5, 2.0]) * ABSENT_TOLERANCE_M
    d = codec.absent_distance_m + offsets
    obs = codec.encode(np.zeros(5), np.zeros(5), d[:, None], np.full((5, 1), 3.0))
    np.testing.assert_array_equal(codec.decode(obs).target_present[:, 0],
                                  [True, False, False, False, True])


def test_ego_before_compares_the_float32_progress_feature(
        sim: Simulator, codec: ObservationCodec) -> None:
    exit_s = sim.table.zone_exit_s_m
    code = np.float32((exit_s - codec.conflict_s_m) / codec.ego_progress_scale_m)
    steps = np.arange(-3, 4)
    obs = np.zeros((steps.size + 2, codec.size), dtype=np.float32)
    obs[:steps.size, 0] = code + steps * np.spacing(code)
    obs[-2:, 0] = codec.encode(np.array([exit_s - 1.0, exit_s + 1.0]), np.zeros(2),
                               np.zeros((2, 0)), np.zeros((2, 0)))[:, 0]
    np.testing.assert_array_equal(codec.ego_before(obs, exit_s),
                                  np.concatenate([steps < 0, [True, False]]))


def test_bad_shapes_are_refused(codec: ObservationCodec) -> None:
    with pytest.raises(ValueError, match=rf"\[B, {codec.size}\]"):
        codec.decode(np.zeros((3, 8), dtype=np.float32))
    with pytest.raises(ValueError, match="observations"):
        codec.decode(np.zeros(10, dtype=np.float32))
    with pytest.raises(ValueError, match="target_d_m"):
        codec.encode(np.zeros(2), np.zeros(2), np.zeros((3, 4)), np.zeros((3, 4)))
    with pytest.raises(ValueError, match="ego_s_m"):
        codec.encode(np.zeros(2), np.zeros(3), np.zeros((2, 4)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="present"):
        codec.encode(np.zeros(2), np.zeros(2), np.zeros((2, 4)), np.zeros((2, 4)),
                     np.ones((2, 4), dtype=np.int8))
    with pytest.raises(ValueError, match="observation params"):
        ObservationCodec.from_params(np.zeros(3), 4)
