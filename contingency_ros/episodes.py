"""Closed-loop episodes: a controller driving the ego through sampled scenarios, offline.

``EpisodeResult`` holds what the paper's Table 1 counts: success (left the intersection without
collision), score (sum of rewards) and decisions taken.
"""

from __future__ import annotations

import hashlib
import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .controller import ControlStep, HierarchicalController
from .estimation import SceneEstimator
from .observation import ObservationCodec
from .perception import Perception
from .planner import ContingencyPlanner, Policy
from .simulator import SimState, Simulator
from .worlds import PackagedWorld, World


@dataclass(frozen=True)
class EpisodeResult:
    success: bool
    collided: bool
    score: float
    decisions: int
    policy_switches: int = 0
    chosen: tuple[int, ...] = ()     # policy index per decision (H-control only)
    # Wall time of each decision (H-control, baselines) and this process's CPU time in it:
    # measurements, not outcomes, so two runs of the same episode still compare equal.
    decision_s: tuple[float, ...] = field(default=(), compare=False)
    decision_cpu_s: tuple[float, ...] = field(default=(), compare=False)
    initial_sha256: str = ""         # state_digest of the initial state the episode began from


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


EVALUATION_P_AGGRESSIVE = 0.5   # the packaged scenario's traffic.p_aggressive: each b_i uniform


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
                          p_aggressive: float | None = None) -> SimState:
    """Initial state (batch of 1) of episode ``index`` of run ``seed``: each target aggressive
    with probability ``p_aggressive`` (default: the scenario's ``traffic.p_aggressive``)."""
    p = sim.scenario.traffic.p_aggressive if p_aggressive is None else p_aggressive
    return sim.sample_initial_state(episode_rngs(seed, index)[0], 1, p_aggressive=p)


def sample_initial_configurations(sim: Simulator, count: int, seed: int,
                                  p_aggressive: float | None = None) -> SimState:
    """Episodes 0..count-1 of run ``seed`` as one batch (the evaluation distribution)."""
    return SimState.concatenate([episode_initial_state(sim, seed, i, p_aggressive)
                                 for i in range(count)])


def state_digest(state: SimState) -> str:
    """SHA-256 of a state of batch 1 (every array, in field order): which initial
    configuration an episode started from, comparable across controllers."""
    if state.batch_size != 1:
        raise ValueError(f"state_digest takes one environment, got {state.batch_size}")
    h = hashlib.sha256()
    for a in (state.ego_s_m, state.ego_v_mps, state.target_d_m, state.target_v_mps,
              state.target_desired_v_mps, state.behaviour, state.decision_index, state.score):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def as_world(world: World | Simulator) -> World:
    """A simulator given where a world is expected is the packaged world over its scenario."""
    return PackagedWorld(world.scenario) if isinstance(world, Simulator) else world


def _perception(world_sim: Simulator, model: Simulator | None) -> Perception:
    """The world's sensors, encoding observations as the model's policies were trained to."""
    return Perception(world_sim, None if model is None or model is world_sim
                      else ObservationCodec.from_simulator(model))


def run_policy(sim: Simulator, policy: Policy, initial: SimState, seed: int = 0,
               first_episode: int = 0, model: Simulator | None = None) -> list[EpisodeResult]:
    """One episode per initial state with a single policy, all episodes batched, in the
    packaged world of ``sim``; environment b is episode ``first_episode + b`` of run ``seed``
    (its sensor noise stream). ``model`` is the scenario the policy was trained for (its
    observation encoding; default ``sim``'s)."""
    perception = _perception(sim, model)
    state = initial.copy()
    b = state.batch_size
    digests = [state_digest(state.take(np.array([i]))) for i in range(b)]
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
                          int(state.decision_index[i]), initial_sha256=digests[i])
            for i in range(b)]


