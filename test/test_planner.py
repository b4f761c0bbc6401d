"""The planner (paper §4.3, Algorithm 2) and H-control, with the scripted reference policies:
the choice, its tie-break, the estimates against a brute-force loop, batching, and whole
episodes."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import pytest
from builders import make_state
from numpy.typing import NDArray

from contingency_ros.belief import Belief, sample_configurations
from contingency_ros.controller import HierarchicalController
from contingency_ros.episodes import run_hcontrol, run_hcontrol_episode
from contingency_ros.estimation import SceneEstimator
from contingency_ros.greedy_policy import GreedyQPolicy
from contingency_ros.perception import Perception
from contingency_ros.planner import ContingencyPlanner, Policy, choose_policy
from contingency_ros.scenario import load_scenario
from contingency_ros.scripted import (
    ConstantPolicy,
    GapAcceptancePolicy,
    StopBeforeConflictPolicy,
    go_policy,
)
from contingency_ros.simulator import AGGRESSIVE, COOPERATIVE, SimState, Simulator

N = 8


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator(load_scenario())


class CountingPolicy:
    """Wraps a policy and records the batch size of every call."""

    def __init__(self, inner: Policy) -> None:
        self.inner = inner
        self.batches: list[int] = []

    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.integer]:
        self.batches.append(int(obs.shape[0]))
        return self.inner(obs)


def danger_state() -> SimState:
    """The ego 17 m along its path at 6 m/s, 7.5 m before the conflict zone; an aggressive
    target 11 m before the conflict point at 9 m/s, the rest of the stream far behind."""
    d = [11.0] + [51.0 + 15.0 * k for k in range(N - 1)]
    return make_state(17.0, 6.0, d, [AGGRESSIVE] + [COOPERATIVE] * (N - 1))


def brute_force_rollout(sim: Simulator, state: SimState, policy: Policy,
                        mu: NDArray[np.int8], horizon: int) -> tuple[bool, int]:
    """One rollout, batch of one, with ``Simulator.step`` directly; ends as the planner's do
    (termination, truncation, ego past the conflict zone, or the horizon). Returns whether it
    collided and the decisions until the ego cleared the conflict zone (the horizon if it
    collided or never did)."""
    s = state.copy()
    s.behaviour[0] = mu
    for step in range(1, horizon + 1):
        action = np.asarray(policy(sim.observation(s)))
        out = sim.step(s, action)
        if out.collided[0]:
            return True, horizon
        if sim.passed_intersection(s)[0]:
            return False, step
        if out.terminated[0] or out.truncated[0]:
            return False, horizon
    return False, horizon


def brute_force_collision(sim: Simulator, state: SimState, policy: Policy,
                          mu: NDArray[np.int8], horizon: int) -> bool:
    return brute_force_rollout(sim, state, policy, mu, horizon)[0]


def brute_force_rates(sim: Simulator, state: SimState, policies: Sequence[Policy],
                      mu: NDArray[np.int8], weights: NDArray[np.float64],
                      horizon: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    hits = np.array([[brute_force_collision(sim, state, p, row, horizon) for row in mu]
                     for p in policies], dtype=np.float64)
    return hits @ weights / weights.sum(), hits


# Weighted means of 0/1 outcomes with weights 1/M are exact up to rounding of the weights.
ULP_SLACK = 1e-12


def in_unit_interval(rates: NDArray[np.float64]) -> bool:
    return bool(((rates >= -ULP_SLACK) & (rates <= 1.0 + ULP_SLACK)).all())


def all_configurations(n: int) -> NDArray[np.int8]:
    return np.array(list(itertools.product((0, 1), repeat=n)), dtype=np.int8)


# ------------------------------------------------------------------------- the choice
def test_go_collides_under_every_mu_and_stopping_never_does(sim: Simulator) -> None:
    state = danger_state()
    horizon = sim.scenario.planner.horizon_decisions
    mu = all_configurations(N)
    go, stop = go_policy(sim), StopBeforeConflictPolicy(sim)
    assert all(brute_force_collision(sim, state, go, row, horizon) for row in mu)
    assert not any(brute_force_collision(sim, state, stop, row, horizon) for row in mu)


def test_planner_chooses_the_stopping_policy(sim: Simulator) -> None:
    planner = ContingencyPlanner(sim)
    decision = planner.decide(danger_state(), Belief.uniform(N),
                              [go_policy(sim), StopBeforeConflictPolicy(sim)],
                              np.random.default_rng(0))
    assert decision.chosen == 1
    np.testing.assert_allclose(decision.collision_rate, [1.0, 0.0], rtol=0, atol=ULP_SLACK)
    assert decision.configurations == min(sim.scenario.planner.samples, 2 ** N)
    assert decision.rollout_decisions >= 1
    assert decision.belief.size == 2 ** N


@pytest.mark.parametrize("by_progress", [False, True])
def test_ties_go_to_the_first_policy(sim: Simulator, by_progress: bool) -> None:
    """Ties that progress cannot break (equal estimates and equal expected time to clear the
    zone) go to the first policy under either tie rule."""
    planner = ContingencyPlanner(sim, samples=32, break_ties_by_progress=by_progress)
    rng = np.random.default_rng(1)
    state, belief = danger_state(), Belief.uniform(N)
    go, stop = go_policy(sim), StopBeforeConflictPolicy(sim)
    # Two identical policies, both always colliding.
    d = planner.decide(state, belief, [go, go_policy(sim)], rng)
    assert d.chosen == 0
    np.testing.assert_allclose(d.collision_rate, [1.0, 1.0], rtol=0, atol=ULP_SLACK)
    # Two collision-free policies, whichever order.
    careful = StopBeforeConflictPolicy(sim, margin_m=2.0)
    for pols in ([stop, careful], [careful, stop]):
        d = planner.decide(state, belief, pols, rng)
        assert d.chosen == 0
        np.testing.assert_array_equal(d.collision_rate, [0.0, 0.0])
    # The first of the best, not merely index 0.
    d = planner.decide(state, belief, [go, careful, stop], rng)
    assert d.chosen == 1
    np.testing.assert_allclose(d.collision_rate, [1.0, 0.0, 0.0], rtol=0, atol=ULP_SLACK)
    # With an empty road every policy is collision-free: pi* (listed first) keeps control.
    d = planner.decide(empty_road(), belief, [go, stop], rng)
    assert d.chosen == 0
    np.testing.assert_array_equal(d.collision_rate, [0.0, 0.0])


def empty_road() -> SimState:
    return make_state(17.0, 6.0, [150.0 + 15.0 * k for k in range(N)], [AGGRESSIVE] * N)


def test_equally_safe_policies_tie_break_on_progress(sim: Simulator) -> None:
    """On an empty road both policies are safe; full throttle clears the zone sooner than
    holding 6 m/s, so it acts when ties are broken by progress, and pi* (first) otherwise."""
    hold, go = ConstantPolicy(3), go_policy(sim)
    assert sim.accelerations_mps2[3] == 0.0
    belief, rng = Belief.uniform(N), np.random.default_rng(2)
    on = ContingencyPlanner(sim, samples=16, break_ties_by_progress=True)
    off = ContingencyPlanner(sim, samples=16, break_ties_by_progress=False)
    assert ContingencyPlanner(sim).break_ties_by_progress \
        == sim.scenario.planner.break_ties_by_progress
    d_on = on.decide(empty_road(), belief, [hold, go], rng)
    d_off = off.decide(empty_road(), belief, [hold, go], rng)
    for d in (d_on, d_off):
        np.testing.assert_array_equal(d.collision_rate, [0.0, 0.0])
        assert d.clear_decisions[1] < d.clear_decisions[0]
    assert d_on.chosen == 1 and d_off.chosen == 0
    # Safety first: a faster policy with a higher collision estimate is never preferred.
    d = on.decide(danger_state(), belief, [StopBeforeConflictPolicy(sim), go], rng)
    assert d.chosen == 0
    assert d.collision_rate[1] > d.collision_rate[0]


@pytest.mark.parametrize(("rates", "clear", "by_progress", "chosen"), [
    ([0.2, 0.1, 0.1], [1.0, 9.0, 4.0], True, 2),
    ([0.2, 0.1, 0.1], [1.0, 9.0, 4.0], False, 1),
    ([0.1, 0.1, 0.1], [5.0, 4.0, 4.0], True, 1),
    ([0.0, 0.5], [20.0, 1.0], True, 0),
    ([0.3, 0.3 + 1e-13], [9.0, 1.0], True, 1),     # within round-off: a tie
])
def test_choose_policy(rates: list[float], clear: list[float], by_progress: bool,
                       chosen: int) -> None:
    assert choose_policy(np.array(rates), np.array(clear), by_progress) == chosen


def test_an_always_colliding_policy_is_estimated_at_exactly_one(sim: Simulator) -> None:
    decision = ContingencyPlanner(sim, samples=200).decide(
        danger_state(), Belief.uniform(N), [go_policy(sim), StopBeforeConflictPolicy(sim)],
        np.random.default_rng(0))
    assert decision.collision_rate[0] == 1.0
    assert ((decision.collision_rate >= 0.0) & (decision.collision_rate <= 1.0)).all()


# --------------------------------------------------------------- estimates, brute force
def mixed_state(sim: Simulator) -> SimState:
    """A state from a seeded stream where going at once collides under some mu, not all:
    the first candidate found by a fixed search (asserted to exist)."""
    rng = np.random.default_rng(11)
    go = go_policy(sim)
    horizon = sim.scenario.planner.horizon_decisions
    mu = all_configurations(N)
    for _ in range(40):
        state = sim.sample_initial_state(rng, 1, p_aggressive=0.5)
        for ego_s in (8.0, 12.0, 16.0):
            s = state.copy()
            s.ego_s_m[:] = ego_s
            hits = [brute_force_collision(sim, s, go, row, horizon) for row in mu[::17]]
            if any(hits) and not all(hits):
                return s
    raise AssertionError("no state with a mu-dependent outcome found; check the scenario")


@pytest.mark.parametrize("pruned", [False, True])
def test_estimates_match_a_brute_force_loop(sim: Simulator, pruned: bool) -> None:
    state = mixed_state(sim)
    support = np.ones((N, 2), dtype=bool)
    if pruned:   # small enough to be enumerated
        support[[5, 7], COOPERATIVE] = False
        support[6, AGGRESSIVE] = False
    belief = Belief.from_support(support)
    planner = ContingencyPlanner(sim, samples=48)
    policies: list[Policy] = [go_policy(sim), GapAcceptancePolicy(sim, gap_s=1.0),
                              ConstantPolicy(3), StopBeforeConflictPolicy(sim)]

    decision = planner.decide(state, belief, policies, np.random.default_rng(5))
    relevant = state.target_d_m[0] >= sim.table.clear_d_m
    mu, weights, enumerated = sample_configurations(belief, 48, np.random.default_rng(5),
                                                    relevant)
    assert decision.enumerated == enumerated == pruned
    assert decision.configurations == mu.shape[0]
    expected, hits = brute_force_rates(sim, state, policies, mu, weights,
                                       planner.horizon_decisions)
    np.testing.assert_allclose(decision.collision_rate, expected, rtol=0, atol=1e-12)
    assert in_unit_interval(decision.collision_rate)
    clear = np.array([[brute_force_rollout(sim, state, p, row, planner.horizon_decisions)[1]
                       for row in mu] for p in policies], dtype=np.float64)
    np.testing.assert_allclose(decision.clear_decisions, clear @ weights / weights.sum(),
                               rtol=0, atol=1e-9)
    assert 0.0 < expected[0] < 1.0, "the test state should make go's outcome depend on mu"
    assert decision.chosen == int(np.argmin(expected))

    # A weighted mean with uneven weights, through the public rollout entry point.
    uneven = np.random.default_rng(9).uniform(0.1, 3.0, mu.shape[0])
    rates, _ = planner.collision_rates(state, mu, uneven, policies)
    np.testing.assert_allclose(rates, hits @ uneven / uneven.sum(), rtol=0, atol=1e-15)
    assert in_unit_interval(rates)


def test_rollouts_do_not_mutate_the_state(sim: Simulator) -> None:
    state = mixed_state(sim)
    before = state.copy()
    ContingencyPlanner(sim, samples=16).decide(
        state, Belief.uniform(N), [go_policy(sim)], np.random.default_rng(0))
    for name in ("ego_s_m", "ego_v_mps", "target_d_m", "target_v_mps", "behaviour",
                 "decision_index", "score"):
        np.testing.assert_array_equal(getattr(state, name), getattr(before, name))


def test_policies_are_called_once_per_rollout_step(sim: Simulator) -> None:
    samples = 64
    planner = ContingencyPlanner(sim, samples=samples, share=False)
    go = CountingPolicy(go_policy(sim))
    stop = CountingPolicy(StopBeforeConflictPolicy(sim))
    decision = planner.decide(mixed_state(sim), Belief.uniform(N), [go, stop],
                              np.random.default_rng(0))
    steps = decision.rollout_decisions
    assert decision.configurations == samples
    # Stopping never finishes early: one call per step, each on all its rollouts.
    assert stop.batches == [samples] * steps
    # Going finishes early (collision or past the zone): at most one call per step, on at
    # most its own rollouts, and never one call per rollout.
    assert 1 <= len(go.batches) <= steps
    assert go.batches[0] == samples
    assert all(1 <= b <= samples for b in go.batches)
    assert go.batches == sorted(go.batches, reverse=True)


def test_shared_rollouts_give_the_same_estimates_with_less_work(sim: Simulator) -> None:
    """Rollouts that still share a physical state share its simulation and its policy call;
    the estimates are exactly those of simulating every rollout on its own."""
    state = mixed_state(sim)
    mu = all_configurations(N)
    weights = np.random.default_rng(2).uniform(0.5, 2.0, mu.shape[0])
    policies: list[Policy] = [go_policy(sim), GapAcceptancePolicy(sim, gap_s=1.0),
                              StopBeforeConflictPolicy(sim)]
    plain = ContingencyPlanner(sim, share=False).rollout(state, mu, weights, policies)
    counting = [CountingPolicy(p) for p in policies]
    shared = ContingencyPlanner(sim).rollout(state, mu, weights, counting)
    np.testing.assert_array_equal(shared.collided, plain.collided)
    np.testing.assert_array_equal(shared.configurations, plain.configurations)
    assert shared.decisions == plain.decisions
    assert 0 < plain.collided.mean() < 1, "the test state should make outcomes depend on mu"
    # Every rollout starts from the same state: one distinct observation per policy.
    assert all(c.batches[0] == 1 for c in counting)
    assert all(len(c.batches) <= shared.decisions for c in counting)
    assert shared.simulated_rows + shared.shared_rows == plain.simulated_rows
    assert plain.shared_rows == 0
    assert shared.simulated_rows < plain.simulated_rows / 4
    assert shared.policy_rows < plain.policy_rows / 4


def test_duplicate_configurations_are_merged_with_their_weights(sim: Simulator) -> None:
    state = mixed_state(sim)
    rng = np.random.default_rng(4)
    mu = (rng.random((300, N)) < 0.5).astype(np.int8)
    mu[:, :3] = 1                                   # force many duplicates
    weights = rng.uniform(0.1, 1.0, mu.shape[0])
    policies: list[Policy] = [go_policy(sim), StopBeforeConflictPolicy(sim)]
    planner = ContingencyPlanner(sim)
    merged = planner.rollout(state, mu, weights, policies)
    assert merged.configurations.shape[0] == np.unique(mu, axis=0).shape[0] < 300
    np.testing.assert_allclose(merged.weights.sum(), weights.sum())
    expected, _ = brute_force_rates(sim, state, policies, mu, weights, planner.horizon_decisions)
    np.testing.assert_allclose(merged.collision_rates(), expected, rtol=0, atol=1e-12)


def test_a_bad_policy_output_is_refused_by_name(sim: Simulator) -> None:
    planner = ContingencyPlanner(sim, samples=8)
    state = mixed_state(sim)
    with pytest.raises(ValueError, match=r"action indices must be in \[0, 6\)"):
        planner.decide(state, Belief.uniform(N), [ConstantPolicy(9)], np.random.default_rng(0))
    with pytest.raises(ValueError, match="integer actions of shape"):
        planner.decide(state, Belief.uniform(N), [lambda obs: np.zeros(len(obs) + 1, int)],
                       np.random.default_rng(0))


def random_greedy_policy(sim: Simulator, seed: int, n_actions: int) -> GreedyQPolicy:
    rng = np.random.default_rng(seed)
    sizes = (sim.observation_size, 32, 32, n_actions)
    return GreedyQPolicy([(rng.normal(0.0, 0.5, (i, o)).astype(np.float32),
                           rng.normal(0.0, 0.1, o).astype(np.float32))
                          for i, o in itertools.pairwise(sizes)])


def test_a_q_network_writes_the_actions_its_call_returns(sim: Simulator) -> None:
    """The engine lets a Q-network write its argmax into its buffer; the rollouts are those of
    the same network called as a plain function (and checked)."""
    state = mixed_state(sim)
    rng = np.random.default_rng(11)
    mu = (rng.random((120, N)) < 0.5).astype(np.int8)
    weights = rng.uniform(0.1, 1.0, mu.shape[0])
    nets = [random_greedy_policy(sim, seed, sim.n_actions) for seed in (1, 2)]
    direct = ContingencyPlanner(sim).rollout(state, mu, weights, nets)
    called = ContingencyPlanner(sim).rollout(state, mu, weights,
                                            [lambda obs, n=n: n(obs) for n in nets])
    assert direct.simulated_rows > 0
    for name in ("collided", "clear_decisions", "configurations", "weights"):
        np.testing.assert_array_equal(getattr(direct, name), getattr(called, name))
    assert (direct.decisions, direct.simulated_rows, direct.policy_rows) == \
        (called.decisions, called.simulated_rows, called.policy_rows)


def test_a_q_network_with_more_actions_than_the_simulator_is_checked(sim: Simulator) -> None:
    wide = random_greedy_policy(sim, 3, sim.n_actions + 40)
    planner = ContingencyPlanner(sim, samples=8)
    with pytest.raises(ValueError, match=rf"action indices must be in \[0, {sim.n_actions}\)"):
        planner.decide(mixed_state(sim), Belief.uniform(N), [wide], np.random.default_rng(0))


# --------------------------------------------------------------------------- episodes
def episode_initial_states(sim: Simulator) -> SimState:
    return sim.sample_initial_state(np.random.default_rng(7), 8, p_aggressive=0.5)


@pytest.fixture(scope="module")
def hcontrol_results(sim: Simulator) -> tuple[SimState, list]:
    initial = episode_initial_states(sim)
    policies = [go_policy(sim), StopBeforeConflictPolicy(sim)]
    return initial, run_hcontrol(sim, policies, initial, seed=3)


def test_hcontrol_never_collides_with_go_and_stop(sim: Simulator, hcontrol_results) -> None:
    initial, results = hcontrol_results
    mixed = initial.behaviour.min(axis=1) != initial.behaviour.max(axis=1)
    assert mixed.all(), "every episode should have both behaviours"
    max_decisions = sim.scenario.timing.max_decisions
    for r in results:
        assert not r.collided
        assert r.success or r.decisions == max_decisions
    assert any(r.success for r in results), "go should be chosen once the way is clear"
    assert any(0 in r.chosen for r in results) and any(1 in r.chosen for r in results)


def test_run_hcontrol_results_are_consistent(sim: Simulator, hcontrol_results) -> None:
    initial, results = hcontrol_results
    policies: list[Policy] = [go_policy(sim), StopBeforeConflictPolicy(sim)]
    assert len(results) == initial.batch_size
    step_reward = sim.scenario.reward.step
    for i, r in enumerate(results):
        assert not (r.success and r.collided)
        assert len(r.chosen) == r.decisions
        assert set(r.chosen) <= {0, 1}
        assert r.policy_switches == sum(a != b for a, b in itertools.pairwise(r.chosen))
        assert r.score == pytest.approx(step_reward * r.decisions)
        # Replaying the chosen policies reproduces the episode exactly.
        state = initial.take(np.array([i]))
        for p in r.chosen:
            out = sim.step(state, np.asarray(policies[p](sim.observation(state))))
        assert bool(out.success[0]) == r.success and bool(out.collided[0]) == r.collided
        assert int(state.decision_index[0]) == r.decisions
        assert float(state.score[0]) == r.score

    # The same seed gives the same episodes, as does driving the controller by hand.
    again = run_hcontrol(sim, policies, initial, seed=3)
    assert again == results
    controller = HierarchicalController(sim, policies, np.random.default_rng(3))
    by_hand = [run_hcontrol_episode(sim, controller, initial.take(np.array([i])))
               for i in range(initial.batch_size)]
    assert by_hand == results


def test_controller_plans_from_the_estimate_of_the_perceived_scene(sim: Simulator) -> None:
    """H-control sees only the perceived scene: it plans from the estimator's model of it and
    the chosen policy acts on that model's observation, which with exact perception is the
    simulator's own observation of the true state, bit for bit."""
    initial = sim.sample_initial_state(np.random.default_rng(5), 1, p_aggressive=0.5)
    controller = HierarchicalController(sim, [go_policy(sim), StopBeforeConflictPolicy(sim)],
                                        np.random.default_rng(0),
                                        ContingencyPlanner(sim, samples=32))
    perception = Perception(sim)
    controller.reset()
    state = initial.copy()
    first = controller.act(perception.sense(state, None))
    assert first.decision.belief is first.estimate.belief
    np.testing.assert_array_equal(first.estimate.belief.probabilities, np.full((N, 2), 0.5))
    np.testing.assert_array_equal(first.observation, sim.observation(state))
    np.testing.assert_array_equal(first.estimate.state.target_d_m, state.target_d_m)
    assert first.action == int(controller.policies[first.policy_index](
        first.observation)[0])
    applied = float(sim.accelerations_mps2[first.action])
    sim.step(state, np.array([first.action]))
    second = controller.act(perception.sense(state, None, 0, applied))
    assert second.decision.belief is second.estimate.belief
    assert second.estimate.state.decision_index[0] == 1
    np.testing.assert_array_equal(second.estimate.state.target_v_mps, state.target_v_mps)
    np.testing.assert_array_equal(second.observation, sim.observation(state))
    # reset() starts the next episode afresh: the same scene gives the first estimate again.
    controller.reset()
    again = controller.act(perception.sense(initial, None))
    np.testing.assert_array_equal(again.estimate.belief.probabilities,
                                  first.estimate.belief.probabilities)
    assert again.action == first.action


