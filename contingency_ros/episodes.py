"""Closed-loop episodes: a controller driving the ego through sampled scenarios, offline.

``EpisodeResult`` holds what the paper's Table 1 counts: success (left the intersection without
collision), score (sum of rewards) and decisions taken.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .controller import ControlStep, HierarchicalController
from .estimation import SceneEstimator
from .perception import Perception
from .planner import ContingencyPlanner, Policy
from .simulator import SimState, Simulator


@dataclass(frozen=True)
class EpisodeResult:
    success: bool
    collided: bool
    score: float
    decisions: int
    policy_switches: int = 0
    chosen: tuple[int, ...] = ()     # policy index per decision (H-control only)


@dataclass(frozen=True)
class Summary:
    episodes: int
    success_rate: float
    avg_score: float            # over successful episodes, as in the paper (nan if none)
    collision_rate: float

    @classmethod
    def of(cls, results: Sequence[EpisodeResult]) -> Summary:
        n = len(results)
        wins = [r.score for r in results if r.success]
        return cls(
            episodes=n,
            success_rate=len(wins) / n if n else float("nan"),
            avg_score=float(np.mean(wins)) if wins else float("nan"),
            collision_rate=sum(r.collided for r in results) / n if n else float("nan"),
        )


EVALUATION_P_AGGRESSIVE = 0.5   # each b_i drawn uniformly from {cooperative, aggressive}


def episode_rngs(seed: int, index: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The two generators of episode ``index`` of run ``seed``: scenario draw, planner samples.

    Every consumer (contingency-eval, contingency-demo, the ROS sim and planner nodes) derives
    an episode from (seed, index) alone, so the same episode is the same everywhere. The
    planner node takes its own seed for the second stream (``planner_rng``)."""
    return np.random.default_rng([seed, index, 0]), planner_rng(seed, index)


def planner_rng(seed: int, index: int) -> np.random.Generator:
    """The planner's sampling stream for episode ``index`` under planner seed ``seed``."""
    return np.random.default_rng([seed, index, 1])


def perception_rng(seed: int, index: int) -> np.random.Generator:
    """The sensor noise of episode ``index`` of run ``seed`` (offline and in sim_node)."""
    return np.random.default_rng([seed, index, 2])


def episode_initial_state(sim: Simulator, seed: int, index: int,
                          p_aggressive: float = EVALUATION_P_AGGRESSIVE) -> SimState:
    """Initial state (batch of 1) of episode ``index`` of run ``seed``."""
    return sim.sample_initial_state(episode_rngs(seed, index)[0], 1, p_aggressive=p_aggressive)


def sample_initial_configurations(sim: Simulator, count: int, seed: int,
                                  p_aggressive: float = EVALUATION_P_AGGRESSIVE) -> SimState:
    """Episodes 0..count-1 of run ``seed`` as one batch (the evaluation distribution)."""
    return SimState.concatenate([episode_initial_state(sim, seed, i, p_aggressive)
                                 for i in range(count)])


def run_policy(sim: Simulator, policy: Policy, initial: SimState, seed: int = 0,
               first_episode: int = 0) -> list[EpisodeResult]:
    """One episode per initial state with a single policy, all episodes batched; environment
    b is episode ``first_episode + b`` of run ``seed`` (its sensor noise stream)."""
    perception = Perception(sim)
    state = initial.copy()
    b = state.batch_size
    rngs = ([perception_rng(seed, first_episode + i) for i in range(b)]
            if perception.noisy else None)
    active = np.ones(b, dtype=bool)
    success = np.zeros(b, dtype=bool)
    collided = np.zeros(b, dtype=bool)
    while active.any():
        actions = policy(perception.sense_batch(state, rngs))
        out = sim.step(state, actions, active)
        success |= out.success
        collided |= out.collided
        active &= ~(out.terminated | out.truncated)
    return [EpisodeResult(bool(success[i]), bool(collided[i]), float(state.score[i]),
                          int(state.decision_index[i])) for i in range(b)]


def run_hcontrol_episode(sim: Simulator, controller: HierarchicalController, initial: SimState,
                         episode: int = 0, perception_rng: np.random.Generator | None = None,
                         on_step: Callable[[SimState, ControlStep], None] | None = None,
                         ) -> EpisodeResult:
    """One episode (initial state of batch 1) driven by H-control, which sees the scene only
    through ``Perception`` (and the truth only if its estimator is the privileged ablation)."""
    perception = Perception(sim)
    state = initial.copy()
    controller.reset()
    chosen: list[int] = []
    applied = 0.0
    while True:
        scene = perception.sense(state, perception_rng, episode, applied)
        step = controller.act(scene, truth=state if controller.privileged else None)
        chosen.append(step.policy_index)
        applied = float(sim.accelerations_mps2[step.action])
        out = sim.step(state, np.array([step.action]))
        if on_step is not None:
            on_step(state, step)
        if out.terminated[0] or out.truncated[0]:
            break
    switches = sum(1 for a, b in itertools.pairwise(chosen) if a != b)
    return EpisodeResult(bool(out.success[0]), bool(out.collided[0]), float(state.score[0]),
                         int(state.decision_index[0]), switches, tuple(chosen))


def run_hcontrol(sim: Simulator, policies: Sequence[Policy], initial: SimState, seed: int,
                 progress: Callable[[int], None] | None = None,
                 planner: ContingencyPlanner | None = None,
                 estimator: SceneEstimator | None = None,
                 first_episode: int = 0) -> list[EpisodeResult]:
    """H-control over every initial state in ``initial`` (episode ``first_episode + i`` of run
    ``seed``); the planner of episode k samples with ``planner_rng(seed, k)`` and perceives
    with ``perception_rng(seed, k)``."""
    controller = HierarchicalController(sim, policies, np.random.default_rng(seed), planner,
                                        estimator)
    results = []
    for i in range(initial.batch_size):
        k = first_episode + i
        controller.rng = planner_rng(seed, k)
        results.append(run_hcontrol_episode(sim, controller, initial.take(np.array([i])), k,
                                            perception_rng(seed, k)))
        if progress is not None:
            progress(1)
    return results
