"""The world interface: what an episode needs from the place the ego drives in.

Every backend keeps its true state as a ``SimState`` of batch 1 in the world scenario's terms
(the ego's arc length and speed along its path; per target, its distance before the conflict
point, speed, desired speed and behaviour). That is the one form the perception boundary, the
recorder's ground truth and the markers read, whichever backend produced it; the planner and
the policies never read it.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..scenario import Scenario
from ..simulator import SimState, Simulator, StepOutcome

WORLDS = ("packaged", "sumo")


class WorldError(ValueError):
    """A world cannot be built or run (unknown name, missing backend, backend failure)."""


class World(Protocol):
    """One episode at a time, batch 1."""

    scenario: Scenario          # the world's scenario: geometry, timing, actions, perception
    sim: Simulator              # the world scenario's geometry, action set and observation

    @property
    def state(self) -> SimState:
        """The true state now (batch 1); consumers only read it."""
        ...

    def reset(self, initial: SimState, seed: int, episode: int) -> SimState:
        """Start an episode from the sampled configuration ``initial`` (batch 1) of episode
        ``episode`` of run ``seed`` (which seeds the backend's own randomness); returns the
        true state at decision 0."""
        ...

    def step(self, action: int | None) -> StepOutcome:
        """One decision with ego action index ``action``; ``None`` lets the backend's own
        driver drive the ego (only where ``supports_own_driver``)."""
        ...

    @property
    def supports_own_driver(self) -> bool:
        ...

    def close(self) -> None:
        ...


def check_action(sim: Simulator, action: int | None, own_driver: bool) -> None:
    if action is None:
        if not own_driver:
            raise WorldError("this world has no driver of its own for the ego: pass an action")
        return
    if not 0 <= int(action) < sim.n_actions:
        raise WorldError(f"action index {action} out of range [0, {sim.n_actions})")


def check_one_episode(initial: SimState) -> None:
    """A world's ``reset`` takes one episode (batch 1)."""
    if initial.batch_size != 1:
        raise WorldError(f"a world runs one episode at a time, got a batch of "
                         f"{initial.batch_size}")


def current_state(state: SimState | None) -> SimState:
    """A world's ``state``: the episode's, once ``reset`` started one."""
    if state is None:
        raise WorldError("the world has no episode yet: call reset first")
    return state


def make_world(name: str, scenario: Scenario) -> World:
    """The world backend ``name`` (one of ``WORLDS``) over ``scenario``."""
    if name == "packaged":
        from .packaged import PackagedWorld

        return PackagedWorld(scenario)
    if name == "sumo":
        from .sumo import SumoWorld  # imports libsumo; a missing install is a WorldError

        return SumoWorld(scenario)
    raise WorldError(f"unknown world '{name}'; known: {', '.join(WORLDS)}")


def one_action(action: int) -> np.ndarray:
    return np.array([int(action)], dtype=np.int64)
