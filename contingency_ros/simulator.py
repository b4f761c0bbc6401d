"""The vectorised left-turn simulator: one ``step`` for training, evaluation, planner rollouts
and the simulator node.

State is held as arrays over B independent environments (``SimState``); ``Simulator.step``
advances all of them by one decision (``decision_dt_s``) in ``physics_dt_s`` sub-steps, in place.
Targets are indexed front to back along their lane (index 0 is the one nearest to, or past, the
conflict point); car-following keeps that order.

Target longitudinal control is the Intelligent Driver Model towards the car ahead. Behaviour
b_i = 1 (aggressive) ignores the ego. Behaviour b_i = 0 (cooperative) lowers its desired speed to
``yield_speed_mps`` while the ego is approaching the conflict point — within
``ego_trigger_distance_m`` of it, not yet past the conflict zone, and moving at
``ego_min_speed_mps`` or more (an ego waiting before the zone is not taken as turning) — and the
target is between ``commit_distance_m`` and ``yield_range_m`` before the conflict point; its
speed never falls below ``yield_speed_mps``, so it never stops, even for an ego halted in its
lane.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from .dynamics import (
    observation_kernel,
    pack_observation_params,
    pack_step_params,
    step_kernel,
    yielding_kernel,
)
from .geometry import ConflictTable, EgoPath
from .scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

COOPERATIVE = 0
AGGRESSIVE = 1


@dataclass
class SimState:
    """Arrays over B environments and N targets. Mutated in place by ``Simulator.step``."""

    ego_s_m: FloatArray             # [B] arc length along the ego path
    ego_v_mps: FloatArray           # [B]
    target_d_m: FloatArray          # [B, N] distance before the conflict point (negative: past)
    target_v_mps: FloatArray        # [B, N]
    target_desired_v_mps: FloatArray  # [B, N] IDM desired speed
    behaviour: NDArray[np.int8]     # [B, N] 0 cooperative, 1 aggressive (hidden from the ego)
    decision_index: IntArray        # [B] decisions taken so far this episode
    score: FloatArray               # [B] sum of rewards so far

    def __post_init__(self) -> None:
        # The compiled kernel writes in place: an int array here would silently truncate.
        for name in ("ego_s_m", "ego_v_mps", "target_d_m", "target_v_mps",
                     "target_desired_v_mps", "score"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name), dtype=np.float64))
        self.behaviour = np.ascontiguousarray(self.behaviour, dtype=np.int8)
        self.decision_index = np.ascontiguousarray(self.decision_index, dtype=np.int64)
        b = self.ego_s_m.shape[0]
        if self.target_d_m.ndim != 2 or self.target_d_m.shape[0] != b:
            raise ValueError(f"target arrays must be [B={b}, N], got {self.target_d_m.shape}")
        for name in ("target_v_mps", "target_desired_v_mps", "behaviour"):
            if getattr(self, name).shape != self.target_d_m.shape:
                raise ValueError(f"{name} has shape {getattr(self, name).shape}, expected "
                                 f"{self.target_d_m.shape}")

    @property
    def batch_size(self) -> int:
        return int(self.ego_s_m.shape[0])

    @property
    def target_count(self) -> int:
        return int(self.target_d_m.shape[1])

    def copy(self) -> SimState:
        return SimState(**{f.name: getattr(self, f.name).copy() for f in fields(self)})

    def take(self, index: IntArray | BoolArray | slice) -> SimState:
        """The environments selected by ``index`` (a copy)."""
        return SimState(**{f.name: getattr(self, f.name)[index].copy() for f in fields(self)})

    def repeat(self, times: int) -> SimState:
        """Each environment repeated ``times`` times, consecutively (B -> B * times)."""
        return SimState(**{f.name: np.repeat(getattr(self, f.name), times, axis=0)
                           for f in fields(self)})

    def assign(self, index: IntArray | BoolArray, other: SimState) -> None:
        """Overwrite the environments at ``index`` with those of ``other``."""
        for f in fields(self):
            getattr(self, f.name)[index] = getattr(other, f.name)

    @staticmethod
    def concatenate(states: list[SimState]) -> SimState:
        return SimState(**{f.name: np.concatenate([getattr(s, f.name) for s in states], axis=0)
                           for f in fields(SimState)})


@dataclass(frozen=True)
class StepOutcome:
    """Result of one decision step for each environment, all [B]."""

    reward: FloatArray
    collided: BoolArray
    success: BoolArray
    terminated: BoolArray   # collided or success
    truncated: BoolArray    # episode limit reached without termination


class Simulator:
    """Dynamics, rewards and observations of the scenario, over batches of environments."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.path = EgoPath.from_scenario(scenario)
        self.table = ConflictTable.build(scenario)
        self.accelerations_mps2 = np.asarray(scenario.ego.accelerations_mps2, dtype=np.float64)
        self.n_actions = int(self.accelerations_mps2.size)
        self.observation_size = scenario.observation.size
        idm = scenario.targets.idm
        coop = scenario.targets.cooperative
        self.step_params = pack_step_params(
            table_ds=self.table.ds_m, substeps=scenario.timing.substeps,
            dt=scenario.timing.physics_dt_s, ego_v_max=scenario.ego.max_speed_mps,
            length=scenario.vehicles.length_m, conflict_s=self.path.conflict_s_m,
            zone_exit_s=self.table.zone_exit_s_m, coop_trigger=coop.ego_trigger_distance_m,
            coop_ego_min_speed=coop.ego_min_speed_mps,
            coop_range=coop.yield_range_m, coop_commit=coop.commit_distance_m,
            coop_speed=coop.yield_speed_mps, coop_decel=coop.yield_deceleration_mps2,
            idm_a=idm.max_acceleration_mps2,
            idm_b_sqrt2=2.0 * np.sqrt(idm.max_acceleration_mps2
                                      * idm.comfortable_deceleration_mps2),
            idm_b_max=idm.max_deceleration_mps2, idm_T=idm.time_headway_s,
            idm_s0=idm.minimum_gap_m, idm_delta=idm.acceleration_exponent,
            goal_s=self.path.goal_s_m, max_decisions=scenario.timing.max_decisions,
            reward_collision=scenario.reward.collision, reward_step=scenario.reward.step)
        obs = scenario.observation
        self.observation_params = pack_observation_params(
            clear_d=self.table.clear_d_m, conflict_s=self.path.conflict_s_m,
            ego_scale=obs.ego_progress_scale_m, speed_scale=obs.speed_scale_mps,
            distance_scale=obs.target_distance_scale_m, absent_d=obs.absent_target_distance_m,
            absent_v=scenario.targets.desired_speed_max_mps)

    # ----------------------------------------------------------------------------- episodes
    def sample_initial_state(self, rng: np.random.Generator, batch_size: int = 1,
                             behaviour: NDArray[np.integer] | None = None,
                             p_aggressive: float = 1.0,
                             target_count: int | None = None) -> SimState:
        """Initial states p(s_0): ego at the start of its path, a randomised stream of targets.

        ``behaviour`` [B, N] or [N] fixes mu; otherwise each b_i is aggressive with probability
        ``p_aggressive`` (1.0 = the training distribution).
        """
        sc = self.scenario
        t = sc.targets
        n = t.count if target_count is None else target_count
        desired = rng.uniform(t.desired_speed_min_mps, t.desired_speed_max_mps, (batch_size, n))
        first = rng.uniform(t.first_distance_min_m, t.first_distance_max_m, batch_size)
        headway = rng.uniform(t.time_headway_min_s, t.time_headway_max_s, (batch_size, n))
        spacing = headway * desired
        spacing[:, 0] = 0.0
        d = first[:, None] + np.cumsum(spacing, axis=1)
        if behaviour is None:
            b = (rng.random((batch_size, n)) < p_aggressive).astype(np.int8)
        else:
            b = np.broadcast_to(np.asarray(behaviour, dtype=np.int8), (batch_size, n)).copy()
        return SimState(
            ego_s_m=np.zeros(batch_size),
            ego_v_mps=np.full(batch_size, sc.ego.initial_speed_mps),
            target_d_m=d,
            target_v_mps=desired.copy(),
            target_desired_v_mps=desired,
            behaviour=b,
            decision_index=np.zeros(batch_size, dtype=np.int64),
            score=np.zeros(batch_size),
        )

    # ----------------------------------------------------------------------------- dynamics
    def cooperative_yielding(self, state: SimState) -> BoolArray:
        """[B, N] which cooperative targets are yielding to the ego right now."""
        out = np.empty(state.target_d_m.shape, dtype=bool)
        yielding_kernel(state.ego_s_m, state.ego_v_mps, state.target_d_m, state.behaviour, out,
                        self.step_params)
        return out

    def step(self, state: SimState, action: NDArray[np.integer],
             active: BoolArray | None = None) -> StepOutcome:
        """Advance every environment by one decision with action indices ``action`` [B].

        An environment that collides is frozen at the collision instant for the rest of the
        step. ``active`` [B] (default all) selects the environments to advance; the others are
        left untouched and report a zero reward and no event.
        """
        b = state.batch_size
        if active is None:
            act = np.ones(b, dtype=bool)
        else:
            act = np.asarray(active)
            if act.shape != (b,) or act.dtype != np.bool_:
                raise ValueError(f"active must be a bool array of shape ({b},), got "
                                 f"{act.dtype} {act.shape}")
        action = np.asarray(action)
        if action.shape != (b,) or not np.issubdtype(action.dtype, np.integer):
            raise ValueError(f"action must be integer indices of shape ({b},), got "
                             f"{action.dtype} {action.shape}")
        if b and (action.min() < 0 or action.max() >= self.n_actions):
            raise ValueError(f"action indices must be in [0, {self.n_actions}), got "
                             f"{action.min()}..{action.max()}")
        collided = np.empty(b, dtype=bool)
        success = np.empty(b, dtype=bool)
        truncated = np.empty(b, dtype=bool)
        reward = np.empty(b)
        step_kernel(
            state.ego_s_m, state.ego_v_mps, state.target_d_m, state.target_v_mps,
            state.target_desired_v_mps, state.behaviour, self.accelerations_mps2[action],
            act, collided, success, truncated, reward, state.decision_index, state.score,
            self.table.d_lo_m, self.table.d_hi_m, self.step_params)
        return StepOutcome(reward, collided, success, collided | success, truncated)

    # ------------------------------------------------------------------------- observations
    def observation(self, state: SimState) -> NDArray[np.float32]:
        """The policies' input [B, 2 + 2K]: ego progress to the conflict point and speed, then
        the K nearest targets not yet past the conflict zone as (distance, speed) pairs, nearest
        first; empty slots hold a far, fast target. Every feature is divided by its scale.
        ``observation.ObservationCodec`` encodes the same from arrays and decodes it back to
        metres and metres per second."""
        o = self.scenario.observation
        out = np.empty((state.batch_size, o.size), dtype=np.float32)
        observation_kernel(
            state.ego_s_m, state.ego_v_mps, state.target_d_m, state.target_v_mps, out,
            self.observation_params)
        return out

    def passed_intersection(self, state: SimState) -> BoolArray:
        """[B] the ego is past the conflict zone (x_ego > x_int of appendix A.2)."""
        return state.ego_s_m >= self.table.zone_exit_s_m
