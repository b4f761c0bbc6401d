"""Model-error detection: targets whose readings the planner's model cannot explain.

The estimator (``estimation.SceneEstimator``) explains every target by one of its hypotheses
h = (b, v0). Two tests ask whether any of them does (``docs/planner.md``, "When the world
leaves the model"):

* **Outside the desired-speed range.** The desired-speed prior is a mixture,
  p(v0) = (1 - eps) U[spawn range] + eps U[wide range]; a target's posterior mass on the wide
  component, p_out = p(v0 outside the model's population | first reading), says whether it
  drives at a speed the model's drivers never do. Flag: p_out > 1/2, i.e. log-odds
  lambda_out = log(p_out / (1 - p_out)) > 0.
* **Motion no hypothesis predicts.** With nu the smallest normalised innovation squared over
  the hypotheses at a reading, nu = min_h (z - x_h)^T S_h^-1 (z - x_h) (``update_tracks``), the
  log-likelihood ratio of "the innovation is k times larger than the model says" (2-D
  Gaussian, scale k = ``belief.model_error_inflation``) against the model is

      l = nu (1 - 1/k^2) / 2 - 2 log k

  and its CUSUM, C <- max(0, C + l), accumulates evidence over readings; flag C > h
  (``belief.model_error_threshold``, a log-likelihood ratio).

A target's score is max(lambda_out, C - h) (log-odds beyond the threshold: > 0 flagged); a
flagged target stays *unexplained* for the rest of its track (latched). The first test's cause
the estimator repairs itself (the desired-speed hypotheses follow the reading); the second's it
cannot (no driver model of the planner's moves like that), so targets flagged by the motion
test (*unpredicted*, latched too) are planned for conservatively
(``planner.ContingencyPlanner.conservative``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
LOG_ODDS_CLIP = 50.0    # |log-odds| reported at most (exact readings give +-inf)
_TINY = 1e-300


@dataclass(frozen=True)
class ModelErrorReport:
    """The model-error tests' verdict on the targets of one estimate (lane order)."""

    score: FloatArray           # [n] max(lambda_out, C - h): > 0 flagged now
    unexplained: BoolArray      # [n] flagged by either test, now or earlier in the track
    unpredicted: BoolArray      # [n] flagged by the motion test, now or earlier

    @property
    def detected(self) -> bool:
        """Some target's readings leave the model."""
        return bool(self.unexplained.any())

    @property
    def max_score(self) -> float:
        return float(self.score.max()) if self.score.size else 0.0

    @classmethod
    def none(cls, n: int) -> ModelErrorReport:
        return cls(np.full(n, -LOG_ODDS_CLIP), np.zeros(n, dtype=bool), np.zeros(n, dtype=bool))


def innovation_llr(nis: FloatArray, inflation: float) -> FloatArray:
    """Per reading: log N(e; 0, k^2 S) - log N(e; 0, S) for a 2-D innovation e with
    e^T S^-1 e = ``nis`` and k = ``inflation`` (> 1)."""
    k2 = inflation * inflation
    return 0.5 * nis * (1.0 - 1.0 / k2) - 2.0 * math.log(inflation)


def cusum(previous: FloatArray, llr: FloatArray) -> FloatArray:
    """One CUSUM step: max(0, C + l)."""
    return np.maximum(0.0, previous + llr)


def outside_log_odds(p_outside: FloatArray) -> FloatArray:
    """log(p / (1 - p)), clipped to +-LOG_ODDS_CLIP."""
    p = np.clip(p_outside, 0.0, 1.0)
    lo = np.log(np.maximum(p, _TINY)) - np.log(np.maximum(1.0 - p, _TINY))
    return np.clip(lo, -LOG_ODDS_CLIP, LOG_ODDS_CLIP)


def scores(p_outside: FloatArray, cusum_llr: FloatArray, threshold: float) -> FloatArray:
    """Each target's model-error score, > 0 where it is flagged."""
    return np.maximum(outside_log_odds(p_outside), cusum_llr - threshold)
