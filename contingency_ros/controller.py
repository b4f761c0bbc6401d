"""The hierarchical controller (H-control): belief p(mu | tau) + planner over a set of policies.

The same object drives offline evaluation and the ROS planner node, so both make the same
decisions from the same perceived states.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .belief import Belief, BeliefUpdate, update_belief
from .planner import ContingencyPlanner, PlannerDecision, Policy
from .simulator import SimState, Simulator


@dataclass(frozen=True)
class ControlStep:
    action: int                      # action index applied
    policy_index: int                # which policy it came from
    decision: PlannerDecision
    belief_update: BeliefUpdate | None   # None at the first decision of an episode


class HierarchicalController:
    """Algorithm 2 over a full episode: call ``reset`` at the episode start, then ``act`` on each
    perceived state (batch of 1); ``act`` returns the action of the policy the planner chose."""

    def __init__(self, sim: Simulator, policies: Sequence[Policy], rng: np.random.Generator,
                 planner: ContingencyPlanner | None = None) -> None:
        if not policies:
            raise ValueError("H-control needs at least one policy")
        self.sim = sim
        self.policies = list(policies)
        self.planner = planner if planner is not None else ContingencyPlanner(sim)
        self.rng = rng
        self._belief: Belief | None = None
        self._previous: SimState | None = None
        self._last_action = 0

    @property
    def belief(self) -> Belief | None:
        return self._belief

    def reset(self, target_count: int) -> None:
        self._belief = Belief.uniform(target_count)
        self._previous = None

    def act(self, seen: SimState, policies: Sequence[Policy] | None = None) -> ControlStep:
        """Update the belief with the newest perceived state, plan, and act.

        ``policies`` overrides the set for this decision (the ROS planner's set changes as
        policy nodes come and go); the first one is pi* and wins ties.
        """
        if self._belief is None:
            self.reset(seen.target_count)
        assert self._belief is not None
        pols = self.policies if policies is None else list(policies)
        update = None
        if self._previous is not None:
            update = update_belief(self.sim, self._belief, self._previous, self._last_action,
                                   seen)
            self._belief = update.belief
        decision = self.planner.decide(seen, self._belief, pols, self.rng)
        action = int(pols[decision.chosen](self.sim.observation(seen))[0])
        self._previous = seen.copy()
        self._last_action = action
        return ControlStep(action, decision.chosen, decision, update)

    def record_applied(self, action: int) -> None:
        """Tell the belief which action was really applied (if not the one ``act`` returned)."""
        self._last_action = int(action)
