"""Low-pass filter on the residual actions only (SPEC / paper "Low Pass Filter"):

    r_lpf = alpha * r + (1 - alpha) * r_lpf_prev        (alpha = 0.1, ``LPFConfig.alpha``)

applied per component of the (num_envs, 12) foot-position residual, in place on the filter
state; the kernel output is not filtered. Starting from ``r_lpf = 0`` under a constant input
``r``, the filtered value after k steps is ``r (1 - (1 - alpha)^k)``.

Both kernels are allocation-free and host-sync-free: safe inside a captured control step.

Runs: ``python -m pytest tests/test_lpf.py -q``.
"""

from __future__ import annotations

import warp as wp


@wp.func
def lpf_update(r: float, r_prev: float, alpha: float) -> float:
    """One step of the first-order filter: ``alpha r + (1 - alpha) r_prev``."""
    return alpha * r + (1.0 - alpha) * r_prev


@wp.kernel
def lpf_step(r: wp.array2d[float], alpha: float, r_lpf: wp.array2d[float]):
    """Filter the residual into the state, in place. Launch with ``dim=(num_envs, 12)``.

    Args:
        r: raw (already clipped) residual. Shape: (num_envs, 12)
        alpha: filter coefficient in (0, 1] (0.1).
        r_lpf: in/out filter state = filtered residual. Shape: (num_envs, 12)
    """
    i, j = wp.tid()
    r_lpf[i, j] = lpf_update(r[i, j], r_lpf[i, j], alpha)


@wp.kernel
def lpf_reset(mask: wp.array[wp.int32], r_lpf: wp.array2d[float], value: float):
    """Set the filter state to ``value`` (usually 0) for envs with ``mask != 0``.

    Launch with ``dim=(num_envs, 12)``.

    Args:
        mask: envs to reset. Shape: (num_envs,), int32
        r_lpf: in/out filter state. Shape: (num_envs, 12)
        value: state after reset.
    """
    i, j = wp.tid()
    if mask[i] != 0:
        r_lpf[i, j] = value
