"""Double DQN with a target network (paper §2.1; van Hasselt et al. 2016).

    L = ( Q_theta(o_t, a_t) - [ r_t + gamma (1 - done) Q_theta'(o', argmax_a' Q_theta(o', a')) ] )^2

The greedy next action comes from the online network theta, its value from the frozen target
network theta'.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..qnetwork import QNetwork
from .replay import ReplayBuffer, Transitions


def ddqn_target_from_q(q_next_online: torch.Tensor, q_next_target: torch.Tensor,
                       reward: torch.Tensor, terminated: torch.Tensor,
                       gamma: float) -> torch.Tensor:
    """r + gamma (1 - terminated) Q'(o', argmax_a Q(o', a)) from both networks' Q(o', .) [B, A]."""
    next_action = q_next_online.argmax(dim=1, keepdim=True)                 # [B, 1] from theta
    next_value = q_next_target.gather(1, next_action).squeeze(1)            # [B] from theta'
    return reward + gamma * (1.0 - terminated) * next_value


def double_dqn_targets(online: nn.Module, target: nn.Module, batch: Transitions,
                       gamma: float) -> torch.Tensor:
    """The regression target of ``batch`` [B] (no gradient)."""
    next_obs = torch.as_tensor(batch.next_obs)
    with torch.no_grad():
        return ddqn_target_from_q(online(next_obs), target(next_obs),
                                  torch.as_tensor(batch.reward),
                                  torch.as_tensor(batch.terminated), gamma)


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
    """One policy being learned: online and target Q-networks, optimiser, replay memory."""

    def __init__(self, observation_size: int, n_actions: int, config: DQNConfig,
                 seed: int) -> None:
        self.config = config
        torch.manual_seed(seed)
        self.online = QNetwork(observation_size, n_actions, config.hidden_sizes)
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=config.learning_rate,
                                          foreach=True)
        self.buffer = ReplayBuffer(config.buffer_capacity, observation_size)
        self.updates = 0
        self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray, epsilon: float) -> np.ndarray:
        """epsilon-greedy actions [B] for observations [B, obs]."""
        with torch.no_grad():
            greedy = self.online(torch.as_tensor(obs)).argmax(dim=1).numpy()
        explore = self.rng.random(obs.shape[0]) < epsilon
        random_a = self.rng.integers(0, self.online.n_actions, obs.shape[0])
        return np.where(explore, random_a, greedy).astype(np.int64)

    def update(self) -> float:
        """One gradient step on a sampled minibatch; returns the loss."""
        batch = self.buffer.sample(self.config.batch_size, self.rng)
        n = self.config.batch_size
        # One online pass over [o_t; o_{t+1}]: Q(o_t, .) for the loss, argmax over Q(o_{t+1}, .)
        # for the Double-DQN target (same result as two passes, half the calls).
        both = self.online(torch.as_tensor(np.concatenate([batch.obs, batch.next_obs])))
        q, q_next_online = both[:n], both[n:].detach()                               # [B, A]
        with torch.no_grad():
            y = ddqn_target_from_q(q_next_online, self.target(torch.as_tensor(batch.next_obs)),
                                   torch.as_tensor(batch.reward),
                                   torch.as_tensor(batch.terminated), self.config.gamma)  # [B]
        q_taken = q.gather(1, torch.as_tensor(batch.action)[:, None]).squeeze(1)      # [B]
        loss = nn.functional.mse_loss(q_taken, y)   # the paper's squared TD error
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.online.parameters(), self.config.max_grad_norm)
        self.optimizer.step()
        self.updates += 1
        if self.updates % self.config.target_update_every == 0:
            self.target.load_state_dict(self.online.state_dict())
        return float(loss.item())
