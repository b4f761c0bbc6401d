"""The SUMO world: Eclipse SUMO (libsumo, in this process) drives the oncoming targets.

The ego is a SUMO vehicle on the left-turn route. Under ``step(action)`` its speed is set at
every physics sub-step from the scenario's acceleration, integrated as the packaged simulator
does (v1 = clip(v0 + a dt, 0, v_max), SUMO's ballistic update moves it (v0 + v1) / 2 dt), with
SUMO's checks off (speed mode 0); under ``step(None)`` SUMO's own driver and junction model
drive it. The true state is kept in the scenario's terms (``SimState``, batch 1): the ego's arc
length s is its starting s plus SUMO's odometer, a target's d is read from its position along
the (straight) southbound lane.

A collision is either SUMO's own (junction shape overlap, ``--collision.check-junctions``) or
the scenario's footprints overlapping (the ``ConflictTable`` test of the packaged simulator on
the mapped s and d, at every sub-step). The episode freezes at the first; SUMO then runs up to
``confirm_collision_s`` further, out of sight, to see whether the other detector agrees, which
``collision_log`` records for the comparison in ``docs/sumo.md``.

libsumo runs one simulation per process: one ``SumoWorld`` may be open at a time, and every
episode reloads SUMO (``libsumo.load``) with its own seed.
"""

from __future__ import annotations

import math
import os
import tempfile
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import numpy as np

from ...scenario import Scenario
from ...simulator import SimState, Simulator, StepOutcome
from ..base import WorldError, check_action, check_one_episode, current_state
from .backend import require_libsumo
from .collisions import CollisionCounts, CollisionRecord
from .network import SumoNetwork, build_network
from .vtypes import (
    AGGRESSIVE_TYPE,
    COOPERATIVE_TYPE,
    EGO_ROUTE,
    EGO_TYPE,
    TARGET_ROUTE,
    SumoDrivers,
)

EGO_ID = "ego"
SPEED_MODE_SUMO = 31        # SUMO's default: every safety check and right of way on
SPEED_MODE_NONE = 0         # every check off: the commanded speed, exactly
SEED_STREAM = 3             # np.random.default_rng([seed, episode, 3]) seeds SUMO
PLACEMENT_TOLERANCE_M = 1e-3
SUMO_OPTIONS = (
    "--step-method.ballistic", "true",          # x += (v0 + v1) / 2 dt, as the simulator
    "--collision.check-junctions", "true",      # shape overlap inside the junction
    "--collision.action", "warn",               # keep both vehicles; we detect and freeze
    "--collision.mingap-factor", "0",           # only physical contact counts
    "--time-to-teleport", "-1",                 # a waiting ego is never teleported
    "--insertion-checks", "none",               # place every vehicle exactly where asked
    "--no-warnings", "true",
    "--no-step-log", "true",
    "--begin", "0",
)

_live: weakref.ref[SumoWorld] | None = None


@dataclass
class _Episode:
    seed: int
    episode: int
    ids: list[str]
    s0_m: float
    odometer0_m: float
    ego_s_m: float
    ego_v_mps: float
    d_m: list[float]
    v_mps: list[float]
    in_sim: list[bool]          # still a SUMO vehicle (False: left the network)
    read_tick: list[int]        # the tick of its last reading
    ego_in_sim: bool = True
    tick: int = 0               # physics sub-steps since decision 0
    mode: int | None = None     # the ego's current speed mode (None: not set yet)
    collided: bool = False
    partners: list[str] = field(default_factory=list)
    gone: list[int] = field(default_factory=list)   # the targets no longer in SUMO


