"""The belief p(mu | tau) of appendix A.4: pruning by simulated speed, never empty, cumulative,
and the configurations the planner rolls out (exact enumeration or sampling without
replacement)."""

from __future__ import annotations

import itertools

import builders
import numpy as np
import pytest

from contingency_ros.belief import Belief, sample_configurations, update_belief
from contingency_ros.scenario import load_scenario
from contingency_ros.scripted import GapAcceptancePolicy
from contingency_ros.simulator import AGGRESSIVE, COOPERATIVE, SimState, Simulator

N = 8


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator(load_scenario())


def make_state(ego_s: float, ego_v: float, d: list[float], behaviour: list[int],
               v: float = 9.0) -> SimState:
    """One environment; every target at speed ``v`` equal to its desired speed."""
    assert sorted(d) == list(d), "targets are ordered front to back"
    return builders.make_state(ego_s, ego_v, d, behaviour, v)


# Target 0 in the yield range, targets 1.. far beyond it (not reacting within one decision).
# One target in the cooperative yield range, the others beyond it (they behave alike under
# both behaviours).
_YIELD_RANGE_M = load_scenario().targets.cooperative.yield_range_m
D_NEAR_AND_FAR = [15.0] + [_YIELD_RANGE_M + 5.0 + 15.0 * k for k in range(N - 1)]
HOLD = 3   # action index of 0 m/s^2 in the packaged scenario
# An ego moving fast enough to be taken as turning (above the cooperative speed floor); the
# states where nothing should be learnt hold the ego still at the start instead.
APPROACH_V_MPS = load_scenario().targets.cooperative.ego_min_speed_mps + 1.0


def approaching_ego_s(sim: Simulator) -> float:
    """An ego arc length inside the cooperative trigger distance, well before the zone."""
    s = sim.path.conflict_s_m - sim.scenario.targets.cooperative.ego_trigger_distance_m + 2.0
    assert s + 3.0 < sim.table.zone_enter_s_m
    return s


def one_decision(sim: Simulator, previous: SimState, action: int) -> SimState:
    observed = previous.copy()
    out = sim.step(observed, np.array([action]))
    assert not out.terminated[0]
    return observed


def hide_truth(state: SimState) -> SimState:
    """A copy whose hidden behaviours are all wrong: the belief must not read them."""
    seen = state.copy()
    seen.behaviour[:] = 1 - seen.behaviour
    return seen


def test_hold_is_zero_acceleration(sim: Simulator) -> None:
    assert sim.accelerations_mps2[HOLD] == 0.0


# ----------------------------------------------------------------------------------- Belief
def test_uniform_belief_has_2_to_the_n_members() -> None:
    for n in (1, 3, 8, 20):
        b = Belief.uniform(n)
        assert b.size == 2 ** n
        assert b.support.shape == (n, 2) and b.support.all()
        np.testing.assert_array_equal(b.probabilities(), np.full((n, 2), 0.5))


def test_belief_size_counts_only_undetermined_targets() -> None:
    support = np.ones((N, 2), dtype=bool)
    support[0, AGGRESSIVE] = False
    support[3, COOPERATIVE] = False
    b = Belief(support)
    assert b.size == 2 ** (N - 2)
    assert b.p_aggressive()[0] == 0.0 and b.p_aggressive()[3] == 1.0


def test_empty_support_is_refused() -> None:
    support = np.ones((N, 2), dtype=bool)
    support[2] = False
    with pytest.raises(ValueError):
        Belief(support)


