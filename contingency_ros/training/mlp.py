"""The Q-network as training sees it: a float32 MLP in numpy with its own backward pass and Adam.

The networks are tiny (10 -> 64 -> 64 -> 6) and the minibatches small (64 rows), so a torch
update is almost all per-operator overhead (about 1.5 ms here, for well under 1 MFLOP of work).
The same update in numpy, with every parameter in one flat vector (one Adam step, one gradient
norm, one copy for the target network), costs a fraction of that. The mathematics is torch's:
``nn.Linear`` layers with ReLU, the mean squared error, ``clip_grad_norm_`` and ``torch.optim.
Adam`` with its defaults; ``test/test_dqn.py`` checks an update against torch's.

Weights leave (and may enter) as ``QNetwork`` (torch) state dicts, so checkpoints are torch's.

Every matrix product runs in ``kernels.py`` (compiled loops with one fixed order of operations)
rather than BLAS, and initialisation draws from numpy's seeded generator rather than torch's
``nn.Linear`` init (whose kernels differ by CPU too): the same seed gives the same weights bit for
bit on any x86-64 CPU (``models/README.md``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from numpy.typing import NDArray

from ..greedy_policy import linear_weights
from ..qnetwork import QNetwork
from .kernels import mlp_backward, mlp_forward, sum_of_squares

F32 = NDArray[np.float32]


class NumpyMLP:
    """ReLU MLP whose parameters are views into one flat float32 vector ``flat``."""

    def __init__(self, sizes: Sequence[int]) -> None:
        if len(sizes) < 2 or min(sizes) < 1:
            raise ValueError(f"bad MLP layer sizes {list(sizes)}")
        self.sizes = tuple(int(s) for s in sizes)
        count = sum(i * o + o for i, o in zip(self.sizes[:-1], self.sizes[1:], strict=True))
        self.flat: F32 = np.zeros(count, dtype=np.float32)
        self.layers = self.views(self.flat)
        self.grad: F32 = np.zeros_like(self.flat)     # written by ``backward``
        self._sizes = np.asarray(self.sizes, dtype=np.int64)

    def views(self, flat: F32) -> list[tuple[F32, F32]]:
        """(W [in, out], b [out]) per layer, as views into ``flat`` (parameters or gradients)."""
        out, at = [], 0
        for i, o in zip(self.sizes[:-1], self.sizes[1:], strict=True):
            w = flat[at:at + i * o].reshape(i, o)
            at += i * o
            out.append((w, flat[at:at + o]))
            at += o
        return out

    @classmethod
    def initialised(cls, sizes: Sequence[int], rng: np.random.Generator) -> NumpyMLP:
        """Weights and biases uniform on [-1/sqrt(fan_in), 1/sqrt(fan_in)), the distribution of
        torch's ``nn.Linear`` init, drawn from ``rng`` layer by layer (W [in, out] row-major,
        then b). Exact IEEE arithmetic on numpy's generator, so the same on every CPU."""
        mlp = cls(sizes)
        for (w, b), fan_in in zip(mlp.layers, mlp.sizes[:-1], strict=True):
            bound = 1.0 / np.sqrt(np.float64(fan_in))
            for p in (w, b):
                p[...] = (bound * (2.0 * rng.random(p.shape) - 1.0)).astype(np.float32)
        return mlp

    # ----------------------------------------------------------------------- torch interchange
    @classmethod
    def from_network(cls, net: QNetwork) -> NumpyMLP:
        mlp = cls((net.observation_size, *net.hidden_sizes, net.n_actions))
        mlp.load_state_dict(net.state_dict())
        return mlp

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        given = linear_weights(state)
        if len(given) != len(self.layers):
            raise ValueError(f"state dict has {len(given)} linear layers, the MLP "
                             f"{len(self.layers)}")
        for (w, b), (w_given, b_given) in zip(self.layers, given, strict=True):
            w[...] = w_given
            b[...] = b_given

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The weights in ``QNetwork``'s naming and layout (torch tensors, copies)."""
        out: dict[str, torch.Tensor] = {}
        for k, (w, b) in enumerate(self.layers):
            out[f"layers.{2 * k}.weight"] = torch.from_numpy(np.ascontiguousarray(w.T).copy())
            out[f"layers.{2 * k}.bias"] = torch.from_numpy(b.copy())
        return out

    def to_network(self) -> QNetwork:
        net = QNetwork(self.sizes[0], self.sizes[-1], self.sizes[1:-1])
        net.load_state_dict(self.state_dict())
        return net

    def copy_from(self, other: NumpyMLP) -> None:
        self.flat[...] = other.flat

    # ------------------------------------------------------------------------------- compute
    def __call__(self, x: F32) -> F32:
        return self.forward(x)[0]

    def forward(self, x: F32) -> tuple[F32, F32]:
        """Output [rows, out] and every layer's input (x, then each post-ReLU activation) in
        one flat vector, for ``backward`` (``kernels.py``)."""
        x = np.ascontiguousarray(x, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.sizes[0]:
            raise ValueError(f"inputs must be [B, {self.sizes[0]}], got {x.shape}")
        rows = x.shape[0]
        acts = np.empty(rows * sum(self.sizes), dtype=np.float32)
        mlp_forward(self.flat, self._sizes, x, acts)
        return acts[acts.size - rows * self.sizes[-1]:].reshape(rows, self.sizes[-1]), acts

    def backward(self, acts: F32, d_out: F32) -> None:
        """Gradient of a loss with dL/d(output) = ``d_out``, written into the flat ``grad``;
        ``acts`` from ``forward``."""
        mlp_backward(self.flat, self._sizes, acts, np.ascontiguousarray(d_out, np.float32),
                     self.grad)


@dataclass
class Adam:
    """``torch.optim.Adam`` with its defaults (no weight decay, no amsgrad), on a flat vector."""

    size: int
    lr: float
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    step_count: int = 0
    m: F32 = field(init=False)
    v: F32 = field(init=False)

    def __post_init__(self) -> None:
        self.m = np.zeros(self.size, dtype=np.float32)
        self.v = np.zeros(self.size, dtype=np.float32)
        self._tmp = np.zeros(self.size, dtype=np.float32)

    def step(self, params: F32, grad: F32) -> None:
        b1, b2 = self.betas
        self.step_count += 1
        t = self.step_count
        self.m *= b1
        self.m += (1.0 - b1) * grad
        self.v *= b2
        np.multiply(grad, grad, out=self._tmp)
        self._tmp *= 1.0 - b2
        self.v += self._tmp
        step_size = self.lr / (1.0 - b1 ** t)
        np.sqrt(self.v, out=self._tmp)
        self._tmp /= np.float32(np.sqrt(1.0 - b2 ** t))
        self._tmp += np.float32(self.eps)
        np.divide(self.m, self._tmp, out=self._tmp)
        self._tmp *= np.float32(step_size)
        params -= self._tmp


def clip_grad_norm(grad: F32, max_norm: float) -> float:
    """``torch.nn.utils.clip_grad_norm_`` on a flat gradient; returns the norm before."""
    norm = float(np.sqrt(sum_of_squares(grad)))
    coef = max_norm / (norm + 1e-6)
    if coef < 1.0:
        grad *= np.float32(coef)
    return norm
