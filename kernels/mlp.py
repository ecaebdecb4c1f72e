"""The frozen kernel MLP evaluated by Warp kernels, so the kernel controller runs inside the
captured control step (no torch, no host sync in the loop).

A layer is one launch of :data:`dense_kernel` with ``dim = (num_envs, out_features)``: each thread
computes one output neuron ``y = act(b + W x)``. Input normalisation, output de-normalisation and
the kernel-ind per-leg layout are separate small kernels.
"""

from __future__ import annotations

import warp as wp


@wp.kernel
def dense_kernel(
    x: wp.array2d[float],
    weight: wp.array2d[float],
    bias: wp.array[float],
    relu: int,
    y: wp.array2d[float],
):
    """``y[i, j] = act(bias[j] + sum_k weight[j, k] x[i, k])``; weight is (out, in) as in torch."""
    i, j = wp.tid()
    acc = bias[j]
    for k in range(weight.shape[1]):
        acc += weight[j, k] * x[i, k]
    if relu != 0 and acc < 0.0:
        acc = 0.0
    y[i, j] = acc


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
