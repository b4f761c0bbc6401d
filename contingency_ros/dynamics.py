"""The compiled inner loop of ``Simulator.step``: one decision of ego and target dynamics with
collision detection, for every active environment of a batch.

One fused loop (numba, cached on disk) instead of ~40 numpy calls per physics sub-step: the
planner steps hundreds of rollouts dozens of times per decision, and numpy's per-call overhead
on arrays this small was 1.2 ms per step for 400 environments. The model is documented in
``simulator.py``; this file only computes it.
"""

from __future__ import annotations

import numba
import numpy as np

STEP_PARAMS = (
    "table_ds", "substeps", "dt", "ego_v_max", "length", "conflict_s", "zone_exit_s",
    "coop_trigger", "coop_ego_min_speed", "coop_range", "coop_commit", "coop_speed",
    "coop_decel", "idm_a",
    "idm_b_sqrt2", "idm_b_max", "idm_T", "idm_s0", "idm_delta",
    "goal_s", "max_decisions", "reward_collision", "reward_step",
)


def pack_step_params(**values: float) -> np.ndarray:
    """The kernel's constants as one float64 array, in ``STEP_PARAMS`` order (one argument
    instead of eighteen keeps the per-call overhead down)."""
    return _pack("step", STEP_PARAMS, values)


OBSERVATION_PARAMS = ("clear_d", "conflict_s", "ego_scale", "speed_scale", "distance_scale",
                      "absent_d", "absent_v")


def pack_observation_params(**values: float) -> np.ndarray:
    """The observation's constants as one float64 array, in ``OBSERVATION_PARAMS`` order."""
    return _pack("observation", OBSERVATION_PARAMS, values)


def _pack(what: str, order: tuple[str, ...], values: dict[str, float]) -> np.ndarray:
    missing = set(order) - set(values)
    extra = set(values) - set(order)
    if missing or extra:
        raise ValueError(f"{what} params: missing {sorted(missing)}, unknown {sorted(extra)}")
    return np.array([float(values[k]) for k in order])


@numba.njit(cache=True, nogil=True, inline="always")
def ego_approaches(s: float, v: float, params: np.ndarray) -> bool:
    """"The ego approaches the intersection", as a cooperative driver sees it: within the
    trigger distance of the conflict point, not yet past the zone, and moving at least the
    speed floor."""
    conflict_s, zone_exit_s, coop_trigger, coop_ego_min_speed = (
        params[5], params[6], params[7], params[8])
    return (conflict_s - s <= coop_trigger) and (s < zone_exit_s) and (v >= coop_ego_min_speed)


@numba.njit(cache=True, nogil=True, inline="always")
def in_yield_window(d: float, params: np.ndarray) -> bool:
    """A target at distance ``d`` yields (if cooperative and the ego approaches): nearer than
    the yield range and not yet committed."""
    coop_range, coop_commit = params[9], params[10]
    return d > coop_commit and d < coop_range


@numba.njit(cache=True, nogil=True)
def yielding_kernel(
    ego_s: np.ndarray, ego_v: np.ndarray, tgt_d: np.ndarray, behaviour: np.ndarray,
    out: np.ndarray,                                 # [B, N] bool out
    params: np.ndarray,                              # see ``pack_step_params``
) -> None:
    """Which cooperative targets yield to the ego in the given state (``advance_env``'s
    condition, evaluated outside a step: drawing, tests)."""
    for b in range(tgt_d.shape[0]):
        approaching = ego_approaches(ego_s[b], ego_v[b], params)
        for i in range(tgt_d.shape[1]):
            out[b, i] = approaching and behaviour[b, i] == 0 and in_yield_window(tgt_d[b, i],
                                                                                 params)


