"""The belief p(mu | tau) over the targets' hidden behaviours, and how the planner samples it
(paper §4.3, appendix A.4).

Targets are independent: p(mu | tau) = prod_i p(b_i | tau), with b_i in {0 cooperative,
1 aggressive}. ``Belief`` holds the marginals p(b_i = b) [N, 2]; how they are updated from
what the sensors report is ``estimation.SceneEstimator``'s work (Bayes with the sensor model, or
the paper's epsilon_v consistency filter).

The *support* of target i is the set of behaviours whose probability is at least
``support_threshold``; it is never empty (the most probable behaviour is always in it). Only
targets whose support holds both behaviours (and that can still reach the ego) are sampled;
the others are fixed to their most probable behaviour.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .simulator import AGGRESSIVE, COOPERATIVE

BEHAVIOURS = (COOPERATIVE, AGGRESSIVE)


@dataclass(frozen=True)
class Belief:
    """``probabilities[i, b]`` = p(b_i = b | tau), shape [N, 2], rows summing to 1."""

    probabilities: NDArray[np.float64]
    support_threshold: float = 0.0

    def __post_init__(self) -> None:
        p = np.array(self.probabilities, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"belief probabilities must have shape [N, 2], got {p.shape}")
        if not np.isfinite(p).all() or (p < 0.0).any():
            raise ValueError("belief probabilities must be finite and >= 0")
        total = p.sum(axis=1, keepdims=True)
        if (total <= 0.0).any():
            raise ValueError("belief is empty for some target; that is never allowed")
        if not 0.0 <= self.support_threshold < 0.5:
            raise ValueError(f"support_threshold must be in [0, 0.5), got "
                             f"{self.support_threshold}")
        object.__setattr__(self, "probabilities", p / total)

    @classmethod
    def uniform(cls, target_count: int, support_threshold: float = 0.0) -> Belief:
        return cls(np.full((target_count, 2), 0.5), support_threshold)

    @classmethod
    def from_support(cls, support: NDArray[np.bool_]) -> Belief:
        """Uniform over each target's set of possible behaviours (the paper's belief)."""
        s = np.asarray(support, dtype=bool)
        if s.ndim != 2 or s.shape[1] != 2:
            raise ValueError(f"belief support must have shape [N, 2], got {s.shape}")
        if not s.any(axis=1).all():
            raise ValueError("belief support is empty for some target; that is never allowed")
        return cls(s.astype(np.float64))

    @property
    def target_count(self) -> int:
        return int(self.probabilities.shape[0])

    @property
    def support(self) -> NDArray[np.bool_]:
        """[N, 2] behaviours still rolled out: probability >= the threshold (and > 0), plus the
        most probable one."""
        p = self.probabilities
        s = (p >= self.support_threshold) & (p > 0.0)
        s[np.arange(p.shape[0]), np.argmax(p, axis=1)] = True
        return s

    @property
    def size(self) -> int:
        """Number of configurations mu in the support (an exact Python int)."""
        return 1 << int((self.support.sum(axis=1) == 2).sum())

    def p_aggressive(self) -> NDArray[np.float64]:
        return self.probabilities[:, AGGRESSIVE].copy()


def sample_configurations(belief: Belief, max_samples: int, rng: np.random.Generator,
                          relevant: NDArray[np.bool_] | None = None,
                          ) -> tuple[NDArray[np.int8], NDArray[np.float64], bool]:
    """Configurations mu [S, N] to roll out, their weights [S] (summing to 1), and whether the
    support was enumerated exactly.

    Targets outside ``relevant`` (already past the conflict zone: their behaviour can no longer
    change the outcome) and targets with a one-behaviour support are fixed (to aggressive when
    both are possible, else to their only behaviour). If the remaining support has at most
    ``max_samples`` members it is enumerated, each weighted by its probability
    prod_i p(b_i); otherwise ``max_samples`` distinct members are drawn without replacement:
    uniformly when every sampled marginal is 1/2 (the paper's belief), else in proportion to
    p(mu) (successive draws, repeats skipped), each weighted by its probability, renormalised.
    """
    if max_samples < 1:
        raise ValueError(f"max_samples must be >= 1, got {max_samples}")
    support = belief.support
    n = belief.target_count
    rel = np.ones(n, dtype=bool) if relevant is None else np.asarray(relevant, dtype=bool)
    free = np.flatnonzero(support.all(axis=1) & rel)
    base = np.where(support[:, AGGRESSIVE], AGGRESSIVE, COOPERATIVE).astype(np.int8)
    p_free = belief.probabilities[free, AGGRESSIVE]               # [F]
    n_free = free.size
    size = 1 << n_free
    uniform = bool(np.all(p_free == 0.5))
    if size <= max_samples:
        codes = np.arange(size, dtype=np.int64)
        enumerated = True
    elif n_free > 62:  # pragma: no cover - more than 62 undetermined targets
        raise ValueError(f"{n_free} undetermined targets: too many to sample")
    elif uniform:
        codes = _distinct_codes(size, max_samples, rng)
        enumerated = False
    else:
        codes = _distinct_weighted_codes(p_free, max_samples, rng)
        enumerated = False
    bits = ((codes[:, None] >> np.arange(n_free)[None, :]) & 1).astype(np.int8)   # [S, F]
    mu = np.repeat(base[None, :], codes.size, axis=0)
    mu[:, free] = bits
    if uniform:
        weights = np.full(codes.size, 1.0 / codes.size)
    else:
        log_p = np.where(bits == AGGRESSIVE, np.log(p_free)[None, :],
                         np.log1p(-p_free)[None, :]).sum(axis=1)
        w = np.exp(log_p - log_p.max())
        weights = w / w.sum()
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


_WEIGHTED_ROUNDS = 8     # draw rounds before settling for fewer distinct members
_GUMBEL_MAX_FREE = 16    # rank all members (Gumbel-top-k) when there are at most 2^16 of them
_GUMBEL_PER_SAMPLE = 16  # ... and at most this many per sample wanted (else drawing is cheaper)


def _distinct_weighted_codes(p_aggressive: NDArray[np.float64], count: int,
                             rng: np.random.Generator) -> NDArray[np.int64]:
    """``count`` distinct configurations of the free targets (bit f = target f aggressive),
    drawn one after another from prod_f Bernoulli(p_f), repeats skipped. For a small support
    (or one not much larger than ``count``) every member is ranked once (Gumbel-top-k), which is
    exact; otherwise draws come in rounds, and a very peaked belief may have fewer than
    ``count`` members worth drawing: after a few rounds the distinct ones drawn so far are
    returned."""
    n_free = p_aggressive.size
    if n_free <= 8 or (n_free <= _GUMBEL_MAX_FREE
                       and (1 << n_free) <= _GUMBEL_PER_SAMPLE * count):
        # Every member's log-probability plus a Gumbel draw, the ``count`` largest: exactly
        # successive sampling without replacement in proportion to p(mu) (Gumbel-top-k).
        codes = np.arange(1 << n_free, dtype=np.int64)
        bits = (codes[:, None] >> np.arange(n_free)[None, :]) & 1                 # [S, F]
        log_p = np.where(bits == 1, np.log(p_aggressive)[None, :],
                         np.log1p(-p_aggressive)[None, :]).sum(axis=1)
        keys = log_p + rng.gumbel(size=codes.size)
        if count >= codes.size:
            return codes[np.argsort(-keys, kind="stable")]
        top = np.argpartition(-keys, count - 1)[:count]
        return codes[top[np.argsort(-keys[top], kind="stable")]]
    weights = np.int64(1) << np.arange(n_free, dtype=np.int64)
    drawn = np.empty(0, dtype=np.int64)
    for _ in range(_WEIGHTED_ROUNDS):
        draws = rng.random((2 * count, p_aggressive.size)) < p_aggressive[None, :]
        drawn = np.concatenate([drawn, draws.astype(np.int64) @ weights])
        _, first = np.unique(drawn, return_index=True)
        if first.size >= count:
            break
    # Distinct codes in the order they were first drawn, the first ``count`` of them.
    return drawn[np.sort(first)[:count]]
