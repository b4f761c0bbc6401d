"""Double DQN with a target network (paper §2.1; van Hasselt et al. 2016).

    L = ( Q_theta(o_t, a_t) - [ r_t + gamma (1 - done) Q_theta'(o', argmax_a' Q_theta(o', a')) ] )^2

The greedy next action comes from the online network theta, its value from the frozen target
network theta'.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..greedy_policy import GreedyQPolicy
from ..qnetwork import QNetwork
from .mlp import Adam, NumpyMLP, clip_grad_norm
from .replay import ReplayBuffer, Transitions

QFunction = Callable[[NDArray[np.float32]], NDArray[np.float32]]
"""Observations [B, obs] -> Q-values [B, A]."""


def ddqn_target_from_q(q_next_online: NDArray[np.float32], q_next_target: NDArray[np.float32],
                       reward: NDArray[np.floating], terminated: NDArray[np.floating],
                       gamma: float) -> NDArray[np.float32]:
    """r + gamma (1 - terminated) Q'(o', argmax_a Q(o', a)) from both networks' Q(o', .) [B, A]."""
    next_action = np.argmax(q_next_online, axis=1)                                 # from theta
    next_value = np.take_along_axis(q_next_target, next_action[:, None], axis=1)[:, 0]  # theta'
    not_done = 1.0 - np.asarray(terminated, dtype=np.float32)
    return (np.asarray(reward, dtype=np.float32)
            + np.float32(gamma) * not_done * next_value).astype(np.float32)


def double_dqn_targets(online: QFunction, target: QFunction, batch: Transitions,
                       gamma: float) -> NDArray[np.float32]:
    """The regression target of ``batch`` [B]."""
    return ddqn_target_from_q(online(batch.next_obs), target(batch.next_obs), batch.reward,
                              batch.terminated, gamma)


@dataclass(frozen=True)
class DQNConfig:
    hidden_sizes: tuple[int, ...]
    learning_rate: float
    gamma: float
    batch_size: int
    buffer_capacity: int
    target_update_every: int       # gradient updates between hard target-network copies
    max_grad_norm: float


class DQNLearner:
    """One policy being learned: online and target Q-networks, optimiser, replay memory.

    The networks start from ``NumpyMLP.initialised`` (nn.Linear's distribution, drawn from a
    child of ``seed``'s numpy seed sequence) and are trained in numpy with compiled kernels
    (``mlp.py``, ``kernels.py``): no BLAS and no torch kernel computes anything, so the weights
    do not depend on the CPU. ``network()`` hands the current weights back as a ``QNetwork``."""

    def __init__(self, observation_size: int, n_actions: int, config: DQNConfig,
                 seed: int) -> None:
        self.config = config
        init_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        self.online = NumpyMLP.initialised(
            (observation_size, *config.hidden_sizes, n_actions), init_rng)
        self.target = NumpyMLP(self.online.sizes)
        self.target.copy_from(self.online)
        self.n_actions = n_actions
        self.optimizer = Adam(self.online.flat.size, config.learning_rate)
        self.buffer = ReplayBuffer(config.buffer_capacity, observation_size)
        self.updates = 0
        self.rng = np.random.default_rng(seed)

    def network(self) -> QNetwork:
        """The online network's current weights as a torch ``QNetwork`` (a copy)."""
        return self.online.to_network()

    def greedy_policy(self) -> GreedyQPolicy:
        return GreedyQPolicy([(w.copy(), b.copy()) for w, b in self.online.layers])

    def act(self, obs: np.ndarray, epsilon: float) -> np.ndarray:
        """epsilon-greedy actions [B] for observations [B, obs]."""
        greedy = np.argmax(self.online(obs), axis=1)
        explore = self.rng.random(obs.shape[0]) < epsilon
        random_a = self.rng.integers(0, self.n_actions, obs.shape[0])
        return np.where(explore, random_a, greedy).astype(np.int64)

    def update(self) -> float:
        """One gradient step on a sampled minibatch; returns the loss (before the step)."""
        cfg = self.config
        batch = self.buffer.sample(cfg.batch_size, self.rng)
        n = cfg.batch_size
        q, inputs = self.online.forward(batch.obs)                                    # [B, A]
        y = ddqn_target_from_q(self.online(batch.next_obs), self.target(batch.next_obs),
                               batch.reward, batch.terminated, cfg.gamma)             # [B]
        rows = np.arange(n)
        td = q[rows, batch.action] - y
        loss = float(np.mean(td * td))       # the paper's squared TD error
        d_q = np.zeros_like(q)
        d_q[rows, batch.action] = td * np.float32(2.0 / n)
        self.online.backward(inputs, d_q)
        clip_grad_norm(self.online.grad, cfg.max_grad_norm)
        self.optimizer.step(self.online.flat, self.online.grad)
        self.updates += 1
        if self.updates % cfg.target_update_every == 0:
            self.target.copy_from(self.online)
        return loss