def test_a_privileged_controller_is_given_the_truth(sim: Simulator) -> None:
    initial = sim.sample_initial_state(np.random.default_rng(6), 1, p_aggressive=0.5)
    controller = HierarchicalController(sim, [go_policy(sim), StopBeforeConflictPolicy(sim)],
                                        np.random.default_rng(0),
                                        ContingencyPlanner(sim, samples=32),
                                        SceneEstimator(sim, privileged=True))
    assert controller.privileged and not HierarchicalController(sim, [go_policy(sim)],
                                                                np.random.default_rng(0)).privileged
    scene = Perception(sim).sense(initial, None)
    with pytest.raises(ValueError, match="true state"):
        controller.act(scene)
    step = controller.act(scene, truth=initial)
    np.testing.assert_array_equal(step.estimate.state.target_desired_v_mps,
                                  initial.target_desired_v_mps)


# ------------------------------------------------------------------------- bad inputs
def test_bad_inputs_are_refused(sim: Simulator) -> None:
    planner = ContingencyPlanner(sim, samples=8)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError):
        planner.decide(danger_state(), Belief.uniform(N), [], rng)
    two = SimState.concatenate([danger_state(), danger_state()])
    with pytest.raises(ValueError):
        planner.decide(two, Belief.uniform(N), [go_policy(sim)], rng)
    with pytest.raises(ValueError):
        HierarchicalController(sim, [], rng)
    with pytest.raises(ValueError):
        ContingencyPlanner(sim, samples=0)
    with pytest.raises(ValueError):
        ContingencyPlanner(sim, horizon_decisions=0)


