"""The Q-network arithmetic of training, compiled with one fixed order of operations.

numpy's matrix products call BLAS (OpenBLAS in numpy's wheels), which picks its kernels by the
CPU it runs on (Haswell, SkylakeX, Zen, ...; ``OPENBLAS_CORETYPE`` overrides it): each kernel
sums the products of a dot product in its own order, blocking and vector width, with or without
fused multiply-adds, so the same matrix product rounds differently on different CPUs. A Q-value
differing in its last bit can change an argmax, then an action, an episode, the replay buffer
and every weight after it. The loops here fix the order instead: every output element of a
matrix product is one sum over its inputs in index order, ``((0 + x0 w0) + x1 w1) + ...``, then
the bias; the gradients likewise (over the batch rows in order). They are compiled by numba
without ``fastmath``, so LLVM may neither reorder a sum nor fuse a multiply and an add (it
vectorises across the independent output elements only), and every operation is an IEEE-754
float32 multiply or add: the result is the same bit for bit on any x86-64 CPU, whatever its
vector width. ``test/test_training_determinism.py`` trains under different OpenBLAS and torch
kernels and thread counts and requires identical weights.

The parameters are one flat float32 vector, layer after layer: W [in, out] row-major, then
b [out] (``mlp.NumpyMLP.views``). Activations are one flat float32 vector too: the input, then
each layer's output, each a block [rows, size] row-major.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True, nogil=True, inline="always")
def _matmul(a: NDArray[np.float32], b: NDArray[np.float32], c: NDArray[np.float32]) -> None:
    """c = a b ([m, t] [t, n]): c[i, j] = ((0 + a[i, 0] b[0, j]) + a[i, 1] b[1, j]) + ...

    Row by row of c, eight terms of every sum at a time (in their order), the loop over the
    independent columns j innermost: LLVM vectorises it without reordering any sum."""
    zero = np.float32(0.0)
    m, t_len = a.shape
    n = b.shape[1]
    t8 = t_len - t_len % 8
    for i in range(m):
        ai = a[i]
        ci = c[i]
        for j in range(n):
            ci[j] = zero
        for t in range(0, t8, 8):
            x0, x1, x2, x3 = ai[t], ai[t + 1], ai[t + 2], ai[t + 3]
            x4, x5, x6, x7 = ai[t + 4], ai[t + 5], ai[t + 6], ai[t + 7]
            b0, b1, b2, b3 = b[t], b[t + 1], b[t + 2], b[t + 3]
            b4, b5, b6, b7 = b[t + 4], b[t + 5], b[t + 6], b[t + 7]
            for j in range(n):
                ci[j] = (((((((ci[j] + x0 * b0[j]) + x1 * b1[j]) + x2 * b2[j]) + x3 * b3[j])
                          + x4 * b4[j]) + x5 * b5[j]) + x6 * b6[j]) + x7 * b7[j]
        for t in range(t8, t_len):
            x = ai[t]
            bt = b[t]
            for j in range(n):
                ci[j] += x * bt[j]


@numba.njit(cache=True, nogil=True, inline="always")
def _dense(x: NDArray[np.float32], w: NDArray[np.float32], b: NDArray[np.float32],
           y: NDArray[np.float32], relu: bool) -> None:
    """y = x W + b [rows, out] (the product summed over the inputs in order, then the bias),
    ReLU'd if ``relu``."""
    zero = np.float32(0.0)
    _matmul(x, w, y)
    for r in range(y.shape[0]):
        yr = y[r]
        for j in range(y.shape[1]):
            v = yr[j] + b[j]
            if relu and v < zero:
                v = zero
            yr[j] = v


@numba.njit(cache=True, nogil=True, inline="always")
def _dense_grad(x: NDArray[np.float32], g: NDArray[np.float32], gw: NDArray[np.float32],
                gb: NDArray[np.float32]) -> None:
    """gW = x^T g [in, out] and gb = sum_r g [out], summed over the rows r in order."""
    zero = np.float32(0.0)
    _matmul(np.ascontiguousarray(x.T), g, gw)
    for j in range(gb.shape[0]):
        gb[j] = zero
    for r in range(g.shape[0]):
        gr = g[r]
        for j in range(gb.shape[0]):
            gb[j] += gr[j]


