"""Swing and stance legs of the MPC expert, as Warp kernels on the simulation device.

Swing legs follow a Raibert-heuristic foothold: relative to the hip, in the yaw-aligned frame,

    p_land,xy = v_hip t_stance / 2 - k (v_hip,des - v_hip)        (k = 0.03)
    p_land,z  = mean height of the stance feet (the ground under the robot; -(ride_height -
                foot_radius) when no foot is in stance)

reached from the lift-off position along a curve whose height peaks ``step_height`` above the
higher of lift-off and touch-down at mid-swing; IK turns the reference into PD joint targets.
Stance legs run on torques ``tau = -J(q)^T R^T f`` from the MPC's ground reaction forces ``f``
(world frame), with the PD gains scaled to zero.

:data:`mpc_pack_kernel` gathers the per-env state the QP needs into one (num_envs, PACK) array so
the host reads it with one copy per control step.
"""

from __future__ import annotations

import warp as wp

from kresl_warp.kernels.command import quat_yaw, yaw_frame
from kresl_warp.kernels.gait import GaitState, gait_leg_phase, gait_step_period
from kresl_warp.kernels.ik import ABD_OFFSET, hip_offset, leg_fk, leg_ik, leg_jacobian, leg_side
from kresl_warp.kernels.state import PDTargets, RobotView

RAIBERT_GAIN = 0.03
"""Raibert feedback gain on the hip velocity error [s]."""
FOOT_RADIUS = 0.02
HORIZON = 10
"""MPC horizon steps (must match ConvexMPCConfig.horizon)."""
MPC_DT = 0.025
"""MPC step [s] (must match ConvexMPCConfig.dt)."""

# Packed per-env state (floats): rpy, position, v and w (yaw frame), feet relative to the COM
# (trunk axes, 12), swing mask (4), predicted stance over the horizon (H x 4), command (3), ride
# height, feet relative to the trunk origin (trunk axes, 12), raw and normalised phases (4 + 4),
# joint angles (12), step height, target reached, body contact.
OFF_RPY, OFF_POS, OFF_V, OFF_W, OFF_FEET_COM, OFF_SWING, OFF_SCHED = 0, 3, 6, 9, 12, 24, 28
OFF_CMD = OFF_SCHED + 4 * HORIZON
OFF_RIDE = OFF_CMD + 3
OFF_FEET = OFF_RIDE + 1
OFF_PHASE = OFF_FEET + 12
OFF_PHASE_NORM = OFF_PHASE + 4
OFF_Q = OFF_PHASE_NORM + 4
OFF_STEP = OFF_Q + 12
OFF_REACHED = OFF_STEP + 1
OFF_BODY_CONTACT = OFF_REACHED + 1
PACK = OFF_BODY_CONTACT + 1
"""Floats per env in the packed state."""
_OFF_SCHED = wp.constant(OFF_SCHED)
_HORIZON = wp.constant(HORIZON)
_MPC_DT = wp.constant(MPC_DT)
_OFF_CMD = wp.constant(OFF_CMD)
_OFF_FEET = wp.constant(OFF_FEET)
_OFF_PHASE = wp.constant(OFF_PHASE)
_OFF_PHASE_NORM = wp.constant(OFF_PHASE_NORM)
_OFF_Q = wp.constant(OFF_Q)
_OFF_STEP = wp.constant(OFF_STEP)
_OFF_REACHED = wp.constant(OFF_REACHED)
_OFF_BODY_CONTACT = wp.constant(OFF_BODY_CONTACT)

_ABD_C = wp.constant(ABD_OFFSET)
_RADIUS = wp.constant(FOOT_RADIUS)


@wp.func
def roll_pitch(q: wp.quat) -> wp.vec2:
    """(roll, pitch) of an xyzw quaternion, ZYX convention."""
    x = q[0]
    y = q[1]
    z = q[2]
    w = q[3]
    roll = wp.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = wp.asin(wp.clamp(2.0 * (w * y - z * x), -1.0, 1.0))
    return wp.vec2(roll, pitch)


@wp.func
def swing_curve(s: float, p0: wp.vec3, p1: wp.vec3, height: float) -> wp.vec3:
    """Swing reference at swing progress ``s`` in [0, 1] from ``p0`` to ``p1``: planar cosine
    blend, height through two parabola halves peaking ``height`` above max(z0, z1) at s = 0.5."""
    s = wp.clamp(s, 0.0, 1.0)
    u = 0.5 - 0.5 * wp.cos(wp.pi * s)
    apex = wp.max(p0[2], p1[2]) + height
    z = float(0.0)
    if s <= 0.5:
        a = 1.0 - 2.0 * s
        z = p0[2] + (apex - p0[2]) * (1.0 - a * a)
    else:
        b = 2.0 * s - 1.0
        z = apex + (p1[2] - apex) * b * b
    return wp.vec3(p0[0] + (p1[0] - p0[0]) * u, p0[1] + (p1[1] - p0[1]) * u, z)