# ---------------------------------------------------------- margins and per-behaviour starts
def near_miss_state() -> SimState:
    """The ego at the start, a lone aggressive target far enough ahead that going now clears
    it, the others far behind: go is safe by a few metres."""
    d = [-6.0] + [120.0 + 15.0 * k for k in range(N - 1)]
    return make_state(17.0, 6.0, d, [AGGRESSIVE] * N)


def test_a_zero_margin_and_equal_behaviour_states_change_nothing(sim: Simulator) -> None:
    from contingency_ros.rollouts import rollout

    state = danger_state()
    mu = all_configurations(N)[::7]
    w = np.full(mu.shape[0], 1.0 / mu.shape[0])
    policies = [go_policy(sim), StopBeforeConflictPolicy(sim)]
    plain = rollout(sim, state, mu, w, policies, 20)
    same = rollout(sim, state, mu, w, policies, 20, margin_m=np.zeros(N),
                   by_behaviour=(np.repeat(state.target_d_m[0][:, None], 2, axis=1),
                                 np.repeat(state.target_v_mps[0][:, None], 2, axis=1)))
    np.testing.assert_array_equal(plain.collided, same.collided)
    np.testing.assert_array_equal(plain.clear_decisions, same.clear_decisions)
    assert (plain.simulated_rows, plain.shared_rows) == (same.simulated_rows, same.shared_rows)


