"""The POMCP baseline: pomdp-py's POMCP (Silver & Veness 2010) planning the ego's acceleration
over the hidden behaviours.

* States (``TurnState``) are the project's simulator states (batch of 1) with every target's
  behaviour set; the generative model is ``Simulator.step`` of the planner's model
  (``TurnTransitionModel``), one decision per step, rewards from the scenario's ``reward``
  section (``TurnRewardModel``). Collision, success and the episode limit are absorbing, with
  reward 0 after them.
* Observations (``TurnObservation``) are the policies' observation of the next state, rounded
  to 1e-3: the model is deterministic given the behaviours, so the branches of the tree are
  the distinct outcomes the sampled behaviours lead to.
* Actions (``TurnAction``) are the scenario's acceleration set.
* The root's particles are drawn at every decision from the estimator's belief exactly as
  H-control's planner draws its configurations (``ContingencyPlanner.conservative`` and
  ``belief.sample_configurations`` with the planner's M and stream), each configuration
  repeated in proportion to its weight, from the estimate's state given each behaviour
  (``SceneEstimate.d_by_behaviour_m``). The tree is rebuilt from them at each decision.
* max_depth is the planner's rollout horizon (``planner.horizon_decisions``); the discount
  is 1 (the episode's score is the undiscounted sum of rewards); rollouts follow pi* greedily
  (``PiStarRollout``; docs/baselines.md says why).

pomdp-py draws from Python's ``random`` module (the particles, ties): ``reset_stream`` seeds
it from the episode's planner stream, so an episode replays the same.
"""

from __future__ import annotations

import random
from collections.abc import Sequence

import numpy as np
import pomdp_py
from numpy.typing import NDArray

from ..belief import sample_configurations
from ..estimation import SceneEstimate, SceneEstimator
from ..perception import PerceivedScene
from ..planner import ContingencyPlanner, Policy
from ..simulator import SimState, Simulator
from . import PomcpParams

_OBS_DECIMALS = 3       # observation features are rounded to this many decimals


class TurnAction(pomdp_py.Action):
    """Action index ``index`` of the scenario's acceleration set."""

    def __init__(self, index: int, accel_mps2: float) -> None:
        self.index = index
        self.accel_mps2 = accel_mps2
        self.name = f"a{index}({accel_mps2:+g} m/s^2)"

    def __hash__(self) -> int:
        return hash(self.index)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, TurnAction) and other.index == self.index

    def __repr__(self) -> str:
        return self.name


class TurnObservation(pomdp_py.Observation):
    """What the ego sees after a step: the rounded policy observation, or the episode's end."""

    def __init__(self, key: bytes) -> None:
        self.key = key

    def __hash__(self) -> int:
        return hash(self.key)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, TurnObservation) and other.key == self.key


class TurnState(pomdp_py.State):
    """A simulator state of batch 1 (behaviours set), with what the step into it produced:
    its reward, whether the episode ended, the policy observation and its rounded key.
    Two states are equal when their arrays are (``state_key``: compared as bytes, since
    pomdp-py compares particles often)."""

    def __init__(self, sim_state: SimState, observation: NDArray[np.float32], reward: float,
                 terminal: bool) -> None:
        self.sim_state = sim_state
        self.observation = observation
        self.reward = reward
        self.terminal = terminal
        self.key = b"end" if terminal else np.round(observation, _OBS_DECIMALS).tobytes()
        s = sim_state
        self.state_key = b"".join(a.tobytes() for a in (
            s.ego_s_m, s.ego_v_mps, s.target_d_m, s.target_v_mps, s.target_desired_v_mps,
            s.behaviour, s.decision_index)) + (b"T" if terminal else b"")

    def __hash__(self) -> int:
        return hash(self.state_key)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, TurnState) and other.state_key == self.state_key


class TurnTransitionModel(pomdp_py.TransitionModel):
    """One decision of the planner's model from a state; deterministic."""

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim

    def sample(self, state: TurnState, action: TurnAction) -> TurnState:
        if state.terminal:
            return state
        nxt = state.sim_state.copy()
        out = self.sim.step(nxt, np.array([action.index], dtype=np.int64))
        return TurnState(nxt, self.sim.observation(nxt), float(out.reward[0]),
                         bool(out.terminated[0] or out.truncated[0]))


class TurnObservationModel(pomdp_py.ObservationModel):
    def sample(self, next_state: TurnState, action: TurnAction) -> TurnObservation:
        return TurnObservation(next_state.key)


