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
from .model_error import ModelErrorReport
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
    model_error: bool                        # some target's readings leave the model (those
    #                                          whose motion did: planned conservatively)
    model_error_score: float                 # the largest target score (> 0: flagged)


class ContingencyPlanner:
    """Chooses, at each decision, the policy with the lowest estimated collision rate."""

    def __init__(self, sim: Simulator, samples: int | None = None,
                 horizon_decisions: int | None = None, share: bool = True,
                 break_ties_by_progress: bool | None = None) -> None:
        cfg = sim.scenario.planner
        self.margin_sigmas = cfg.uncertainty_margin_sigmas
        self.unexplained_min_p = (0.0 if cfg.unexplained_min_probability <= 0.0 else
                                  max(cfg.unexplained_min_probability,
                                      sim.scenario.belief.support_threshold))
        self.unexplained_margin_m = cfg.unexplained_margin_m
        self.unexplained_gap_keeping = cfg.unexplained_gap_keeping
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
                gap_keeping: NDArray[np.bool_] | None = None,
                ) -> RolloutResult:
        """The rollouts behind ``collision_rates``, with the engine's counters."""
        return rollout(self.sim, state, mu, weights, policies, self.horizon_decisions,
                       share=self.share, margin_m=margin_m, by_behaviour=by_behaviour,
                       gap_keeping=gap_keeping)

    def margin(self, position_std_m: NDArray[np.float64],
               ) -> NDArray[np.float64] | None:
        """Each target's collision margin [N] in the rollouts: k sigma of its estimated
        position (None: exact). Speed and desired-speed errors are not in it: the rollouts
        already start from the state given each sampled behaviour, and the desired speed
        tracks the readings."""
        if self.margin_sigmas <= 0.0 or not np.any(position_std_m):
            return None
        return self.margin_sigmas * position_std_m

    def conservative(self, belief: Belief, margin: NDArray[np.float64] | None,
                     unexplained: NDArray[np.bool_],
                     ) -> tuple[Belief, NDArray[np.float64] | None]:
        """The belief and margin [N] the rollouts use when the targets ``unexplained`` [N]
        leave the model: each of them keeps both behaviours (p(b) clipped into
        [p_min, 1 - p_min], p_min = ``planner.unexplained_min_probability`` raised to the
        support threshold; 0: the belief as it is), and its collision interval widens by
        ``planner.unexplained_margin_m``."""
        if not unexplained.any():
            return belief, margin
        lo = self.unexplained_min_p
        if lo > 0.0:
            p = belief.probabilities.copy()
            p[unexplained, 1] = np.clip(p[unexplained, 1], lo, 1.0 - lo)
            p[unexplained, 0] = 1.0 - p[unexplained, 1]
            belief = Belief(p, belief.support_threshold)
        if self.unexplained_margin_m > 0.0:
            margin = np.zeros(unexplained.size) if margin is None else margin.copy()
            margin[unexplained] += self.unexplained_margin_m
        return belief, margin

    def decide(self, state: SimState, belief: Belief, policies: Sequence[Policy],
               rng: np.random.Generator, position_std_m: NDArray[np.float64] | None = None,
               by_behaviour: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
               model_error: ModelErrorReport | None = None,
               ) -> PlannerDecision:
        """Algorithm 2, one decision: which of ``policies`` acts now from ``state`` (B=1).
        ``position_std_m`` [N]: how uncertain the targets' positions are (default exact); the
        rollouts' collision intervals widen by ``margin``.
        ``by_behaviour``: the targets' (d, v) given each behaviour (``rollouts.rollout``).
        ``model_error``: the estimator's model-error tests on the targets (default: none
        flagged); targets whose motion the model did not predict are planned for by
        ``conservative``, and the decision reports the verdict."""
        if not policies:
            raise ValueError("the planner needs at least one policy")
        if state.batch_size != 1:
            raise ValueError(f"decide() takes one environment, got {state.batch_size}")
        t0 = time.perf_counter()
        relevant = state.target_d_m[0] >= self.sim.table.clear_d_m
        margin = None if position_std_m is None else self.margin(position_std_m)
        report = ModelErrorReport.none(state.target_count) if model_error is None \
            else model_error
        # Only targets that can still reach the ego are planned for conservatively.
        unpredicted = report.unpredicted & relevant
        belief, margin = self.conservative(belief, margin, unpredicted)
        # The model in doubt: the rollouts also run with every target that can still reach
        # the ego keeping its gap, and each policy is judged by the worse of the two.
        keeping = relevant if self.unexplained_gap_keeping and unpredicted.any() else None
        mu, weights, enumerated = sample_configurations(belief, self.samples, rng, relevant)
        rates, clear, decisions = self._estimates(state, mu, weights, policies, margin,
                                                  by_behaviour, keeping)
        tied = rates <= rates.min() + _TIE
        if margin is not None and tied.sum() > 1 and rates.min() > 0.0:
            # Equally unsafe with the margin: the nominal rollouts (no margin) decide among
            # them, so that an allowance for uncertainty never hands control to the quicker
            # of two policies that only the allowance made equal.
            n_rates, n_clear, _ = self._estimates(state, mu, weights, policies, None,
                                                  by_behaviour, keeping)
            rates = np.where(tied, n_rates, rates)
            clear = np.where(tied, n_clear, clear)
        chosen = choose_policy(rates, clear, self.break_ties_by_progress)
        return PlannerDecision(chosen, rates, clear, belief, int(mu.shape[0]), enumerated,
                               decisions, time.perf_counter() - t0, report.detected,
                               report.max_score if model_error is not None else 0.0)

    def _estimates(self, state: SimState, mu: NDArray[np.int8], weights: NDArray[np.float64],
                   policies: Sequence[Policy], margin: NDArray[np.float64] | None,
                   by_behaviour: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
                   keeping: NDArray[np.bool_] | None,
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
        """Each policy's collision rate and expected decisions to clear the zone, and the
        longest rollout: under IDM, and with ``keeping`` (not None) the worse of IDM and the
        targets ``keeping`` their gap (per policy; its clearing time is the gap keepers' unless
        IDM's rate is the larger)."""
        idm = self.rollout(state, mu, weights, policies, margin, by_behaviour)
        rates, clear = idm.collision_rates(), idm.expected_clear_decisions()
        if keeping is None:
            return rates, clear, idm.decisions
        kept = self.rollout(state, mu, weights, policies, margin, by_behaviour, keeping)
        kept_rates = kept.collision_rates()
        idm_worse = rates > kept_rates
        return (np.where(idm_worse, rates, kept_rates),
                np.where(idm_worse, clear, kept.expected_clear_decisions()),
                max(idm.decisions, kept.decisions))


def choose_policy(collision_rate: NDArray[np.float64], clear_decisions: NDArray[np.float64],
                  break_ties_by_progress: bool) -> int:
    """The index of the policy with the lowest collision rate; among equal rates the one with
    the fewest expected decisions to clear the zone (if asked), then the first."""
    tied = np.flatnonzero(collision_rate <= float(collision_rate.min()) + _TIE)
    if break_ties_by_progress and tied.size > 1:
        soonest = clear_decisions[tied]
        tied = tied[soonest <= float(soonest.min()) + _TIE]
    return int(tied[0])

