"""The frozen kernel MLP evaluated by Warp kernels, so the kernel controller runs inside the
captured control step (no torch, no host sync in the loop).

A layer is one tiled launch of :func:`dense_layer`: each block computes a ``(tile_m, TILE_N)``
block of ``y = act(x W^T + b)`` with ``wp.tile_matmul`` over ``TILE_K``-wide slices of the input
(zero-filled past the array's edges, so any width works). Tiles let the compiler vectorise the
inner products on the CPU, where a thread per output neuron runs scalar code (6-9x slower at
16-256 rows: ``benchmarks/mlp_speed.py``), and use the GPU's shared memory on CUDA. Input normalisation,
output de-normalisation and the kernel-ind per-leg layout are separate small kernels.
"""

from __future__ import annotations

import functools

import warp as wp

TILE_K = 32
"""Input features per matmul slice."""
TILE_N = 64
"""Output features per block."""
CUDA_BLOCK_DIM = 64
"""Threads per block on CUDA (the CPU runs a block on one thread)."""


def tile_rows(rows: int) -> int:
    """Rows per block: 16 for small batches (the evaluation's 16 envs), 32 from 64 rows on."""
    return 32 if rows >= 64 else 16


@functools.cache
def dense_layer(tile_m: int):
    """The tiled dense layer kernel for ``tile_m`` rows per block. Launch with
    ``wp.launch_tiled(k, dim=(ceil(rows / tile_m), ceil(out / TILE_N)), inputs=[num_k_slices, relu,
    x (rows, in), weight_t (in, out), bias (1, out)], outputs=[y (rows, out)])``:
    ``y = act(x weight_t + bias)``, ``act`` ReLU when ``relu`` is non-zero."""
    tm, tk, tn = int(tile_m), TILE_K, TILE_N

    def dense(nk: int, relu: int, x: wp.array2d[float], weight_t: wp.array2d[float], bias: wp.array2d[float],
              y: wp.array2d[float]):
        i, j = wp.tid()
        acc = wp.tile_zeros(shape=(tm, tn), dtype=float)
        for kk in range(nk):  # a runtime bound: an unrolled loop would hold every slice's tiles at once
            a = wp.tile_load(x, shape=(tm, tk), offset=(i * tm, kk * tk))
            w = wp.tile_load(weight_t, shape=(tk, tn), offset=(kk * tk, j * tn))
            wp.tile_matmul(a, w, acc)
        b = wp.tile_broadcast(wp.tile_load(bias, shape=(1, tn), offset=(0, j * tn)), shape=(tm, tn))
        out = acc + b
        if relu != 0:
            out = wp.tile_map(wp.max, out, wp.tile_zeros(shape=(tm, tn), dtype=float))
        wp.tile_store(y, out, offset=(i * tm, j * tn))

    dense.__name__ = dense.__qualname__ = f"dense_layer_{tm}"
    return wp.kernel(dense, module="unique")


def launch_dense(x: wp.array, weight_t: wp.array, bias: wp.array, relu: bool, y: wp.array) -> None:
    """``y = act(x weight_t + bias)`` for ``x`` (rows, in), ``weight_t`` (in, out), ``bias`` (1, out)."""
    rows, width = x.shape
    out = weight_t.shape[1]
    tm = tile_rows(rows)
    block = CUDA_BLOCK_DIM if x.device.is_cuda else 1
    wp.launch_tiled(dense_layer(tm), dim=((rows + tm - 1) // tm, (out + TILE_N - 1) // TILE_N),
                    inputs=[(width + TILE_K - 1) // TILE_K, int(relu), x, weight_t, bias], outputs=[y],
                    block_dim=block, device=x.device)


@wp.kernel
def normalise_kernel(x: wp.array2d[float], mean: wp.array[float], std: wp.array[float], y: wp.array2d[float]):
    """``y = (x - mean) / std`` per feature."""
    i, j = wp.tid()
    y[i, j] = (x[i, j] - mean[j]) / std[j]


@wp.kernel
def denormalise_kernel(x: wp.array2d[float], mean: wp.array[float], std: wp.array[float], y: wp.array2d[float]):
    """``y = x std + mean`` per feature."""
    i, j = wp.tid()
    y[i, j] = x[i, j] * std[j] + mean[j]
