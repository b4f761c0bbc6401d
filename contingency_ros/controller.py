"""The hierarchical controller (H-control): estimator + belief + planner over a set of policies.

It sees only what the sensors report (``perception.PerceivedScene``). The same object drives
offline evaluation and the ROS planner node, so both make the same decisions from the same
perceived scenes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .estimation import SceneEstimate, SceneEstimator
from .perception import PerceivedScene
from .planner import ContingencyPlanner, PlannerDecision, Policy
from .simulator import SimState, Simulator


@dataclass(frozen=True)
class ControlStep:
    action: int                      # action index applied
    policy_index: int                # which policy it came from
    decision: PlannerDecision
    estimate: SceneEstimate          # the model of the scene the planner rolled out from
    observation: NDArray[np.float32]  # [1, obs] of the estimate: what the chosen policy acted on


class HierarchicalController:
    """Algorithm 2 over a full episode: call ``reset`` at the episode start, then ``act`` on each
    perceived scene; ``act`` returns the action of the policy the planner chose, computed on
    the observation of the planner's estimate of the scene — the state its rollouts started
    from, so that the policy acts as it was planned to. With exact perception the estimate is
    the reading itself, bit for bit, and this is the observation the policy nodes see."""

    def __init__(self, sim: Simulator, policies: Sequence[Policy], rng: np.random.Generator,
                 planner: ContingencyPlanner | None = None,
                 estimator: SceneEstimator | None = None) -> None:
        if not policies:
            raise ValueError("H-control needs at least one policy")
        self.sim = sim
        self.policies = list(policies)
        self.planner = planner if planner is not None else ContingencyPlanner(sim)
        self.estimator = estimator if estimator is not None else SceneEstimator(sim)
        self.rng = rng

    @property
    def privileged(self) -> bool:
        return self.estimator.privileged

    def reset(self) -> None:
        self.estimator.reset()

    def act(self, scene: PerceivedScene, policies: Sequence[Policy] | None = None,
            truth: SimState | None = None) -> ControlStep:
        """Update the estimate with the newest scene, plan, and act.

        ``policies`` overrides the set for this decision (the ROS planner's set changes as
        policy nodes come and go); the first one is pi* and wins ties. ``truth`` is read only
        by a privileged estimator (the ablation).
        """
        pols = self.policies if policies is None else list(policies)
        estimate = self.estimator.update(scene, truth)
        # The privileged ablation is the planner without the boundary: no margin either.
        if self.privileged:
            decision = self.planner.decide(estimate.state, estimate.belief, pols, self.rng)
        else:
            decision = self.planner.decide(
                estimate.state, estimate.belief, pols, self.rng, estimate.d_std_m,
                (estimate.d_by_behaviour_m, estimate.v_by_behaviour_mps),
                estimate.model_error)
        observation = self.sim.observation(estimate.state)
        action = int(pols[decision.chosen](observation)[0])
        return ControlStep(action, decision.chosen, decision, estimate, observation)
