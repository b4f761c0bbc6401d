"""The policies' observation vector, both ways: ``encode`` from metres and metres per second,
``decode`` back to them, with the layout and scales in one place.

Layout [B, 2 + 2K] float32 (``Simulator.observation``, computed by ``dynamics.observe_env``):

    [0]          (ego_s - conflict_s) / ego_progress_scale   ego progress to the conflict point
    [1]          ego_v / speed_scale
    [2 + 2k]     d_k / distance_scale                        k-th nearest target not yet past
    [3 + 2k]     v_k / speed_scale                           the conflict zone (d >= clear_d)

Absent slots (fewer than K such targets) hold (absent_d, absent_v). Every feature is computed
in float64 and rounded once to float32, as the kernel does, so ``encode`` of a simulator state
is bit-identical to ``Simulator.observation``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .dynamics import OBSERVATION_PARAMS
from .scenario import Scenario
from .simulator import Simulator

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

ABSENT_TOLERANCE_M = 1e-3
"""A slot whose decoded distance is within this of ``absent_distance_m`` reads as empty. The
filler decodes to it within float32 rounding (~1e-5 m at 100 m); a real target that close to
it is taken for the filler too (replay-buffer initialisation always read slots this way)."""


@dataclass(frozen=True)
class DecodedObservation:
    """An observation batch in metres and metres per second (float64)."""

    ego_to_conflict_m: FloatArray      # [B] ego arc length minus the conflict point's
    ego_s_m: FloatArray                # [B] ego arc length along its path
    ego_speed_mps: FloatArray          # [B]
    target_distance_m: FloatArray      # [B, K] nearest first; the filler's where absent
    target_speed_mps: FloatArray       # [B, K] the filler's where absent
    target_present: BoolArray          # [B, K] the slot holds a real target, not the filler


@dataclass(frozen=True)
class ObservationCodec:
    """The observation's scales and constants (the same numbers the kernel is given)."""

    targets_observed: int              # K
    clear_d_m: float                   # a target with d below this is past the conflict zone
    conflict_s_m: float                # the ego's arc length at the conflict point
    ego_progress_scale_m: float
    speed_scale_mps: float
    target_distance_scale_m: float
    absent_distance_m: float           # an empty slot's distance ...
    absent_speed_mps: float            # ... and speed

    @classmethod
    def from_params(cls, observation_params: NDArray[np.float64],
                    targets_observed: int) -> ObservationCodec:
        """From the kernel's packed constants (``Simulator.observation_params``)."""
        if len(observation_params) != len(OBSERVATION_PARAMS):
            raise ValueError(f"observation params hold {len(OBSERVATION_PARAMS)} values "
                             f"{OBSERVATION_PARAMS}, got {len(observation_params)}")
        p = dict(zip(OBSERVATION_PARAMS, (float(x) for x in observation_params), strict=True))
        return cls(
            targets_observed=int(targets_observed), clear_d_m=p["clear_d"],
            conflict_s_m=p["conflict_s"], ego_progress_scale_m=p["ego_scale"],
            speed_scale_mps=p["speed_scale"], target_distance_scale_m=p["distance_scale"],
            absent_distance_m=p["absent_d"], absent_speed_mps=p["absent_v"])

    @classmethod
    def from_simulator(cls, sim: Simulator) -> ObservationCodec:
        return cls.from_params(sim.observation_params,
                               sim.scenario.observation.targets_observed)

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> ObservationCodec:
        """Builds the scenario's geometry (~50 ms); prefer ``from_simulator`` if one exists."""
        return cls.from_simulator(Simulator(scenario))

    @property
    def size(self) -> int:
        """Length of the observation vector, 2 + 2K."""
        return 2 + 2 * self.targets_observed

    # ------------------------------------------------------------------------------- encode
    def encode(self, ego_s_m: ArrayLike, ego_v_mps: ArrayLike, target_d_m: ArrayLike,
               target_v_mps: ArrayLike, present: ArrayLike | None = None,
               ) -> NDArray[np.float32]:
        """The observation [B, 2 + 2K] of egos ``ego_s_m``, ``ego_v_mps`` [B] among targets at
        distances ``target_d_m`` and speeds ``target_v_mps`` [B, N], in any order.

        ``present`` [B, N] (default all) marks the targets the sensors report; the others are
        skipped as if they did not exist. Of the present targets with d >= clear_d, the K
        nearest fill the slots, nearest first (equal distances keep their given order)."""
        s = np.asarray(ego_s_m, dtype=np.float64)
        v = np.asarray(ego_v_mps, dtype=np.float64)
        d = np.asarray(target_d_m, dtype=np.float64)
        vt = np.asarray(target_v_mps, dtype=np.float64)
        if s.ndim != 1 or v.shape != s.shape:
            raise ValueError(f"ego_s_m and ego_v_mps must both be [B], got {s.shape} and "
                             f"{v.shape}")
        b = s.shape[0]
        if d.ndim != 2 or d.shape[0] != b or vt.shape != d.shape:
            raise ValueError(f"target_d_m and target_v_mps must both be [B={b}, N], got "
                             f"{d.shape} and {vt.shape}")
        if present is None:
            seen = np.ones(d.shape, dtype=bool)
        else:
            seen = np.asarray(present)
            if seen.shape != d.shape or seen.dtype != np.bool_:
                raise ValueError(f"present must be a bool array of shape {d.shape}, got "
                                 f"{seen.dtype} {seen.shape}")
        k_obs = self.targets_observed
        candidate = seen & (d >= self.clear_d_m)                              # [B, N]
        # Candidates first, nearest first (whatever a skipped target's d holds, NaN included);
        # lexsort is stable, so equal distances keep lane order, the kernel's order.
        order = np.lexsort((d, ~candidate), axis=1)[:, :k_obs]                # [B, <=K]
        filled = np.take_along_axis(candidate, order, axis=1)                  # [B, <=K]
        slot_d = np.full((b, k_obs), self.absent_distance_m)
        slot_v = np.full((b, k_obs), self.absent_speed_mps)
        n_taken = order.shape[1]
        slot_d[:, :n_taken] = np.where(filled, np.take_along_axis(d, order, axis=1),
                                       self.absent_distance_m)
        slot_v[:, :n_taken] = np.where(filled, np.take_along_axis(vt, order, axis=1),
                                       self.absent_speed_mps)
        out = np.empty((b, self.size), dtype=np.float32)
        out[:, 0] = (s - self.conflict_s_m) / self.ego_progress_scale_m
        out[:, 1] = v / self.speed_scale_mps
        out[:, 2::2] = slot_d / self.target_distance_scale_m
        out[:, 3::2] = slot_v / self.speed_scale_mps
        return out

    def ego_before(self, obs: NDArray[np.float32], ego_s_m: float) -> BoolArray:
        """[B] whether each observation's ego is before arc length ``ego_s_m``, decided on the
        float32 progress feature against ``ego_s_m``'s own encoding (the comparison a policy
        could make; it can differ from comparing decoded metres by one float32 step)."""
        threshold = np.float32((ego_s_m - self.conflict_s_m) / self.ego_progress_scale_m)
        return np.asarray(self._check(obs)[:, 0] < threshold)

    # ------------------------------------------------------------------------------- decode
    def decode(self, obs: NDArray[np.floating]) -> DecodedObservation:
        """``obs`` [B, 2 + 2K] back in metres and metres per second (float64, exact products
        of the float32 features and the scales)."""
        wide = self._check(obs).astype(np.float64)
        to_conflict = wide[:, 0] * self.ego_progress_scale_m
        d = wide[:, 2::2] * self.target_distance_scale_m
        return DecodedObservation(
            ego_to_conflict_m=to_conflict,
            ego_s_m=to_conflict + self.conflict_s_m,
            ego_speed_mps=wide[:, 1] * self.speed_scale_mps,
            target_distance_m=d,
            target_speed_mps=wide[:, 3::2] * self.speed_scale_mps,
            target_present=np.abs(d - self.absent_distance_m) > ABSENT_TOLERANCE_M,
        )

    def ego_to_conflict_m(self, obs: NDArray[np.floating]) -> FloatArray:
        """[B] ``decode(obs).ego_to_conflict_m`` alone (cheaper, for whole replay buffers)."""
        return self._check(obs)[:, 0].astype(np.float64) * self.ego_progress_scale_m

    def ego_s_m(self, obs: NDArray[np.floating]) -> FloatArray:
        """[B] ``decode(obs).ego_s_m`` alone."""
        return self.ego_to_conflict_m(obs) + self.conflict_s_m

    def ego_speed_mps(self, obs: NDArray[np.floating]) -> FloatArray:
        """[B] ``decode(obs).ego_speed_mps`` alone."""
        return self._check(obs)[:, 1].astype(np.float64) * self.speed_scale_mps

    def _check(self, obs: NDArray[np.floating]) -> NDArray[np.floating]:
        obs = np.asarray(obs)
        if obs.ndim != 2 or obs.shape[1] != self.size:
            raise ValueError(f"observations must be [B, {self.size}] (2 + 2K, K = "
                             f"{self.targets_observed}), got shape {obs.shape}")
        return obs
