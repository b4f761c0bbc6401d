"""The hierarchical controller's planner (paper §4.3, Algorithm 2), batched.

At a decision, for every available policy pi and every sampled configuration mu_i ~ p(mu | tau),
roll pi out in the simulator from the current observed state with the targets' behaviours set to
mu_i, to the end of the episode or ``horizon_decisions``; C(pi, mu_i) = 1 if it collides. Then

    pi_chosen = argmin_pi  sum_i w_i C(pi, mu_i)         (ties go to the first policy, pi*)

with w_i = 1/M for sampled configurations, or the exact probabilities when the support is
enumerated. All P x M rollouts advance together: one ``Simulator.step`` over the whole batch and
one call of each policy on its M observations per decision, never a Python loop over rollouts.
A rollout stops counting once its ego is past the conflict zone (nothing can hit it any more).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .belief import Belief, sample_configurations
from .simulator import SimState, Simulator

Policy = Callable[[NDArray[np.float32]], NDArray[np.integer]]
"""A policy maps a batch of observations [B, obs] to action indices [B]."""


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
                 horizon_decisions: int | None = None) -> None:
        cfg = sim.scenario.planner
        self.sim = sim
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
        """Weighted collision rate [P] of each policy over configurations ``mu`` [S, N]."""
        sim = self.sim
        n_pol, n_cfg = len(policies), mu.shape[0]
        batch = state.repeat(n_pol * n_cfg)
        batch.behaviour[:] = np.tile(mu, (n_pol, 1))
        rows = np.arange(n_pol * n_cfg)          # rollout id of each row still in the batch
        collided = np.zeros(n_pol * n_cfg, dtype=bool)
        steps = 0
        while steps < self.horizon_decisions and rows.size:
            obs = sim.observation(batch)
            # Rows stay sorted by rollout id, so each policy owns one contiguous segment.
            bounds = np.searchsorted(rows, np.arange(n_pol + 1) * n_cfg)
            actions = np.empty(rows.size, dtype=np.int64)
            for p, policy in enumerate(policies):
                lo, hi = int(bounds[p]), int(bounds[p + 1])
                if hi > lo:
                    actions[lo:hi] = policy(obs[lo:hi])
            out = sim.step(batch, actions)
            collided[rows[out.collided]] = True
            keep = ~(out.terminated | out.truncated | sim.passed_intersection(batch))
            if not keep.all():
                # Finished rollouts leave the batch: the rest step on fewer rows.
                batch = batch.take(keep)
                rows = rows[keep]
            steps += 1
        per_policy = collided.reshape(n_pol, n_cfg).astype(np.float64)
        # Clipped: a weighted mean of 0/1 outcomes, without float round-off past 1.
        return np.clip(per_policy @ weights / weights.sum(), 0.0, 1.0), steps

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
