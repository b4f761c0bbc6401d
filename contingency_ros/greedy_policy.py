"""The greedy policy of a Q-network, in numpy: what acts everywhere a trained policy drives.

``GreedyQPolicy`` holds float32 copies of the weights and evaluates argmax_a Q(o, a) with one
matrix product per layer. At the planner's batch sizes (tens to hundreds of rows) that is
cheaper than a torch call, and it needs no torch: offline evaluation, planner rollouts and the
policy nodes load a checkpoint without importing it. Training's network is
``qnetwork.QNetwork`` (torch); the weights carry over in its naming (``layers.<k>.weight``
[out, in], ``layers.<k>.bias`` [out]).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from .qnetwork import QNetwork

Layers = Sequence[tuple[NDArray[np.float32], NDArray[np.float32]]]


def linear_weights(arrays: Mapping[str, Any]) -> list[tuple[NDArray[np.float32],
                                                          NDArray[np.float32]]]:
    """(W^T, b) per linear layer, in layer order, as contiguous float32 numpy arrays, from
    weights in ``QNetwork``'s naming (numpy arrays or torch tensors)."""
    names = sorted({k.rsplit(".", 1)[0] for k in arrays if k.endswith(".weight")},
                   key=lambda n: int(n.split(".")[-1]))
    out = []
    for name in names:
        w = as_array(arrays[f"{name}.weight"]).astype(np.float32)
        b = as_array(arrays[f"{name}.bias"]).astype(np.float32)
        out.append((np.ascontiguousarray(w.T), b.copy()))
    return out


def as_array(value: Any) -> NDArray[Any]:
    """A numpy array from a numpy array or a torch tensor (without importing torch)."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    return np.asarray(value)


def relu_mlp_forward(layers: Layers, x: NDArray[np.float32],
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

    def __init__(self, layers: Layers) -> None:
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

    def actions_into(self, obs: NDArray[np.float32], out: NDArray[np.int64]) -> None:
        """``out[:] = self(obs)`` without the checks and the copy, for the rollout engine's
        own float32 [B, obs] buffers (the same arithmetic, hence the same actions)."""
        relu_mlp_forward(self.layers, obs).argmax(axis=1, out=out)
