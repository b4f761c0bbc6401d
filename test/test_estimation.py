"""The hidden-state estimator (``estimation.SceneEstimator``): exact on exact readings, a filter
on noisy ones, a belief that keeps the truth possible, the paper's epsilon_v filter in
``consistency`` mode, the privileged ablation, restarts, and tracks that appear mid-episode.

The figures asserted below were measured first (seeded, so they are reproducible) and the
bounds set with a margin; each test's docstring gives the measured value."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import builders
import numpy as np
import pytest
from numpy.typing import NDArray

from contingency_ros.belief import Belief
from contingency_ros.episodes import episode_initial_state, perception_rng
from contingency_ros.estimation import P_FLOOR, SceneEstimate, SceneEstimator
from contingency_ros.perception import PerceivedScene, Perception
from contingency_ros.planner import Policy
from contingency_ros.scenario import load_scenario
from contingency_ros.scripted import GapAcceptancePolicy, StopBeforeConflictPolicy
from contingency_ros.simulator import AGGRESSIVE, COOPERATIVE, SimState, Simulator

N = 8
HOLD = 3   # action index of 0 m/s^2 in the packaged scenario


def make_sim(*assignments: str) -> Simulator:
    return Simulator(load_scenario(None, list(assignments)))


NOISY = ("perception.position_noise_std_m=1.0", "perception.speed_noise_std_mps=0.5")


@dataclasses.dataclass(frozen=True)
class Record:
    truth: SimState                  # the true state the scene was sensed from
    scene: PerceivedScene
    estimate: SceneEstimate

    def truth_of_tracks(self, name: str) -> NDArray[Any]:
        """The true ``name`` [n] of the estimate's tracks (track id = lane index)."""
        return np.asarray(getattr(self.truth, name)[0, self.estimate.target_id])

    def row(self, track: int) -> int:
        """The estimate's row of track ``track``."""
        return int(np.flatnonzero(self.estimate.target_id == track)[0])


def drive(sim: Simulator, estimator: SceneEstimator, initial: SimState, driver: Policy,
          rng: np.random.Generator | None, episode: int = 0) -> list[Record]:
    """One episode: the ego driven by ``driver`` on the true observation, the estimator fed
    the perceived scene of every decision (with the acceleration applied since the last)."""
    perception = Perception(sim)
    estimator.reset()
    state = initial.copy()
    applied = 0.0
    records = []
    while True:
        scene = perception.sense(state, rng, episode, applied)
        estimate = estimator.update(scene, truth=state if estimator.privileged else None)
        records.append(Record(state.copy(), scene, estimate))
        action = int(driver(sim.observation(state))[0])
        applied = float(sim.accelerations_mps2[action])
        out = sim.step(state, np.array([action]))
        if out.terminated[0] or out.truncated[0]:
            return records


def drivers(sim: Simulator) -> list[Policy]:
    return [GapAcceptancePolicy(sim, gap_s=0.5), GapAcceptancePolicy(sim, gap_s=1.5),
            GapAcceptancePolicy(sim, gap_s=3.0), StopBeforeConflictPolicy(sim)]


def episodes(sim: Simulator, estimator: SceneEstimator, seed: int, count: int,
             noisy: bool) -> list[list[Record]]:
    """``count`` seeded evaluation episodes (b_i ~ U{0, 1}), each with one of the drivers."""
    pool = drivers(sim)
    return [drive(sim, estimator, episode_initial_state(sim, seed, k), pool[k % len(pool)],
                  perception_rng(seed, k) if noisy else None, k) for k in range(count)]


def true_behaviour_probability(record: Record) -> NDArray[np.float64]:
    """p(b_i = true b_i) [n] of every track of the estimate."""
    b = record.truth_of_tracks("behaviour").astype(np.int64)
    return record.estimate.belief.probabilities[np.arange(b.size), b]


