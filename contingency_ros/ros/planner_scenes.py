"""The planner's side of each perceived scene: which scenes and observations it takes
(``arbitration.SceneOrder``, ``arbitration.ObservationCheck``), the controller that plans on
them, and the decision waiting for its chosen node's action (``arbitration.CommandArbiter``).
A plain class: ``planner_node`` feeds it the messages and publishes what it returns.

For each scene the controller runs ``HierarchicalController.act`` (estimate of the hidden
state and belief update, then batched rollouts of every usable mirror; with none, the safe
fallback). It starts afresh at the first scene of each episode, with the sampling stream
``planner_rng(seed, episode)``: with the sim's seed, the stack in lockstep reproduces offline
H-control episode by episode.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np
from std_msgs.msg import Float32MultiArray

from contingency_msgs.msg import PerceivedScene

from ..controller import HierarchicalController
from ..episodes import episode_initial_state, planner_rng
from ..perception import Perception
from ..planner import ContingencyPlanner
from ..scenario import Scenario
from ..scripted import SafeFallbackPolicy
from ..simulator import Simulator
from .arbitration import CommandArbiter, ObservationCheck, Pending, Planned, SceneOrder
from .convert import MessageError, Scene, SceneCodec, parse_observation
from .diagnostics import ERROR
from .effects import Problem
from .registry import PolicyRecord


class ScenePlanner:
    """``take`` a scene, ``plan`` it over the usable policies, ``arbiter.open`` the result;
    observations go to ``on_observation``. ``clock``: monotonic seconds (when ``act``
    returned)."""

    def __init__(self, scenario: Scenario, samples: int, seed: int,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.sim = Simulator(scenario)
        self.codec = SceneCodec(scenario.ego.max_speed_mps)
        self.perception = Perception(self.sim)
        self.fallback = SafeFallbackPolicy(self.sim)
        self.controller = HierarchicalController(
            self.sim, [self.fallback], np.random.default_rng(0),
            ContingencyPlanner(self.sim, samples or None))
        self.seed = seed
        self.clock = clock
        self.order = SceneOrder()
        self._problems: list[Problem] = []
        self.observations = ObservationCheck(self._report)
        self.arbiter = CommandArbiter(self.observations)

    def _report(self, kind: str, text: str) -> None:
        self._problems.append(Problem(kind, text))

    def _drain(self) -> list[Problem]:
        out, self._problems = self._problems, []
        return out

    @property
    def episode(self) -> int | None:
        """The episode of the latest scene."""
        return self.order.episode

    def warm_up(self) -> None:
        """Compile and allocate before the first real decision (numba), then start afresh."""
        state = episode_initial_state(self.sim, 0, 0)
        rng = np.random.default_rng(0)
        self.controller.act(self.perception.sense(state, rng), policies=[self.fallback])
        self.sim.step(state, np.array([0]))
        self.controller.act(self.perception.sense(state, rng, 0, float(
            self.sim.accelerations_mps2[0])), policies=[self.fallback])
        self.controller.reset()

    def on_observation(self, msg: Float32MultiArray) -> list[Problem]:
        """An observation on the wire, checked against its scene's; the problems it raises."""
        try:
            label, obs = parse_observation(msg, self.sim.observation_size)
        except MessageError as exc:
            return [Problem("bad_observation", str(exc))]
        refused = self.observations.on_wire(label, obs, self.order.last_label)
        return [Problem.of(refused)] if refused is not None else self._drain()

    def take(self, msg: PerceivedScene) -> Scene | Problem:
        """The decoded scene, or why it is dropped. A scene of a later episode begins it: the
        controller starts afresh with ``planner_rng(seed, episode)``."""
        try:
            scene = self.codec.parse(msg)
        except MessageError as exc:
            return Problem("bad_scene", str(exc))
        refused = self.order.check(scene.label, scene.stamp_ns)
        if refused is not None:
            return Problem.of(refused)
        if self.order.begins_episode(scene.label):
            self.order.begin_episode(scene.label.episode)
            self.controller.reset()
            self.controller.rng = planner_rng(self.seed, scene.label.episode)
        return scene

    def plan(self, scene: Scene, received: float, records: Sequence[PolicyRecord],
             deadline_s: float) -> tuple[Pending, list[Problem]]:
        """Plan ``scene`` (arrived at ``received``) over ``records``, the usable policies in
        planning order; the decision to open (after ``arbiter.supersede``), waiting at most
        ``deadline_s`` for the chosen node's action, and the problems planning raised."""
        self.order.take(scene.label, scene.stamp_ns)
        used = [Planned.of(r) for r in records]
        policies = [r.mirror for r in records]
        step = self.controller.act(scene.scene, policies=policies or [self.fallback])
        self.observations.on_scene(scene.label, self.perception.observation(scene.scene))
        chosen = used[step.policy_index] if used else None
        pending = Pending(scene, received, received + deadline_s, step, used, chosen,
                          self.clock(), deadline_s)
        problems = self._drain()
        if chosen is None:
            problems.append(Problem("no_usable_policy", f"decision {scene.label}: no usable "
                                    "policy; safe fallback drives", ERROR))
        return pending, problems