@wp.kernel
def mpc_pack_kernel(
    robot: RobotView,
    com_offset: wp.vec3,
    gait: GaitState,
    command: wp.array2d[float],
    step_height: wp.array[float],
    ride_height: wp.array[float],
    reached: wp.array[wp.int32],
    body_contact: wp.array[wp.int32],
    pack: wp.array2d[float],
):
    """dim num_envs: the QP inputs of every env, see :data:`PACK` for the layout.

    Args:
        robot: trunk pose, velocity and leg joints (the world's views).
        com_offset: trunk COM in trunk coordinates [m].
        gait: clock, gait rows and leg phases (the command generator's).
        command: (vx, vy, yaw rate), heading frame. Shape: (num_envs, 3)
        step_height, ride_height: swing lift and trunk height commands [m]. Shape: (num_envs,)
        reached: target reached this step. Shape: (num_envs,), int32
        body_contact: trunk or thigh contact. Shape: (num_envs,), int32
        pack: out, the QP inputs. Shape: (num_envs, PACK)
    """
    i = wp.tid()
    X = robot.root_tf[i]
    q = wp.transform_get_rotation(X)
    p = wp.transform_get_translation(X)
    rp = roll_pitch(q)
    qy = yaw_frame(q)
    v = wp.quat_rotate_inv(qy, wp.spatial_top(robot.root_vel[i]))
    w = wp.quat_rotate_inv(qy, wp.spatial_bottom(robot.root_vel[i]))
    pack[i, 0] = rp[0]
    pack[i, 1] = rp[1]
    pack[i, 2] = quat_yaw(q)
    for c in range(3):
        pack[i, 3 + c] = p[c]
        pack[i, 6 + c] = v[c]
        pack[i, 9 + c] = w[c]
    for leg in range(4):
        j = 3 * leg
        f = leg_fk(leg, wp.vec3(robot.joint_pos[i, j], robot.joint_pos[i, j + 1], robot.joint_pos[i, j + 2]))
        rel = f - com_offset
        for c in range(3):
            pack[i, 12 + j + c] = rel[c]
            pack[i, _OFF_FEET + j + c] = f[c]
        pack[i, 24 + leg] = float(gait.swing[i, leg])
        pack[i, _OFF_PHASE + leg] = gait.phase[i, leg]
        pack[i, _OFF_PHASE_NORM + leg] = gait.phase_norm[i, leg]
        for c in range(3):
            pack[i, _OFF_Q + j + c] = robot.joint_pos[i, j + c]
    t_step = gait_step_period(gait.t_stance[i], gait.r_swing[i])
    for h in range(_HORIZON):
        for leg in range(4):
            phi = gait_leg_phase(gait.theta[i, leg], gait.t[i] + float(h) * _MPC_DT, t_step)
            st = float(0.0)
            if phi > gait.r_swing[i]:
                st = 1.0
            pack[i, _OFF_SCHED + 4 * h + leg] = st
    for c in range(3):
        pack[i, _OFF_CMD + c] = command[i, c]
    pack[i, _OFF_CMD + 3] = ride_height[i]
    pack[i, _OFF_STEP] = step_height[i]
    pack[i, _OFF_REACHED] = float(reached[i])
    pack[i, _OFF_BODY_CONTACT] = float(body_contact[i])


@wp.struct
class LegState:
    """The expert's per-leg arrays around :data:`swing_stance_kernel` (``MPCExpert.legs``)."""

    forces: wp.array2d[wp.vec3]
    """Ground reaction forces from the MPC, world frame [N]. Shape: (num_envs, 4)."""
    prev_swing: wp.array2d[wp.int32]
    """Swing mask of the previous control step. Shape: (num_envs, 4)."""
    liftoff: wp.array2d[wp.vec3]
    """Foot position at lift-off, yaw frame relative to the trunk origin [m]. Shape: (num_envs, 4)."""
    feet_ref: wp.array2d[float]
    """Trunk-frame swing reference (the swing label), the current foot position for stance legs [m].
    Shape: (num_envs, 12)."""