class SumoWorld:
    """``World`` over Eclipse SUMO (see the module docstring); ``supports_own_driver``."""

    supports_own_driver = True

    def __init__(self, scenario: Scenario, drivers: SumoDrivers | None = None,
                 cache_dir: Path | None = None, confirm_collision_s: float = 1.0) -> None:
        self._ls: ModuleType = require_libsumo()
        self.scenario = scenario
        self.sim = Simulator(scenario)
        self.drivers = SumoDrivers() if drivers is None else drivers
        self.confirm_collision_s = float(confirm_collision_s)
        self.collision_log: list[CollisionRecord] = []
        self.target_collisions = 0     # SUMO collisions between two targets (not the ego's)
        self.physics_steps = 0         # SUMO simulation steps taken (every one, all episodes)
        self.closed = True
        self._episode: _Episode | None = None
        self._state: SimState | None = None
        self.network: SumoNetwork = build_network(scenario, self.drivers, cache_dir)
        self._init_mapping()
        fd, log = tempfile.mkstemp(prefix="contingency-sumo-", suffix=".log")
        os.close(fd)
        self._error_log = Path(log)
        self._remove_log = weakref.finalize(self, _unlink_quietly, self._error_log)
        try:
            _claim(self)
        except WorldError:
            self._remove_log()
            raise
        self.closed = False
        try:
            self._run_sumo("start", 0)
        except WorldError:
            self.close()
            raise

    # ------------------------------------------------------------------------- geometry
    def _init_mapping(self) -> None:
        sc, path, table = self.scenario, self.sim.path, self.sim.table
        self._length_m = sc.vehicles.length_m
        self._dt_s = sc.timing.physics_dt_s
        self._substeps = sc.timing.substeps
        self._v_max = sc.ego.max_speed_mps
        x0, y0, _ = path.pose(np.array([0.0]))
        ego_route, target_route = self.network.ego_route, self.network.target_route
        # Route distances (SUMO's lane positions, of a vehicle's front) of the scenario's
        # references: the ego's centre at s = 0 and a target's centre at d = 0.
        self.ego_start_m = ego_route.offset_of((float(x0[0]), float(y0[0])))
        self.target_conflict_m = target_route.offset_of(path.conflict_point)
        self._conflict_y_m = path.conflict_point[1]
        lane_x = path.target_lane_x_m
        if any(abs(x - lane_x) > 1e-3 for x, _ in target_route.shape()):
            raise WorldError(f"the SUMO oncoming route is not the straight line x = {lane_x} "
                             f"m ({self.network.net_file})")
        self._lo = table.d_lo_m.tolist()
        self._hi = table.d_hi_m.tolist()
        self._ds_m = table.ds_m
        self._accels = self.sim.accelerations_mps2.tolist()

    # --------------------------------------------------------------------------- SUMO run
    def _options(self, sumo_seed: int) -> list[str]:
        return ["-n", str(self.network.net_file), "-r", str(self.network.route_file),
                "--step-length", f"{self._dt_s:.6g}", *SUMO_OPTIONS,
                "--error-log", str(self._error_log), "--seed", str(sumo_seed)]

    def _run_sumo(self, how: str, sumo_seed: int) -> None:
        ls = self._ls
        try:
            if how == "start":
                ls.start(["sumo", *self._options(sumo_seed)])
            else:
                ls.load(self._options(sumo_seed))
        except (ls.TraCIException, ls.FatalTraCIError, RuntimeError) as exc:
            raise WorldError(f"SUMO failed to {how} (network {self.network.net_file}): "
                             f"{self._sumo_message(exc)}") from exc

    def _sumo_message(self, exc: BaseException) -> str:
        try:
            log = self._error_log.read_text().strip()
        except OSError:
            log = ""
        return log or str(exc)

    # ---------------------------------------------------------------------------- episodes
    @property
    def state(self) -> SimState:
        return current_state(self._state)

    def reset(self, initial: SimState, seed: int, episode: int) -> SimState:
        if self.closed:
            raise WorldError("this SumoWorld is closed")
        check_one_episode(initial)
        rng = np.random.default_rng([seed, episode, SEED_STREAM])
        self._episode = None
        self._run_sumo("load", int(rng.integers(0, 2**31 - 1)))
        ls, length = self._ls, self._length_m
        n = initial.target_count
        s0 = float(initial.ego_s_m[0])
        ep = _Episode(seed, episode, [f"target{i}" for i in range(n)], s0, 0.0, s0,
                      float(initial.ego_v_mps[0]), initial.target_d_m[0].tolist(),
                      initial.target_v_mps[0].tolist(), [True] * n, [0] * n)
        moves: list[tuple[str, str, float]] = []
        self._add(EGO_ID, EGO_ROUTE, EGO_TYPE, self.ego_start_m + s0 + length / 2.0,
                  ep.ego_v_mps, moves, is_ego=True)
        target_route = self.network.target_route
        for i, vid in enumerate(ep.ids):
            front = self.target_conflict_m - ep.d_m[i] + length / 2.0
            if front > target_route.length_m:
                ep.in_sim[i] = False                    # already beyond the network's end
                ep.gone.append(i)
                continue
            vtype = AGGRESSIVE_TYPE if initial.behaviour[0, i] else COOPERATIVE_TYPE
            self._add(vid, TARGET_ROUTE, vtype, front, ep.v_mps[i], moves, index=i)
        try:
            ls.simulationStep()                         # inserts, without moving anyone
            self.physics_steps += 1
            for vid, lane, pos in moves:
                ls.vehicle.moveTo(vid, lane, pos)
            for i, vid in enumerate(ep.ids):
                if ep.in_sim[i]:
                    ls.vehicle.setMaxSpeed(vid, float(initial.target_desired_v_mps[0, i]))
            ep.odometer0_m = ls.vehicle.getDistance(EGO_ID)
        except ls.TraCIException as exc:
            raise WorldError(f"SUMO could not place the episode's vehicles: "
                             f"{self._sumo_message(exc)}") from exc
        self._read_targets(ep, range(n))
        self._check_placement(ep, initial, ls.vehicle.getPosition(EGO_ID))
        state = initial.copy()
        state.target_d_m[0] = ep.d_m
        state.target_v_mps[0] = ep.v_mps
        self._episode, self._state = ep, state
        return state

    def _add(self, vid: str, route: str, vtype: str, front_m: float, speed_mps: float,
             moves: list[tuple[str, str, float]], is_ego: bool = False,
             index: int = -1) -> None:
        lanes = (self.network.ego_route if is_ego else self.network.target_route)
        if front_m < self._length_m:
            what = "the ego" if is_ego else f"target {index}"
            raise WorldError(f"{what} starts beyond the SUMO network's approach ({front_m:.1f} "
                             f"m of road ahead of its rear is missing): the network is built "
                             f"for the scenario's spawn distances")
        k, pos = lanes.locate(front_m)
        first = lanes.lanes[0]
        depart = pos if k == 0 else first.length_m
        try:
            self._ls.vehicle.add(vid, route, typeID=vtype, depart="now", departLane="0",
                                 departPos=f"{depart:.6f}", departSpeed=f"{speed_mps:.6f}")
        except self._ls.TraCIException as exc:
            raise WorldError(f"SUMO refused vehicle '{vid}' (type {vtype}, front at "
                             f"{front_m:.2f} m of its route, speed {speed_mps:.2f} m/s): "
                             f"{exc}") from exc
        if k > 0:
            moves.append((vid, lanes.lanes[k].lane_id, pos))

    def _check_placement(self, ep: _Episode, initial: SimState,
                         ego_front: tuple[float, float]) -> None:
        x, y, _ = self.sim.path.pose(np.array([ep.s0_m + self._length_m / 2.0]))
        off_m = math.hypot(ego_front[0] - float(x[0]), ego_front[1] - float(y[0]))
        if off_m > PLACEMENT_TOLERANCE_M:
            raise WorldError(f"SUMO placed the ego's front {off_m:.3f} m from where the "
                             f"scenario puts it at s = {ep.s0_m:.3f} m")
        want = initial.target_d_m[0]
        off = [abs(ep.d_m[i] - want[i]) for i in range(len(ep.ids)) if ep.in_sim[i]]
        if off and max(off) > PLACEMENT_TOLERANCE_M:
            worst = int(np.argmax([abs(ep.d_m[i] - want[i]) if ep.in_sim[i] else 0.0
                                   for i in range(len(ep.ids))]))
            raise WorldError(f"SUMO placed target {worst} at d = {ep.d_m[worst]:.3f} m, not "
                             f"{want[worst]:.3f} m")

    # ------------------------------------------------------------------------------- step
    def step(self, action: int | None) -> StepOutcome:
        check_action(self.sim, action, self.supports_own_driver)
        ep = self._episode
        if ep is None or self._state is None:
            raise WorldError("the world has no episode yet: call reset first")
        if ep.collided:
            raise WorldError(f"episode {ep.episode} of run {ep.seed} ended in a collision: "
                             f"call reset")
        accel = None if action is None else self._accels[int(action)]
        self._set_mode(ep, SPEED_MODE_SUMO if action is None else SPEED_MODE_NONE)
        sumo_hit = footprint_hit = False
        for sub in range(self._substeps):
            sumo_hit, footprint_hit = self._tick(ep, accel, sub == self._substeps - 1)
            if sumo_hit or footprint_hit:
                break
        state = self._state
        collided = sumo_hit or footprint_hit
        if collided:
            self._read_targets(ep, range(len(ep.ids)))
        self._publish(ep, state)
        if collided:
            self._record_collision(ep, int(state.decision_index[0]) + 1, sumo_hit,
                                   footprint_hit, accel)
        return self._outcome(state, collided)

    def _set_mode(self, ep: _Episode, mode: int) -> None:
        if ep.mode == mode:
            return
        vehicle = self._ls.vehicle
        if ep.ego_in_sim:
            vehicle.setSpeedMode(EGO_ID, mode)
            if mode == SPEED_MODE_SUMO:
                vehicle.setSpeed(EGO_ID, -1.0)      # hand the speed back to SUMO's driver
        ep.mode = mode

    def _tick(self, ep: _Episode, accel: float | None, read_all: bool) -> tuple[bool, bool]:
        """One physics sub-step; (SUMO saw the ego collide, the footprints overlap)."""
        ls = self._ls
        vehicle, simulation = ls.vehicle, ls.simulation
        dt = self._dt_s
        v1 = ep.ego_v_mps
        if accel is not None:
            v1 = min(max(v1 + accel * dt, 0.0), self._v_max)
            if ep.ego_in_sim:
                vehicle.setSpeed(EGO_ID, v1)
        ls.simulationStep()
        self.physics_steps += 1
        ep.tick += 1
        if simulation.getArrivedNumber():
            self._arrivals(ep, simulation.getArrivedIDList())
        if ep.ego_in_sim:
            ep.ego_s_m = ep.s0_m + vehicle.getDistance(EGO_ID) - ep.odometer0_m
            ep.ego_v_mps = vehicle.getSpeed(EGO_ID)
        else:                       # past the end of its exit: on at the speed it had
            ep.ego_s_m += 0.5 * (ep.ego_v_mps + v1) * dt
            ep.ego_v_mps = v1
        for i in ep.gone:
            ep.d_m[i] -= ep.v_mps[i] * dt
        s = ep.ego_s_m
        k = min(int(s / self._ds_m), len(self._lo) - 1) if s > 0.0 else 0
        lo, hi = self._lo[k], self._hi[k]
        in_zone = lo <= hi
        if in_zone or read_all:
            self._read_targets(ep, range(len(ep.ids)))
        footprint = False
        if in_zone:
            for i, d in enumerate(ep.d_m):
                if lo <= d <= hi:
                    footprint = True
                    ep.partners.append(ep.ids[i])
                    break
        sumo = False
        if simulation.getCollidingVehiclesNumber():
            for c in simulation.getCollisions():
                if EGO_ID in (c.collider, c.victim):
                    sumo = True
                    ep.partners.insert(0, c.victim if c.collider == EGO_ID else c.collider)
                else:
                    self.target_collisions += 1
        return sumo, footprint

    def _arrivals(self, ep: _Episode, arrived: tuple[str, ...]) -> None:
        for vid in arrived:
            if vid == EGO_ID:
                ep.ego_in_sim = False
                continue
            i = ep.ids.index(vid)
            ep.in_sim[i] = False
            ep.gone.append(i)
            # It left during this tick: carry it from its last reading at its last speed.
            ep.d_m[i] -= ep.v_mps[i] * self._dt_s * (ep.tick - 1 - ep.read_tick[i])

    def _read_targets(self, ep: _Episode, which: range) -> None:
        vehicle = self._ls.vehicle
        half, y_cp = self._length_m / 2.0, self._conflict_y_m
        for i in which:
            if ep.in_sim[i]:
                vid = ep.ids[i]
                # Heading south: the centre is half a length north of SUMO's front.
                ep.d_m[i] = vehicle.getPosition(vid)[1] + half - y_cp
                ep.v_mps[i] = vehicle.getSpeed(vid)
                ep.read_tick[i] = ep.tick

    def _publish(self, ep: _Episode, state: SimState) -> None:
        state.ego_s_m[0] = ep.ego_s_m
        state.ego_v_mps[0] = ep.ego_v_mps
        state.target_d_m[0] = ep.d_m
        state.target_v_mps[0] = ep.v_mps

    def _outcome(self, state: SimState, collided: bool) -> StepOutcome:
        """The packaged simulator's episode bookkeeping (``dynamics.step_kernel``)."""
        sc = self.scenario
        state.decision_index[0] += 1
        success = truncated = False
        if collided:
            reward = sc.reward.collision
        else:
            reward = sc.reward.step
            if state.ego_s_m[0] >= self.sim.path.goal_s_m:
                success = True
            elif state.decision_index[0] >= sc.timing.max_decisions:
                truncated = True
        state.score[0] += reward
        return StepOutcome(np.array([reward]), np.array([collided]), np.array([success]),
                           np.array([collided or success]), np.array([truncated]))

    # ------------------------------------------------------------------------- collisions
    def _record_collision(self, ep: _Episode, decision: int, sumo_hit: bool,
                          footprint_hit: bool, accel: float | None) -> None:
        """Freeze the episode, then run SUMO on (out of sight) until the other detector
        agrees or ``confirm_collision_s`` has passed."""
        ep.collided = True
        at = ep.tick * self._dt_s
        sumo_t = at if sumo_hit else None
        foot_t = at if footprint_hit else None
        partner = ep.partners[0] if ep.partners else ""
        shadow = _Episode(**{**vars(ep), "d_m": list(ep.d_m), "v_mps": list(ep.v_mps),
                             "in_sim": list(ep.in_sim), "read_tick": list(ep.read_tick),
                             "partners": [], "gone": list(ep.gone)})
        ticks = math.floor(self.confirm_collision_s / self._dt_s + 1e-9)
        for _ in range(ticks):
            if sumo_t is not None and foot_t is not None:
                break
            more_sumo, more_foot = self._tick(shadow, accel, True)
            t = shadow.tick * self._dt_s
            if more_sumo and sumo_t is None:
                sumo_t = t
            if more_foot and foot_t is None:
                foot_t = t
        self.collision_log.append(CollisionRecord(ep.seed, ep.episode, decision, sumo_t,
                                                  foot_t, partner))

    @property
    def collision_counts(self) -> CollisionCounts:
        return CollisionCounts.of(self.collision_log)

    @property
    def collisions(self) -> int:
        """Collided episodes (either detector)."""
        return len(self.collision_log)

    @property
    def collisions_sumo(self) -> int:
        """Collided episodes in which SUMO saw the ego collide (within the window)."""
        return self.collision_counts.sumo

    @property
    def collisions_footprint(self) -> int:
        """Collided episodes in which the scenario's footprints overlapped (within it)."""
        return self.collision_counts.footprint

    # ------------------------------------------------------------------------------ close
    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._episode = None
        try:
            self._ls.close()
        except (self._ls.TraCIException, self._ls.FatalTraCIError, RuntimeError):
            pass
        _release(self)
        self._remove_log()

    def __enter__(self) -> SumoWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _unlink_quietly(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass


def _claim(world: SumoWorld) -> None:
    """One open SumoWorld per process (libsumo holds a single simulation)."""
    global _live
    other = None if _live is None else _live()
    if other is not None and not other.closed:
        raise WorldError("a SumoWorld is already open in this process and libsumo runs one "
                         "SUMO simulation per process: close() it before opening another")
    if other is None and _live is not None:
        try:                                        # one dropped without close()
            world._ls.close()
        except (world._ls.TraCIException, world._ls.FatalTraCIError, RuntimeError):
            pass
    _live = weakref.ref(world)


def _release(world: SumoWorld) -> None:
    global _live
    if _live is not None and _live() is world:
        _live = None
