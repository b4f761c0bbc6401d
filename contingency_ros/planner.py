"""The hierarchical controller's planner (paper §4.3, Algorithm 2), batched.

At a decision, for every available policy pi and every sampled configuration mu_i ~ p(mu | tau),
roll pi out in the simulator from the current observed state with the targets' behaviours set to
mu_i, to the end of the episode or ``horizon_decisions``; C(pi, mu_i) = 1 if it collides. Then

    pi_chosen = argmin_pi  sum_i w_i C(pi, mu_i)

with w_i = 1/M for sampled configurations, or the exact probabilities when the support is
enumerated. All P x M rollouts advance together (``rollouts.py``): one compiled step over the
whole batch and one call of each policy on its distinct observations per decision, never a
Python loop over rollouts. A rollout stops counting once its ego is past the conflict zone
(nothing can hit it any more).

Algorithm 2 does not say how ties are broken, and ties are the common case: most decisions find
every policy at the same estimate, often 0. With ``planner.break_ties_by_progress`` (the
scenario's default) the tied policy that gets the ego past the conflict zone soonest on average,
sum_i w_i T(pi, mu_i) with T the decisions until it cleared the zone (the horizon if it collided
or never did), acts; remaining ties, and every tie when the option is off, go to the first
policy, pi*. Safety still comes first: the tie-break never picks a policy with a higher estimate.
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

_TIE = 1e-12    # estimates closer than this are equal (float round-off of the weighted sums)

__all__ = ["ContingencyPlanner", "PlannerDecision", "Policy", "choose_policy"]


@dataclass(frozen=True)
class PlannerDecision:
    chosen: int                              # index into the policies given
    collision_rate: NDArray[np.float64]      # [P] estimated P(fail | pi, mu)
    clear_decisions: NDArray[np.float64]     # [P] expected decisions until past the zone
    belief: Belief
    configurations: int                      # how many mu were rolled out
    enumerated: bool                         # the support was enumerated exactly
    rollout_decisions: int                   # decisions simulated (longest rollout)
    compute_time_s: float


class ContingencyPlanner:
    """Chooses, at each decision, the policy with the lowest estimated collision rate."""

    def __init__(self, sim: Simulator, samples: int | None = None,
                 horizon_decisions: int | None = None, share: bool = True,
                 break_ties_by_progress: bool | None = None) -> None:
        cfg = sim.scenario.planner
        self.margin_sigmas = cfg.uncertainty_margin_sigmas
        self.sim = sim
        self.share = share      # False: no shared work between rollouts (same estimates)
        self.break_ties_by_progress = cfg.break_ties_by_progress \
            if break_ties_by_progress is None else break_ties_by_progress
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
                policies: Sequence[Policy],
                margin_m: NDArray[np.float64] | None = None,
                by_behaviour: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
                ) -> RolloutResult:
        """The rollouts behind ``collision_rates``, with the engine's counters."""
        return rollout(self.sim, state, mu, weights, policies, self.horizon_decisions,
                       share=self.share, margin_m=margin_m, by_behaviour=by_behaviour)

    def margin(self, position_std_m: NDArray[np.float64],
               ) -> NDArray[np.float64] | None:
        """Each target's collision margin [N] in the rollouts: k sigma of its estimated
        position (None: exact). Speed and desired-speed errors are not in it: the rollouts
        already start from the state given each sampled behaviour, and the desired speed
        tracks the readings."""
        if self.margin_sigmas <= 0.0 or not np.any(position_std_m):
            return None
        return self.margin_sigmas * position_std_m

    def decide(self, state: SimState, belief: Belief, policies: Sequence[Policy],
               rng: np.random.Generator, position_std_m: NDArray[np.float64] | None = None,
               by_behaviour: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
               ) -> PlannerDecision:
        """Algorithm 2, one decision: which of ``policies`` acts now from ``state`` (B=1).
        ``position_std_m`` [N]: how uncertain the targets' positions are (default exact); the
        rollouts' collision intervals widen by ``margin``.
        ``by_behaviour``: the targets' (d, v) given each behaviour (``rollouts.rollout``)."""
        if not policies:
            raise ValueError("the planner needs at least one policy")
        if state.batch_size != 1:
            raise ValueError(f"decide() takes one environment, got {state.batch_size}")
        t0 = time.perf_counter()
        relevant = state.target_d_m[0] >= self.sim.table.clear_d_m
        mu, weights, enumerated = sample_configurations(belief, self.samples, rng, relevant)
        margin = None if position_std_m is None else self.margin(position_std_m)
        result = self.rollout(state, mu, weights, policies, margin, by_behaviour)
        rates, clear = result.collision_rates(), result.expected_clear_decisions()
        tied = rates <= rates.min() + _TIE
        if margin is not None and tied.sum() > 1 and rates.min() > 0.0:
            # Equally unsafe with the margin: the nominal rollouts (no margin) decide among
            # them, so that an allowance for uncertainty never hands control to the quicker
            # of two policies that only the allowance made equal.
            nominal = self.rollout(state, mu, weights, policies, None, by_behaviour)
            rates = np.where(tied, nominal.collision_rates(), rates)
            clear = np.where(tied, nominal.expected_clear_decisions(), clear)
        chosen = choose_policy(rates, clear, self.break_ties_by_progress)
        return PlannerDecision(chosen, rates, clear, belief, int(mu.shape[0]), enumerated,
                               result.decisions, time.perf_counter() - t0)


def choose_policy(collision_rate: NDArray[np.float64], clear_decisions: NDArray[np.float64],
                  break_ties_by_progress: bool) -> int:
    """The index of the policy with the lowest collision rate; among equal rates the one with
    the fewest expected decisions to clear the zone (if asked), then the first."""
    tied = np.flatnonzero(collision_rate <= float(collision_rate.min()) + _TIE)
    if break_ties_by_progress and tied.size > 1:
        soonest = clear_decisions[tied]
        tied = tied[soonest <= float(soonest.min()) + _TIE]
    return int(tied[0])