@wp.kernel
def swing_stance_kernel(
    robot: RobotView,
    gait: GaitState,
    command: wp.array2d[float],
    step_height: wp.array[float],
    ride_height: wp.array[float],
    raibert_gain: float,
    legs: LegState,
    targets: PDTargets,
):
    """dim (num_envs, 4): swing legs -> Raibert reference -> IK -> PD targets; stance legs ->
    ``-J^T R^T f`` torques.

    Args:
        robot, gait, command, step_height, ride_height: as :data:`mpc_pack_kernel`.
        raibert_gain: Raibert's velocity feedback gain ``k``.
        legs: the MPC's ``forces``; ``prev_swing`` and ``liftoff`` (updated here); out ``feet_ref``.
        targets: out, the world's PD targets (position PD in swing, torques in stance).
    """
    i, leg = wp.tid()
    X = robot.root_tf[i]
    q = wp.transform_get_rotation(X)
    qy = yaw_frame(q)
    q_rp = wp.quat_inverse(qy) * q  # trunk axes -> yaw-aligned axes
    j = 3 * leg
    qj = wp.vec3(robot.joint_pos[i, j], robot.joint_pos[i, j + 1], robot.joint_pos[i, j + 2])
    foot = leg_fk(leg, qj)  # trunk frame
    foot_yaw = wp.quat_rotate(q_rp, foot)

    if gait.swing[i, leg] != 0:
        if legs.prev_swing[i, leg] == 0:
            legs.liftoff[i, leg] = foot_yaw
        hip = wp.quat_rotate(q_rp, hip_offset(leg) + wp.vec3(0.0, leg_side(leg) * _ABD_C, 0.0))
        v = wp.quat_rotate_inv(qy, wp.spatial_top(robot.root_vel[i]))
        w = wp.quat_rotate_inv(qy, wp.spatial_bottom(robot.root_vel[i]))
        v_hip = v + wp.cross(wp.vec3(0.0, 0.0, w[2]), hip)
        v_des = wp.vec3(command[i, 0], command[i, 1], 0.0) + wp.cross(wp.vec3(0.0, 0.0, command[i, 2]), hip)
        land = hip + v_hip * (0.5 * gait.t_stance[i]) - raibert_gain * (v_des - v_hip)
        # touch down at the height of the feet in stance (the ground under the robot); the ride
        # height command acts through the MPC's height target
        z_land = -(ride_height[i] - _RADIUS)
        n_st = float(0.0)
        z_st = float(0.0)
        for o in range(4):
            if gait.swing[i, o] == 0:
                oj = 3 * o
                qo = wp.vec3(robot.joint_pos[i, oj], robot.joint_pos[i, oj + 1], robot.joint_pos[i, oj + 2])
                fo = leg_fk(o, qo)
                z_st = z_st + wp.quat_rotate(q_rp, fo)[2]
                n_st = n_st + 1.0
        if n_st > 0.0:
            z_land = z_st / n_st
        land = wp.vec3(land[0], land[1], z_land)
        s = gait.phase[i, leg] / gait.r_swing[i]
        ref_yaw = swing_curve(s, legs.liftoff[i, leg], land, step_height[i])
        ref = wp.quat_rotate_inv(q_rp, ref_yaw)
        qt, flag = leg_ik(leg, ref)
        targets.q_target[i, j] = qt[0]
        targets.q_target[i, j + 1] = qt[1]
        targets.q_target[i, j + 2] = qt[2]
        for c in range(3):
            targets.kp_scale[i, j + c] = 1.0
            targets.kd_scale[i, j + c] = 1.0
            targets.tau_ff[i, j + c] = 0.0
            legs.feet_ref[i, j + c] = ref[c]
    else:
        f_trunk = wp.quat_rotate_inv(q, legs.forces[i, leg])
        J = leg_jacobian(leg, qj)
        tau = -(wp.transpose(J) @ f_trunk)
        for c in range(3):
            targets.q_target[i, j + c] = qj[c]
            targets.kp_scale[i, j + c] = 0.0
            targets.kd_scale[i, j + c] = 0.0
            targets.tau_ff[i, j + c] = tau[c]
            legs.feet_ref[i, j + c] = foot[c]
    legs.prev_swing[i, leg] = gait.swing[i, leg]


@wp.kernel
def label_kernel(
    swing: wp.array2d[wp.int32],
    feet_ref: wp.array2d[float],
    joint_pos: wp.array2d[float],
    labels: wp.array2d[float],
):
    """dim (num_envs, 4): kernel training labels after the control step — swing legs: the
    Raibert swing reference; stance legs: the foot position after the MPC torques were applied."""
    i, leg = wp.tid()
    j = 3 * leg
    if swing[i, leg] != 0:
        for c in range(3):
            labels[i, j + c] = feet_ref[i, j + c]
    else:
        f = leg_fk(leg, wp.vec3(joint_pos[i, j], joint_pos[i, j + 1], joint_pos[i, j + 2]))
        for c in range(3):
            labels[i, j + c] = f[c]