def test_a_margin_widens_only_its_own_target(sim: Simulator) -> None:
    """Go passes the lone target just ahead; a margin on that target turns the pass into a
    collision, the same margin on a far target does not."""
    from contingency_ros.rollouts import rollout

    state = near_miss_state()
    mu = np.full((1, N), AGGRESSIVE, dtype=np.int8)
    w = np.ones(1)
    go = [go_policy(sim)]
    assert not rollout(sim, state, mu, w, go, 20).collided.any()
    near = np.zeros(N)
    near[0] = 30.0
    far = np.zeros(N)
    far[-1] = 30.0
    assert rollout(sim, state, mu, w, go, 20, margin_m=near).collided.all()
    assert not rollout(sim, state, mu, w, go, 20, margin_m=far).collided.any()


def test_rollouts_start_from_the_state_given_each_behaviour(sim: Simulator) -> None:
    """The target's position given 'cooperative' puts it in the ego's way, given 'aggressive'
    out of it: the configuration's behaviour picks which start its rollout uses."""
    from contingency_ros.rollouts import rollout

    state = near_miss_state()
    mu = np.array([[COOPERATIVE] + [AGGRESSIVE] * (N - 1), [AGGRESSIVE] * N], dtype=np.int8)
    d_b = np.repeat(state.target_d_m[0][:, None], 2, axis=1)
    v_b = np.repeat(state.target_v_mps[0][:, None], 2, axis=1)
    d_b[0, COOPERATIVE] = 11.0      # in the way of an ego that goes (as in danger_state)
    result = rollout(sim, state, mu, np.full(2, 0.5), [go_policy(sim)], 20,
                     by_behaviour=(d_b, v_b))
    assert result.collided.tolist() == [[True, False]]
    with pytest.raises(ValueError, match="by_behaviour"):
        rollout(sim, state, mu, np.full(2, 0.5), [go_policy(sim)], 20,
                by_behaviour=(d_b[:, :1], v_b[:, :1]))


