"""Analytic leg kinematics of the Unitree A1: forward kinematics, inverse kinematics and the foot
Jacobian of each leg, in the trunk (base) frame, as Warp functions and batched kernels.

This is the paper's "Leg IK" box (SPEC): foot targets in the base frame -> 12 joint targets for
the PD. FK is its inverse; the Jacobian gives stance torques ``tau = J^T f`` for the MPC.

Geometry of one leg (trunk frame, mirrors ``kresl_warp/assets/a1.xml``)::

    hip (abduction) joint  at HIP_OFFSET[leg] = (+-0.183, +-0.047, 0), axis x, angle q0
    thigh joint            at (0, side * 0.08505, 0) from the hip, axis y,      angle q1
    calf (knee) joint      at (0, 0, -0.2) from the thigh,            axis y,   angle q2
    foot centre            at (0, 0, -0.2) from the calf (site ``{leg}_foot``)

``side`` is -1 for the right legs (FR, RR) and +1 for the left legs (FL, RL). Joint zero is the
straight leg hanging down. With ``a = side * ABD_OFFSET`` the foot, relative to its hip joint, is::

    x = -L_THIGH sin(q1) - L_CALF sin(q1 + q2)          (in the leg plane)
    z = -L_THIGH cos(q1) - L_CALF cos(q1 + q2)          (in the leg plane)
    p = (x, cos(q0) a - sin(q0) z, sin(q0) a + cos(q0) z)

Inverse kinematics picks the branch the A1 uses: knee negative (``q2 < 0``, knee backward) and
the foot below the abduction axis in the leg plane (``z <= 0``). A target outside the workspace is
clamped onto it and flagged. The workspace is what the joint limits of the knee allow:

* in the y-z plane the foot must lie outside the abduction offset circle ``|(py, pz)| >= a``;
* the hip-to-foot distance in the leg plane ``r = |(x, z)|`` must lie in ``[R_MIN, R_MAX]``,
  ``R_MIN`` at the folded knee limit ``KNEE_MIN`` and ``R_MAX`` at ``KNEE_MAX`` (the A1 cannot
  straighten its knee, so ``R_MAX`` ~= 0.359 m rather than ``L_THIGH + L_CALF`` = 0.4 m).

A clamped target keeps its direction as seen from the thigh joint (the abduction angle is kept,
the leg-plane vector is scaled). The abduction and hip joint limits are not enforced: their
targets are left to the PD and the simulator's joint limits.

Joint vectors are laid out per env as FR(hip, thigh, calf), FL, RR, RL (12 floats); feet as
FR, FL, RR, RL. The kernels allocate nothing and never sync, so they can be launched inside a
captured (CUDA-graph) control step. ``leg_fk``, ``leg_ik`` and ``leg_jacobian`` are ``@wp.func``
so other kernels can call them directly.
"""

from __future__ import annotations

import math

import warp as wp

# ---------------------------------------------------------------------------------------------
# Leg geometry. These numbers mirror kresl_warp/assets/a1.xml (body ``pos`` attributes, joint
# ranges of the ``knee`` default class); change both together.
# ---------------------------------------------------------------------------------------------
HIP_X = 0.183
"""|x| of each hip (abduction) joint from the trunk origin [m]."""
HIP_Y = 0.047
"""|y| of each hip (abduction) joint from the trunk origin [m]."""
ABD_OFFSET = 0.08505
"""Lateral offset from the hip joint to the thigh joint [m] (outward: -y right, +y left)."""
L_THIGH = 0.2
"""Thigh length, thigh joint to calf joint [m]."""
L_CALF = 0.2
"""Calf length, calf joint to foot centre [m]."""
KNEE_MIN = -2.69653
"""Lower (most folded) knee joint limit [rad]."""
KNEE_MAX = -0.916298
"""Upper (most extended) knee joint limit [rad]; the knee never straightens."""
HIP_MIN = -1.0472
"""Lower thigh (hip pitch) joint limit [rad]; IK returns q1 in [HIP_MIN, HIP_MIN + 2 pi)."""

R_MIN = math.sqrt(L_THIGH**2 + L_CALF**2 + 2.0 * L_THIGH * L_CALF * math.cos(KNEE_MIN))
"""Shortest leg-plane hip-to-foot distance, knee at KNEE_MIN [m] (~0.0889)."""
R_MAX = math.sqrt(L_THIGH**2 + L_CALF**2 + 2.0 * L_THIGH * L_CALF * math.cos(KNEE_MAX))
"""Longest leg-plane hip-to-foot distance, knee at KNEE_MAX [m] (~0.3588)."""

