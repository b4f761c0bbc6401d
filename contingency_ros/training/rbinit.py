"""Replay-buffer initialisation (paper §4.2, appendix A.2).

A contingency episode may start, with probability beta, from a state mapped back from an
observation sampled uniformly from pi*'s replay buffer among those where the ego has not passed
the intersection (x_ego < x_int), credited with the reward pi* had accumulated by then.

An observation holds the ego's progress and speed and the K nearest targets not yet past the
conflict zone; the rest of the scene is rebuilt: targets already past are placed well beyond the
conflict zone, and when every slot is filled (there may be more traffic behind) the remaining
targets are spawned behind the last observed one with the scenario's headways. Every target is
aggressive, as in training. "We're not assured to map back onto the exact same environment
state", as the paper says, but onto one that produces this observation.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..observation import ObservationCodec
from ..simulator import AGGRESSIVE, SimState, Simulator
from .replay import ReplayBuffer


def eligible_indices(sim: Simulator, buffer: ReplayBuffer) -> NDArray[np.int64]:
    """Buffer indices of observations with the ego not yet past the intersection."""
    ego_s = ObservationCodec.from_simulator(sim).ego_s_m(buffer.obs[:len(buffer)])
    return np.flatnonzero(ego_s < sim.table.zone_exit_s_m)


def state_from_observation(sim: Simulator, obs: NDArray[np.float32], decision_index: int,
                           score: float, rng: np.random.Generator) -> SimState:
    """A single-environment state whose observation is ``obs`` (up to float32 rounding)."""
    sc = sim.scenario
    o = sc.observation
    t = sc.targets
    n = t.count
    seen = ObservationCodec.from_simulator(sim).decode(np.asarray(obs)[None, :])
    ego_s, ego_v = seen.ego_s_m[0], seen.ego_speed_mps[0]
    # Real targets may be farther than an empty slot's distance: the mask, not the distance.
    present = seen.target_present[0]
    d_seen, v_seen = seen.target_distance_m[0, present], seen.target_speed_mps[0, present]
    k = int(d_seen.size)
    behind = n - k if k == o.targets_observed else 0
    past = n - k - behind
    d_past = sim.table.clear_d_m - 30.0 - 15.0 * np.arange(past)[::-1]     # front-most first
    v_past = np.full(past, t.desired_speed_max_mps)
    desired_behind = rng.uniform(t.desired_speed_min_mps, t.desired_speed_max_mps, behind)
    headway = rng.uniform(t.time_headway_min_s, t.time_headway_max_s, behind)
    last = d_seen[-1] if k else sim.table.clear_d_m
    d_behind = last + np.cumsum(np.maximum(headway * desired_behind,
                                           sc.vehicles.length_m + t.idm.minimum_gap_m))
    d = np.concatenate([d_past, d_seen, d_behind])
    v = np.concatenate([v_past, v_seen, desired_behind])
    desired = np.concatenate([v_past, np.clip(v_seen, t.desired_speed_min_mps,
                                              t.desired_speed_max_mps), desired_behind])
    return SimState(
        ego_s_m=np.array([ego_s]),
        ego_v_mps=np.array([ego_v]),
        target_d_m=d[None, :],
        target_v_mps=v[None, :],
        target_desired_v_mps=desired[None, :],
        behaviour=np.full((1, n), AGGRESSIVE, dtype=np.int8),
        decision_index=np.array([decision_index], dtype=np.int64),
        score=np.array([score], dtype=np.float64),
    )


def sample_initial_state(sim: Simulator, buffer: ReplayBuffer,
                         rng: np.random.Generator) -> SimState | None:
    """p(s~_pi*): a state from pi*'s buffer before the intersection, or None if there is none."""
    idx = eligible_indices(sim, buffer)
    if idx.size == 0:
        return None
    i = int(idx[rng.integers(0, idx.size)])
    return state_from_observation(sim, buffer.obs[i], int(buffer.decision_index[i]),
                                  float(buffer.score_before[i]), rng)
