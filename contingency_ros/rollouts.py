"""The planner's rollout engine: every policy under every configuration mu, all at once.

Rollouts from one state that differ only in mu (or in the policy) follow the same physical
trajectory until a hidden behaviour makes a difference, which happens only when a cooperative
driver's yield condition or speed floor comes into play (``dynamics.advance_env`` reports which
targets that happened to). The engine exploits that, exactly:

* configurations are merged when equal (their weights add) and sorted with the nearest target
  most significant, so rollouts that still share a physical state sit next to each other;
* a row whose physical state and action equal those of the row simulated just before it, and
  whose behaviours agree with that row's on every target its decision was sensitive to,
  copies its result instead of simulating;
* each policy is called once per decision on its distinct observations only (a policy is a
  deterministic function of the observation, so equal rows get equal actions).

Finished rollouts (collided, past the conflict zone, or at the episode limit) leave the batch;
the remaining rows are compacted in place, in order.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from .dynamics import P_MAX_DECISIONS, advance_env, observe_env
from .simulator import SimState, Simulator

Policy = Callable[[NDArray[np.float32]], NDArray[np.integer]]
"""A policy maps a batch of observations [B, obs] to action indices [B]; it must be a
deterministic function of the observation."""


@dataclass(frozen=True)
class RolloutResult:
    configurations: NDArray[np.int8]     # [S, N] the mu rolled out (distinct, sorted, if shared)
    weights: NDArray[np.float64]         # [S] their summed weights
    collided: NDArray[np.bool_]          # [P, S] C(pi, mu)
    clear_decisions: NDArray[np.int64]   # [P, S] decisions until the ego cleared the conflict
    #                                      zone; the horizon if it collided or never cleared it
    decisions: int                       # decisions simulated (longest rollout)
    simulated_rows: int                  # row-decisions the simulator actually computed
    shared_rows: int                     # row-decisions copied from an identical neighbour
    policy_rows: int                     # observations the policies were called on

    def collision_rates(self) -> NDArray[np.float64]:
        """Weighted collision rate [P], clipped against float round-off past 1."""
        return np.clip(self._weighted_mean(self.collided), 0.0, 1.0)

    def expected_clear_decisions(self) -> NDArray[np.float64]:
        """Weighted mean [P] of ``clear_decisions``: how soon each policy gets the ego past
        the conflict zone (a rollout that collides or never clears it counts the horizon)."""
        return self._weighted_mean(self.clear_decisions)

    def _weighted_mean(self, per_rollout: NDArray[np.generic]) -> NDArray[np.float64]:
        """[P] mean over the configurations of a [P, S] array, with their weights."""
        return per_rollout.astype(np.float64) @ self.weights / self.weights.sum()


def merge_configurations(mu: NDArray[np.int8], weights: NDArray[np.float64],
                         ) -> tuple[NDArray[np.int8], NDArray[np.float64]]:
    """Distinct rows of ``mu`` [S, N], lexicographically sorted (target 0 most significant),
    each with the sum of its weights."""
    if mu.ndim != 2 or weights.shape != (mu.shape[0],):
        raise ValueError(f"mu must be [S, N] with weights [S], got {mu.shape} and "
                         f"{weights.shape}")
    if mu.shape[0] == 0:
        raise ValueError("no configurations to roll out")
    mu = np.asarray(mu, dtype=np.int8)
    if mu.size and (mu.min() < 0 or mu.max() > 1):
        raise ValueError(f"mu holds behaviours 0 (cooperative) or 1 (aggressive), got values "
                         f"{mu.min()}..{mu.max()}")
    n = mu.shape[1]
    if n <= 62:
        # One integer per row, target 0 the most significant bit: sorting integers is much
        # cheaper than sorting rows, and gives the same order.
        codes = (mu.astype(np.int64) << np.arange(n - 1, -1, -1, dtype=np.int64)).sum(axis=1)
        _, first, inverse = np.unique(codes, return_index=True, return_inverse=True)
        unique = mu[first]
    else:
        unique, inverse = np.unique(mu, axis=0, return_inverse=True)
    summed = np.bincount(inverse.reshape(-1), weights=weights,
                         minlength=unique.shape[0]).astype(np.float64)
    return np.ascontiguousarray(unique), summed


def rollout(sim: Simulator, state: SimState, mu: NDArray[np.int8],
            weights: NDArray[np.float64], policies: Sequence[Policy], horizon_decisions: int,
            share: bool = True,
            margin_m: NDArray[np.float64] | None = None,
            by_behaviour: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
            gap_keeping: NDArray[np.bool_] | None = None,
            ) -> RolloutResult:
    """Roll every policy out from ``state`` (B = 1) under every configuration ``mu`` [S, N]
    for at most ``horizon_decisions`` decisions. ``share=False`` rolls every configuration out
    on its own, duplicates included, and calls the policies on every observation: the same
    estimates, for tests and benchmarks. ``margin_m`` [N] (default none) widens each
    target's collision interval by that many metres at each end in every rollout: the
    planner's allowance for what it does not know exactly of the targets' positions.
    ``by_behaviour`` = (d [N, 2], v [N, 2]): each target's position and speed given each
    behaviour, which a rollout then starts from under its configuration's behaviours (the rows
    still share work exactly where their states agree). ``gap_keeping`` [N] (default none):
    targets that brake for their leader only inside IDM's desired gap (``dynamics.advance_env``).
    """
    if state.batch_size != 1:
        raise ValueError(f"rollouts start from one environment, got {state.batch_size}")
    if mu.ndim != 2 or mu.shape[1] != state.target_count:
        raise ValueError(f"mu must be [S, {state.target_count}], got {mu.shape}")
    if share:
        configs, w = merge_configurations(mu, np.asarray(weights, dtype=np.float64))
    else:
        configs, w = np.ascontiguousarray(mu, dtype=np.int8), np.asarray(weights, np.float64)
    n_pol, n_cfg = len(policies), configs.shape[0]
    total = n_pol * n_cfg
    batch = state.repeat(total)
    batch.behaviour[:] = np.tile(configs, (n_pol, 1))
    if by_behaviour is not None:
        d_b, v_b = by_behaviour
        if d_b.shape != (state.target_count, 2) or v_b.shape != d_b.shape:
            raise ValueError(f"by_behaviour must be two [{state.target_count}, 2] arrays, got "
                             f"{d_b.shape} and {v_b.shape}")
        cols = np.arange(state.target_count)[None, :]
        batch.target_d_m[:] = d_b[cols, batch.behaviour]
        batch.target_v_mps[:] = v_b[cols, batch.behaviour]
    rollout_id = np.arange(total, dtype=np.int64)
    collided = np.zeros(total, dtype=np.bool_)
    clear_decisions = np.full(total, horizon_decisions, dtype=np.int64)
    unique_obs = np.empty((total, sim.observation_size), dtype=np.float32)
    unique_index = np.empty(total, dtype=np.int64)
    unique_policy = np.empty(total, dtype=np.int64)
    unique_action = np.empty(total, dtype=np.int64)
    counts = np.zeros(2, dtype=np.int64)         # simulated, shared
    if margin_m is None:
        margin = np.zeros(state.target_count)
    else:
        margin = np.ascontiguousarray(margin_m, dtype=np.float64)
        if margin.shape != (state.target_count,):
            raise ValueError(f"margin_m must be [{state.target_count}] metres, got "
                             f"{margin.shape}")
    keeping = np.zeros(state.target_count)
    if gap_keeping is not None:
        if np.shape(gap_keeping) != (state.target_count,):
            raise ValueError(f"gap_keeping must be [{state.target_count}] flags, got "
                             f"{np.shape(gap_keeping)}")
        keeping[np.asarray(gap_keeping, dtype=bool)] = 1.0
    write_actions = [_action_writer(policy, sim.n_actions) for policy in policies]
    bounds = np.empty(n_pol + 1, dtype=np.int64)
    n, steps, policy_rows = total, 0, 0
    while steps < horizon_decisions and n:
        n_unique = observe_distinct(
            n, batch.ego_s_m, batch.ego_v_mps, batch.target_d_m, batch.target_v_mps,
            rollout_id, n_cfg, unique_obs, unique_index, unique_policy, sim.observation_params,
            share, bounds)
        for p, write in enumerate(write_actions):
            lo, hi = bounds[p], bounds[p + 1]
            if hi > lo:
                write(unique_obs[lo:hi], unique_action[lo:hi])
        policy_rows += n_unique
        n = advance_rollouts(
            n, batch.ego_s_m, batch.ego_v_mps, batch.target_d_m, batch.target_v_mps,
            batch.target_desired_v_mps, batch.behaviour, batch.decision_index, rollout_id,
            unique_index, unique_action, sim.accelerations_mps2, collided, clear_decisions,
            steps + 1, sim.table.d_lo_m, sim.table.d_hi_m, sim.step_params,
            sim.table.zone_exit_s_m, share, counts, margin, keeping)
        steps += 1
    return RolloutResult(configs, w, collided.reshape(n_pol, n_cfg),
                         clear_decisions.reshape(n_pol, n_cfg), steps, int(counts[0]),
                         int(counts[1]), policy_rows)


ActionWriter = Callable[[NDArray[np.float32], NDArray[np.int64]], None]


def _action_writer(policy: Policy, n_actions: int) -> ActionWriter:
    """How the engine gets a policy's actions for a batch of observations into its action
    buffer: a policy that offers ``actions_into(obs, out)`` and declares ``n_actions`` equal to
    the simulator's writes them itself (no copy, and its argmax is in range by construction);
    any other callable is called and its answer checked (shape, integer type, range)."""
    into = getattr(policy, "actions_into", None)
    if into is not None and getattr(policy, "n_actions", None) == n_actions:
        return into

    def checked(obs: NDArray[np.float32], out: NDArray[np.int64]) -> None:
        actions = np.asarray(policy(obs))
        if actions.shape != out.shape or actions.dtype.kind not in "iu":
            raise ValueError(f"a policy must return integer actions of shape "
                             f"{out.shape}, got {actions.dtype} {actions.shape}")
        _check_action_range(actions, n_actions)
        out[:] = actions
    return checked


def _check_action_range(actions: NDArray[np.integer], n_actions: int) -> None:
    if not _actions_in_range(actions, n_actions):
        raise ValueError(f"action indices must be in [0, {n_actions}), got "
                         f"{actions.min()}..{actions.max()}")


@numba.njit(cache=True, nogil=True)
def _actions_in_range(actions: np.ndarray, n_actions: int) -> bool:
    for a in actions:
        if a < 0 or a >= n_actions:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def observe_distinct(
    n: int, ego_s: np.ndarray, ego_v: np.ndarray, tgt_d: np.ndarray, tgt_v: np.ndarray,
    rollout_id: np.ndarray, n_cfg: int,
    unique_obs: np.ndarray,        # [R, obs] out: distinct observations, grouped by policy
    unique_index: np.ndarray,      # [R] out: row -> its observation in unique_obs
    unique_policy: np.ndarray,     # [R] out: policy of each distinct observation
    obs_params: np.ndarray, share: bool,
    bounds: np.ndarray,            # [P + 1] out: policy p owns rows [bounds[p], bounds[p+1])
) -> int:
    """Observations of the first ``n`` rows; a row equal to the previous distinct one of the
    same policy is not repeated. Returns how many distinct observations were written (rows
    are in policy order, so each policy's observations are one slice)."""
    u = 0
    width = unique_obs.shape[1]
    for j in range(n):
        p = rollout_id[j] // n_cfg
        observe_env(j, ego_s, ego_v, tgt_d, tgt_v, unique_obs, u, obs_params)
        same = share and u > 0 and unique_policy[u - 1] == p
        if same:
            for c in range(width):
                if unique_obs[u, c] != unique_obs[u - 1, c]:
                    same = False
                    break
        if same:
            unique_index[j] = u - 1
        else:
            unique_policy[u] = p
            unique_index[j] = u
            u += 1
    k = 0
    for p in range(bounds.shape[0]):
        while k < u and unique_policy[k] < p:
            k += 1
        bounds[p] = k
    return u


@numba.njit(cache=True, nogil=True)
def advance_rollouts(
    n: int, ego_s: np.ndarray, ego_v: np.ndarray, tgt_d: np.ndarray, tgt_v: np.ndarray,
    tgt_v_desired: np.ndarray, behaviour: np.ndarray, decision_index: np.ndarray,
    rollout_id: np.ndarray, unique_index: np.ndarray, unique_action: np.ndarray,
    accelerations: np.ndarray, collided: np.ndarray, clear_decisions: np.ndarray, step: int,
    table_lo: np.ndarray, table_hi: np.ndarray, params: np.ndarray, zone_exit_s: float,
    share: bool, counts: np.ndarray,
    margin: np.ndarray,            # [N] m widening each target's collision interval, this step
    gap_keeping: np.ndarray,       # [N] > 0: the target keeps its speed outside the desired gap
) -> int:
    """One decision of the first ``n`` rows; returns how many are still running, compacted to
    the front in order. ``collided[rollout_id]`` is set for rows that collide, and
    ``clear_decisions[rollout_id] = step`` for rows whose ego leaves the conflict zone."""
    max_decisions = params[P_MAX_DECISIONS]
    n_tgt = tgt_d.shape[1]
    acc = np.empty(n_tgt)
    sensitive = np.zeros(n_tgt, dtype=np.bool_)
    # The last simulated row: its state before and after the decision, action, outcome, and
    # the targets whose behaviour its decision depended on.
    pre = np.empty(2 + 2 * n_tgt)
    post = np.empty(2 + 2 * n_tgt)
    last_behaviour = np.empty(n_tgt, dtype=np.int8)
    last_action = -1
    last_collided = False
    w = 0
    for j in range(n):
        action = unique_action[unique_index[j]]
        reuse = share and action == last_action and ego_s[j] == pre[0] and ego_v[j] == pre[1]
        if reuse:
            for i in range(n_tgt):
                if tgt_d[j, i] != pre[2 + i] or tgt_v[j, i] != pre[2 + n_tgt + i] or (
                        sensitive[i] and behaviour[j, i] != last_behaviour[i]):
                    reuse = False
                    break
        if reuse:
            ego_s[j] = post[0]
            ego_v[j] = post[1]
            for i in range(n_tgt):
                tgt_d[j, i] = post[2 + i]
                tgt_v[j, i] = post[2 + n_tgt + i]
            hit = last_collided
            counts[1] += 1
        else:
            pre[0] = ego_s[j]
            pre[1] = ego_v[j]
            for i in range(n_tgt):
                pre[2 + i] = tgt_d[j, i]
                pre[2 + n_tgt + i] = tgt_v[j, i]
            hit = advance_env(j, ego_s, ego_v, tgt_d, tgt_v, tgt_v_desired, behaviour,
                                accelerations[action], table_lo, table_hi, params, acc,
                                sensitive, margin, gap_keeping)
            for i in range(n_tgt):
                last_behaviour[i] = behaviour[j, i]
            post[0] = ego_s[j]
            post[1] = ego_v[j]
            for i in range(n_tgt):
                post[2 + i] = tgt_d[j, i]
                post[2 + n_tgt + i] = tgt_v[j, i]
            last_action = action
            last_collided = hit
            counts[0] += 1
        decision_index[j] += 1
        if hit:
            collided[rollout_id[j]] = True
            continue
        if ego_s[j] >= zone_exit_s:
            clear_decisions[rollout_id[j]] = step
            continue
        if decision_index[j] >= max_decisions:
            continue
        if w != j:
            ego_s[w] = ego_s[j]
            ego_v[w] = ego_v[j]
            decision_index[w] = decision_index[j]
            rollout_id[w] = rollout_id[j]
            for i in range(n_tgt):
                tgt_d[w, i] = tgt_d[j, i]
                tgt_v[w, i] = tgt_v[j, i]
                tgt_v_desired[w, i] = tgt_v_desired[j, i]
                behaviour[w, i] = behaviour[j, i]
        w += 1
    return w
