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

    def cells(self, speeds_mps: NDArray[np.floating]) -> NDArray[np.int64]:
        """Histogram cell of each speed; speeds outside [0, v_max] go to the end cells. The one
        binning used everywhere (the trainer counts episodes incrementally with it)."""
        v = np.clip(np.asarray(speeds_mps, dtype=np.float64), 0.0, self.max_speed_mps - 1e-9)
        return (v / self.max_speed_mps * self.bins).astype(np.int64)

    def density_of_counts(self, counts: NDArray[np.number]) -> NDArray[np.float64]:
        """Density [bins] from per-cell counts, integrating to 1 over [0, v_max]."""
        total = float(np.sum(counts))
        if total <= 0:
            raise ValueError("speed density of an empty trajectory")
        return np.asarray(counts, dtype=np.float64) / (total * self.max_speed_mps / self.bins)

    def density(self, speeds_mps: NDArray[np.floating]) -> NDArray[np.float64]:
        """Histogram density of ego speeds, [bins], integrating to 1 over [0, v_max]."""
        cells = self.cells(speeds_mps)
        if cells.size == 0:
            raise ValueError("speed density of an empty trajectory")
        return self.density_of_counts(np.bincount(cells, minlength=self.bins))

    def metric(self, episode_speeds_mps: NDArray[np.floating],
               reference_speeds_mps: NDArray[np.floating]) -> float:
        """M: L1 distance between the two speed densities, in [0, 2]."""
        return self.metric_of_densities(self.density(episode_speeds_mps),
                                        self.density(reference_speeds_mps))

    def metric_of_densities(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
        return float(np.abs(a - b).sum() * self.max_speed_mps / self.bins)

    def reward(self, metric: float) -> float:
        """R_pen for a metric value M."""
        return -self.alpha / (metric + self.delta)
