"""PD controller (paper Fig. 1, "PD"): joint torques at 1 kHz.

``tau = clamp(sp Kp (q* - q) - sd Kd qd + tau_ff, -limit, limit)``, written to Newton's
``control.joint_f`` (explicit torques; the MJCF has no MuJoCo actuators). The per-joint gain
scales ``sp``, ``sd`` (default 1) and feed-forward ``tau_ff`` (default 0) let the MPC expert
run its stance legs on ``J^T f`` torques and its swing legs on position PD in the same kernel.
"""

from __future__ import annotations

import warp as wp


@wp.func
def pd_torque(q: float, qd: float, q_target: float, kp: float, kd: float, tau_ff: float, limit: float) -> float:
    """One joint: clamped PD + feed-forward torque [N m]."""
    return wp.clamp(kp * (q_target - q) - kd * qd + tau_ff, -limit, limit)


@wp.kernel
def pd_kernel(
    joint_q: wp.array[float],
    joint_qd: wp.array[float],
    q_start: wp.array[wp.int32],
    qd_start: wp.array[wp.int32],
    q_target: wp.array2d[float],
    kp_scale: wp.array2d[float],
    kd_scale: wp.array2d[float],
    tau_ff: wp.array2d[float],
    kp: wp.vec3,
    kd: wp.vec3,
    limit: float,
    joint_f: wp.array[float],
    tau: wp.array2d[float],
):
    """Launch with dim (num_envs, 12).

    Args:
        joint_q, joint_qd: Newton's flat generalized coordinates / velocities of all worlds.
        q_start, qd_start: index of each env's robot free joint in ``joint_q`` / ``joint_qd``.
            Shape (num_envs,). The 12 leg joints follow the 7 (6) free-joint entries.
        q_target: joint targets q*, shape (num_envs, 12).
        kp_scale, kd_scale: per-joint gain scales, shape (num_envs, 12).
        tau_ff: feed-forward torques [N m], shape (num_envs, 12).
        kp, kd: gains for (abductor, hip, knee).
        limit: motor torque limit [N m].
        joint_f: Newton's flat generalized forces; leg entries are overwritten.
        tau: the applied (clamped) torques, shape (num_envs, 12).
    """
    e, j = wp.tid()
    iq = q_start[e] + 7 + j
    iv = qd_start[e] + 6 + j
    k = j % 3
    t = pd_torque(
        joint_q[iq], joint_qd[iv], q_target[e, j], kp_scale[e, j] * kp[k], kd_scale[e, j] * kd[k], tau_ff[e, j], limit
    )
    joint_f[iv] = t
    tau[e, j] = t