# ---------------------------------------------------------------------------------- pruning
@pytest.mark.parametrize("truth_visible", [True, False])
def test_cooperative_target_that_yields_loses_aggressive(sim: Simulator,
                                                         truth_visible: bool) -> None:
    behaviour = [COOPERATIVE, COOPERATIVE, AGGRESSIVE, COOPERATIVE,
                 AGGRESSIVE, COOPERATIVE, AGGRESSIVE, AGGRESSIVE]
    previous = make_state(approaching_ego_s(sim), APPROACH_V_MPS, D_NEAR_AND_FAR, behaviour)
    assert sim.cooperative_yielding(previous)[0, 0]
    observed = one_decision(sim, previous, HOLD)
    assert observed.target_v_mps[0, 0] < 9.0 - 1.0, "the cooperative target really slowed"

    fed = previous if truth_visible else hide_truth(previous)
    update = update_belief(sim, Belief.uniform(N), fed, HOLD,
                           observed if truth_visible else hide_truth(observed))
    support = update.belief.support
    np.testing.assert_array_equal(support[0], [True, False])
    # The far targets behave alike under both behaviours: nothing learnt about them.
    assert support[1:].all()
    assert update.belief.size == 2 ** (N - 1)
    assert not update.unexplained.any()
    np.testing.assert_array_equal(update.observed_speed_mps, observed.target_v_mps[0])
    # The prediction for the true behaviour is the observation itself (same model).
    assert update.predicted_speed_mps[0, COOPERATIVE] == pytest.approx(
        observed.target_v_mps[0, 0], abs=1e-9)
    assert abs(update.predicted_speed_mps[0, AGGRESSIVE] - observed.target_v_mps[0, 0]) \
        > sim.scenario.belief.speed_tolerance_mps


def test_aggressive_target_that_does_not_yield_loses_cooperative(sim: Simulator) -> None:
    behaviour = [AGGRESSIVE] + [COOPERATIVE] * (N - 1)
    previous = make_state(approaching_ego_s(sim), APPROACH_V_MPS, D_NEAR_AND_FAR, behaviour)
    observed = one_decision(sim, previous, HOLD)
    update = update_belief(sim, Belief.uniform(N), hide_truth(previous), HOLD,
                           hide_truth(observed))
    np.testing.assert_array_equal(update.belief.support[0], [False, True])
    assert update.belief.support[1:].all()
    assert not update.unexplained.any()


