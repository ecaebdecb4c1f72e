"""NumPy-friendly leg kinematics of the Unitree A1: thin wrappers over ``kernels/ik.py``.

For tests, data processing and the NumPy side of the MPC. Inside the control loop launch the
Warp kernels (or call ``leg_ik`` / ``leg_fk`` from your own kernel) instead: these wrappers
allocate device arrays and copy back to the host on every call.

Inputs may be NumPy arrays (anything ``np.asarray`` takes) or ``wp.array``; they are computed in
float32 on ``device`` and returned as float32 NumPy arrays. A single robot may be passed without
the batch axis, and the result then has none either.

Example::

    from kresl_warp import kinematics as kin
    feet = kin.foot_positions(np.tile([0.0, 0.9, -1.8], 4))   # (4, 3)
    q, unreachable = kin.joint_angles(feet)                    # (12,), (4,)
"""

from __future__ import annotations

import numpy as np
import warp as wp

from kresl_warp.kernels import ik as _ik

HIP_OFFSETS = np.array(
    [
        [_ik.HIP_X, -_ik.HIP_Y, 0.0],  # FR
        [_ik.HIP_X, _ik.HIP_Y, 0.0],  # FL
        [-_ik.HIP_X, -_ik.HIP_Y, 0.0],  # RR
        [-_ik.HIP_X, _ik.HIP_Y, 0.0],  # RL
    ]
)
"""Hip (abduction) joint positions in the trunk frame [m]. Shape: (4, 3), legs FR, FL, RR, RL."""
HIP_OFFSETS.setflags(write=False)

ABD_OFFSET = _ik.ABD_OFFSET
"""Hip-to-thigh-joint lateral offset [m] (-y for right legs, +y for left legs)."""
L_THIGH = _ik.L_THIGH
"""Thigh length [m]."""
L_CALF = _ik.L_CALF
"""Calf length, knee to foot centre [m]."""
FOOT_RADIUS = 0.02
"""Foot sphere radius [m]. Foot positions are sphere centres; the contact is this far below."""
KNEE_RANGE = (_ik.KNEE_MIN, _ik.KNEE_MAX)
"""Knee joint limits [rad]; IK always returns a knee angle inside them."""
R_MIN = _ik.R_MIN
"""Shortest reachable leg-plane hip-to-foot distance (knee fully folded) [m]."""
R_MAX = _ik.R_MAX
"""Longest reachable leg-plane hip-to-foot distance (knee at its extension limit) [m]."""

LEG_SIDES = np.array([-1.0, 1.0, -1.0, 1.0])
"""Lateral side of each leg: -1 right (FR, RR), +1 left (FL, RL). Shape: (4,)."""


def _as_numpy(x, name: str) -> np.ndarray:
    if isinstance(x, wp.array):
        x = x.numpy()
    try:
        return np.asarray(x, dtype=np.float32)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a numeric array: {err}") from None


def _joint_batch(q, name: str = "q") -> tuple[np.ndarray, bool]:
    """``q`` as a (N, 12) float32 array, and whether the caller passed a single (12,) vector."""
    arr = _as_numpy(q, name)
    if arr.shape == (12,):
        return arr.reshape(1, 12), True
    if arr.ndim == 2 and arr.shape[1] == 12:
        return np.ascontiguousarray(arr), False
    raise ValueError(f"{name} must have shape (N, 12) or (12,), got {arr.shape}")


def _feet_batch(feet) -> tuple[np.ndarray, bool]:
    """``feet`` as a (N, 4, 3) float32 array, and whether the caller passed a single robot.

    Accepted shapes: (N, 4, 3), (4, 3), (N, 12) (xyz per leg, as the kernel MLP emits) and (12,).
    """
    arr = _as_numpy(feet, "feet")
    if arr.shape in ((4, 3), (12,)):
        return arr.reshape(1, 4, 3), True
    if arr.ndim == 3 and arr.shape[1:] == (4, 3):
        return np.ascontiguousarray(arr), False
    if arr.ndim == 2 and arr.shape[1] == 12:
        return np.ascontiguousarray(arr.reshape(-1, 4, 3)), False
    raise ValueError(f"feet must have shape (N, 4, 3), (4, 3), (N, 12) or (12,), got {arr.shape}")


def foot_positions(q, device: str = "cpu") -> np.ndarray:
    """Forward kinematics: foot centres in the trunk frame.

    Args:
        q: joint angles [rad]. Shape: (N, 12) or (12,), FR(hip, thigh, calf), FL, RR, RL.
        device: Warp device to compute on.

    Returns:
        Foot centres [m], float32. Shape: (N, 4, 3), or (4, 3) for a (12,) input.
    """
    qn, single = _joint_batch(q)
    n = qn.shape[0]
    out = np.zeros((n, 4, 3), dtype=np.float32)
    if n:
        q_wp = wp.array(qn, dtype=float, device=device)
        feet_wp = wp.empty((n, 4), dtype=wp.vec3, device=device)
        wp.launch(
            _ik.foot_positions_kernel, dim=(n, 4), inputs=[q_wp], outputs=[feet_wp], device=device
        )
        out = feet_wp.numpy().reshape(n, 4, 3)
    return out[0] if single else out


def joint_angles(feet, device: str = "cpu") -> tuple[np.ndarray, np.ndarray]:
    """Inverse kinematics (knee-negative branch), clamping unreachable targets onto the workspace.

    Args:
        feet: foot targets in the trunk frame [m]. Shape: (N, 4, 3), (N, 12), (4, 3) or (12,).
        device: Warp device to compute on.

    Returns:
        ``(q, unreachable)``: joint angles [rad], float32, shape (N, 12); and a bool mask of the
        targets that were clamped, shape (N, 4). Without the batch axis for a single robot.
        ``foot_positions(q)`` is the (clamped) target.
    """
    fn, single = _feet_batch(feet)
    n = fn.shape[0]
    q = np.zeros((n, 12), dtype=np.float32)
    flags = np.zeros((n, 4), dtype=bool)
    if n:
        feet_wp = wp.array(fn, dtype=wp.vec3, device=device)
        q_wp = wp.empty((n, 12), dtype=float, device=device)
        flag_wp = wp.empty((n, 4), dtype=wp.int32, device=device)
        wp.launch(
            _ik.joint_angles_kernel,
            dim=(n, 4),
            inputs=[feet_wp],
            outputs=[q_wp, flag_wp],
            device=device,
        )
        q = q_wp.numpy()
        flags = flag_wp.numpy().astype(bool)
    return (q[0], flags[0]) if single else (q, flags)


def foot_jacobians(q, device: str = "cpu") -> np.ndarray:
    """Trunk-frame foot Jacobians ``J[n, leg, r, c] = d foot[n, leg, r] / d q[n, 3 leg + c]``.

    Args:
        q: joint angles [rad]. Shape: (N, 12) or (12,).
        device: Warp device to compute on.

    Returns:
        Jacobians [m / rad], float32. Shape: (N, 4, 3, 3), or (4, 3, 3) for a (12,) input.
    """
    qn, single = _joint_batch(q)
    n = qn.shape[0]
    out = np.zeros((n, 4, 3, 3), dtype=np.float32)
    if n:
        q_wp = wp.array(qn, dtype=float, device=device)
        jac_wp = wp.empty((n, 4), dtype=wp.mat33, device=device)
        wp.launch(
            _ik.foot_jacobians_kernel, dim=(n, 4), inputs=[q_wp], outputs=[jac_wp], device=device
        )
        out = jac_wp.numpy().reshape(n, 4, 3, 3)
    return out[0] if single else out