@numba.njit(cache=True, nogil=True, inline="always")
def advance_env(
    b: int, ego_s: np.ndarray, ego_v: np.ndarray, tgt_d: np.ndarray, tgt_v: np.ndarray,
    tgt_v_desired: np.ndarray, behaviour: np.ndarray, ego_accel: float,
    table_lo: np.ndarray, table_hi: np.ndarray, params: np.ndarray,
    acc: np.ndarray,                                  # [N] scratch
    sensitive: np.ndarray,                            # [N] bool out
) -> bool:
    """One decision (``substeps`` physics sub-steps) of environment ``b``, in place; a collided
    environment is frozen at the collision instant. Returns whether the ego collided.

    ``sensitive[i]``: at some sub-step target i's behaviour changed, or would have changed, its
    motion (a cooperative driver's yield condition held, or its speed floor bit). The decision
    is the same for every assignment of behaviours that agrees on the sensitive targets: the
    planner's rollouts that differ only there share it (``rollouts.py``)."""
    (table_ds, substeps_f, dt, ego_v_max, length, coop_speed, coop_decel, idm_a, idm_b_sqrt2,
     idm_b_max, idm_T, idm_s0, idm_delta) = (
        params[0], params[1], params[2], params[3], params[4], params[11], params[12],
        params[13], params[14], params[15], params[16], params[17], params[18])
    substeps = int(substeps_f)
    n_tgt = tgt_d.shape[1]
    n_cells = table_lo.shape[0]
    delta_is_4 = idm_delta == 4.0
    for i in range(n_tgt):
        sensitive[i] = False
    for _ in range(substeps):
        # Ego: constant acceleration over the sub-step, speed clipped to [0, v_max].
        v0 = ego_v[b]
        v1 = v0 + ego_accel * dt
        if v1 < 0.0:
            v1 = 0.0
        elif v1 > ego_v_max:
            v1 = ego_v_max
        s = ego_s[b] + 0.5 * (v0 + v1) * dt
        ego_s[b] = s
        ego_v[b] = v1
        approaching = ego_approaches(s, v1, params)
        # Targets: IDM accelerations from the current state, then integrate.
        for i in range(n_tgt):
            d = tgt_d[b, i]
            v = tgt_v[b, i]
            v0_eff = tgt_v_desired[b, i]
            if approaching and in_yield_window(d, params):
                sensitive[i] = True
                if behaviour[b, i] == 0:
                    v0_eff = coop_speed
            r = v / v0_eff
            if delta_is_4:
                r2 = r * r
                free = idm_a * (1.0 - r2 * r2)
            else:
                free = idm_a * (1.0 - r ** idm_delta)
            if free < -coop_decel:
                free = -coop_decel
            if i > 0:
                gap = d - tgt_d[b, i - 1] - length
                if gap < 0.1:
                    gap = 0.1
                dyn = v * idm_T + v * (v - tgt_v[b, i - 1]) / idm_b_sqrt2
                if dyn < 0.0:
                    dyn = 0.0
                s_star = idm_s0 + dyn
                free -= idm_a * (s_star / gap) * (s_star / gap)
            if free < -idm_b_max:
                free = -idm_b_max
            elif free > idm_a:
                free = idm_a
            acc[i] = free
        k = int(s / table_ds)
        if k >= n_cells:
            k = n_cells - 1
        lo = table_lo[k]
        hi = table_hi[k]
        hit = False
        for i in range(n_tgt):
            v = tgt_v[b, i]
            v_new = v + acc[i] * dt
            coop_floor = coop_speed if v >= coop_speed else v
            if v_new < coop_floor:
                sensitive[i] = True
                v_new = coop_floor if behaviour[b, i] == 0 else max(v_new, 0.0)
            d_new = tgt_d[b, i] - 0.5 * (v + v_new) * dt
            tgt_d[b, i] = d_new
            tgt_v[b, i] = v_new
            if d_new >= lo and d_new <= hi:
                hit = True
        if hit:
            return True
    return False


