"""The trajectory penalty of the contingency policy (paper eq. 3-4, §5.2).

    M(tau_pi1, E[tau_pi*]) = integral | nu(phi(tau_pi1)) - nu(phi(E[tau_pi*])) | dphi
    R_pen = - alpha / (M + delta),   alpha = 3, delta = 0.1

phi(o) is the ego speed; nu a probability density over it, estimated by a histogram on
``bins`` equal cells over [0, v_max] (so M is in [0, 2]: 0 for identical densities, 2 for
disjoint ones). E[tau_pi*] is replaced, as in the paper, by the last 100 samples of pi*'s replay
buffer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class TrajectoryPenalty:
    alpha: float = 3.0
    delta: float = 0.1
    max_speed_mps: float = 9.0
    bins: int = 10

    def __post_init__(self) -> None:
        if self.delta <= 0:
            raise ValueError(f"trajectory penalty delta must be > 0, got {self.delta}")
        if self.bins < 1 or self.max_speed_mps <= 0:
            raise ValueError(f"bad speed histogram: {self.bins} bins over {self.max_speed_mps} m/s")

    def density(self, speeds_mps: NDArray[np.floating]) -> NDArray[np.float64]:
        """Histogram density of ego speeds, [bins], integrating to 1 over [0, v_max]."""
        v = np.clip(np.asarray(speeds_mps, dtype=np.float64), 0.0, self.max_speed_mps)
        if v.size == 0:
            raise ValueError("speed density of an empty trajectory")
        counts, _ = np.histogram(v, bins=self.bins, range=(0.0, self.max_speed_mps))
        width = self.max_speed_mps / self.bins
        return counts / (counts.sum() * width)

    def metric(self, episode_speeds_mps: NDArray[np.floating],
               reference_speeds_mps: NDArray[np.floating]) -> float:
        """M: L1 distance between the two speed densities, in [0, 2]."""
        width = self.max_speed_mps / self.bins
        diff = self.density(episode_speeds_mps) - self.density(reference_speeds_mps)
        return float(np.abs(diff).sum() * width)

    def reward(self, metric: float) -> float:
        """R_pen for a metric value M."""
        return -self.alpha / (metric + self.delta)