def test_policies_the_margin_makes_equally_unsafe_are_told_apart_without_it(
        sim: Simulator, monkeypatch: pytest.MonkeyPatch) -> None:
    """With the margin both policies collide (a tie the progress rule would hand to the
    quicker, pi*); the nominal rollouts find only pi* colliding, so pi1 acts. Without a tie,
    or with exact positions, the nominal rollouts are never run."""
    from contingency_ros.rollouts import RolloutResult

    calls: list[bool] = []

    def fake(self: ContingencyPlanner, state: SimState, mu: NDArray[np.int8],
             weights: NDArray[np.float64], policies: Sequence[Policy],
             margin_m: object = None, by_behaviour: object = None,
             gap_keeping: object = None) -> RolloutResult:
        calls.append(margin_m is not None)
        hit = np.array([[True], [True]]) if margin_m is not None else np.array([[True], [False]])
        clear = np.array([[5], [9]]) if margin_m is not None else np.array([[20], [9]])
        return RolloutResult(mu[:1], np.ones(1), hit, clear, 3, 1, 0, 1)

    monkeypatch.setattr(ContingencyPlanner, "rollout", fake)
    planner = ContingencyPlanner(sim)
    state, belief = danger_state(), Belief.uniform(N)
    pols = [go_policy(sim), StopBeforeConflictPolicy(sim)]
    uncertain = np.full(N, 1.0)
    d = planner.decide(state, belief, pols, np.random.default_rng(0), uncertain)
    assert calls == [True, False] and d.chosen == 1
    np.testing.assert_array_equal(d.collision_rate, [1.0, 0.0])
    calls.clear()
    d = planner.decide(state, belief, pols, np.random.default_rng(0), np.zeros(N))
    assert calls == [False]      # exact positions: no margin, one rollout
