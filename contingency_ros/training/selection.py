"""Checkpoint selection on the training distribution only.

Every ``every_steps`` environment transitions of a learner, its greedy policy drives a fixed set
of held-out episodes of the training distribution (every target aggressive, initial states drawn
once from a stream of the training seed that no training environment uses). The learner keeps
the weights with the best mean of its own objective over those episodes:

- pi*: the episode score, the sum of the rewards R;
- a contingency learner: the score plus its trajectory penalty R_pen = -alpha / (M + delta),
  M measured against pi*'s latest buffer samples as in training (for pi2_rbinit, the smaller
  distance to pi*'s and pi1_rbinit's). Its objective is comparable between evaluations only
  once those references stop moving, so a contingency learner is evaluated once every learner
  it refers to has taken all its transitions.

Mixed traffic, the evaluation distribution, is never looked at.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..simulator import SimState, Simulator
from .penalty import TrajectoryPenalty

QFunction = Callable[[NDArray[np.float32]], NDArray[np.float32]]

FINAL_WEIGHTS = "final"     # a run's sub-directory of its final weights, beside the selected

SELECTION_RULE = ("the weights with the best mean objective (pi*: score R; contingency: "
                  "R + R_pen) of the greedy policy on held-out all-aggressive episodes")


def count_speeds(sim: Simulator, state: SimState, idx: NDArray[np.intp],
                 counts: NDArray[np.float64], penalty: TrajectoryPenalty,
                 approach_only: bool) -> None:
    """Add the ego speeds of environments ``idx`` to their histogram rows of ``counts``
    (only those before the intersection when phi counts the approach)."""
    if approach_only:
        idx = idx[~sim.passed_intersection(state)[idx]]
    counts[idx, penalty.cells(state.ego_v_mps[idx])] += 1.0


@dataclass(frozen=True)
class Evaluation:
    policy: str
    steps: int               # the learner's environment transitions when evaluated
    objective: float         # mean score (+ R_pen for a contingency learner)
    success_rate: float
    avg_score: float         # mean of R over all the episodes
    avg_metric: float | None  # mean M against the references (None without one: pi*)


class CheckpointSelector:
    """Held-out training-distribution episodes and the best weights found so far per learner."""

    def __init__(self, sim: Simulator, penalty: TrajectoryPenalty, episodes: int,
                 rng: np.random.Generator, approach_only: bool) -> None:
        self.sim, self.penalty, self.approach_only = sim, penalty, approach_only
        self.initial = sim.sample_initial_state(rng, episodes, p_aggressive=1.0)
        self.best: dict[str, tuple[Evaluation, NDArray[np.float32]]] = {}
        self.history: list[Evaluation] = []

    def rollout(self, q: QFunction) -> tuple[SimState, NDArray[np.bool_], NDArray[np.float64]]:
        """Greedy episodes from every held-out initial state: final states, success, speed
        histograms."""
        sim = self.sim
        state = self.initial.copy()
        b = state.batch_size
        counts = np.zeros((b, self.penalty.bins))
        count_speeds(sim, state, np.arange(b), counts, self.penalty, self.approach_only)
        active = np.ones(b, dtype=bool)
        success = np.zeros(b, dtype=bool)
        while active.any():
            actions = np.argmax(q(sim.observation(state)), axis=1).astype(np.int64)
            stepped = np.flatnonzero(active)
            out = sim.step(state, actions, active)
            success |= out.success
            count_speeds(sim, state, stepped, counts, self.penalty, self.approach_only)
            active &= ~(out.terminated | out.truncated)
        return state, success, counts

    def evaluate(self, policy: str, steps: int, q: QFunction, flat: NDArray[np.float32],
                 reference_density: NDArray[np.float64] | Sequence[NDArray[np.float64]] | None,
                 ) -> Evaluation:
        """Score ``q`` (whose parameters are ``flat``) and keep a copy of them if it is the
        learner's best. ``reference_density`` given (one, or several: M is the distance to
        the nearest): the objective includes R_pen."""
        state, success, counts = self.rollout(q)
        score = state.score.astype(np.float64)
        metric = np.full(state.batch_size, np.nan)
        objective = score.copy()
        if reference_density is not None:
            refs = ([reference_density] if isinstance(reference_density, np.ndarray)
                    else list(reference_density))
            for i in range(state.batch_size):
                density = self.penalty.density_of_counts(counts[i])
                metric[i] = min(self.penalty.metric_of_densities(density, ref) for ref in refs)
                objective[i] += self.penalty.reward(metric[i])
        ev = Evaluation(policy, steps, float(objective.mean()), float(success.mean()),
                        float(score.mean()),
                        float(metric.mean()) if reference_density is not None else None)
        self.history.append(ev)
        best = self.best.get(policy)
        if best is None or ev.objective > best[0].objective:
            self.best[policy] = (ev, flat.copy())
        return ev

    def chosen(self, policy: str) -> tuple[Evaluation, NDArray[np.float32]] | None:
        return self.best.get(policy)
