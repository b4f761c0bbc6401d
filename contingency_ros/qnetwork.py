"""The Q-network that training optimises (torch).

Acting never needs it: ``greedy_policy.GreedyQPolicy`` evaluates the same weights in numpy.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class QNetwork(nn.Module):
    """MLP: observation [B, obs] -> Q-values [B, n_actions], ReLU hidden layers."""

    def __init__(self, observation_size: int, n_actions: int,
                 hidden_sizes: Sequence[int] = (64, 64)) -> None:
        super().__init__()
        if observation_size < 1 or n_actions < 1 or not hidden_sizes or min(hidden_sizes) < 1:
            raise ValueError(f"bad Q-network shape: obs {observation_size}, actions {n_actions}, "
                             f"hidden {list(hidden_sizes)}")
        self.observation_size = observation_size
        self.n_actions = n_actions
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        layers: list[nn.Module] = []
        width = observation_size
        for h in self.hidden_sizes:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, n_actions))
        self.layers = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.layers(obs)
