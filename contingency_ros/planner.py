"""The hierarchical controller's planner (paper §4.3, Algorithm 2), batched.

At a decision, for every available policy pi and every sampled configuration mu_i ~ p(mu | tau),
roll pi out in the simulator from the current observed state with the targets' behaviours set to
mu_i, to the end of the episode or ``horizon_decisions``; C(pi, mu_i) = 1 if it collides. Then

    pi_chosen = argmin_pi  sum_i w_i C(pi, mu_i)         (ties go to the first policy, pi*)

with w_i = 1/M for sampled configurations, or the exact probabilities when the support is
enumerated. All P x M rollouts advance together (``rollouts.py``): one compiled step over the
whole batch and one call of each policy on its distinct observations per decision, never a
Python loop over rollouts. A rollout stops counting once its ego is past the conflict zone
(nothing can hit it any more).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .belief import Belief, sample_configurations
from .rollouts import Policy, RolloutResult, rollout
from .simulator import SimState, Simulator

__all__ = ["ContingencyPlanner", "PlannerDecision", "Policy"]


@dataclass(frozen=True)
class PlannerDecision:
    chosen: int                              # index into the policies given
    collision_rate: NDArray[np.float64]      # [P] estimated P(fail | pi, mu)
    belief: Belief
    configurations: int                      # how many mu were rolled out
    enumerated: bool                         # the support was enumerated exactly
    rollout_decisions: int                   # decisions simulated (longest rollout)
    compute_time_s: float


class ContingencyPlanner:
    """Chooses, at each decision, the policy with the lowest estimated collision rate."""

    def __init__(self, sim: Simulator, samples: int | None = None,
                 horizon_decisions: int | None = None, share: bool = True) -> None:
        cfg = sim.scenario.planner
        self.sim = sim
        self.share = share      # False: no shared work between rollouts (same estimates)
        self.samples = cfg.samples if samples is None else samples
        self.horizon_decisions = cfg.horizon_decisions if horizon_decisions is None \
            else horizon_decisions
        if self.samples < 1:
            raise ValueError(f"planner samples must be >= 1, got {self.samples}")
        if self.horizon_decisions < 1:
            raise ValueError(f"planner horizon must be >= 1, got {self.horizon_decisions}")

    def collision_rates(self, state: SimState, mu: NDArray[np.int8],
                        weights: NDArray[np.float64], policies: Sequence[Policy],
                        ) -> tuple[NDArray[np.float64], int]:
        """Weighted collision rate [P] of each policy over configurations ``mu`` [S, N], and
        the number of decisions simulated (the longest rollout)."""
        result = self.rollout(state, mu, weights, policies)
        return result.collision_rates(), result.decisions

    def rollout(self, state: SimState, mu: NDArray[np.int8], weights: NDArray[np.float64],
                policies: Sequence[Policy]) -> RolloutResult:
        """The rollouts behind ``collision_rates``, with the engine's counters."""
        return rollout(self.sim, state, mu, weights, policies, self.horizon_decisions,
                       share=self.share)

    def decide(self, state: SimState, belief: Belief, policies: Sequence[Policy],
               rng: np.random.Generator) -> PlannerDecision:
        """Algorithm 2, one decision: which of ``policies`` acts now from ``state`` (B=1)."""
        if not policies:
            raise ValueError("the planner needs at least one policy")
        if state.batch_size != 1:
            raise ValueError(f"decide() takes one environment, got {state.batch_size}")
        t0 = time.perf_counter()
        relevant = state.target_d_m[0] >= self.sim.table.clear_d_m
        mu, weights, enumerated = sample_configurations(belief, self.samples, rng, relevant)
        rates, steps = self.collision_rates(state, mu, weights, policies)
        best = float(rates.min())
        chosen = int(np.flatnonzero(rates <= best + 1e-12)[0])
        return PlannerDecision(chosen, rates, belief, int(mu.shape[0]), enumerated, steps,
                               time.perf_counter() - t0)