@numba.njit(cache=True, nogil=True)
def step_kernel(
    ego_s: np.ndarray, ego_v: np.ndarray,            # [B] in/out
    tgt_d: np.ndarray, tgt_v: np.ndarray,            # [B, N] in/out
    tgt_v_desired: np.ndarray, behaviour: np.ndarray,  # [B, N]
    ego_accel: np.ndarray,                           # [B] m/s^2 of the chosen action
    active: np.ndarray,                              # [B] bool: environments to advance
    collided_out: np.ndarray,                        # [B] bool out
    success_out: np.ndarray,                         # [B] bool out
    truncated_out: np.ndarray,                       # [B] bool out
    reward_out: np.ndarray,                          # [B] float out (0 where inactive)
    decision_index: np.ndarray, score: np.ndarray,   # [B] in/out
    table_lo: np.ndarray, table_hi: np.ndarray,      # conflict table cells
    params: np.ndarray,                              # see ``pack_step_params``
) -> None:
    goal_s, max_decisions, reward_collision, reward_step = (
        params[19], params[20], params[21], params[22])
    n_env, n_tgt = tgt_d.shape
    acc = np.empty(n_tgt)
    sensitive = np.empty(n_tgt, dtype=np.bool_)
    for b in range(n_env):
        collided_out[b] = False
        success_out[b] = False
        truncated_out[b] = False
        reward_out[b] = 0.0
        if not active[b]:
            continue
        collided_out[b] = advance_env(b, ego_s, ego_v, tgt_d, tgt_v, tgt_v_desired, behaviour,
                                      ego_accel[b], table_lo, table_hi, params, acc, sensitive)
        # Episode bookkeeping: reward -5 on collision (terminal), -0.1 otherwise; success once
        # the ego reaches the goal; truncation at the episode limit if neither happened.
        decision_index[b] += 1
        if collided_out[b]:
            reward_out[b] = reward_collision
        else:
            reward_out[b] = reward_step
            if ego_s[b] >= goal_s:
                success_out[b] = True
            elif decision_index[b] >= max_decisions:
                truncated_out[b] = True
        score[b] += reward_out[b]


@numba.njit(cache=True, nogil=True, inline="always")
def observe_env(
    b: int, ego_s: np.ndarray, ego_v: np.ndarray, tgt_d: np.ndarray, tgt_v: np.ndarray,
    out: np.ndarray, row: int,                       # writes out[row, :] (float32)
    obs_params: np.ndarray,                          # see ``pack_observation_params``
) -> None:
    """The observation of environment ``b`` (layout in ``Simulator.observation``)."""
    clear_d, conflict_s, ego_scale, speed_scale, distance_scale, absent_d, absent_v = (
        obs_params[0], obs_params[1], obs_params[2], obs_params[3], obs_params[4],
        obs_params[5], obs_params[6])
    n_tgt = tgt_d.shape[1]
    k_obs = (out.shape[1] - 2) // 2
    out[row, 0] = (ego_s[b] - conflict_s) / ego_scale
    out[row, 1] = ego_v[b] / speed_scale
    # Targets are ordered front to back: skip those already past the conflict zone.
    first = 0
    while first < n_tgt and tgt_d[b, first] < clear_d:
        first += 1
    for k in range(k_obs):
        i = first + k
        if i < n_tgt:
            out[row, 2 + 2 * k] = tgt_d[b, i] / distance_scale
            out[row, 3 + 2 * k] = tgt_v[b, i] / speed_scale
        else:
            out[row, 2 + 2 * k] = absent_d / distance_scale
            out[row, 3 + 2 * k] = absent_v / speed_scale


@numba.njit(cache=True, nogil=True)
def observation_kernel(
    ego_s: np.ndarray, ego_v: np.ndarray, tgt_d: np.ndarray, tgt_v: np.ndarray,
    out: np.ndarray,                                   # [B, 2 + 2K] float32 out
    obs_params: np.ndarray,                            # see ``pack_observation_params``
) -> None:
    for b in range(tgt_d.shape[0]):
        observe_env(b, ego_s, ego_v, tgt_d, tgt_v, out, b, obs_params)