class TurnRewardModel(pomdp_py.RewardModel):
    """The scenario's reward of the step (``reward.step``, ``reward.collision``); 0 once the
    episode has ended."""

    def sample(self, state: TurnState, action: TurnAction, next_state: TurnState) -> float:
        return 0.0 if state.terminal else next_state.reward


class PiStarRollout(pomdp_py.RolloutPolicy):
    """The agent's policy model: every action is always available; rollouts act as pi*
    greedily on the state's observation."""

    def __init__(self, actions: Sequence[TurnAction], pi_star: Policy) -> None:
        self.actions = list(actions)
        self.pi_star = pi_star

    def get_all_actions(self, state: TurnState | None = None,
                        history: tuple[object, ...] | None = None) -> list[TurnAction]:
        return self.actions

    def rollout(self, state: TurnState, history: tuple[object, ...] | None = None,
                ) -> TurnAction:
        if state.terminal:
            return self.actions[0]
        return self.actions[int(self.pi_star(state.observation)[0])]


class PomcpController:
    """POMCP over one episode: ``reset`` at its start, ``act`` on each perceived scene."""

    def __init__(self, sim: Simulator, pi_star: Policy, params: PomcpParams | None = None,
                 planner: ContingencyPlanner | None = None,
                 estimator: SceneEstimator | None = None,
                 rng: np.random.Generator | None = None) -> None:
        self.sim = sim
        self.params = PomcpParams() if params is None else params
        self.planner = planner if planner is not None else ContingencyPlanner(sim)
        self.estimator = estimator if estimator is not None else SceneEstimator(sim)
        self.particles = (self.planner.samples if self.params.particles is None
                          else self.params.particles)
        self.max_depth = self.planner.horizon_decisions
        self.actions = [TurnAction(i, float(a)) for i, a in enumerate(sim.accelerations_mps2)]
        self.policy_model = PiStarRollout(self.actions, pi_star)
        self.transition = TurnTransitionModel(sim)
        self.observation_model = TurnObservationModel()
        self.reward_model = TurnRewardModel()
        self.rng = np.random.default_rng(0) if rng is None else rng
        self.last_num_sims = 0
        self.last_tree: object | None = None     # the root VNode of the last decision

    def reset_stream(self, episode: int, rng: np.random.Generator) -> None:
        """The sampling stream of an episode (``planner_rng``), and Python's ``random``,
        which pomdp-py draws from, seeded from it."""
        self.rng = rng
        random.seed(int(rng.integers(2 ** 63)))

    def reset(self) -> None:
        self.estimator.reset()

    def root_particles(self, estimate: SceneEstimate) -> list[TurnState]:
        """``self.particles`` states from the estimate, behaviours drawn as the planner
        draws its configurations (each distinct one repeated in proportion to its weight)."""
        state = estimate.state
        relevant = state.target_d_m[0] >= self.sim.table.clear_d_m
        belief, _ = self.planner.conservative(estimate.belief, None,
                                              estimate.model_error.unpredicted & relevant)
        mu, weights, _ = sample_configurations(belief, self.planner.samples, self.rng,
                                               relevant)
        pick = self.rng.choice(mu.shape[0], size=self.particles, p=weights / weights.sum())
        cols = np.arange(state.target_count)
        out: list[TurnState] = []
        cache: dict[int, TurnState] = {}
        for j in pick.tolist():
            if j not in cache:
                s = state.copy()
                s.behaviour[0] = mu[j]
                s.target_d_m[0] = estimate.d_by_behaviour_m[cols, mu[j]]
                s.target_v_mps[0] = estimate.v_by_behaviour_mps[cols, mu[j]]
                cache[j] = TurnState(s, self.sim.observation(s), 0.0, False)
            out.append(cache[j])
        return out

    def plan(self, estimate: SceneEstimate) -> int:
        """One POMCP search from the estimate; the action index with the best value."""
        agent = pomdp_py.Agent(pomdp_py.Particles(self.root_particles(estimate)),
                               self.policy_model, self.transition, self.observation_model,
                               self.reward_model)
        p = self.params
        pomcp = pomdp_py.POMCP(max_depth=self.max_depth,
                               num_sims=p.sims,
                               planning_time=-1.0 if p.time_s is None else p.time_s,
                               discount_factor=1.0, exploration_const=p.exploration_const,
                               rollout_policy=self.policy_model)
        action = pomcp.plan(agent)
        self.last_num_sims = int(pomcp.last_num_sims)
        self.last_tree = agent.tree
        return int(action.index)

    def act(self, scene: PerceivedScene) -> int:
        return self.plan(self.estimator.update(scene))
