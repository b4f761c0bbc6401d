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

# Where each constant sits in the packed array. The kernels index ``params`` only through these
# (numba reads module-level ints as compile-time constants): reordering or extending the tuple
# moves them along with it. ``test/test_kernel_params.py`` holds both sides to that. numba's
# disk cache of a kernel in another file that calls into this one (``rollouts.py``) is keyed
# on that file alone and keeps the old constants and code: clear ``__pycache__`` after an edit
# here.
P_TABLE_DS = STEP_PARAMS.index("table_ds")
P_SUBSTEPS = STEP_PARAMS.index("substeps")
P_DT = STEP_PARAMS.index("dt")
P_EGO_V_MAX = STEP_PARAMS.index("ego_v_max")
P_LENGTH = STEP_PARAMS.index("length")
P_CONFLICT_S = STEP_PARAMS.index("conflict_s")
P_ZONE_EXIT_S = STEP_PARAMS.index("zone_exit_s")
P_COOP_TRIGGER = STEP_PARAMS.index("coop_trigger")
P_COOP_EGO_MIN_SPEED = STEP_PARAMS.index("coop_ego_min_speed")
P_COOP_RANGE = STEP_PARAMS.index("coop_range")
P_COOP_COMMIT = STEP_PARAMS.index("coop_commit")
P_COOP_SPEED = STEP_PARAMS.index("coop_speed")
P_COOP_DECEL = STEP_PARAMS.index("coop_decel")
P_IDM_A = STEP_PARAMS.index("idm_a")
P_IDM_B_SQRT2 = STEP_PARAMS.index("idm_b_sqrt2")
P_IDM_B_MAX = STEP_PARAMS.index("idm_b_max")
P_IDM_T = STEP_PARAMS.index("idm_T")
P_IDM_S0 = STEP_PARAMS.index("idm_s0")
P_IDM_DELTA = STEP_PARAMS.index("idm_delta")
P_GOAL_S = STEP_PARAMS.index("goal_s")
P_MAX_DECISIONS = STEP_PARAMS.index("max_decisions")
P_REWARD_COLLISION = STEP_PARAMS.index("reward_collision")
P_REWARD_STEP = STEP_PARAMS.index("reward_step")


def pack_step_params(**values: float) -> np.ndarray:
    """The kernel's constants as one float64 array, in ``STEP_PARAMS`` order (one argument
    instead of eighteen keeps the per-call overhead down)."""
    return _pack("step", STEP_PARAMS, values)


OBSERVATION_PARAMS = ("clear_d", "conflict_s", "ego_scale", "speed_scale", "distance_scale",
                      "absent_d", "absent_v")

OBS_CLEAR_D = OBSERVATION_PARAMS.index("clear_d")
OBS_CONFLICT_S = OBSERVATION_PARAMS.index("conflict_s")
OBS_EGO_SCALE = OBSERVATION_PARAMS.index("ego_scale")
OBS_SPEED_SCALE = OBSERVATION_PARAMS.index("speed_scale")
OBS_DISTANCE_SCALE = OBSERVATION_PARAMS.index("distance_scale")
OBS_ABSENT_D = OBSERVATION_PARAMS.index("absent_d")
OBS_ABSENT_V = OBSERVATION_PARAMS.index("absent_v")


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
        params[P_CONFLICT_S], params[P_ZONE_EXIT_S], params[P_COOP_TRIGGER],
        params[P_COOP_EGO_MIN_SPEED])
    return (conflict_s - s <= coop_trigger) and (s < zone_exit_s) and (v >= coop_ego_min_speed)


@numba.njit(cache=True, nogil=True, inline="always")
def in_yield_window(d: float, params: np.ndarray) -> bool:
    """A target at distance ``d`` yields (if cooperative and the ego approaches): nearer than
    the yield range and not yet committed."""
    coop_range, coop_commit = params[P_COOP_RANGE], params[P_COOP_COMMIT]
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
    margin: np.ndarray,                               # [N] m added to both ends of target i's
                                                      # collision interval (0: the true one)
    gap_keeping: np.ndarray,                          # [N] > 0: target i brakes for its leader
                                                      # only inside IDM's desired gap (0: IDM)
) -> bool:
    """One decision (``substeps`` physics sub-steps) of environment ``b``, in place; a collided
    environment is frozen at the collision instant. Returns whether the ego collided.

    ``sensitive[i]``: at some sub-step target i's behaviour changed, or would have changed, its
    motion (a cooperative driver's yield condition held, or its speed floor bit). The decision
    is the same for every assignment of behaviours that agrees on the sensitive targets: the
    planner's rollouts that differ only there share it (``rollouts.py``).

    ``gap_keeping[i]`` > 0 replaces IDM's interaction term −a (s*/g)² by −a ((s*/g)² − 1)⁺: a
    follower that keeps its speed while its gap g is at least the desired gap s* (as a
    Krauss driver keeps v·τ), where IDM brakes already near it. The planner's rollouts use it for
    targets whose motion its model did not predict; the simulator never does."""
    (table_ds, substeps_f, dt, ego_v_max, length, coop_speed, coop_decel, idm_a, idm_b_sqrt2,
     idm_b_max, idm_T, idm_s0, idm_delta) = (
        params[P_TABLE_DS], params[P_SUBSTEPS], params[P_DT], params[P_EGO_V_MAX],
        params[P_LENGTH], params[P_COOP_SPEED], params[P_COOP_DECEL], params[P_IDM_A],
        params[P_IDM_B_SQRT2], params[P_IDM_B_MAX], params[P_IDM_T], params[P_IDM_S0],
        params[P_IDM_DELTA])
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
                r = s_star / gap
                if gap_keeping[i] <= 0.0:
                    free -= idm_a * r * r
                elif r > 1.0:
                    free -= idm_a * (r * r - 1.0)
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
            if d_new >= lo - margin[i] and d_new <= hi + margin[i]:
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
        params[P_GOAL_S], params[P_MAX_DECISIONS], params[P_REWARD_COLLISION],
        params[P_REWARD_STEP])
    n_env, n_tgt = tgt_d.shape
    acc = np.empty(n_tgt)
    no_margin = np.zeros(n_tgt)
    sensitive = np.empty(n_tgt, dtype=np.bool_)
    for b in range(n_env):
        collided_out[b] = False
        success_out[b] = False
        truncated_out[b] = False
        reward_out[b] = 0.0
        if not active[b]:
            continue
        collided_out[b] = advance_env(b, ego_s, ego_v, tgt_d, tgt_v, tgt_v_desired, behaviour,
                                      ego_accel[b], table_lo, table_hi, params, acc, sensitive,
                                      no_margin, no_margin)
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
    """The observation of environment ``b`` (layout in ``Simulator.observation``).

    ``observation.ObservationCodec`` is its numpy twin (``encode``, bit-identical on simulator
    states) and its inverse (``decode``): change the layout in both, and decode through it
    rather than indexing the vector."""
    clear_d, conflict_s, ego_scale, speed_scale, distance_scale, absent_d, absent_v = (
        obs_params[OBS_CLEAR_D], obs_params[OBS_CONFLICT_S], obs_params[OBS_EGO_SCALE],
        obs_params[OBS_SPEED_SCALE], obs_params[OBS_DISTANCE_SCALE], obs_params[OBS_ABSENT_D],
        obs_params[OBS_ABSENT_V])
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