_HIP_X = wp.constant(HIP_X)
_HIP_Y = wp.constant(HIP_Y)
_ABD = wp.constant(ABD_OFFSET)
_L1 = wp.constant(L_THIGH)
_L2 = wp.constant(L_CALF)
_KNEE_MIN = wp.constant(KNEE_MIN)
_KNEE_MAX = wp.constant(KNEE_MAX)
_HIP_MIN = wp.constant(HIP_MIN)
_R_MIN = wp.constant(R_MIN)
_R_MAX = wp.constant(R_MAX)
_TWO_PI = wp.constant(2.0 * math.pi)


# ---------------------------------------------------------------------------------------------
# One leg
# ---------------------------------------------------------------------------------------------
@wp.func
def leg_side(leg: int) -> float:
    """-1 for the right legs (FR = 0, RR = 2), +1 for the left legs (FL = 1, RL = 3)."""
    if leg % 2 == 0:
        return -1.0
    return 1.0


@wp.func
def hip_offset(leg: int) -> wp.vec3:
    """Position of the leg's hip (abduction) joint in the trunk frame [m]."""
    x = _HIP_X
    if leg >= 2:
        x = -_HIP_X
    return wp.vec3(x, leg_side(leg) * _HIP_Y, 0.0)


@wp.func
def leg_fk(leg: int, q: wp.vec3) -> wp.vec3:
    """Foot centre in the trunk frame [m] for joint angles ``q = (q_hip, q_thigh, q_calf)``."""
    a = leg_side(leg) * _ABD
    q12 = q[1] + q[2]
    x = -_L1 * wp.sin(q[1]) - _L2 * wp.sin(q12)
    z = -_L1 * wp.cos(q[1]) - _L2 * wp.cos(q12)
    c0 = wp.cos(q[0])
    s0 = wp.sin(q[0])
    return hip_offset(leg) + wp.vec3(x, c0 * a - s0 * z, s0 * a + c0 * z)


@wp.func
def leg_jacobian(leg: int, q: wp.vec3) -> wp.mat33:
    """Foot Jacobian ``J[i, j] = d foot_i / d q_j`` in the trunk frame (rows x, y, z)."""
    a = leg_side(leg) * _ABD
    q12 = q[1] + q[2]
    s1 = wp.sin(q[1])
    c1 = wp.cos(q[1])
    s12 = wp.sin(q12)
    c12 = wp.cos(q12)
    x = -_L1 * s1 - _L2 * s12
    z = -_L1 * c1 - _L2 * c12
    c0 = wp.cos(q[0])
    s0 = wp.sin(q[0])
    # leg-plane partials: dx/dq1 = z, dz/dq1 = -x, dx/dq2 = -L2 c12, dz/dq2 = L2 s12
    dx2 = -_L2 * c12
    dz2 = _L2 * s12
    return wp.mat33(
        0.0, z, dx2,
        -s0 * a - c0 * z, s0 * x, -s0 * dz2,
        c0 * a - s0 * z, -c0 * x, c0 * dz2,
    )  # fmt: skip