@numba.njit(cache=True, nogil=True, inline="always")
def _dense_input_grad(g: NDArray[np.float32], w: NDArray[np.float32], x: NDArray[np.float32],
                      gx: NDArray[np.float32]) -> None:
    """gx = g W^T [rows, in] (summed over the outputs j in order), zero where the layer input
    x (a ReLU output) is not positive."""
    zero = np.float32(0.0)
    _matmul(g, np.ascontiguousarray(w.T), gx)
    for r in range(gx.shape[0]):
        gxr = gx[r]
        xr = x[r]
        for k in range(gx.shape[1]):
            if xr[k] <= zero:
                gxr[k] = zero


@numba.njit(cache=True, nogil=True, inline="always")
def _offsets(sizes: NDArray[np.int64], rows: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Offsets of each layer's W in the parameters and of each layer's input in ``acts``."""
    n_layers = sizes.shape[0] - 1
    params = np.zeros(n_layers + 1, dtype=np.int64)
    cols = np.zeros(n_layers + 2, dtype=np.int64)
    for layer in range(n_layers):
        params[layer + 1] = params[layer] + sizes[layer] * sizes[layer + 1] + sizes[layer + 1]
    for layer in range(n_layers + 1):
        cols[layer + 1] = cols[layer] + rows * sizes[layer]
    return params, cols


@numba.njit(cache=True, nogil=True)
def mlp_forward(flat: NDArray[np.float32], sizes: NDArray[np.int64], x: NDArray[np.float32],
                acts: NDArray[np.float32]) -> None:
    """Fill ``acts`` (flat, rows * sum(sizes)): x, then each layer's output (ReLU but the
    last's), each block [rows, size] row-major."""
    rows = x.shape[0]
    n_layers = sizes.shape[0] - 1
    params, cols = _offsets(sizes, rows)
    acts[cols[0]:cols[1]] = x.reshape(rows * sizes[0])
    for layer in range(n_layers):
        fan_in, fan_out = sizes[layer], sizes[layer + 1]
        p = params[layer]
        w = flat[p:p + fan_in * fan_out].reshape((fan_in, fan_out))
        b = flat[p + fan_in * fan_out:p + fan_in * fan_out + fan_out]
        h = acts[cols[layer]:cols[layer + 1]].reshape((rows, fan_in))
        y = acts[cols[layer + 1]:cols[layer + 2]].reshape((rows, fan_out))
        _dense(h, w, b, y, layer < n_layers - 1)


@numba.njit(cache=True, nogil=True)
def mlp_backward(flat: NDArray[np.float32], sizes: NDArray[np.int64], acts: NDArray[np.float32],
                 d_out: NDArray[np.float32], grad: NDArray[np.float32]) -> None:
    """Write dL/d(parameters) into ``grad`` (the layout of ``flat``) from dL/d(output)
    ``d_out`` [rows, out] and the activations of ``mlp_forward``."""
    rows = d_out.shape[0]
    n_layers = sizes.shape[0] - 1
    params, cols = _offsets(sizes, rows)
    g = d_out
    for layer in range(n_layers - 1, -1, -1):
        fan_in, fan_out = sizes[layer], sizes[layer + 1]
        p = params[layer]
        x = acts[cols[layer]:cols[layer + 1]].reshape((rows, fan_in))
        gw = grad[p:p + fan_in * fan_out].reshape((fan_in, fan_out))
        gb = grad[p + fan_in * fan_out:p + fan_in * fan_out + fan_out]
        _dense_grad(x, g, gw, gb)
        if layer > 0:
            w = flat[p:p + fan_in * fan_out].reshape((fan_in, fan_out))
            gx = np.empty((rows, fan_in), dtype=np.float32)
            _dense_input_grad(g, w, x, gx)
            g = gx


@numba.njit(cache=True, nogil=True)
def sum_of_squares(x: NDArray[np.float32]) -> float:
    """sum x_i^2 in index order, in float64."""
    s = 0.0
    for i in range(x.shape[0]):
        v = np.float64(x[i])
        s += v * v
    return s
