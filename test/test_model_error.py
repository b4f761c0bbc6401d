"""Model-error detection (``model_error``, ``estimation.SceneEstimator``): targets whose
readings the planner's model cannot explain are flagged in a world whose drivers leave the
model, and never in the packaged world (world = model); the planner then plans for them
conservatively and says so in its decision.

The worlds used here are validation perturbations (desired speeds 6.5-8.5 m/s, cooperative
drivers slowing to 3 m/s instead of 2), never the reported evaluation conditions."""

from __future__ import annotations

import numpy as np
import pytest
from builders import make_state

from contingency_ros import model_error
from contingency_ros.belief import Belief
from contingency_ros.controller import ControlStep, HierarchicalController
from contingency_ros.episodes import episode_initial_state, perception_rng, run_hcontrol_episode
from contingency_ros.estimation import SceneEstimator
from contingency_ros.model_error import ModelErrorReport
from contingency_ros.perception import Perception
from contingency_ros.planner import ContingencyPlanner, Policy
from contingency_ros.scenario import load_scenario
from contingency_ros.scripted import GapAcceptancePolicy, StopBeforeConflictPolicy
from contingency_ros.simulator import AGGRESSIVE, COOPERATIVE, SimState, Simulator

N = 8
SLOWER = ("targets.desired_speed_min_mps=6.5", "targets.desired_speed_max_mps=8.5")
YIELDS_LESS = ("targets.cooperative.yield_speed_mps=3.0",)
NOISY = ("perception.position_noise_std_m=0.5", "perception.speed_noise_std_mps=0.5")
SEED = 1001      # a validation seed


def flagged_episodes(world: Simulator, model: Simulator, count: int, noisy: bool = False,
                     ) -> list[bool]:
    """Per episode: whether the estimator (on ``model``) flagged any target at any decision,
    the ego driven by gap-acceptance drivers on the true state of ``world``."""
    perception = Perception(world)
    estimator = SceneEstimator(model)
    out = []
    for k in range(count):
        state = episode_initial_state(world, SEED, k)
        driver = GapAcceptancePolicy(world, gap_s=(0.5, 1.5, 3.0)[k % 3])
        rng = perception_rng(SEED, k) if noisy else None
        estimator.reset()
        applied, flagged = 0.0, False
        while True:
            report = estimator.update(perception.sense(state, rng, k, applied)).model_error
            assert report.unexplained.shape == report.score.shape == (N,)
            # Flags are latched; the motion test's are a part of them.
            np.testing.assert_array_equal(report.unexplained | (report.score > 0),
                                          report.unexplained)
            np.testing.assert_array_equal(report.unexplained | report.unpredicted,
                                          report.unexplained)
            flagged |= report.detected
            action = int(driver(world.observation(state))[0])
            applied = float(world.accelerations_mps2[action])
            result = world.step(state, np.array([action]))
            if result.terminated[0] or result.truncated[0]:
                break
        out.append(flagged)
    return out


def test_detection_is_quiet_in_the_packaged_world() -> None:
    """World = model, exact readings: no target is ever flagged (12 episodes)."""
    sim = Simulator(load_scenario())
    assert not any(flagged_episodes(sim, sim, 12))


def test_detection_is_quiet_in_the_packaged_world_under_the_stated_noise() -> None:
    """World = model with noise the sensor states truthfully: no episode flagged
    (12 episodes; measured 0 of 40 on seed 1001)."""
    sim = Simulator(load_scenario(None, list(NOISY)))
    assert not any(flagged_episodes(sim, sim, 12, noisy=True))


def test_detection_fires_when_the_drivers_are_slower_than_the_model() -> None:
    """Desired speeds 6.5-8.5 m/s against the model's 8-10: every episode has targets whose
    exact first reading is below every desired speed the model's drivers have."""
    model = Simulator(load_scenario())
    world = Simulator(load_scenario(None, list(SLOWER)))
    assert all(flagged_episodes(world, model, 8))


def test_detection_fires_when_cooperative_drivers_yield_less() -> None:
    """Cooperative drivers slowing to 3 m/s where the model's slow to 2: the motion no
    hypothesis predicts (the CUSUM test) flags some episodes (measured 7 of 12), and the
    model's own world never (previous tests)."""
    model = Simulator(load_scenario())
    world = Simulator(load_scenario(None, list(YIELDS_LESS)))
    assert sum(flagged_episodes(world, model, 12)) >= 3


