"""PD controller (paper Fig. 1, "PD"): joint torques at 1 kHz.

``tau = clamp(sp Kp (q* - q) - sd Kd qd + tau_ff, -limit, limit)``, written to Newton's
``control.joint_f`` (explicit torques; the MJCF has no MuJoCo actuators). The per-joint gain
scales ``sp``, ``sd`` (default 1) and feed-forward ``tau_ff`` (default 0) let the MPC expert
run its stance legs on ``J^T f`` torques and its swing legs on position PD in the same kernel.
"""

from __future__ import annotations

import warp as wp

from kresl_warp.kernels.state import JointState, PDTargets


@wp.func
def pd_torque(q: float, qd: float, q_target: float, kp: float, kd: float, tau_ff: float, limit: float) -> float:
    """One joint: clamped PD + feed-forward torque [N m]."""
    return wp.clamp(kp * (q_target - q) - kd * qd + tau_ff, -limit, limit)


@wp.kernel
def pd_kernel(
    joints: JointState,
    targets: PDTargets,
    kp: wp.vec3,
    kd: wp.vec3,
    limit: float,
    joint_f: wp.array[float],
    tau: wp.array2d[float],
):
    """Launch with dim (num_envs, 12).

    Args:
        joints: Newton's joint coordinates / velocities and each env's robot free joint in them
            (the 12 leg joints follow the 7 (6) free-joint entries).
        targets: joint targets, gain scales and feed-forward torques, each (num_envs, 12).
        kp, kd: gains for (abductor, hip, knee).
        limit: motor torque limit [N m].
        joint_f: Newton's flat generalized forces; leg entries are overwritten.
        tau: the applied (clamped) torques, shape (num_envs, 12).
    """
    e, j = wp.tid()
    iq = joints.q_start[e] + 7 + j
    iv = joints.qd_start[e] + 6 + j
    k = j % 3
    t = pd_torque(
        joints.joint_q[iq],
        joints.joint_qd[iv],
        targets.q_target[e, j],
        targets.kp_scale[e, j] * kp[k],
        targets.kd_scale[e, j] * kd[k],
        targets.tau_ff[e, j],
        limit,
    )
    joint_f[iv] = t
    tau[e, j] = t