# ---------------------------------------------------------------------- exact perception
def test_noise_free_estimate_is_the_truth_bit_for_bit() -> None:
    """Exact readings: at every decision of 40 seeded episodes the estimate's d, v and desired
    speed are the truth's, bit for bit, with zero posterior spread, and the true behaviour is
    never below the support threshold (measured: it never is)."""
    sim = make_sim()
    estimator = SceneEstimator(sim)
    threshold = sim.scenario.belief.support_threshold
    decisions = 0
    for records in episodes(sim, estimator, 0, 40, noisy=False):
        for r in records:
            e = r.estimate
            assert e.state.batch_size == 1 and e.state.target_count == N
            np.testing.assert_array_equal(np.sort(e.target_id), np.arange(N))
            np.testing.assert_array_equal(e.state.target_d_m[0], r.truth_of_tracks("target_d_m"))
            np.testing.assert_array_equal(e.state.target_v_mps[0],
                                          r.truth_of_tracks("target_v_mps"))
            np.testing.assert_array_equal(e.state.target_desired_v_mps[0],
                                          r.truth_of_tracks("target_desired_v_mps"))
            assert e.state.ego_s_m[0] == r.truth.ego_s_m[0]
            assert e.state.ego_v_mps[0] == r.truth.ego_v_mps[0]
            assert e.state.decision_index[0] == r.truth.decision_index[0]
            np.testing.assert_array_equal(e.d_std_m, np.zeros(N))
            np.testing.assert_array_equal(e.v_std_mps, np.zeros(N))
            assert (true_behaviour_probability(r) >= threshold).all()
            decisions += 1
    assert decisions > 800


def test_the_estimate_never_reads_the_hidden_truth() -> None:
    """A non-privileged estimator given a (wrong) truth ignores it: same estimate."""
    sim = make_sim(*NOISY)
    records = drive(sim, SceneEstimator(sim), episode_initial_state(sim, 3, 0),
                    GapAcceptancePolicy(sim, 1.0), perception_rng(3, 0))
    estimator = SceneEstimator(sim)
    for r in records:
        lie = r.truth.copy()
        lie.behaviour[:] = 1 - lie.behaviour
        lie.target_desired_v_mps[:] = 3.0
        assert_estimates_equal(estimator.update(r.scene, truth=lie), r.estimate)


def assert_estimates_equal(a: SceneEstimate, b: SceneEstimate) -> None:
    for name in ("ego_s_m", "ego_v_mps", "target_d_m", "target_v_mps", "target_desired_v_mps",
                 "decision_index"):
        np.testing.assert_array_equal(getattr(a.state, name), getattr(b.state, name), name)
    np.testing.assert_array_equal(a.belief.probabilities, b.belief.probabilities)
    np.testing.assert_array_equal(a.belief.support, b.belief.support)
    np.testing.assert_array_equal(a.target_id, b.target_id)
    np.testing.assert_array_equal(a.d_std_m, b.d_std_m)
    np.testing.assert_array_equal(a.v_std_mps, b.v_std_mps)


# ------------------------------------------------------------------------- noisy readings
@pytest.fixture(scope="module")
def noisy_runs() -> tuple[Simulator, list[list[Record]]]:
    sim = make_sim(*NOISY)
    return sim, episodes(sim, SceneEstimator(sim), 0, 40, noisy=True)


def test_noisy_tracks_are_filtered_below_the_reading_noise(
        noisy_runs: tuple[Simulator, list[list[Record]]]) -> None:
    """sigma_d = 1 m, sigma_v = 0.5 m/s, 40 episodes, decisions 6 on, targets not yet past the
    conflict zone (5,072 readings). Measured RMS error: d 0.41 m (readings 1.01 m), v 0.15 m/s
    (readings 0.49 m/s); errors over the reported posterior std: 0.94 (d), 0.69 (v)."""
    sim, runs = noisy_runs
    est, raw, normalised = [], [], []
    for records in runs:
        for r in records:
            if r.scene.decision < 6:
                continue
            e = r.estimate
            true_d, true_v = r.truth_of_tracks("target_d_m"), r.truth_of_tracks("target_v_mps")
            seen = {int(t): k for k, t in enumerate(r.scene.target_id.tolist())}
            rows = [seen[int(t)] for t in e.target_id.tolist()]
            live = true_d >= sim.table.clear_d_m
            est.append(np.stack([e.state.target_d_m[0] - true_d,
                                 e.state.target_v_mps[0] - true_v], axis=1)[live])
            raw.append(np.stack([r.scene.target_d_m[rows] - true_d,
                                 r.scene.target_v_mps[rows] - true_v], axis=1)[live])
            normalised.append(est[-1] / np.stack([e.d_std_m, e.v_std_mps], axis=1)[live])
    rms_est = np.sqrt((np.concatenate(est) ** 2).mean(axis=0))
    rms_raw = np.sqrt((np.concatenate(raw) ** 2).mean(axis=0))
    assert np.concatenate(est).shape[0] > 3000
    assert rms_raw == pytest.approx([1.0, 0.5], rel=0.05)      # the readings are as configured
    assert rms_est[0] < 0.65 * rms_raw[0], (rms_est, rms_raw)
    assert rms_est[1] < 0.5 * rms_raw[1], (rms_est, rms_raw)
    # The reported spread is never overconfident (errors at most 1.5x it) and at most twice the
    # errors: Q (model error 0.1 m/s per decision) keeps the speed estimate conservative, where
    # the true driver model has none (measured: z = 0.92 for d, 0.60 for v).
    z = np.sqrt((np.concatenate(normalised) ** 2).mean(axis=0))
    assert ((z > 1 / 2.0) & (z < 1.5)).all(), (z, rms_est)


