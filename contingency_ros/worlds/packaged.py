"""The packaged world: the project's own simulator, built from the world scenario.

With the same scenario as the model this is exactly the world every earlier figure drove in;
with a world-only override (``contingency-eval --world-set``) the traffic behaves differently
from what the planner's model believes.
"""

from __future__ import annotations

from ..scenario import Scenario
from ..simulator import SimState, Simulator, StepOutcome
from .base import check_action, check_one_episode, current_state, one_action


class PackagedWorld:
    supports_own_driver = False

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.sim = Simulator(scenario)
        self._state: SimState | None = None

    @property
    def state(self) -> SimState:
        return current_state(self._state)

    def reset(self, initial: SimState, seed: int, episode: int) -> SimState:
        check_one_episode(initial)
        self._state = initial.copy()
        return self._state

    def step(self, action: int | None) -> StepOutcome:
        check_action(self.sim, action, self.supports_own_driver)
        assert action is not None
        return self.sim.step(self.state, one_action(action))

    def close(self) -> None:
        self._state = None
