"""Baselines a user would pick instead of H-control, as controllers of contingency-eval.

* ``time_margin`` (``time_margin.TimeMarginRule``): gap acceptance on the perceived targets'
  constant-speed arrival intervals at the conflict zone; no belief, no policies.
* ``pomcp`` (``pomcp.PomcpController``): pomdp-py's POMCP over the project's simulator, its
  particles drawn from the same estimator and belief H-control plans with (the ``baselines``
  extra: ``pip install 'contingency_ros[baselines]'``; imported only when asked for).

Both see the world only through ``Perception``, like H-control, and drive the same initial
configurations as every other controller (``run_baseline``, the streams of
``episodes.episode_rngs``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..episodes import (
    EpisodeResult,
    _perception,
    as_world,
    perception_rng,
    planner_rng,
    state_digest,
)
from ..perception import PerceivedScene
from ..simulator import SimState, Simulator
from ..worlds import World
from .time_margin import TimeMarginParams, TimeMarginRule

TIME_MARGIN = "time_margin"
POMCP = "pomcp"
BASELINES = (TIME_MARGIN, POMCP)
# The checkpoints each baseline loads: POMCP's rollouts follow pi* greedily.
BASELINE_POLICIES: dict[str, tuple[str, ...]] = {TIME_MARGIN: (), POMCP: ("pi_star",)}

DEFAULT_POMCP_SIMS = 300               # simulations per decision when no budget is given
DEFAULT_POMCP_EXPLORATION = 5.0        # UCB1 constant: |reward.collision| of the scenario

__all__ = ["BASELINES", "BASELINE_POLICIES", "POMCP", "TIME_MARGIN", "BaselineController",
           "PomcpParams", "TimeMarginParams", "TimeMarginRule", "run_baseline"]


@dataclass(frozen=True)
class PomcpParams:
    """POMCP's budget per decision: ``num_sims`` simulations or ``time_s`` seconds (one of
    the two; neither: ``DEFAULT_POMCP_SIMS``), its particles (None: the planner's M) and
    UCB1's exploration constant."""

    num_sims: int | None = None
    time_s: float | None = None
    particles: int | None = None
    exploration_const: float = DEFAULT_POMCP_EXPLORATION

    def __post_init__(self) -> None:
        if self.num_sims is not None and self.time_s is not None:
            raise ValueError("give POMCP a budget in simulations or in seconds, not both")
        for name in ("num_sims", "particles"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v <= 0):
                raise ValueError(f"POMCP {name} must be a positive integer, got {v!r}")
        for name in ("time_s", "exploration_const"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                                  or not math.isfinite(v) or v <= 0.0):
                raise ValueError(f"POMCP {name} must be a positive number, got {v!r}")

    @property
    def sims(self) -> int:
        """Simulations per decision (-1: bounded by ``time_s`` instead)."""
        if self.time_s is not None:
            return -1
        return DEFAULT_POMCP_SIMS if self.num_sims is None else self.num_sims

    @property
    def label(self) -> str:
        return f"{self.time_s:g} s" if self.time_s is not None else f"{self.sims} sims"


class BaselineController(Protocol):
    """A controller that acts on perceived scenes, one episode at a time."""

    def reset(self) -> None: ...

    def act(self, scene: PerceivedScene) -> int: ...


def run_baseline_episode(world: World | Simulator, controller: BaselineController,
                         initial: SimState, episode: int, seed: int,
                         model: Simulator | None = None,
                         rng: np.random.Generator | None = None) -> EpisodeResult:
    """One episode (``initial`` of batch 1, episode ``episode`` of run ``seed``) driven by
    ``controller`` on what ``Perception`` reports (noise from ``perception_rng``)."""
    world = as_world(world)
    perception = _perception(world.sim, model)
    p_rng = rng if rng is not None else perception_rng(seed, episode)
    digest = state_digest(initial)
    world.reset(initial, seed, episode)
    controller.reset()
    applied = 0.0
    decision_s: list[float] = []
    decision_cpu_s: list[float] = []
    while True:
        scene = perception.sense(world.state, p_rng, episode, applied)
        t0, c0 = time.perf_counter(), time.process_time()
        action = controller.act(scene)
        decision_s.append(time.perf_counter() - t0)
        decision_cpu_s.append(time.process_time() - c0)
        applied = float(world.sim.accelerations_mps2[action])
        out = world.step(action)
        if out.terminated[0] or out.truncated[0]:
            break
    state = world.state
    return EpisodeResult(bool(out.success[0]), bool(out.collided[0]), float(state.score[0]),
                         int(state.decision_index[0]), decision_s=tuple(decision_s),
                         decision_cpu_s=tuple(decision_cpu_s), initial_sha256=digest)


def run_baseline(world: World | Simulator, controller: BaselineController, initial: SimState,
                 seed: int, first_episode: int = 0, model: Simulator | None = None,
                 on_episode: Callable[[int, np.random.Generator], None] | None = None,
                 ) -> list[EpisodeResult]:
    """``controller`` over every initial state in ``initial`` (episode ``first_episode + i``
    of run ``seed``); ``on_episode(k, planner_rng(seed, k))`` runs before episode k (POMCP
    takes its sampling stream there, as H-control's planner does)."""
    results = []
    for i in range(initial.batch_size):
        k = first_episode + i
        if on_episode is not None:
            on_episode(k, planner_rng(seed, k))
        results.append(run_baseline_episode(world, controller, initial.take(np.array([i])),
                                            k, seed, model))
    return results