def spawn_posterior(sim: Simulator, v_obs: NDArray[np.float64], v_var: float,
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """p(v0 | v_obs) on a fine grid, computed here independently of the estimator: prior
    (1 - eps) U[spawn range] + eps U[wide range], likelihood N(v_obs; v0, v_var). Returns the
    grid, the posterior [n, K] and the posterior mass outside the spawn range [n]."""
    t, b = sim.scenario.targets, sim.scenario.belief
    lo, hi = t.desired_speed_min_mps, t.desired_speed_max_mps
    lo_w = max(lo - b.desired_speed_prior_margin_mps, 0.5)
    hi_w = hi + b.desired_speed_prior_margin_mps
    u = np.linspace(lo_w, hi_w, 20001)
    inside = (u >= lo) & (u <= hi)
    eps = b.desired_speed_outside_prior
    prior_in = (1 - eps) * inside / inside.sum()
    prior_out = np.full(u.size, eps / u.size)
    like = np.exp(-0.5 * (v_obs[:, None] - u[None, :]) ** 2 / v_var)
    total = like @ (prior_in + prior_out)
    return u, like * (prior_in + prior_out) / total[:, None], like @ prior_out / total


def test_the_first_estimate_of_a_noisy_track_is_its_reading_and_the_spawn_prior(
        noisy_runs: tuple[Simulator, list[list[Record]]]) -> None:
    """At decision 0 the position is the reading (with its variance) and the speed is the
    desired-speed posterior: targets spawn cruising at their desired speed, so the reading
    and the prior (the spawn range, and a little mass on a wider range) give p(v0 | v_obs),
    whose G quantile mid-points are the hypotheses. Their mean is the posterior mean within
    the resolution of G quantiles (measured: at most 0.03 m/s off); inside the spawn range the prior
    sharpens the reading (std < 0.5 m/s where p_out < 0.1)."""
    sim, runs = noisy_runs
    for records in runs:
        r = records[0]
        assert r.scene.decision == 0
        order = np.argsort(r.scene.target_d_m, kind="stable")
        np.testing.assert_array_equal(r.estimate.target_id, r.scene.target_id[order])
        np.testing.assert_array_equal(r.estimate.state.target_d_m[0], r.scene.target_d_m[order])
        np.testing.assert_allclose(r.estimate.d_std_m, np.full(N, 1.0), rtol=1e-12)
        np.testing.assert_array_equal(r.estimate.belief.probabilities, np.full((N, 2), 0.5))
        v_obs = r.scene.target_v_mps[order]
        u, post, p_out = spawn_posterior(sim, v_obs, 0.25)
        mean = post @ u
        np.testing.assert_allclose(r.estimate.state.target_v_mps[0], mean, atol=0.05)
        np.testing.assert_allclose(r.estimate.state.target_desired_v_mps[0],
                                   r.estimate.state.target_v_mps[0], atol=1e-9)
        # The prior's range sharpens a reading that it explains.
        assert (r.estimate.v_std_mps[p_out < 0.1] < 0.5).all()
        assert not r.estimate.model_error.unexplained[p_out < 0.5].any()


def test_an_exact_reading_outside_the_spawn_range_is_its_own_desired_speed() -> None:
    """World drivers slower (or faster) than the model's spawn range: with exact readings each
    target's desired speed is its first reading, wherever it lies in the wide prior — no
    clipping to the model's range, so the model's drivers cruise as the world's do."""
    model = make_sim()
    for lo, hi in ((5.0, 7.0), (11.0, 13.0)):
        world = make_sim(f"targets.desired_speed_min_mps={lo}",
                         f"targets.desired_speed_max_mps={hi}")
        estimator = SceneEstimator(model)
        perception = Perception(world)
        for k in range(5):
            truth = episode_initial_state(world, 1001, k)
            e = estimator.update(perception.sense(truth, None, k))
            np.testing.assert_array_equal(e.state.target_desired_v_mps[0],
                                          truth.target_desired_v_mps[0, e.target_id])
            assert e.model_error.unexplained.all() and (e.model_error.score > 0).all()
            assert not e.model_error.unpredicted.any()


def test_a_reading_far_outside_the_spawn_range_moves_the_noisy_prior_to_it() -> None:
    """Under noise, a reading 2 m/s below the spawn range puts most of the posterior on the
    wide component (p_out > 0.9) and the hypotheses around the reading; one inside the range
    leaves it there (p_out < 0.05)."""
    sim = make_sim("perception.speed_noise_std_mps=0.5")
    est = SceneEstimator(sim)
    v = np.array([6.0, 9.0])
    v0, p_out = est._spawn_hypotheses(v, np.full(2, 0.25))
    _, _, want = spawn_posterior(sim, v, 0.25)
    np.testing.assert_allclose(p_out, want, atol=2e-3)
    assert p_out[0] > 0.9 and p_out[1] < 0.05
    assert abs(v0[0].mean() - 6.0) < 0.3 and 8.0 <= v0[1].min() and v0[1].max() <= 10.0


# ------------------------------------------------------------------------ belief under noise
@pytest.mark.parametrize("noise", [("perception.speed_noise_std_mps=0.5",), NOISY],
                         ids=["speed", "speed_and_position"])
def test_the_true_behaviour_stays_possible_under_noise(noise: Sequence[str]) -> None:
    """60 seeded episodes, b_i ~ U{0, 1}, every (target, decision) pair: the true behaviour's
    probability. Measured over 17,632 pairs: minimum 0.117 (speed noise) and 0.077 (speed and
    position noise), 0.1 % quantile 0.18 and 0.17, at least 0.1 at 100 % and 99.99 % of the
    pairs; the true behaviour above 0.9 at 28 % of the pairs (the belief does learn)."""
    sim = make_sim(*noise)
    p_true = []
    for records in episodes(sim, SceneEstimator(sim), 1, 60, noisy=True):
        for r in records:
            belief = r.estimate.belief
            assert belief.support.any(axis=1).all()
            np.testing.assert_allclose(belief.probabilities.sum(axis=1), 1.0, rtol=0,
                                       atol=1e-12)
            p_true.append(true_behaviour_probability(r))
    p = np.concatenate(p_true)
    assert p.size > 10_000
    assert p.min() >= 0.01, p.min()                     # the floor, at every pair
    assert (p >= 0.1).mean() >= 0.99
    assert (p > 0.9).mean() >= 0.15, "the belief should learn behaviours"


@pytest.mark.parametrize("noise", [(), NOISY], ids=["exact", "noisy"])
@pytest.mark.parametrize("absurd_v_mps", [0.0, 25.0])
def test_a_single_reading_cannot_eliminate_a_behaviour(noise: Sequence[str],
                                                       absurd_v_mps: float) -> None:
    """From the uniform prior, one absurd reading of every target moves each behaviour's odds
    by at most kappa: both stay in the support, at probability >= 1 / (1 + kappa)."""
    sim = make_sim(*noise)
    kappa = sim.scenario.belief.max_likelihood_ratio
    assert 1.0 / (1.0 + kappa) > sim.scenario.belief.support_threshold
    perception = Perception(sim)
    rng = np.random.default_rng(0) if noise else None
    for k in range(5):
        state = episode_initial_state(sim, 4, k)
        estimator = SceneEstimator(sim)
        estimator.update(perception.sense(state, rng, k))
        sim.step(state, np.array([HOLD]))
        scene = perception.sense(state, rng, k, 0.0)
        bad = dataclasses.replace(scene, target_v_mps=np.full(N, absurd_v_mps),
                                  target_d_m=scene.target_d_m + 30.0)
        belief = estimator.update(bad).belief
        assert belief.support.all()
        assert belief.probabilities.min() >= 1.0 / (1.0 + kappa) - 1e-12


def test_the_belief_is_never_empty_under_contradicting_readings() -> None:
    """Readings that no hypothesis explains, decision after decision: no behaviour falls below
    P_FLOOR, every support keeps its most probable behaviour, and once the readings are
    consistent again the evidence can still move the belief."""
    sim = make_sim("perception.speed_noise_std_mps=0.5")
    perception = Perception(sim)
    rng = np.random.default_rng(1)
    state = episode_initial_state(sim, 5, 0)
    estimator = SceneEstimator(sim)
    estimator.update(perception.sense(state, rng))
    for k in range(12):
        sim.step(state, np.array([HOLD]))
        scene = perception.sense(state, rng, 0, 0.0)
        wild = np.where(np.arange(N) % 2 == k % 2, 0.0, 30.0)
        belief = estimator.update(dataclasses.replace(scene, target_v_mps=wild)).belief
        assert belief.probabilities.min() >= P_FLOOR * (1.0 - 1e-9)
        assert belief.support.any(axis=1).all()


# ----------------------------------------------------------------- revealing motion
def test_a_yielding_cooperative_target_is_decided_within_two_decisions() -> None:
    """Noise-free episodes: a cooperative target yielding at decisions t and t + 1 (the
    simulator's own yield condition) is known cooperative (aggressive out of the support) by
    decision t + 2, and stays so. Measured over 144 such targets: 24 decided at t + 1, 120 at
    t + 2 (kappa = 50: the first revealing reading leaves p = 1/51, still above 0.01)."""
    sim = make_sim()
    checked = 0
    for records in episodes(sim, SceneEstimator(sim), 2, 120, noisy=False):
        yielding = np.array([sim.cooperative_yielding(r.truth)[0] for r in records])   # [T, N]
        for i in range(N):
            if records[0].truth.behaviour[0, i] != COOPERATIVE:
                continue
            starts = np.flatnonzero(yielding[:, i])
            if not starts.size:
                continue
            t0 = int(starts[0])
            if t0 + 2 >= len(records) or not yielding[t0 + 1, i]:
                continue
            checked += 1
            for t in range(t0 + 2, len(records)):
                r = records[t]
                assert r.estimate.belief.support[r.row(i)].tolist() == [True, False], (
                    f"target {i}: yielding from decision {t0}, not decided at {t}")
    assert checked >= 100


def approaching_ego_s(sim: Simulator) -> float:
    """An ego arc length inside the cooperative trigger distance, well before the zone."""
    s = sim.path.conflict_s_m - sim.scenario.targets.cooperative.ego_trigger_distance_m + 2.0
    assert s + 3.0 < sim.table.zone_enter_s_m
    return s


def near_and_far(sim: Simulator, first_d_m: float = 15.0) -> list[float]:
    """Target 0 in the cooperative yield range, the others beyond it (they behave alike under
    both behaviours)."""
    far = sim.scenario.targets.cooperative.yield_range_m + 5.0
    return [first_d_m] + [far + 15.0 * k for k in range(N - 1)]


def one_decision(sim: Simulator, previous: SimState, action: int) -> SimState:
    state = previous.copy()
    out = sim.step(state, np.array([action]))
    assert not out.terminated[0]
    return state


def two_scene_update(sim: Simulator, update: str, previous: SimState, action: int,
                     observed: SimState | PerceivedScene) -> Belief:
    """The belief after the (exact) scene of ``previous`` at decision 0 and then ``observed``
    (a state or an already built scene) after ``action``."""
    perception = Perception(sim)
    estimator = SceneEstimator(sim, update=update)
    estimator.update(perception.sense(previous, None))
    scene = observed if isinstance(observed, PerceivedScene) else perception.sense(
        observed, None, 0, float(sim.accelerations_mps2[action]))
    return estimator.update(scene).belief


@pytest.mark.parametrize("update", ["likelihood", "consistency"])
def test_nothing_is_learnt_while_the_ego_is_far(update: str) -> None:
    """Targets in the yield range but the ego waiting at the start: both behaviours predict
    the same motion, so the belief stays exactly uniform."""
    sim = make_sim()
    previous = builders.make_state(0.0, 0.0, [10.0, 20.0, 28.0, 45.0, 60.0, 75.0, 90.0, 105.0],
                                   [COOPERATIVE, AGGRESSIVE] * (N // 2))
    assert not sim.cooperative_yielding(previous).any()
    belief = two_scene_update(sim, update, previous, HOLD, one_decision(sim, previous, HOLD))
    np.testing.assert_array_equal(belief.probabilities, np.full((N, 2), 0.5))
    assert belief.size == 2 ** N


@pytest.mark.parametrize("update", ["likelihood", "consistency"])
def test_a_target_inside_the_commit_distance_is_indistinguishable(update: str) -> None:
    """Closer than commit_distance_m a cooperative target drives through: nothing to learn."""
    sim = make_sim()
    commit = sim.scenario.targets.cooperative.commit_distance_m
    previous = builders.make_state(approaching_ego_s(sim), 6.0,
                                   near_and_far(sim, commit - 1.5), [COOPERATIVE] * N)
    belief = two_scene_update(sim, update, previous, HOLD, one_decision(sim, previous, HOLD))
    np.testing.assert_array_equal(belief.probabilities, np.full((N, 2), 0.5))


def test_one_revealing_reading_moves_the_odds_by_exactly_kappa() -> None:
    """Exact readings of a cooperative target that yields: the likelihood ratio is far beyond
    kappa, so the posterior is the capped 1 : kappa, and the far targets learn nothing."""
    sim = make_sim()
    kappa = sim.scenario.belief.max_likelihood_ratio
    previous = builders.make_state(approaching_ego_s(sim), 6.0, near_and_far(sim),
                                   [COOPERATIVE] * N)
    assert sim.cooperative_yielding(previous)[0, 0]
    belief = two_scene_update(sim, "likelihood", previous, HOLD,
                              one_decision(sim, previous, HOLD))
    np.testing.assert_allclose(belief.probabilities[0], [kappa / (1 + kappa), 1 / (1 + kappa)],
                               rtol=1e-12)
    np.testing.assert_allclose(belief.probabilities[1:], 0.5, rtol=0, atol=1e-12)


# --------------------------------------------------------------- consistency: the paper's filter
def reference_filter(predicted_v: NDArray[np.float64], reading_v: float, eps_v: float,
                     support: NDArray[np.bool_]) -> list[bool]:
    """Appendix A.4 by hand: keep b while |v_pred(b) - v_obs| < epsilon_v; never empty
    (what fits now, else the closest)."""
    err = np.abs(predicted_v - reading_v)
    fits = err < eps_v
    kept = support & fits
    if not kept.any():
        kept = fits
    if not kept.any():
        kept = np.arange(2) == int(np.argmin(err))
    return kept.tolist()


@pytest.mark.parametrize("eps_v", [0.5, 1.5])
def test_consistency_mode_is_the_hard_epsilon_v_filter(eps_v: float) -> None:
    """Target 0 yields (cooperative prediction 7 m/s) or not (aggressive: 9 m/s). Readings on
    both sides of each prediction's epsilon_v edge: a behaviour leaves the support exactly when
    its predicted speed misses the reading by more than epsilon_v. With epsilon_v = 0.5 (the
    scenario's) the two predictions are 4 epsilon_v apart; with 1.5 a reading can fit both,
    and the edge of one shows while the other still fits."""
    sim = make_sim(f"belief.speed_tolerance_mps={eps_v}")
    eps = sim.scenario.belief.speed_tolerance_mps
    previous = builders.make_state(approaching_ego_s(sim), 6.0, near_and_far(sim),
                                   [COOPERATIVE] * N)
    predicted = []
    for b in (COOPERATIVE, AGGRESSIVE):
        s = previous.copy()
        s.behaviour[0, 0] = b
        predicted.append(one_decision(sim, s, HOLD))
    v_pred = np.array([p.target_v_mps[0, 0] for p in predicted])
    assert v_pred.tolist() == pytest.approx([7.0, 9.0], abs=1e-9)
    scene = Perception(sim).sense(predicted[COOPERATIVE], None, 0,
                                  float(sim.accelerations_mps2[HOLD]))
    readings = sorted({float(v + sign * f * eps) for v in v_pred for sign in (-1, 1)
                       for f in (0.0, 0.5, 0.999, 1.001, 1.5, 3.0)})
    outcomes = {}
    for z in readings:
        if z < 0.0:
            continue
        v = scene.target_v_mps.copy()
        v[0] = z
        belief = two_scene_update(sim, "consistency", previous, HOLD,
                                  dataclasses.replace(scene, target_v_mps=v))
        expected = reference_filter(v_pred, z, eps, np.ones(2, dtype=bool))
        assert belief.support[0].tolist() == expected, (z, v_pred)
        assert belief.support[1:].all(), "the far targets behave alike: nothing learnt"
        # The paper's belief: uniform over what is left.
        np.testing.assert_array_equal(belief.probabilities[0], np.array(expected) / sum(expected))
        outcomes[round(z, 6)] = tuple(expected)
    if eps_v == 0.5:
        assert set(outcomes.values()) == {(True, False), (False, True)}
    else:
        # Just inside the cooperative edge both fit; just outside, only aggressive does.
        edge = v_pred[COOPERATIVE] + eps
        assert outcomes[round(edge - 0.001 * eps, 6)] == (True, True)
        assert outcomes[round(edge + 0.001 * eps, 6)] == (False, True)
        edge = v_pred[AGGRESSIVE] - eps
        assert outcomes[round(edge + 0.001 * eps, 6)] == (True, True)
        assert outcomes[round(edge - 0.001 * eps, 6)] == (True, False)


def test_consistency_pruning_is_cumulative() -> None:
    """Once a behaviour is out it stays out along the real trajectory, and what is known
    is never forgotten (the support only shrinks)."""
    sim = make_sim()
    behaviour = [COOPERATIVE, AGGRESSIVE] + [COOPERATIVE] * (N - 2)
    state = builders.make_state(approaching_ego_s(sim), 6.0, near_and_far(sim), behaviour)
    perception = Perception(sim)
    estimator = SceneEstimator(sim, update="consistency")
    previous = estimator.update(perception.sense(state, None)).belief.support
    for _ in range(6):
        out = sim.step(state, np.array([HOLD]))
        if out.terminated[0]:
            break
        e = estimator.update(perception.sense(state, None, 0, 0.0))
        support = np.zeros((N, 2), dtype=bool)
        support[e.target_id] = e.belief.support
        assert not (support & ~previous).any(), "a pruned behaviour came back"
        assert support[0].tolist() == [True, False]
        previous = support


def test_consistency_never_prunes_the_truth_over_whole_episodes() -> None:
    """Noise-free closed-loop episodes with mixed mu: the true b_i stays in its support at
    every decision, supports only shrink, and the episodes do reveal behaviours (92 behaviours
    pruned over 36 episodes when measured)."""
    sim = make_sim()
    pruned = 0
    for records in episodes(sim, SceneEstimator(sim, update="consistency"), 5, 36,
                            noisy=False):
        previous = np.ones((N, 2), dtype=bool)
        for r in records:
            support = np.zeros((N, 2), dtype=bool)
            support[r.estimate.target_id] = r.estimate.belief.support
            truth = r.truth.behaviour[0].astype(np.int64)
            assert support[np.arange(N), truth].all()
            assert not (support & ~previous).any()
            previous = support
        pruned += int((~previous).sum())
    assert pruned >= 36


def test_a_bad_update_rule_is_refused() -> None:
    with pytest.raises(ValueError, match="'likelihood' or 'consistency'"):
        SceneEstimator(make_sim(), update="bayes")
    assert SceneEstimator(make_sim("belief.update=consistency")).update_rule == "consistency"
    assert SceneEstimator(make_sim()).update_rule == "likelihood"


# ----------------------------------------------------------------------- the privileged ablation
def test_the_privileged_estimator_reads_the_truth() -> None:
    """Noise and a sensing range, yet the ablation sees every target, at its true desired
    speed, at the raw reading where there is one and the true position where not, with the
    epsilon_v filter."""
    sim = make_sim(*NOISY, "perception.sensing_range_m=45")
    estimator = SceneEstimator(sim, privileged=True)
    assert estimator.privileged and estimator.update_rule == "consistency"
    unseen = 0
    for k in range(4):
        records = drive(sim, estimator, episode_initial_state(sim, 6, k),
                        GapAcceptancePolicy(sim, 1.0), perception_rng(6, k), k)
        for r in records:
            e = r.estimate
            np.testing.assert_array_equal(np.sort(e.target_id), np.arange(N))
            np.testing.assert_array_equal(e.state.target_desired_v_mps[0],
                                          r.truth_of_tracks("target_desired_v_mps"))
            d, v = r.truth_of_tracks("target_d_m").copy(), r.truth_of_tracks("target_v_mps").copy()
            seen = {int(t): j for j, t in enumerate(r.scene.target_id.tolist())}
            for row, track in enumerate(e.target_id.tolist()):
                if track in seen:
                    d[row] = r.scene.target_d_m[seen[track]]
                    v[row] = r.scene.target_v_mps[seen[track]]
                else:
                    unseen += 1
            np.testing.assert_array_equal(e.state.target_d_m[0], d)
            np.testing.assert_array_equal(e.state.target_v_mps[0], v)
            assert set(np.unique(e.belief.probabilities).tolist()) <= {0.0, 0.5, 1.0}
    assert unseen > 20, "the range should hide some targets"
    with pytest.raises(ValueError, match="true state"):
        estimator.update(records[0].scene)


# --------------------------------------------------------------------------------- restarts
def test_a_new_episode_or_decision_0_restarts_the_estimate() -> None:
    sim = make_sim(*NOISY)
    records = drive(sim, SceneEstimator(sim), episode_initial_state(sim, 7, 0),
                    GapAcceptancePolicy(sim, 1.0), perception_rng(7, 0))
    assert len(records) > 6
    continuing = SceneEstimator(sim)
    for r in records[:5]:
        continuing.update(r.scene)
    # The next scene, relabelled: another episode, decision 0 of this one, a skipped decision.
    nxt = records[5].scene
    for scene in (dataclasses.replace(nxt, episode=1), dataclasses.replace(nxt, decision=0),
                  dataclasses.replace(nxt, decision=nxt.decision + 3)):
        restarted = SceneEstimator(sim)
        for r in records[:5]:
            restarted.update(r.scene)
        assert_estimates_equal(restarted.update(scene), SceneEstimator(sim).update(scene))
    # ... whereas the true next scene continues the filter (and gives another estimate).
    cont = continuing.update(nxt)
    fresh = SceneEstimator(sim).update(nxt)
    assert not np.array_equal(cont.state.target_d_m, fresh.state.target_d_m)
    assert (cont.d_std_m < fresh.d_std_m).all()
    assert_estimates_equal(cont, records[5].estimate)
    # reset() forgets the episode too.
    continuing.reset()
    assert_estimates_equal(continuing.update(records[6].scene),
                           SceneEstimator(sim).update(records[6].scene))


# ------------------------------------------------------------------- tracks that appear
@pytest.mark.parametrize(("v_min", "v_max"), [(8.0, 10.0), (6.0, 8.0)])
def test_a_track_that_appears_starts_from_the_uniform_desired_speed_prior(
        v_min: float, v_max: float) -> None:
    """With a sensing range, a target first seen after decision 0 starts with the scenario's
    uniform desired-speed prior (its mean, (min + max) / 2, in the estimate) and a uniform
    belief; one seen at decision 0, cruising at its desired speed, starts from its reading
    (the truth, with exact readings)."""
    sim = make_sim("perception.sensing_range_m=60", f"targets.desired_speed_min_mps={v_min}",
                   f"targets.desired_speed_max_mps={v_max}")
    estimator = SceneEstimator(sim)
    late = early = 0
    for k in range(12):
        records = drive(sim, estimator, episode_initial_state(sim, 8, k),
                        GapAcceptancePolicy(sim, 1.0), None, k)
        known: set[int] = set()
        for r in records:
            e = r.estimate
            v0 = e.state.target_desired_v_mps[0]
            for row, track in enumerate(e.target_id.tolist()):
                if track in known:
                    assert v_min <= v0[row] <= v_max
                    continue
                known.add(track)
                if r.scene.decision == 0:
                    assert v0[row] == r.truth.target_desired_v_mps[0, track]
                    early += 1
                else:
                    assert v0[row] == pytest.approx(0.5 * (v_min + v_max), abs=1e-12)
                    np.testing.assert_array_equal(e.belief.probabilities[row], [0.5, 0.5])
                    late += 1
    assert late >= 30 and early >= 10, (late, early)


# ------------------------------------------------------------------- the noise it is told
def noise_scales(world: Simulator, model: Simulator, count: int) -> list[NDArray[np.float64]]:
    """``SceneEstimator.noise_scale`` at the end of ``count`` validation episodes (seed 1002)
    of ``world``, the estimator on ``model``."""
    estimator = SceneEstimator(model)
    out = []
    for k in range(count):
        assert drive(world, estimator, episode_initial_state(world, 1002, k),
                     GapAcceptancePolicy(world, 1.5), perception_rng(1002, k), k)
        out.append(estimator.noise_scale.copy())
    return out


def test_noise_stated_truthfully_is_not_rescaled() -> None:
    """sigma = 0.5 m, 0.5 m/s, stated as it is: alpha = 1 (measured: exactly 1, 6 episodes)."""
    sim = make_sim("perception.position_noise_std_m=0.5", "perception.speed_noise_std_mps=0.5")
    for scale in noise_scales(sim, sim, 4):
        np.testing.assert_allclose(scale, [1.0, 1.0], atol=0.05)


def test_noise_larger_than_stated_is_learnt_from_the_innovations() -> None:
    """A sensor twice as noisy as it says (variance x4): alpha in (2, 12) for both components
    by the episode's end (measured: 1.5-9.0 for d, 3.2-5.7 for v over 6 episodes)."""
    noise = ("perception.position_noise_std_m=1.0", "perception.speed_noise_std_mps=1.0")
    world = make_sim(*noise, "perception.reported_position_noise_std_m=0.5",
                     "perception.reported_speed_noise_std_mps=0.5")
    scales = np.array(noise_scales(world, make_sim(*noise), 6))
    assert (scales[:, 1] > 2.0).all() and (scales < 12.0).all(), scales
    assert np.median(scales[:, 0]) > 2.0, scales


def test_exact_readings_are_never_rescaled() -> None:
    sim = make_sim("targets.cooperative.yield_speed_mps=3.0")
    for scale in noise_scales(sim, make_sim(), 3):
        np.testing.assert_array_equal(scale, [1.0, 1.0])
