"""Velocity feedback on the kernel's footholds (a deviation; off by default, as in the paper).

The MPC expert places each swing foot by Raibert's rule (``kresl_warp/mpc/swing.py``):
``land = hip + v_hip T_st / 2 - k (v_des - v_hip)``, with the hip's *measured* velocity. The
kernel learned its footholds from that expert but sees only the command and the phases, so in
its data ``v_hip ~ v_des`` and the feedback part, ``(T_st / 2 + k) (v_hip - v_des)``, is lost: a
pushed robot keeps stepping where an unpushed one would. :data:`foothold_feedback` puts it back
on top of the kernel's foot targets, for swing legs, outside a dead band that leaves ordinary
walking (where the kernel's realised speed is a little off its command) alone.

The offset is a per-leg state: over a swing it blends (the swing curve's cosine blend) from its
value at lift-off to the current feedback; in stance it is held, so a foot that landed wide keeps
its target where it landed. Allocation- and host-sync-free: safe inside a captured step.
"""

from __future__ import annotations

import warp as wp

from kresl_warp.kernels.command import yaw_frame
from kresl_warp.kernels.gait import GaitState
from kresl_warp.kernels.ik import hip_offset
from kresl_warp.kernels.state import RobotView


@wp.struct
class FootholdFeedback:
    """Gains (a :class:`~kresl_warp.config.FootholdConfig`) and per-leg state of
    :data:`foothold_feedback`; :class:`~kresl_warp.pipeline.Pipeline` builds it."""

    gain: float
    """Foothold shift per unit hip-velocity error [s] (the expert's ``T_st / 2 + k``: 0.13)."""
    deadband: float
    """Hip-velocity error left alone [m/s]; beyond it the error's excess acts."""
    limit: float
    """Largest shift [m] (horizontal norm)."""
    offset: wp.array2d[float]
    """The shift now, trunk frame [m]. Shape: (num_envs, 12)."""
    offset_liftoff: wp.array2d[float]
    """The shift at the leg's last lift-off [m]. Shape: (num_envs, 12)."""
    prev_swing: wp.array2d[wp.int32]
    """The leg's swing flag at the previous control step. Shape: (num_envs, 4)."""


@wp.kernel
def foothold_feedback(
    robot: RobotView,
    gait: GaitState,
    command: wp.array2d[float],
    fb: FootholdFeedback,
    kernel_feet: wp.array2d[float],
    feet: wp.array2d[float],
):
    """dim (num_envs, 4): ``feet = kernel_feet + offset``, the offset updated as above.

    Args:
        robot: trunk pose and velocity (world frame).
        gait: swing flags and normalised phases (swing in [1, 2]).
        command: vx, vy [m/s], yaw rate [rad/s] in the heading frame. Shape: (num_envs, 3)
        fb: gains and state (updated here).
        kernel_feet: the kernel's trunk-frame foot targets [m]. Shape: (num_envs, 12)
        feet: out, shifted foot targets [m]. Shape: (num_envs, 12)
    """
    i, leg = wp.tid()
    j = 3 * leg
    q = wp.transform_get_rotation(robot.root_tf[i])
    qy = yaw_frame(q)
    q_rp = wp.quat_inverse(qy) * q  # trunk axes -> yaw-aligned axes
    swing = gait.swing[i, leg]
    if swing != 0:
        if fb.prev_swing[i, leg] == 0:
            for c in range(3):
                fb.offset_liftoff[i, j + c] = fb.offset[i, j + c]
        hip = wp.quat_rotate(q_rp, hip_offset(leg))
        v = wp.quat_rotate_inv(qy, wp.spatial_top(robot.root_vel[i]))
        w = wp.quat_rotate_inv(qy, wp.spatial_bottom(robot.root_vel[i]))
        v_hip = v + wp.cross(wp.vec3(0.0, 0.0, w[2]), hip)
        v_des = wp.vec3(command[i, 0], command[i, 1], 0.0) + wp.cross(wp.vec3(0.0, 0.0, command[i, 2]), hip)
        e = wp.vec3(v_hip[0] - v_des[0], v_hip[1] - v_des[1], 0.0)
        n = wp.length(e)
        shift = wp.vec3(0.0)
        if n > fb.deadband:
            shift = e * (fb.gain * (n - fb.deadband) / n)
        m = wp.length(shift)
        if m > fb.limit:
            shift = shift * (fb.limit / m)
        target = wp.quat_rotate_inv(q_rp, shift)  # yaw-aligned -> trunk frame
        s = wp.clamp(gait.phase_norm[i, leg] - 1.0, 0.0, 1.0)
        u = 0.5 - 0.5 * wp.cos(wp.pi * s)
        for c in range(3):
            o0 = fb.offset_liftoff[i, j + c]
            fb.offset[i, j + c] = o0 + u * (target[c] - o0)
    fb.prev_swing[i, leg] = swing
    for c in range(3):
        feet[i, j + c] = kernel_feet[i, j + c] + fb.offset[i, j + c]


@wp.kernel
def foothold_reset(mask: wp.array[wp.int32], fb: FootholdFeedback):
    """dim (num_envs, 4): masked envs' offsets and swing flags back to zero."""
    i, leg = wp.tid()
    if mask[i] == 0:
        return
    for c in range(3):
        fb.offset[i, 3 * leg + c] = 0.0
        fb.offset_liftoff[i, 3 * leg + c] = 0.0
    fb.prev_swing[i, leg] = 0
