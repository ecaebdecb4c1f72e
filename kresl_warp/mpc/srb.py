"""Single-rigid-body model of the convex MPC: 13-dim state, yaw-frame linearisation, ZOH.

State ``x = (roll, pitch, yaw, p_x, p_y, p_z, w_x, w_y, w_z, v_x, v_y, v_z, -g)`` in the
yaw-aligned frame (world axes rotated by the current yaw, origin under the CoM), with the current
yaw taken as 0. Inputs are the ground reaction forces on the four feet, ``u = (f_FR, f_FL, f_RR,
f_RL)`` (12), in the same frame. Continuous dynamics, linearised about the current roll and pitch
and the current foot positions (the convex-MPC model of Di Carlo et al. 2018, as in
google-research/motion_imitation's MPC):

    d(rpy)/dt = T(pitch) w            T = [[1/cos p, 0, 0], [0, 1, 0], [tan p, 0, 1]]
    dp/dt     = v
    dw/dt     = I_w^-1 sum_i r_i x f_i     I_w = R I R^T,  r_i = R foot_i,  R = Ry(pitch) Rx(roll)
    dv/dt     = sum_i f_i / m + (0, 0, -g)

Both the continuous ``A`` and the augmented ``[[A, B], [0, 0]]`` are nilpotent of order 3
(``A^3 = 0``, ``A^2 B = 0``), so the zero-order-hold discretisation is exact in closed form:
``Ad = I + A dt + A^2 dt^2 / 2``, ``Bd = B dt + A B dt^2 / 2``.

All functions are batched over a leading env axis N and use numpy float64.
"""

from __future__ import annotations

import numpy as np

STATE_DIM = 13
"""Size of the MPC state."""
FORCE_DIM = 12
"""Size of the input: 3 force components x 4 legs."""

ROLL, PITCH, YAW = 0, 1, 2
POS = slice(3, 6)
ANG_VEL = slice(6, 9)
LIN_VEL = slice(9, 12)
GRAVITY = 12


def rot_roll_pitch(roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """Trunk -> yaw-aligned frame rotation ``Ry(pitch) Rx(roll)`` (ZYX Euler with yaw 0).

    Args:
        roll, pitch: Shape (N,) [rad].
    Returns:
        Shape (N, 3, 3).
    """
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    r = np.zeros(roll.shape + (3, 3))
    r[:, 0, 0] = cp
    r[:, 0, 1] = sp * sr
    r[:, 0, 2] = sp * cr
    r[:, 1, 1] = cr
    r[:, 1, 2] = -sr
    r[:, 2, 0] = -sp
    r[:, 2, 1] = cp * sr
    r[:, 2, 2] = cp * cr
    return r


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices: ``skew(a) @ b == cross(a, b)``. Shape (..., 3) -> (..., 3, 3)."""
    s = np.zeros(v.shape[:-1] + (3, 3))
    s[..., 0, 1] = -v[..., 2]
    s[..., 0, 2] = v[..., 1]
    s[..., 1, 0] = v[..., 2]
    s[..., 1, 2] = -v[..., 0]
    s[..., 2, 0] = -v[..., 1]
    s[..., 2, 1] = v[..., 0]
    return s


def continuous_model(
    pitch: np.ndarray, feet_yaw: np.ndarray, mass: np.ndarray, inertia_yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time ``A`` and ``B`` of the yaw-frame linearised single rigid body.

    Args:
        pitch: current pitch [rad]. Shape (N,).
        feet_yaw: foot positions relative to the CoM in the yaw-aligned frame [m]. Shape (N, 4, 3).
        mass: body mass [kg]. Shape (N,).
        inertia_yaw: inertia about the CoM in the yaw-aligned frame ``R I R^T``. Shape (N, 3, 3).
    Returns:
        ``A`` shape (N, 13, 13), ``B`` shape (N, 13, 12).
    """
    n = pitch.shape[0]
    a = np.zeros((n, STATE_DIM, STATE_DIM))
    cp = np.cos(pitch)
    a[:, 0, 6] = 1.0 / cp
    a[:, 1, 7] = 1.0
    a[:, 2, 6] = np.tan(pitch)
    a[:, 2, 8] = 1.0
    a[:, 3, 9] = a[:, 4, 10] = a[:, 5, 11] = 1.0
    a[:, 11, GRAVITY] = 1.0

    b = np.zeros((n, STATE_DIM, 4, 3))
    inv_i = np.linalg.inv(inertia_yaw)  # (N, 3, 3)
    b[:, ANG_VEL] = np.einsum("nij,nljk->nilk", inv_i, skew(feet_yaw))
    inv_m = 1.0 / mass
    for k in range(3):
        b[:, 9 + k, :, k] = inv_m[:, None]
    return a, b.reshape(n, STATE_DIM, FORCE_DIM)


def discretise(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order hold of :func:`continuous_model` (its augmented matrix is nilpotent of
    order 3, so ``expm`` truncates after the quadratic term).

    Args:
        a: Shape (N, 13, 13). b: Shape (N, 13, 12). dt: step [s].
    Returns:
        ``Ad`` shape (N, 13, 13), ``Bd`` shape (N, 13, 12).
    """
    ab = a @ b
    ad = np.eye(STATE_DIM) + a * dt + (a @ a) * (0.5 * dt * dt)
    bd = b * dt + ab * (0.5 * dt * dt)
    return ad, bd


def initial_state(
    roll: np.ndarray, pitch: np.ndarray, height: np.ndarray, w: np.ndarray, v: np.ndarray, g: float
) -> np.ndarray:
    """Current MPC state: yaw 0, CoM at (0, 0, height). Shapes (N,) and (N, 3) -> (N, 13)."""
    x = np.zeros((roll.shape[0], STATE_DIM))
    x[:, ROLL] = roll
    x[:, PITCH] = pitch
    x[:, 5] = height
    x[:, ANG_VEL] = w
    x[:, LIN_VEL] = v
    x[:, GRAVITY] = -g
    return x


def reference(
    v_des: np.ndarray, yaw_rate_des: np.ndarray, height_des: np.ndarray, horizon: int, dt: float, g: float
) -> np.ndarray:
    """Desired states at steps 1..horizon: the commanded planar velocity and yaw rate integrated
    from the current (origin, yaw 0) state, level roll and pitch, the commanded height.

    Args:
        v_des: Shape (N, 2) [m/s]. yaw_rate_des, height_des: Shape (N,).
    Returns:
        Shape (N, horizon, 13).
    """
    n = v_des.shape[0]
    t = dt * np.arange(1, horizon + 1)  # (H,)
    r = np.zeros((n, horizon, STATE_DIM))
    r[:, :, YAW] = yaw_rate_des[:, None] * t
    r[:, :, 3] = v_des[:, None, 0] * t
    r[:, :, 4] = v_des[:, None, 1] * t
    r[:, :, 5] = height_des[:, None]
    r[:, :, 8] = yaw_rate_des[:, None]
    r[:, :, 9] = v_des[:, None, 0]
    r[:, :, 10] = v_des[:, None, 1]
    r[:, :, GRAVITY] = -g
    return r


def ad_pattern() -> np.ndarray:
    """Structural non-zeros of ``Ad`` for any state (bool, shape (13, 13)); the sparse QP keeps
    this pattern fixed so PIQP can update values in place."""
    s = np.zeros((STATE_DIM, STATE_DIM), dtype=bool)
    s[0:3, 6:9] = True
    s[3, 9] = s[4, 10] = s[5, 11] = True
    s[11, GRAVITY] = True
    si = s.astype(int)
    return np.eye(STATE_DIM, dtype=bool) | s | ((si @ si) > 0)
