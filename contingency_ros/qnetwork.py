"""The Q-network of a policy, and its greedy policy for fast batched inference.

``QNetwork`` (torch) is what training optimises. ``GreedyQPolicy`` holds a float32 numpy copy of
the same weights and evaluates argmax_a Q(o, a) with three matrix products: at the planner's
batch sizes (hundreds of rows) that is cheaper than a torch call, and it is the one inference
path used everywhere a trained policy acts (offline evaluation, planner rollouts, policy nodes).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from numpy.typing import NDArray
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


def linear_weights(state_dict: Mapping[str, torch.Tensor]) -> list[tuple[NDArray[np.float32],
                                                                          NDArray[np.float32]]]:
    """(W^T, b) per linear layer, in order, as contiguous float32 numpy arrays."""
    names = sorted({k.rsplit(".", 1)[0] for k in state_dict if k.endswith(".weight")},
                   key=lambda n: int(n.split(".")[-1]))
    out = []
    for name in names:
        w = state_dict[f"{name}.weight"].detach().cpu().numpy().astype(np.float32)
        b = state_dict[f"{name}.bias"].detach().cpu().numpy().astype(np.float32)
        out.append((np.ascontiguousarray(w.T), b.copy()))
    return out


def relu_mlp_forward(layers: Sequence[tuple[NDArray[np.float32], NDArray[np.float32]]],
                     x: NDArray[np.float32],
                     inputs: list[NDArray[np.float32]] | None = None) -> NDArray[np.float32]:
    """x @ W + b per layer (W [in, out]), ReLU between layers, float32. With ``inputs``, the
    input of every layer (x, then each post-ReLU activation) is appended to it (for a backward
    pass)."""
    h = np.asarray(x, dtype=np.float32)
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        if inputs is not None:
            inputs.append(h)
        h = h @ w
        h += b
        if i < last:
            np.maximum(h, 0.0, out=h)
    return h


class GreedyQPolicy:
    """argmax_a Q(o, a) with numpy; ties to the lowest action index (as torch's argmax)."""

    def __init__(self, layers: Sequence[tuple[NDArray[np.float32], NDArray[np.float32]]]) -> None:
        if not layers:
            raise ValueError("a Q-network needs at least one layer")
        self.layers = [(np.ascontiguousarray(w, dtype=np.float32), np.asarray(b, np.float32))
                       for w, b in layers]
        self.observation_size = int(self.layers[0][0].shape[0])
        self.n_actions = int(self.layers[-1][0].shape[1])

    @classmethod
    def from_network(cls, net: QNetwork) -> GreedyQPolicy:
        return cls(linear_weights(net.state_dict()))

    def q_values(self, obs: NDArray[np.float32]) -> NDArray[np.float32]:
        h = np.asarray(obs, dtype=np.float32)
        if h.ndim != 2 or h.shape[1] != self.observation_size:
            raise ValueError(f"observations must be [B, {self.observation_size}], got {h.shape}")
        return relu_mlp_forward(self.layers, h)

    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.int64]:
        return np.argmax(self.q_values(obs), axis=1).astype(np.int64)
