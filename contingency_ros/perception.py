"""The perception boundary: what the ego's sensors report, and nothing else.

``Perception`` turns the simulator's state into a ``PerceivedScene``: the ego's own state
(exact: odometry) and, for every target within the sensing range and in the ego's line of
sight past the scenario's occluders (``occlusion.py``), its position along its lane and its
speed, each with Gaussian noise of the configured standard deviation
(``perception`` in the scenario YAML):

    d_obs = d + e_d,  e_d ~ N(0, sigma_d^2)        v_obs = max(0, v + e_v),  e_v ~ N(0, sigma_v^2)

A target's behaviour, desired speed and driver-model state are never reported: the planner
estimates what it needs of them (``estimation.py``). Offline H-control, the single-policy
controllers and ``sim_node`` all perceive through this object, so that offline and ROS see the
same numbers; the policies' observation vector is computed from the perceived scene.

The variances a scene carries are what the sensor *states* (``reported_*_noise_std``, the true
noise unless set): a world whose sensor is noisier than it says sets them lower.

Noise draws do not depend on the sensing range or the occluders (every target's noise is drawn,
reported or not), so they change what is reported, never the other targets' readings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from .occlusion import line_of_sight

if TYPE_CHECKING:
    # Not at run time: the scene types (``PerceivedScene``, decoded by every ROS node) need
    # neither the simulator nor its numba kernels; ``Perception`` gets them with its Simulator.
    from .observation import ObservationCodec
    from .simulator import SimState, Simulator

FloatArray = NDArray[np.float64]


class PerceptionError(ValueError):
    """A perceived scene is malformed (from another perception stack, or off the wire)."""


@dataclass(frozen=True)
class PerceivedScene:
    """One decision's sensor report for one ego. Targets are nearest to the conflict point
    first (by perceived distance); ``target_id`` is a track id, stable over an episode."""

    episode: int
    decision: int
    ego_s_m: float                      # arc length along the ego path
    ego_v_mps: float
    applied_accel_mps2: float           # applied over the step that led here (0 at decision 0)
    target_id: NDArray[np.int64] = field(repr=False)        # [n]
    target_d_m: FloatArray = field(repr=False)              # [n] distance before the conflict point
    target_v_mps: FloatArray = field(repr=False)            # [n]
    target_d_var_m2: FloatArray = field(repr=False)         # [n] measurement noise variance
    target_v_var_m2ps2: FloatArray = field(repr=False)      # [n]

    def __post_init__(self) -> None:
        arrays = {}
        for name, dtype in (("target_id", np.int64), ("target_d_m", np.float64),
                            ("target_v_mps", np.float64), ("target_d_var_m2", np.float64),
                            ("target_v_var_m2ps2", np.float64)):
            a = np.ascontiguousarray(getattr(self, name), dtype=dtype)
            if a.ndim != 1:
                raise PerceptionError(f"perceived scene: {name} must be one-dimensional, got "
                                      f"shape {a.shape}")
            arrays[name] = a
            object.__setattr__(self, name, a)
        n = arrays["target_id"].size
        for name, a in arrays.items():
            if a.size != n:
                raise PerceptionError(f"perceived scene: {name} has {a.size} values, "
                                      f"target_id has {n}")
        for name in ("ego_s_m", "ego_v_mps", "applied_accel_mps2"):
            if not np.isfinite(getattr(self, name)):
                raise PerceptionError(f"perceived scene: {name} is {getattr(self, name)}")
        for name, a in arrays.items():
            if name != "target_id" and not np.isfinite(a).all():
                raise PerceptionError(f"perceived scene: {name} holds NaN or inf")
        if self.ego_v_mps < 0.0 or (n and arrays["target_v_mps"].min() < 0.0):
            raise PerceptionError("perceived scene: a speed is negative")
        if n and (arrays["target_d_var_m2"].min() < 0.0
                  or arrays["target_v_var_m2ps2"].min() < 0.0):
            raise PerceptionError("perceived scene: a variance is negative")
        if n and (arrays["target_id"].min() < 0
                  or np.unique(arrays["target_id"]).size != n):
            raise PerceptionError(f"perceived scene: target ids {arrays['target_id'].tolist()} "
                                  "must be distinct and >= 0")
        if self.episode < 0 or self.decision < 0:
            raise PerceptionError(f"perceived scene: episode {self.episode} / decision "
                                  f"{self.decision} must be >= 0")

    @property
    def target_count(self) -> int:
        return int(self.target_id.size)


class Perception:
    """The sensor model of the scenario: ``sense`` for one environment, ``sense_batch`` for the
    batched single-policy episodes. Both draw noise in the same order from the generator."""

    def __init__(self, sim: Simulator, codec: ObservationCodec | None = None) -> None:
        """The sensors of ``sim``'s scenario (the world's). ``codec`` encodes the policies'
        observations (``sense_batch``): the model's, which the policies were trained on
        (default: ``sim``'s own, where world and model are one)."""
        cfg = sim.scenario.perception
        self.position_noise_std_m = cfg.position_noise_std_m
        self.speed_noise_std_mps = cfg.speed_noise_std_mps
        self.reported_position_noise_std_m = (cfg.position_noise_std_m
                                              if cfg.reported_position_noise_std_m is None
                                              else cfg.reported_position_noise_std_m)
        self.reported_speed_noise_std_mps = (cfg.speed_noise_std_mps
                                             if cfg.reported_speed_noise_std_mps is None
                                             else cfg.reported_speed_noise_std_mps)
        self.sensing_range_m = cfg.sensing_range_m
        self.occluders = tuple(o.polygon_m for o in cfg.occluders)
        self.path = sim.path
        from .observation import ObservationCodec

        self.codec = ObservationCodec.from_simulator(sim) if codec is None else codec

    @property
    def noisy(self) -> bool:
        return self.position_noise_std_m > 0.0 or self.speed_noise_std_mps > 0.0

    def _readings(self, state: SimState, rng: np.random.Generator | None,
                  ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """Noisy (d, v) [B, N] of every target and which ones are within range [B, N]."""
        d = state.target_d_m.copy()
        v = state.target_v_mps.copy()
        if self.noisy:
            if rng is None:
                raise ValueError("perception noise is configured: pass an rng")
            # One draw each, always, so that the stream does not depend on which noise is 0.
            d += rng.normal(0.0, 1.0, d.shape) * self.position_noise_std_m
            v = np.maximum(0.0, v + rng.normal(0.0, 1.0, v.shape) * self.speed_noise_std_mps)
        present = np.ones(d.shape, dtype=bool)
        if self.limited:
            ex, ey, _ = self.path.pose(state.ego_s_m)
            tx, ty = self.path.target_centre(state.target_d_m.reshape(-1))
            present = self.covers(ex, ey, tx.reshape(d.shape), ty.reshape(d.shape))
        return d, v, present

    @property
    def limited(self) -> bool:
        """Whether the sensors can miss a target (a sensing range or occluders)."""
        return self.sensing_range_m is not None or bool(self.occluders)

    def covers(self, ex: FloatArray, ey: FloatArray, tx: FloatArray, ty: FloatArray,
               ) -> NDArray[np.bool_]:
        """Which points (tx, ty) [B, N] the sensors of the ego at (ex, ey) [B] reach: within
        the sensing range and in the line of sight past every occluder."""
        seen = np.ones(np.shape(tx), dtype=bool)
        if self.sensing_range_m is not None:
            seen = np.hypot(tx - ex[:, None], ty - ey[:, None]) <= self.sensing_range_m
        if self.occluders:
            seen &= line_of_sight(ex, ey, tx, ty, self.occluders)
        return seen

    def sense(self, state: SimState, rng: np.random.Generator | None, episode: int = 0,
              applied_accel_mps2: float = 0.0) -> PerceivedScene:
        """The sensor report of ``state`` (batch of 1)."""
        if state.batch_size != 1:
            raise ValueError(f"sense() takes one environment, got {state.batch_size}")
        d, v, present = self._readings(state, rng)
        ids = np.flatnonzero(present[0])
        order = ids[np.argsort(d[0, ids], kind="stable")]
        n = order.size
        return PerceivedScene(
            episode=int(episode), decision=int(state.decision_index[0]),
            ego_s_m=float(state.ego_s_m[0]), ego_v_mps=float(state.ego_v_mps[0]),
            applied_accel_mps2=float(applied_accel_mps2), target_id=order.astype(np.int64),
            target_d_m=d[0, order], target_v_mps=v[0, order],
            target_d_var_m2=np.full(n, self.reported_position_noise_std_m ** 2),
            target_v_var_m2ps2=np.full(n, self.reported_speed_noise_std_mps ** 2))

    def sense_batch(self, state: SimState, rngs: list[np.random.Generator] | None,
                    ) -> NDArray[np.float32]:
        """The policies' observations [B, obs] of a batch, environment b perceived with
        ``rngs[b]`` (the same draws as ``sense`` on it alone)."""
        if not self.noisy:
            d, v, present = self._readings(state, None)
        else:
            if rngs is None or len(rngs) != state.batch_size:
                raise ValueError("perception noise is configured: pass one rng per environment")
            parts = [self._readings(state.take(np.array([b])), rngs[b])
                     for b in range(state.batch_size)]
            d = np.concatenate([p[0] for p in parts])
            v = np.concatenate([p[1] for p in parts])
            present = np.concatenate([p[2] for p in parts])
        return self.codec.encode(state.ego_s_m, state.ego_v_mps, d, v, present)

    def observation(self, scene: PerceivedScene) -> NDArray[np.float32]:
        """The policies' observation [1, obs] computed from a perceived scene."""
        return self.codec.encode(np.array([scene.ego_s_m]), np.array([scene.ego_v_mps]),
                                 scene.target_d_m[None, :], scene.target_v_mps[None, :])
