"""The paper-literal setting: every choice the paper states, where the project's default differs.

``contingency-train --paper-literal`` and ``contingency-eval --paper-literal`` select it; each
departure and its measured effect is a row of ``docs/deviations.md``.

Training (Lecerf et al., §4 and appendix A):
- phi counts the ego's speed over the whole episode (the project: over the approach only);
- one discount factor for every learner (the project: a longer one for the contingency
  learners, whose penalty arrives only at an episode's end);
- one contingency policy, learned without and with replay-buffer initialisation (the project
  adds a second one with initialisation, pi2_rbinit);
- the final weights are kept (the project: the checkpoint selected on held-out
  training-distribution episodes).

Planner (§3.3 and appendix A.3-A.4):
- equally safe policies: the first listed, pi* (Algorithm 2's argmin; the project: the one that
  clears the conflict zone soonest);
- p(mu | tau) by the epsilon_v consistency filter (the project: Bayes with the sensor model);
- no widening of collision intervals by the estimate's uncertainty (no effect without noise).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

if TYPE_CHECKING:       # keeps this module free of torch for contingency-eval
    from .training.algorithm1 import TrainConfig

SCENARIO_OVERRIDES = (
    "planner.break_ties_by_progress=false",
    "belief.update=consistency",
    "planner.uncertainty_margin_sigmas=0",
)


PAPER_CONTINGENCY = ("pi1", "pi1_rbinit")   # one contingency policy, without and with init.


def training_config(config: TrainConfig) -> TrainConfig:
    """``config`` with the paper's training choices."""
    contingency = tuple(c for c in config.contingency if c in PAPER_CONTINGENCY)
    return dataclasses.replace(config, penalty_phase="episode", contingency=contingency,
                               contingency_gamma=config.gamma, selection_every=0)