def run_policy_in_world(world: World, policy: Policy | None, initial: SimState, seed: int = 0,
                        first_episode: int = 0, model: Simulator | None = None,
                        progress: Callable[[int], None] | None = None) -> list[EpisodeResult]:
    """One episode per initial state, one at a time, in any world: driven by ``policy`` on
    the perceived observation, or, with ``policy=None``, by the world's own driver (SUMO's:
    the ``sumo_driver`` row). Same streams as ``run_policy``."""
    perception = _perception(world.sim, model)
    results = []
    for i in range(initial.batch_size):
        k = first_episode + i
        start = initial.take(np.array([i]))
        digest = state_digest(start)
        state = world.reset(start, seed, k)
        rngs = [perception_rng(seed, k)] if perception.noisy else None
        while True:
            action = None if policy is None else int(
                policy(perception.sense_batch(world.state, rngs))[0])
            out = world.step(action)
            if out.terminated[0] or out.truncated[0]:
                break
        state = world.state
        results.append(EpisodeResult(bool(out.success[0]), bool(out.collided[0]),
                                     float(state.score[0]), int(state.decision_index[0]),
                                     initial_sha256=digest))
        if progress is not None:
            progress(1)
    return results


def run_hcontrol_episode(world: World | Simulator, controller: HierarchicalController,
                         initial: SimState, episode: int = 0,
                         perception_rng: np.random.Generator | None = None,
                         on_step: Callable[[SimState, ControlStep], None] | None = None,
                         seed: int = 0) -> EpisodeResult:
    """One episode (initial state of batch 1, episode ``episode`` of run ``seed``) in
    ``world``, driven by H-control, which sees the world only through ``Perception`` (and the
    truth only if its estimator is the privileged ablation) and plans with its own model
    (``controller.sim``)."""
    world = as_world(world)
    perception = _perception(world.sim, controller.sim)
    digest = state_digest(initial)
    world.reset(initial, seed, episode)
    controller.reset()
    chosen: list[int] = []
    decision_s: list[float] = []
    decision_cpu_s: list[float] = []
    applied = 0.0
    while True:
        state = world.state
        scene = perception.sense(state, perception_rng, episode, applied)
        t0, c0 = time.perf_counter(), time.process_time()
        step = controller.act(scene, truth=state if controller.privileged else None)
        decision_s.append(time.perf_counter() - t0)
        decision_cpu_s.append(time.process_time() - c0)
        chosen.append(step.policy_index)
        applied = float(world.sim.accelerations_mps2[step.action])
        out = world.step(step.action)
        if on_step is not None:
            on_step(world.state, step)
        if out.terminated[0] or out.truncated[0]:
            break
    state = world.state
    switches = sum(1 for a, b in itertools.pairwise(chosen) if a != b)
    return EpisodeResult(bool(out.success[0]), bool(out.collided[0]), float(state.score[0]),
                         int(state.decision_index[0]), switches, tuple(chosen),
                         tuple(decision_s), tuple(decision_cpu_s), digest)


def run_hcontrol(world: World | Simulator, policies: Sequence[Policy], initial: SimState,
                 seed: int, progress: Callable[[int], None] | None = None,
                 planner: ContingencyPlanner | None = None,
                 estimator: SceneEstimator | None = None,
                 first_episode: int = 0, model: Simulator | None = None) -> list[EpisodeResult]:
    """H-control over every initial state in ``initial`` (episode ``first_episode + i`` of run
    ``seed``) in ``world``; the planner of episode k samples with ``planner_rng(seed, k)`` and
    perceives with ``perception_rng(seed, k)``. ``model`` is the planner's model (default: the
    world's own scenario, the world = model case)."""
    world = as_world(world)
    model_sim = world.sim if model is None else model
    controller = HierarchicalController(model_sim, policies, np.random.default_rng(seed),
                                        planner, estimator)
    results = []
    for i in range(initial.batch_size):
        k = first_episode + i
        controller.rng = planner_rng(seed, k)
        results.append(run_hcontrol_episode(world, controller, initial.take(np.array([i])), k,
                                            perception_rng(seed, k), seed=seed))
        if progress is not None:
            progress(1)
    return results