@wp.func
def leg_ik(leg: int, p: wp.vec3):
    """Joint angles reaching foot position ``p`` (trunk frame) on the knee-negative branch.

    Returns ``(q, unreachable)``: ``q`` a ``wp.vec3`` (hip, thigh, calf) [rad] and ``unreachable``
    an ``int`` (1 where ``p`` lay outside the workspace and was clamped onto it, else 0). When
    clamped, ``leg_fk(leg, q)`` is the clamped foot position. ``q1`` is returned in
    ``[HIP_MIN, HIP_MIN + 2 pi)``; ``q2`` in ``[KNEE_MIN, KNEE_MAX]``.
    """
    a = leg_side(leg) * _ABD
    d = p - hip_offset(leg)
    x = d[0]
    py = d[1]
    pz = d[2]
    flag = int(0)

    # abduction offset circle: the y-z projection must lie at least |a| from the x axis
    rho2 = py * py + pz * pz
    if rho2 < a * a:
        flag = 1
        rho = wp.sqrt(rho2)
        if rho > 1.0e-9:
            py = py * (_ABD / rho)
            pz = pz * (_ABD / rho)
        else:
            py = a
            pz = 0.0
        rho2 = a * a
    z = -wp.sqrt(wp.max(rho2 - a * a, 0.0))
    # rotation taking (a, z) to (py, pz)
    q0 = wp.atan2(pz * a - py * z, py * a + pz * z)

    # leg-plane distance clamp to the knee-limited range
    r = wp.sqrt(x * x + z * z)
    if r > _R_MAX or r < _R_MIN:
        flag = 1
        r_new = wp.clamp(r, _R_MIN, _R_MAX)
        if r > 1.0e-9:
            x = x * (r_new / r)
            z = z * (r_new / r)
        else:
            x = 0.0
            z = -r_new
        r = r_new

    c2 = (r * r - _L1 * _L1 - _L2 * _L2) / (2.0 * _L1 * _L2)
    q2 = wp.clamp(-wp.acos(wp.clamp(c2, -1.0, 1.0)), _KNEE_MIN, _KNEE_MAX)
    big_a = _L1 + _L2 * wp.cos(q2)
    big_b = _L2 * wp.sin(q2)
    # (-x, -z) = R(q1) applied to (big_b, big_a) in the (sin, cos) sense; solve for q1
    q1 = wp.atan2(-x * big_a + z * big_b, -z * big_a - x * big_b)
    if q1 < _HIP_MIN:
        q1 = q1 + _TWO_PI
    return wp.vec3(q0, q1, q2), flag


# ---------------------------------------------------------------------------------------------
# Batched kernels, launched with dim = (num_envs, 4)
# ---------------------------------------------------------------------------------------------
@wp.kernel
def foot_positions_kernel(q: wp.array2d[float], feet: wp.array2d[wp.vec3]):
    """Forward kinematics of every leg.

    Args:
        q: joint angles [rad]. Shape: (num_envs, 12), FR(hip, thigh, calf), FL, RR, RL.
        feet: out, foot centres in the trunk frame [m]. Shape: (num_envs, 4).
    """
    i, leg = wp.tid()
    j = 3 * leg
    feet[i, leg] = leg_fk(leg, wp.vec3(q[i, j], q[i, j + 1], q[i, j + 2]))


@wp.kernel
def joint_angles_kernel(
    feet: wp.array2d[wp.vec3], q: wp.array2d[float], unreachable: wp.array2d[wp.int32]
):
    """Inverse kinematics of every leg (see :func:`leg_ik`).

    Args:
        feet: foot targets in the trunk frame [m]. Shape: (num_envs, 4).
        q: out, joint angles [rad]. Shape: (num_envs, 12).
        unreachable: out, 1 where the target was clamped onto the workspace. Shape: (num_envs, 4).
    """
    i, leg = wp.tid()
    qi, flag = leg_ik(leg, feet[i, leg])
    j = 3 * leg
    q[i, j] = qi[0]
    q[i, j + 1] = qi[1]
    q[i, j + 2] = qi[2]
    unreachable[i, leg] = wp.int32(flag)


@wp.kernel
def joint_angles_flat_kernel(
    feet: wp.array2d[float], q: wp.array2d[float], unreachable: wp.array2d[wp.int32]
):
    """Inverse kinematics from flat foot targets, as the kernel MLP / residual produce them.

    Args:
        feet: foot targets in the trunk frame [m], xyz per leg. Shape: (num_envs, 12).
        q: out, joint angles [rad]. Shape: (num_envs, 12).
        unreachable: out, 1 where the target was clamped onto the workspace. Shape: (num_envs, 4).
    """
    i, leg = wp.tid()
    j = 3 * leg
    qi, flag = leg_ik(leg, wp.vec3(feet[i, j], feet[i, j + 1], feet[i, j + 2]))
    q[i, j] = qi[0]
    q[i, j + 1] = qi[1]
    q[i, j + 2] = qi[2]
    unreachable[i, leg] = wp.int32(flag)


@wp.kernel
def foot_jacobians_kernel(q: wp.array2d[float], jac: wp.array2d[wp.mat33]):
    """Foot Jacobians of every leg, ``jac[i, leg][r, c] = d foot_r / d q_(3 leg + c)``.

    Args:
        q: joint angles [rad]. Shape: (num_envs, 12).
        jac: out, trunk-frame foot Jacobians [m / rad]. Shape: (num_envs, 4).
    """
    i, leg = wp.tid()
    j = 3 * leg
    jac[i, leg] = leg_jacobian(leg, wp.vec3(q[i, j], q[i, j + 1], q[i, j + 2]))
