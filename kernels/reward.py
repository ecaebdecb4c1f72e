"""Reward of the residual agent (SPEC "Residual agent", paper Eq. 2 and its reward table).

Per control step, with RBF features ``phi(target, value, q) = exp(-|target - value|^2 q)`` (a vector
term sums the squared errors over its components before the exponential):

| term        | target             | value                                             |     q | weight |
|-------------|--------------------|---------------------------------------------------|------:|-------:|
| lin_vel     | v_cmd (vx, vy)     | base planar velocity in the heading frame         | 18.42 | 0.0076 |
| ang_vel     | yaw-rate command   | base yaw rate (world z angular velocity)          |  7.47 | 0.0264 |
| upright     | (0, 0, -1)         | gravity direction in the base frame (unit vector) |  2.35 | 0.0298 |
| distance    | 0                  | planar distance to the target D_target [m]        |  0.74 | 0.0169 |
| roll_pitch  | (0, 0)             | (pitch, roll) [rad]                               |  7.47 | 0.0298 |
| fall        | -19.8 when the robot fell this step, else 0                                     |
| target      | +8.75 when D_target <= D_min this step, else 0                                   |

``R = sum of the seven terms``. The SPEC's "CoM" row is the uprightness term: its target
(0, 0, -1) is the gravity direction of an upright trunk. The heading frame is the trunk frame
rotated about world z only (yaw), the frame the command generator's ``(vx, vy)`` live in.

The kernel writes every weighted term separately (``terms``, in :data:`TERM_NAMES` order) so each
can be logged, and their sum (``reward``). Allocation- and sync-free: safe in a captured step.

Runs: ``python -m pytest tests/test_envs.py -q -k reward``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import warp as wp

from kresl_warp.kernels.state import RobotView, StepOutcome

if TYPE_CHECKING:
    from kresl_warp.envs.config import RewardConfig

TERM_NAMES = ("lin_vel", "ang_vel", "upright", "distance", "roll_pitch", "fall", "target")
"""Reward terms in the column order of the ``terms`` output."""

NUM_TERMS = len(TERM_NAMES)


@wp.struct
class RewardParams:
    """Weights and RBF steepness of each term (build with :func:`reward_params`)."""

    w_lin_vel: float
    q_lin_vel: float
    w_ang_vel: float
    q_ang_vel: float
    w_upright: float
    q_upright: float
    w_distance: float
    q_distance: float
    w_roll_pitch: float
    q_roll_pitch: float
    fall_penalty: float
    """Added when the robot fell (negative)."""
    target_bonus: float
    """Added when a target is reached."""


def reward_params(cfg: RewardConfig | None = None) -> RewardParams:
    """Kernel constants from a :class:`~kresl_warp.envs.config.RewardConfig` (SPEC defaults)."""
    if cfg is None:
        from kresl_warp.envs.config import RewardConfig

        cfg = RewardConfig()
    p = RewardParams()
    for name in ("lin_vel", "ang_vel", "upright", "distance", "roll_pitch"):
        weight, q = getattr(cfg, name)
        setattr(p, f"w_{name}", float(weight))
        setattr(p, f"q_{name}", float(q))
    p.fall_penalty = float(cfg.fall_penalty)
    p.target_bonus = float(cfg.target_bonus)
    return p


# ----------------------------------------------------------------------------------------------
# Math
# ----------------------------------------------------------------------------------------------


@wp.func
def rbf(err2: float, q: float) -> float:
    """RBF feature ``exp(-err2 q)`` of a squared error ``err2``."""
    return wp.exp(-err2 * q)


@wp.func
def quat_roll(q: wp.quat) -> float:
    """Roll (rotation about the body x axis, Z-Y-X Euler) of ``q = (x, y, z, w)`` [rad]."""
    return wp.atan2(2.0 * (q[3] * q[0] + q[1] * q[2]), 1.0 - 2.0 * (q[0] * q[0] + q[1] * q[1]))


@wp.func
def quat_pitch(q: wp.quat) -> float:
    """Pitch (rotation about the body y axis, Z-Y-X Euler) of ``q = (x, y, z, w)`` [rad]."""
    return wp.asin(wp.clamp(2.0 * (q[3] * q[1] - q[2] * q[0]), -1.0, 1.0))


@wp.func
def quat_heading(q: wp.quat) -> float:
    """Heading (yaw about world z, Z-Y-X Euler) of ``q = (x, y, z, w)`` [rad]."""
    return wp.atan2(2.0 * (q[3] * q[2] + q[0] * q[1]), 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))


@wp.func
def heading_planar(v: wp.vec3, yaw: float) -> wp.vec2:
    """World vector -> its (x, y) in the heading frame (rotation by ``-yaw`` about z)."""
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    return wp.vec2(c * v[0] + s * v[1], -s * v[0] + c * v[1])


# ----------------------------------------------------------------------------------------------
# Kernel
# ----------------------------------------------------------------------------------------------


@wp.kernel
def reward_kernel(robot: RobotView, command: wp.array2d[float], params: RewardParams, outcome: StepOutcome):
    """Reward of one control step. Launch with ``dim=num_envs``.

    Args:
        robot: trunk pose ``[p, q_xyzw]`` (world) and velocity (linear, angular), world frame.
        command: ``(vx, vy, yaw_rate)`` the robot was tracking this step, heading frame.
            Shape: (num_envs, 3)
        params: :class:`RewardParams`.
        outcome: this step's ``distance`` (planar, to the target, after the step [m]), ``fall``
            and ``reached`` flags; out ``terms`` (weighted, in :data:`TERM_NAMES` order,
            (num_envs, 7)) and ``reward`` (their sum, (num_envs,)).
    """
    i = wp.tid()
    q = wp.transform_get_rotation(robot.root_tf[i])
    v = wp.spatial_top(robot.root_vel[i])
    w = wp.spatial_bottom(robot.root_vel[i])

    vp = heading_planar(v, quat_heading(q))
    ex = command[i, 0] - vp[0]
    ey = command[i, 1] - vp[1]
    t_lin = params.w_lin_vel * rbf(ex * ex + ey * ey, params.q_lin_vel)

    ez = command[i, 2] - w[2]
    t_ang = params.w_ang_vel * rbf(ez * ez, params.q_ang_vel)

    g = wp.quat_rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))
    eg = g - wp.vec3(0.0, 0.0, -1.0)
    t_up = params.w_upright * rbf(wp.dot(eg, eg), params.q_upright)

    d = outcome.distance[i]
    t_dist = params.w_distance * rbf(d * d, params.q_distance)

    pitch = quat_pitch(q)
    roll = quat_roll(q)
    t_rp = params.w_roll_pitch * rbf(pitch * pitch + roll * roll, params.q_roll_pitch)

    t_fall = 0.0
    if outcome.fall[i] != 0:
        t_fall = params.fall_penalty
    t_target = 0.0
    if outcome.reached[i] != 0:
        t_target = params.target_bonus

    terms = outcome.terms
    terms[i, 0] = t_lin
    terms[i, 1] = t_ang
    terms[i, 2] = t_up
    terms[i, 3] = t_dist
    terms[i, 4] = t_rp
    terms[i, 5] = t_fall
    terms[i, 6] = t_target
    outcome.reward[i] = t_lin + t_ang + t_up + t_dist + t_rp + t_fall + t_target