def test_hcontrol_reports_model_error_in_its_decisions() -> None:
    """H-control in the slower world reports the model error in every decision
    (``PlannerDecision.model_error``, score > 0); in the packaged world never."""
    model = Simulator(load_scenario())
    policies: list[Policy] = [GapAcceptancePolicy(model, 1.0), StopBeforeConflictPolicy(model)]
    for world, want in ((Simulator(load_scenario(None, list(SLOWER))), True), (model, False)):
        controller = HierarchicalController(model, policies, np.random.default_rng(0))
        for k in range(3):
            steps: list[bool] = []
            scores: list[float] = []

            def record(_state: SimState, step: ControlStep, steps: list[bool] = steps,
                       scores: list[float] = scores) -> None:
                steps.append(step.decision.model_error)
                scores.append(step.decision.model_error_score)

            run_hcontrol_episode(world, controller, episode_initial_state(world, SEED, k), k,
                                 None, record)
            assert steps and all(s == want for s in steps)
            assert all((s > 0) == want for s in scores)


# ------------------------------------------------------------------------- the statistics
def test_the_innovation_test_weighs_large_innovations_only() -> None:
    """l(nu) = nu (1 - 1/k^2) / 2 - 2 log k: negative for innovations the model expects, one
    reading of nu above 2 (h + 2 log k) / (1 - 1/k^2) crosses the threshold h from 0."""
    k, h = 10.0, 6.9
    assert model_error.innovation_llr(np.array([2.0]), k)[0] < -3.0
    cross = 2 * (h + 2 * np.log(k)) / (1 - 1 / k ** 2)
    c = model_error.cusum(np.zeros(2), model_error.innovation_llr(
        np.array([cross - 0.1, cross + 0.1]), k))
    np.testing.assert_array_equal(c > h, [False, True])
    # The CUSUM never goes below 0: old agreement does not excuse new errors.
    assert model_error.cusum(np.array([1.0]), np.array([-5.0]))[0] == 0.0


def test_scores_combine_both_tests() -> None:
    s = model_error.scores(np.array([0.0, 1.0, 0.2, 0.0]), np.array([0.0, 0.0, 0.0, 8.0]), 6.9)
    np.testing.assert_array_equal(s > 0, [False, True, False, True])
    assert np.isfinite(s).all()


# ---------------------------------------------------------------------------- the planner
@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator(load_scenario(None, ["planner.unexplained_min_probability=0.25",
                                          "planner.unexplained_margin_m=1.0"]))


def test_an_unexplained_target_keeps_both_behaviours_and_a_margin(sim: Simulator) -> None:
    planner = ContingencyPlanner(sim)
    p = np.tile([[1.0 - 1e-6, 1e-6]], (N, 1))
    belief = Belief(p, sim.scenario.belief.support_threshold)
    flagged = np.zeros(N, dtype=bool)
    flagged[2] = True
    b, margin = planner.conservative(belief, None, flagged)
    np.testing.assert_allclose(b.probabilities[2], [0.75, 0.25])
    np.testing.assert_array_equal(b.probabilities[~flagged], belief.probabilities[~flagged])
    assert b.support[2].all() and not b.support[~flagged, AGGRESSIVE].any()
    assert margin is not None
    np.testing.assert_array_equal(margin, np.where(flagged, 1.0, 0.0))
    # Nothing flagged: the belief and the margin as they were.
    same, none = planner.conservative(belief, None, np.zeros(N, dtype=bool))
    assert same is belief and none is None


def test_the_decision_reports_what_it_planned_for(sim: Simulator) -> None:
    """A flagged target still before the conflict zone makes the decision conservative and
    says so; the score is the largest target score."""
    planner = ContingencyPlanner(sim)
    d = [11.0] + [51.0 + 15.0 * k for k in range(N - 1)]
    state = make_state(17.0, 6.0, d, [COOPERATIVE] * N)
    belief = Belief(np.tile([[1.0 - 1e-6, 1e-6]], (N, 1)), 0.01)
    policies: list[Policy] = [GapAcceptancePolicy(sim, 0.5), StopBeforeConflictPolicy(sim)]
    flagged = np.zeros(N, dtype=bool)
    flagged[0] = True
    score = np.where(flagged, 3.0, -2.0)
    quiet = planner.decide(state, belief, policies, np.random.default_rng(0))
    loud = planner.decide(state, belief, policies, np.random.default_rng(0),
                          model_error=ModelErrorReport(score, flagged, flagged))
    assert not quiet.model_error and quiet.model_error_score == 0.0
    assert loud.model_error and loud.model_error_score == 3.0
    assert loud.belief.support[0].all()
    assert loud.configurations >= 2 * quiet.configurations
    # Flagged only by the desired-speed test (which the estimator repairs): reported, but
    # planned for as the belief says.
    reported = planner.decide(state, belief, policies, np.random.default_rng(0),
                              model_error=ModelErrorReport(score, flagged, np.zeros(N, dtype=bool)))
    assert reported.model_error and reported.configurations == quiet.configurations
