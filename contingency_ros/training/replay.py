"""A preallocated ring-buffer replay memory (one per policy)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray


class Transitions(NamedTuple):
    obs: NDArray[np.float32]          # [B, obs]
    action: NDArray[np.int64]         # [B]
    reward: NDArray[np.float32]       # [B]
    next_obs: NDArray[np.float32]     # [B, obs]
    terminated: NDArray[np.float32]   # [B] 1.0 where the episode ended by collision/success
                                      # (truncation at the time limit is NOT termination)


class ReplayBuffer:
    """Fixed-capacity memory of (o_t, a_t, r_t, o_{t+1}, terminated) with per-transition extras
    used by replay-buffer initialisation: the decision index and the score before the step."""

    def __init__(self, capacity: int, observation_size: int) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.obs = np.zeros((capacity, observation_size), dtype=np.float32)
        self.next_obs = np.zeros((capacity, observation_size), dtype=np.float32)
        self.action = np.zeros(capacity, dtype=np.int64)
        self.reward = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.decision_index = np.zeros(capacity, dtype=np.int64)
        self.score_before = np.zeros(capacity, dtype=np.float32)
        self._next = 0
        self._size = 0
        self.added = 0      # transitions ever added

    def __len__(self) -> int:
        return self._size

    @property
    def full(self) -> bool:
        return self._size == self.capacity

    def add(self, obs: NDArray[np.float32], action: NDArray[np.integer],
            reward: NDArray[np.floating], next_obs: NDArray[np.float32],
            terminated: NDArray[np.bool_], decision_index: NDArray[np.integer],
            score_before: NDArray[np.floating]) -> None:
        """Store a batch of transitions (arrays with a leading batch dimension)."""
        n = int(np.asarray(action).shape[0])
        idx = (self._next + np.arange(n)) % self.capacity
        self.obs[idx] = obs
        self.action[idx] = action
        self.reward[idx] = reward
        self.next_obs[idx] = next_obs
        self.terminated[idx] = terminated
        self.decision_index[idx] = decision_index
        self.score_before[idx] = score_before
        self._next = int((self._next + n) % self.capacity)
        self._size = min(self.capacity, self._size + n)
        self.added += n

    def sample(self, batch_size: int, rng: np.random.Generator) -> Transitions:
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = rng.integers(0, self._size, batch_size)
        return Transitions(self.obs[idx], self.action[idx], self.reward[idx],
                           self.next_obs[idx], self.terminated[idx])

    def latest(self, count: int) -> NDArray[np.int64]:
        """Indices of the ``count`` most recently added transitions (fewer if not that many)."""
        n = min(count, self._size)
        return (self._next - 1 - np.arange(n)) % self.capacity
