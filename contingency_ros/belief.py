"""The belief p(mu | tau) over the targets' hidden behaviours (paper appendix A.4).

Each target i keeps a set B_i of behaviours b in {0 cooperative, 1 aggressive} still consistent
with what it has been seen doing; targets are independent, and p(mu | tau) is uniform over the
product B_1 x ... x B_N:

    p(b_i) = U(B_i),   B_i <- B_i  ∩  { b : | v_sim_{i,b} - v_obs_i | < eps_v }

where v_sim_{i,b} is target i's speed after one decision simulated from the previous observed
state (with the ego's applied action) under behaviour b, and v_obs_i the speed now observed.
Elimination is cumulative over the episode ("eliminating mu_i from the sampling pool").

Never empty: if no behaviour of a target fits within eps_v (noise, a model mismatch), B_i becomes
the set of behaviours fitting the newest observation, and if none does, the single best-fitting
behaviour. The update reports such targets in ``BeliefUpdate.unexplained``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .simulator import AGGRESSIVE, COOPERATIVE, SimState, Simulator

BEHAVIOURS = (COOPERATIVE, AGGRESSIVE)


@dataclass(frozen=True)
class Belief:
    """``support[i, b]``: behaviour b is still possible for target i. Shape [N, 2]."""

    support: NDArray[np.bool_]

    def __post_init__(self) -> None:
        s = np.asarray(self.support, dtype=bool)
        if s.ndim != 2 or s.shape[1] != 2:
            raise ValueError(f"belief support must have shape [N, 2], got {s.shape}")
        if not s.any(axis=1).all():
            raise ValueError("belief support is empty for some target; that is never allowed")
        object.__setattr__(self, "support", s)

    @classmethod
    def uniform(cls, target_count: int) -> Belief:
        return cls(np.ones((target_count, 2), dtype=bool))

    @property
    def target_count(self) -> int:
        return int(self.support.shape[0])

    @property
    def size(self) -> int:
        """Number of configurations mu in the support (an exact Python int)."""
        return 1 << int((self.support.sum(axis=1) == 2).sum())

    def probabilities(self) -> NDArray[np.float64]:
        """Marginals [N, 2]: p(b_i = b)."""
        s = self.support.astype(np.float64)
        return s / s.sum(axis=1, keepdims=True)

    def p_aggressive(self) -> NDArray[np.float64]:
        return self.probabilities()[:, AGGRESSIVE]


@dataclass(frozen=True)
class BeliefUpdate:
    belief: Belief
    predicted_speed_mps: NDArray[np.float64]   # [N, 2] v_sim for b = 0, 1
    observed_speed_mps: NDArray[np.float64]    # [N]
    unexplained: NDArray[np.bool_]             # [N] targets no retained behaviour explained


def _predict_speeds(sim: Simulator, previous: SimState, action: int,
                    behaviours: NDArray[np.int8]) -> NDArray[np.float64]:
    """Target speeds [R, N] after one decision from ``previous`` (B=1) under R behaviour rows."""
    rows = behaviours.shape[0]
    batch = previous.repeat(rows)
    batch.behaviour[:] = behaviours
    sim.step(batch, np.full(rows, action))
    return batch.target_v_mps


def _shared_behaviour_speeds(sim: Simulator, previous: SimState,
                             action: int) -> NDArray[np.float64]:
    """[N, 2] each target's speed after one decision with every target cooperative (column 0)
    or every target aggressive (column 1)."""
    n = previous.target_count
    rows = np.array([[COOPERATIVE] * n, [AGGRESSIVE] * n], dtype=np.int8)
    return _predict_speeds(sim, previous, action, rows).T.copy()


def update_belief(sim: Simulator, belief: Belief, previous: SimState, action: int,
                  observed: SimState) -> BeliefUpdate:
    """One step of p(mu | tau): prune behaviours whose simulated speed misses the observation.

    ``previous`` and ``observed`` are perceived states (batch of 1) one decision apart, and
    ``action`` the ego's action index applied in between. A target's motion depends on its
    leader's, so v_sim_{i,b} simulates target i under b with every other target at its best
    fit, found first from a simulation with all targets sharing one behaviour: one batched step
    of 2 rows, then one of 2N rows.
    """
    if previous.batch_size != 1 or observed.batch_size != 1:
        raise ValueError("update_belief takes single-environment states")
    n = belief.target_count
    if previous.target_count != n or observed.target_count != n:
        raise ValueError(f"belief has {n} targets but the states have "
                         f"{previous.target_count} and {observed.target_count}")
    eps = sim.scenario.belief.speed_tolerance_mps
    v_obs = observed.target_v_mps[0]
    # Stage 1: every target under the same behaviour, to find each one's best fit.
    coarse = _shared_behaviour_speeds(sim, previous, action)                     # [N, 2]
    best = np.argmin(np.abs(coarse - v_obs[:, None]), axis=1).astype(np.int8)  # [N]
    # Stage 2: target i under b, the others at their best fit (leaders shape followers).
    rows = np.repeat(best[None, :], 2 * n, axis=0)                            # [2N, N]
    idx = np.arange(n)
    rows[2 * idx, idx] = COOPERATIVE
    rows[2 * idx + 1, idx] = AGGRESSIVE
    speeds = _predict_speeds(sim, previous, action, rows)                     # [2N, N]
    v_sim = np.stack([speeds[2 * idx, idx], speeds[2 * idx + 1, idx]], axis=1)  # [N, 2]
    error = np.abs(v_sim - v_obs[:, None])
    fits = error < eps
    support = belief.support & fits
    empty = ~support.any(axis=1)
    unexplained = empty & ~fits.any(axis=1)
    # Never empty: fall back to what fits now, else to the single closest behaviour.
    support[empty] = fits[empty]
    closest = np.zeros_like(support)
    closest[idx, np.argmin(error, axis=1)] = True
    support[unexplained] = closest[unexplained]
    return BeliefUpdate(Belief(support), v_sim, v_obs.copy(), unexplained)


def sample_configurations(belief: Belief, max_samples: int, rng: np.random.Generator,
                          relevant: NDArray[np.bool_] | None = None,
                          ) -> tuple[NDArray[np.int8], NDArray[np.float64], bool]:
    """Configurations mu [S, N] to roll out, their weights [S] (summing to 1), and whether the
    support was enumerated exactly.

    Targets outside ``relevant`` (already past the conflict zone: their behaviour can no longer
    change the outcome) are fixed to one behaviour of their support. If the remaining support has
    at most ``max_samples`` members it is enumerated, each weighted by its probability; otherwise
    ``max_samples`` distinct members are drawn uniformly without replacement, equally weighted.
    """
    if max_samples < 1:
        raise ValueError(f"max_samples must be >= 1, got {max_samples}")
    support = belief.support
    n = belief.target_count
    rel = np.ones(n, dtype=bool) if relevant is None else np.asarray(relevant, dtype=bool)
    free = np.flatnonzero(support.all(axis=1) & rel)
    # Fixed targets: the only behaviour they have, or aggressive when both (irrelevant ones).
    base = np.where(support[:, AGGRESSIVE], AGGRESSIVE, COOPERATIVE).astype(np.int8)
    n_free = free.size
    size = 1 << n_free
    if size <= max_samples:
        codes = np.arange(size, dtype=np.int64)
        enumerated = True
    elif n_free <= 62:
        codes = _distinct_codes(size, max_samples, rng)
        enumerated = False
    else:  # pragma: no cover - more than 62 undetermined targets
        raise ValueError(f"{n_free} undetermined targets: too many to sample")
    bits = ((codes[:, None] >> np.arange(n_free)[None, :]) & 1).astype(np.int8)   # [S, F]
    mu = np.repeat(base[None, :], codes.size, axis=0)
    mu[:, free] = bits
    weights = np.full(codes.size, 1.0 / codes.size)
    return mu, weights, enumerated


def _distinct_codes(size: int, count: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """``count`` distinct integers drawn uniformly from [0, size), without replacement."""
    if size <= 1 << 22:
        return rng.choice(size, count, replace=False).astype(np.int64)
    chosen: set[int] = set()
    while len(chosen) < count:
        for c in rng.integers(0, size, count - len(chosen), dtype=np.int64):
            chosen.add(int(c))
    return np.array(sorted(chosen), dtype=np.int64)