def test_nothing_is_learnt_while_the_ego_is_far(sim: Simulator) -> None:
    """Targets in the yield range but the ego not approaching (waiting at the start): both
    behaviours fit."""
    d = [10.0, 20.0, 28.0, 45.0, 60.0, 75.0, 90.0, 105.0]
    behaviour = [COOPERATIVE, AGGRESSIVE] * (N // 2)
    previous = make_state(0.0, 0.0, d, behaviour)
    assert not sim.cooperative_yielding(previous).any()
    observed = one_decision(sim, previous, HOLD)
    update = update_belief(sim, Belief.uniform(N), previous, HOLD, observed)
    assert update.belief.support.all()
    assert update.belief.size == 2 ** N
    np.testing.assert_allclose(update.predicted_speed_mps[:, 0],
                               update.predicted_speed_mps[:, 1], atol=1e-12)


def test_target_inside_commit_distance_is_indistinguishable(sim: Simulator) -> None:
    """Closer than commit_distance_m a cooperative target drives through: nothing to learn."""
    commit = sim.scenario.targets.cooperative.commit_distance_m
    d = [commit - 1.5, *D_NEAR_AND_FAR[1:]]
    previous = make_state(approaching_ego_s(sim), 0.0, d, [COOPERATIVE] * N)
    observed = one_decision(sim, previous, HOLD)
    update = update_belief(sim, Belief.uniform(N), previous, HOLD, observed)
    assert update.belief.support[0].all()


@pytest.mark.parametrize("bad_speed", [0.0, 20.0])
def test_support_never_empty_for_an_unexplained_observation(sim: Simulator,
                                                            bad_speed: float) -> None:
    behaviour = [COOPERATIVE] * N
    previous = make_state(approaching_ego_s(sim), APPROACH_V_MPS, D_NEAR_AND_FAR, behaviour)
    observed = one_decision(sim, previous, HOLD)
    observed.target_v_mps[0, 0] = bad_speed      # no behaviour explains this
    observed.target_v_mps[0, 3] = bad_speed      # nor this (a far, non-reacting target)
    update = update_belief(sim, Belief.uniform(N), previous, HOLD, observed)
    support = update.belief.support
    assert support.any(axis=1).all()
    np.testing.assert_array_equal(np.flatnonzero(update.unexplained), [0, 3])
    eps = sim.scenario.belief.speed_tolerance_mps
    for i in (0, 3):
        error = np.abs(update.predicted_speed_mps[i] - bad_speed)
        assert (error >= eps).all()
        # Exactly one behaviour kept: the closest one.
        assert support[i].sum() == 1
        assert support[i, int(np.argmin(error))]
    # The others are untouched by the fallback.
    assert support[[1, 2, 4, 5, 6, 7]].all()


def test_support_never_empty_when_the_kept_behaviour_stops_fitting(sim: Simulator) -> None:
    """Target 0 was (wrongly) believed aggressive; it yields: the belief falls back to the
    behaviour that explains the newest observation instead of becoming empty."""
    previous = make_state(approaching_ego_s(sim), APPROACH_V_MPS, D_NEAR_AND_FAR, [COOPERATIVE] * N)
    observed = one_decision(sim, previous, HOLD)
    support = np.ones((N, 2), dtype=bool)
    support[0, COOPERATIVE] = False
    update = update_belief(sim, Belief(support), previous, HOLD, observed)
    np.testing.assert_array_equal(update.belief.support[0], [True, False])


def test_pruning_is_cumulative(sim: Simulator) -> None:
    behaviour = [COOPERATIVE, AGGRESSIVE] + [COOPERATIVE] * (N - 2)
    previous = make_state(approaching_ego_s(sim), APPROACH_V_MPS, D_NEAR_AND_FAR, behaviour)
    observed = one_decision(sim, previous, HOLD)
    belief = update_belief(sim, Belief.uniform(N), previous, HOLD, observed).belief
    np.testing.assert_array_equal(belief.support[0], [True, False])

    # Next, a transition that tells nothing (ego far from the conflict point, both
    # behaviours simulate identically): the pruned behaviour must stay pruned.
    quiet = make_state(0.0, 0.0, D_NEAR_AND_FAR, behaviour)
    quiet_next = one_decision(sim, quiet, HOLD)
    again = update_belief(sim, belief, quiet, HOLD, quiet_next)
    np.testing.assert_array_equal(again.belief.support, belief.support)
    assert again.belief.size == 2 ** (N - 1)

    # And along the real trajectory the support only ever shrinks.
    state, support = observed, belief.support
    for _ in range(6):
        nxt = state.copy()
        out = sim.step(nxt, np.array([HOLD]))
        if out.terminated[0]:
            break
        belief = update_belief(sim, belief, state, HOLD, nxt).belief
        assert not (belief.support & ~support).any(), "a pruned behaviour came back"
        assert belief.support[0].tolist() == [True, False]
        state, support = nxt, belief.support


def test_true_behaviour_is_never_pruned_over_whole_episodes(sim: Simulator) -> None:
    """Closed-loop episodes with mixed mu and varied ego driving: the true b_i of every target
    stays in its support at every decision, the support only shrinks, and the episodes do
    reveal behaviours (otherwise this test would prove nothing)."""
    rng = np.random.default_rng(2024)
    policies = [GapAcceptancePolicy(sim, gap_s=g) for g in (0.5, 1.5, 3.0)]
    pruned_total = 0
    episodes = 36
    initial = sim.sample_initial_state(rng, episodes, p_aggressive=0.5)
    for e in range(episodes):
        state = initial.take(np.array([e]))
        truth = state.behaviour[0].astype(np.int64)
        belief = Belief.uniform(state.target_count)
        # A third of the episodes with a gap-acceptance policy, the rest random actions.
        policy = policies[e % 3] if e % 2 == 0 else None
        while True:
            if policy is None:
                action = int(rng.integers(sim.n_actions))
            else:
                action = int(policy(sim.observation(state))[0])
            previous = state.copy()
            out = sim.step(state, np.array([action]))
            if out.terminated[0]:
                break
            update = update_belief(sim, belief, previous, action, state)
            support = update.belief.support
            assert support[np.arange(state.target_count), truth].all(), (
                f"episode {e}: true behaviour pruned at decision {state.decision_index[0]}")
            assert not update.unexplained.any()
            assert not (support & ~belief.support).any()
            belief = update.belief
            if out.truncated[0]:
                break
        pruned_total += int((~belief.support).sum())
    assert pruned_total >= episodes, "the episodes should reveal some behaviours"


# -------------------------------------------------------------------- sample_configurations
def partial_belief() -> Belief:
    """Targets 0 and 5 known cooperative, 2 known aggressive, 5 undetermined: 32 members."""
    support = np.ones((N, 2), dtype=bool)
    support[[0, 5], AGGRESSIVE] = False
    support[2, COOPERATIVE] = False
    return Belief(support)


def members(belief: Belief) -> set[tuple[int, ...]]:
    choices = [[b for b in (COOPERATIVE, AGGRESSIVE) if belief.support[i, b]]
               for i in range(belief.target_count)]
    return set(itertools.product(*choices))


@pytest.mark.parametrize("max_samples", [32, 33, 200])
def test_small_support_is_enumerated_exactly(max_samples: int) -> None:
    belief = partial_belief()
    assert belief.size == 32
    mu, w, enumerated = sample_configurations(belief, max_samples, np.random.default_rng(0))
    assert enumerated
    assert mu.shape == (32, N) and mu.dtype == np.int8
    rows = {tuple(int(x) for x in r) for r in mu}
    assert len(rows) == 32, "all distinct"
    assert rows == members(belief), "exactly the product of the supports"
    assert w.shape == (32,)
    np.testing.assert_allclose(w, 1.0 / 32)
    assert w.sum() == pytest.approx(1.0)


def test_uniform_eight_targets_fit_200_samples_only_by_sampling() -> None:
    belief = Belief.uniform(N)
    mu, w, enumerated = sample_configurations(belief, 200, np.random.default_rng(1))
    assert not enumerated
    assert mu.shape == (200, N)
    assert len({tuple(r) for r in mu.tolist()}) == 200
    assert set(np.unique(mu).tolist()) <= {0, 1}
    np.testing.assert_allclose(w, 1.0 / 200)
    assert w.sum() == pytest.approx(1.0)


@pytest.mark.parametrize("n_targets", [12, 40])   # rng.choice path and the set-based path
def test_large_support_is_sampled_without_replacement_inside_it(n_targets: int) -> None:
    support = np.ones((n_targets, 2), dtype=bool)
    support[1, AGGRESSIVE] = False
    support[4, COOPERATIVE] = False
    belief = Belief(support)
    mu, w, enumerated = sample_configurations(belief, 150, np.random.default_rng(3))
    assert not enumerated
    assert mu.shape == (150, n_targets)
    assert len({tuple(r) for r in mu.tolist()}) == 150
    assert (mu[:, 1] == COOPERATIVE).all() and (mu[:, 4] == AGGRESSIVE).all()
    # Every row is a member of the support.
    assert support[np.arange(n_targets)[None, :], mu].all()
    assert len(set(w.tolist())) == 1
    assert w.sum() == pytest.approx(1.0)
    # The undetermined targets really vary.
    free = [i for i in range(n_targets) if i not in (1, 4)]
    assert (mu[:, free].min(axis=0) == 0).all() and (mu[:, free].max(axis=0) == 1).all()


def test_irrelevant_targets_are_fixed() -> None:
    belief = Belief.uniform(N)
    relevant = np.ones(N, dtype=bool)
    relevant[[0, 1, 2]] = False            # already past the conflict zone
    mu, w, enumerated = sample_configurations(belief, 200, np.random.default_rng(0), relevant)
    assert enumerated, "2^5 = 32 members once three targets are fixed"
    assert mu.shape == (32, N)
    for i in (0, 1, 2):
        assert len(np.unique(mu[:, i])) == 1
    rows = {tuple(r) for r in mu[:, 3:].tolist()}
    assert rows == set(itertools.product((0, 1), repeat=N - 3))
    np.testing.assert_allclose(w, 1.0 / 32)
    # An irrelevant target with a determined behaviour keeps that behaviour.
    support = np.ones((N, 2), dtype=bool)
    support[0, AGGRESSIVE] = False
    mu2, _, _ = sample_configurations(Belief(support), 200, np.random.default_rng(0), relevant)
    assert (mu2[:, 0] == COOPERATIVE).all()


def test_sampling_is_deterministic_for_a_seeded_rng() -> None:
    belief = Belief.uniform(10)
    a = sample_configurations(belief, 100, np.random.default_rng(42))
    b = sample_configurations(belief, 100, np.random.default_rng(42))
    c = sample_configurations(belief, 100, np.random.default_rng(43))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert {tuple(r) for r in a[0].tolist()} != {tuple(r) for r in c[0].tolist()}


@pytest.mark.parametrize("bad", [0, -1, -200])
def test_bad_max_samples_is_refused(bad: int) -> None:
    with pytest.raises(ValueError):
        sample_configurations(Belief.uniform(N), bad, np.random.default_rng(0))
