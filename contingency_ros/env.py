"""A single left-turn episode as a Gymnasium environment, over ``Simulator`` with batch size 1.

The paper's terms, as they appear here:

* **state s_t** - the ego's arc length and speed on its fixed left-turn path, and each oncoming
  target's distance before the conflict point (where the two centre lines cross), speed and
  IDM desired speed (``SimState``). The initial state is drawn from p(s_0)
  (``Simulator.sample_initial_state``): the ego at the start of its path, a randomised stream of
  N targets.
* **behaviour mu = (b_1, ..., b_N)** - one hidden bit per target: b_i = 1 *aggressive* (drives
  through, ignoring the ego), b_i = 0 *cooperative* (slows towards a yield speed while the ego
  approaches the conflict point, but never stops). The policy never sees mu. Training uses the
  all-aggressive mu (``p_aggressive = 1.0``); evaluation draws each b_i uniformly
  (``p_aggressive = 0.5``) or fixes mu through ``reset(options={"behaviour": [...]})``.
* **action a_t** - an index into the scenario's discrete longitudinal accelerations
  ``ego.accelerations_mps2`` (by default -4, -2, -1, 0, 1, 2 m/s^2), held for one decision
  (``timing.decision_dt_s``).
* **observation o_t** - ``Simulator.observation``: the ego's progress relative to the conflict
  point and its speed, then the K nearest targets not yet past the conflict zone as (distance,
  speed) pairs, nearest first, far fast padding for empty slots; each feature divided by its
  scale. If the scenario configures perception noise or a sensing range, the env observes
  through ``perception.Perception`` with its own ``np_random``.
* **reward r_t** - ``reward.step`` (-0.1) every decision, ``reward.collision`` (-5) instead on
  the decision in which the ego collides, which ends the episode (``terminated``). Reaching the
  end of the path (``path.goal_s_m``) is *success* and also terminates. After
  ``timing.max_decisions`` decisions without either the episode is ``truncated``.
* **score** - the sum of rewards of the episode so far (the paper's per-episode score).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from .perception import Perception
from .scenario import Scenario, load_scenario
from .simulator import SimState, Simulator

ObsArray = NDArray[np.float32]
Action = int | np.integer[Any]

RESET_OPTIONS = ("behaviour", "p_aggressive")


def _check_probability(value: object, name: str) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer,
                                                                     np.floating)):
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    p = float(value)
    if not (math.isfinite(p) and 0.0 <= p <= 1.0):
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    return p


class LeftTurnEnv(gym.Env[ObsArray, Action]):
    """One ego making the unprotected left turn through a stream of oncoming targets.

    ``scenario`` defaults to the packaged left turn (``load_scenario()``). ``p_aggressive`` is
    the probability that each target is aggressive at reset (1.0: the paper's training
    distribution, every target aggressive); ``reset(options=...)`` can override it per episode.

    ``step`` returns ``(observation, reward, terminated, truncated, info)`` with ``info`` holding
    ``collided``, ``success``, ``score`` (sum of rewards so far) and ``decision_index``
    (decisions taken so far). Stepping a finished episode, or before ``reset``, raises
    ``RuntimeError``.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's convention

    def __init__(self, scenario: Scenario | None = None, p_aggressive: float = 1.0) -> None:
        super().__init__()
        self.scenario = load_scenario() if scenario is None else scenario
        self.p_aggressive = _check_probability(p_aggressive, "p_aggressive")
        self.sim = Simulator(self.scenario)
        self.action_space = spaces.Discrete(self.sim.n_actions)
        low, high = self._observation_bounds()
        self.observation_space = spaces.Box(low=low, high=high, dtype=np.float32)
        self.perception = Perception(self.sim)
        self._state: SimState | None = None
        self._done = False

    # --------------------------------------------------------------------------- spaces
    def _observation_bounds(self) -> tuple[ObsArray, ObsArray]:
        """Finite bounds that every observation provably lies in.

        Ego progress: ``s`` starts at 0 and grows by at most ``v_max * decision_dt`` per decision,
        and the last decision starts before the goal. Target distances never grow (speeds are
        never negative) and start at most at the farthest spawn; observed ones are not yet
        cleared (``d >= table.clear_d_m``). Target speeds start at the IDM desired speed and can
        overshoot it by at most one physics sub-step of maximum acceleration. With speed noise
        the speed features have no physical upper bound (float32 max is used).
        """
        sc = self.scenario
        o, t = sc.observation, sc.targets
        path, table = self.sim.path, self.sim.table
        s_max = path.goal_s_m + sc.ego.max_speed_mps * sc.timing.decision_dt_s
        d_spawn_max = (t.first_distance_max_m
                       + (t.count - 1) * t.time_headway_max_s * t.desired_speed_max_mps)
        v_tgt_max = t.desired_speed_max_mps + t.idm.max_acceleration_mps2 * sc.timing.physics_dt_s
        low = np.empty(o.size, dtype=np.float64)
        high = np.empty(o.size, dtype=np.float64)
        low[0] = (0.0 - path.conflict_s_m) / o.ego_progress_scale_m
        high[0] = (s_max - path.conflict_s_m) / o.ego_progress_scale_m
        low[1] = 0.0
        high[1] = sc.ego.max_speed_mps / o.speed_scale_mps
        low[2::2] = min(table.clear_d_m, o.absent_target_distance_m) / o.target_distance_scale_m
        high[2::2] = max(d_spawn_max, o.absent_target_distance_m) / o.target_distance_scale_m
        low[3::2] = 0.0
        high[3::2] = v_tgt_max / o.speed_scale_mps
        low32 = np.nextafter(low.astype(np.float32), np.float32(-np.inf))
        high32 = np.nextafter(high.astype(np.float32), np.float32(np.inf))
        low32[1::2] = 0.0   # speeds: exactly zero is reachable and is the true minimum
        if self.scenario.perception.speed_noise_std_mps > 0.0:
            high32[3::2] = np.finfo(np.float32).max
        if self.scenario.perception.position_noise_std_m > 0.0:
            low32[2::2] = np.finfo(np.float32).min
            high32[2::2] = np.finfo(np.float32).max
        return low32, high32

    # --------------------------------------------------------------------------- episodes
    @property
    def state(self) -> SimState:
        """The simulator state of the current episode (includes the hidden behaviour mu)."""
        if self._state is None:
            raise RuntimeError("LeftTurnEnv has no episode yet: call reset() first")
        return self._state

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[ObsArray, dict[str, Any]]:
        """Start an episode from p(s_0), drawn with ``self.np_random``.

        ``options`` may hold ``"behaviour"`` (N values, each 0 cooperative or 1 aggressive:
        fixes mu) or ``"p_aggressive"`` (a probability in [0, 1] for this episode only), not
        both.
        """
        super().reset(seed=seed)
        behaviour, p_aggressive = self._parse_options(options)
        self._state = self.sim.sample_initial_state(
            self.np_random, 1, behaviour=behaviour, p_aggressive=p_aggressive)
        self._done = False
        return self._observe(), self._info(collided=False, success=False)

    def _parse_options(self, options: Mapping[str, Any] | None
                       ) -> tuple[NDArray[np.int8] | None, float]:
        if options is None:
            return None, self.p_aggressive
        if not isinstance(options, Mapping):
            raise ValueError(f"options must be a mapping, got {type(options).__name__}")
        unknown = sorted(str(k) for k in options if k not in RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset option(s) {', '.join(map(repr, unknown))}; "
                             f"known: {', '.join(RESET_OPTIONS)}")
        if "behaviour" in options and "p_aggressive" in options:
            raise ValueError("reset options 'behaviour' and 'p_aggressive' are exclusive: "
                             "a fixed behaviour leaves nothing to draw")
        p_aggressive = self.p_aggressive
        if "p_aggressive" in options:
            p_aggressive = _check_probability(options["p_aggressive"], "options['p_aggressive']")
        behaviour = None
        if "behaviour" in options:
            behaviour = self._check_behaviour(options["behaviour"])
        return behaviour, p_aggressive

    def _check_behaviour(self, value: object) -> NDArray[np.int8]:
        n = self.scenario.targets.count
        arr = np.asarray(value)
        ok = (arr.shape == (n,) and (np.issubdtype(arr.dtype, np.integer)
                                     or arr.dtype == np.bool_))
        if not ok or not np.isin(arr, (0, 1)).all():
            raise ValueError(f"options['behaviour'] must be {n} values, each 0 (cooperative) or "
                             f"1 (aggressive), got {value!r}")
        return arr.astype(np.int8)

    def step(self, action: Action) -> tuple[ObsArray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply acceleration index ``action`` for one decision."""
        if self._state is None:
            raise RuntimeError("LeftTurnEnv.step() before reset(): call reset() first")
        if self._done:
            raise RuntimeError("LeftTurnEnv.step() after the episode ended (terminated or "
                               "truncated): call reset() first")
        index = self._check_action(action)
        out = self.sim.step(self._state, np.array([index], dtype=np.int64))
        terminated = bool(out.terminated[0])
        truncated = bool(out.truncated[0])
        self._done = terminated or truncated
        info = self._info(collided=bool(out.collided[0]), success=bool(out.success[0]))
        return self._observe(), float(out.reward[0]), terminated, truncated, info

    def _check_action(self, action: object) -> int:
        value = action
        if isinstance(value, np.ndarray) and value.shape == ():
            value = value[()]
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"action must be an int in [0, {self.sim.n_actions}), got "
                             f"{action!r} ({type(action).__name__})")
        index = int(value)
        if not 0 <= index < self.sim.n_actions:
            raise ValueError(f"action must be an int in [0, {self.sim.n_actions}), got {index}")
        return index

    # --------------------------------------------------------------------------- helpers
    def _observe(self) -> ObsArray:
        if not self.perception.noisy and self.scenario.perception.sensing_range_m is None:
            return self.sim.observation(self.state)[0]
        return self.perception.sense_batch(self.state, [self.np_random])[0]

    def _info(self, *, collided: bool, success: bool) -> dict[str, Any]:
        state = self.state
        return {
            "collided": collided,
            "success": success,
            "score": float(state.score[0]),
            "decision_index": int(state.decision_index[0]),
        }
