"""The residual agent's observation (SPEC "Residual agent", paper Table "state features"): 54 floats.

| slice   | name          | n  | what                                                                   |
|---------|---------------|----|------------------------------------------------------------------------|
| 0:3     | base_lin_vel  | 3  | trunk COM linear velocity in the base frame [m/s]                      |
| 3:6     | base_ang_vel  | 3  | trunk angular velocity in the base frame [rad/s]                       |
| 6:8     | v_cmd         | 2  | commanded (vx, vy), heading frame [m/s]                                |
| 8:9     | yaw_cmd       | 1  | commanded yaw rate [rad/s]                                             |
| 9:21    | q             | 12 | joint angles [rad], FR(hip, thigh, calf), FL, RR, RL                   |
| 21:33   | qd            | 12 | joint velocities [rad/s]                                               |
| 33:36   | com           | 3  | trunk origin relative to the centroid of the four feet, heading frame [m] |
| 36:37   | pitch         | 1  | trunk pitch [rad] (Z-Y-X Euler)                                        |
| 37:38   | roll          | 1  | trunk roll [rad]                                                       |
| 38:42   | foot_contact  | 4  | 1 where the foot touches something, FR, FL, RR, RL                     |
| 42:54   | residual      | 12 | low-pass-filtered residual applied this step [m] (delta A^lpf_t-1) |

"CoM position" (the paper does not say in which frame) is the trunk origin seen from the support:
the mean of the four feet (FK of q) subtracted, the vector rotated into the heading frame (yaw
removed, roll and pitch kept). Its z is the height of the trunk above its feet (~0.27 m standing),
its x, y the offset of the trunk over the support polygon: bounded, and the same on any terrain,
unlike a world position. Just-reset envs report no foot contact (they start in the air).
"""

from __future__ import annotations

import warp as wp

from kresl_warp.config import NUM_JOINTS
from kresl_warp.kernels.ik import leg_fk
from kresl_warp.kernels.reward import heading_planar, quat_heading, quat_pitch, quat_roll
from kresl_warp.kernels.state import RobotView

OBS_TERMS = (
    ("base_lin_vel", 3),
    ("base_ang_vel", 3),
    ("v_cmd", 2),
    ("yaw_cmd", 1),
    ("q", 12),
    ("qd", 12),
    ("com", 3),
    ("pitch", 1),
    ("roll", 1),
    ("foot_contact", 4),
    ("residual", 12),
)
"""Observation terms in order, with their sizes."""

OBS_DIM = sum(n for _, n in OBS_TERMS)
"""Observation size (54)."""


def obs_slices() -> dict[str, slice]:
    """Name -> column slice of each term in the observation."""
    out, k = {}, 0
    for name, n in OBS_TERMS:
        out[name] = slice(k, k + n)
        k += n
    return out


# the first column of each term, as observation_kernel writes it (never a literal index)
_COL = {name: cut.start for name, cut in obs_slices().items()}
_LIN_VEL = wp.constant(_COL["base_lin_vel"])
_ANG_VEL = wp.constant(_COL["base_ang_vel"])
_V_CMD = wp.constant(_COL["v_cmd"])
_YAW_CMD = wp.constant(_COL["yaw_cmd"])
_Q = wp.constant(_COL["q"])
_QD = wp.constant(_COL["qd"])
_COM = wp.constant(_COL["com"])
_PITCH = wp.constant(_COL["pitch"])
_ROLL = wp.constant(_COL["roll"])
_FOOT_CONTACT = wp.constant(_COL["foot_contact"])
_RESIDUAL = wp.constant(_COL["residual"])
_NUM_JOINTS = wp.constant(NUM_JOINTS)


@wp.func
def support_relative_com(q_rot: wp.quat, joints: wp.array2d[float], i: int) -> wp.vec3:
    """Trunk origin minus the feet centroid, in the heading frame [m]."""
    c = wp.vec3(0.0)
    for leg in range(4):
        j = 3 * leg
        c = c + leg_fk(leg, wp.vec3(joints[i, j], joints[i, j + 1], joints[i, j + 2]))
    rel = wp.quat_rotate(q_rot, -0.25 * c)
    xy = heading_planar(rel, quat_heading(q_rot))
    return wp.vec3(xy[0], xy[1], rel[2])


@wp.kernel
def observation_kernel(
    robot: RobotView,
    command: wp.array2d[float],
    foot_contact: wp.array2d[wp.int32],
    fresh: wp.array[wp.int32],
    r_lpf: wp.array2d[float],
    obs: wp.array2d[float],
):
    """Assemble the observation. Launch with ``dim=num_envs``.

    Args:
        robot: trunk pose (world), (linear, angular) velocity (world frame), q and qd (strided
            views are fine).
        command: ``(vx, vy, yaw_rate)``. Shape: (num_envs, 3)
        foot_contact: foot contact flags. Shape: (num_envs, 4), int32
        fresh: 1 for envs reset this step (their contacts read 0). Shape: (num_envs,), int32
        r_lpf: filtered residual [m]. Shape: (num_envs, 12)
        obs: out. Shape: (num_envs, 54)
    """
    i = wp.tid()
    rot = wp.transform_get_rotation(robot.root_tf[i])
    vb = wp.quat_rotate_inv(rot, wp.spatial_top(robot.root_vel[i]))
    wb = wp.quat_rotate_inv(rot, wp.spatial_bottom(robot.root_vel[i]))
    for k in range(3):
        obs[i, _LIN_VEL + k] = vb[k]
        obs[i, _ANG_VEL + k] = wb[k]
    obs[i, _V_CMD] = command[i, 0]
    obs[i, _V_CMD + 1] = command[i, 1]
    obs[i, _YAW_CMD] = command[i, 2]
    for j in range(_NUM_JOINTS):
        obs[i, _Q + j] = robot.joint_pos[i, j]
        obs[i, _QD + j] = robot.joint_vel[i, j]
    com = support_relative_com(rot, robot.joint_pos, i)
    for k in range(3):
        obs[i, _COM + k] = com[k]
    obs[i, _PITCH] = quat_pitch(rot)
    obs[i, _ROLL] = quat_roll(rot)
    for leg in range(4):
        c = 0.0
        if fresh[i] == 0 and foot_contact[i, leg] != 0:
            c = 1.0
        obs[i, _FOOT_CONTACT + leg] = c
    for j in range(_NUM_JOINTS):
        obs[i, _RESIDUAL + j] = r_lpf[i, j]
