"""Foothold velocity feedback (kernels/foothold.py) against the Raibert-rule arithmetic written
out in NumPy: direction and size of the shift, dead band, limit, frames, swing blend, stance hold."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from kresl_warp.config import NUM_JOINTS, FootholdConfig, gait
from kresl_warp.kernels import gait as gait_k
from kresl_warp.kernels.foothold import FootholdFeedback, foothold_feedback, foothold_reset
from kresl_warp.kernels.state import RobotView, make_struct

GAIN, DEADBAND, LIMIT = 0.13, 0.3, 0.15


def quat_axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.r_[axis * np.sin(angle / 2), np.cos(angle / 2)]  # x, y, z, w


def quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def rot(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


class Rig:
    """One env per case: a trunk pose and velocity, a command, swing flags and phases."""

    def __init__(self, device, n, gain=GAIN, deadband=DEADBAND, limit=LIMIT):
        self.n, self.device = n, device
        self.root_tf = wp.zeros(n, dtype=wp.transform, device=device)
        self.root_vel = wp.zeros(n, dtype=wp.spatial_vector, device=device)
        z = wp.zeros((n, NUM_JOINTS), dtype=float, device=device)
        self.robot = make_struct(RobotView, root_tf=self.root_tf, root_vel=self.root_vel, joint_pos=z, joint_vel=z)
        self.gait = gait_k.gait_state(gait("trot"), n, device)
        self.command = wp.zeros((n, 3), dtype=float, device=device)
        self.fb = make_struct(FootholdFeedback, gain=gain, deadband=deadband, limit=limit,
                              offset=wp.zeros((n, NUM_JOINTS), dtype=float, device=device),
                              offset_liftoff=wp.zeros((n, NUM_JOINTS), dtype=float, device=device),
                              prev_swing=wp.zeros((n, 4), dtype=wp.int32, device=device))
        self.kernel_feet = wp.array(np.random.default_rng(0).normal(0, 0.1, (n, NUM_JOINTS)).astype(np.float32),
                                    dtype=float, device=device)
        self.feet = wp.zeros((n, NUM_JOINTS), dtype=float, device=device)

    def set(self, quats, lin_vel, ang_vel, command, swing, phase_norm):
        tf = np.zeros((self.n, 7), np.float32)
        tf[:, 2] = 0.25
        tf[:, 3:] = quats
        self.root_tf.assign(tf)
        self.root_vel.assign(np.c_[lin_vel, ang_vel].astype(np.float32))
        self.command.assign(np.asarray(command, np.float32))
        self.gait.swing.assign(np.asarray(swing, np.int32))
        self.gait.phase_norm.assign(np.asarray(phase_norm, np.float32))

    def step(self):
        wp.launch(foothold_feedback, dim=(self.n, 4), inputs=[self.robot, self.gait, self.command, self.fb,
                                                              self.kernel_feet], outputs=[self.feet], device=self.device)
        return self.fb.offset.numpy().reshape(self.n, 4, 3)


def raibert_shift(error):
    """The expected yaw-frame shift for a horizontal hip-velocity error (NumPy, float64)."""
    e = np.asarray(error, float)
    norm = np.linalg.norm(e)
    s = np.zeros(3) if norm <= DEADBAND else e * GAIN * (norm - DEADBAND) / norm
    m = np.linalg.norm(s)
    return s * (LIMIT / m) if m > LIMIT else s


def test_defaults_are_off():
    assert FootholdConfig().gain == 0.0  # the paper: the kernel's footholds as they are


def test_shift_direction_size_frames_and_deadband(device):
    """Legs swinging at touch-down (u = 1) land shifted along the velocity error by the rule;
    stance legs and errors inside the dead band are left alone; the shift is horizontal in the
    yaw-aligned frame and expressed in the trunk frame."""
    yaw90 = quat_axis_angle([0, 0, 1], np.pi / 2)
    pitch = quat_mul(yaw90, quat_axis_angle([0, 1, 0], 0.3))  # yawed 90 deg, then pitched 0.3 rad
    ident = np.array([0, 0, 0, 1.0])
    cases = [  # quat, world linear velocity, world angular velocity, command
        (ident, [1.0, 0.0, 0.0], [0, 0, 0], [0.0, 0.0, 0.0]),    # 1 m/s surge: shift 0.091 m forward
        (ident, [0.2, 0.0, 0.0], [0, 0, 0], [0.0, 0.0, 0.0]),    # inside the dead band
        (ident, [0.0, -5.0, 0.0], [0, 0, 0], [0.0, 0.0, 0.0]),   # clipped at the limit
        (yaw90, [0.0, 1.5, 0.0], [0, 0, 0], [0.5, 0.0, 0.0]),    # heading +y at 1.5 for 0.5 commanded
        (pitch, [0.0, 1.5, 0.0], [0, 0, 0], [0.5, 0.0, 0.0]),    # the same, trunk pitched
        (ident, [0.0, 0.0, 0.0], [0, 0, 1.0], [0.0, 0.0, 1.0]),  # turning as commanded: no error
    ]
    n = len(cases)
    rig = Rig(device, n)
    swing = np.tile([1, 0, 0, 1], (n, 1))
    rig.set(np.array([c[0] for c in cases]), np.array([c[1] for c in cases]), np.array([c[2] for c in cases]),
            np.array([c[3] for c in cases]), swing, np.where(swing == 1, 2.0, 0.5))
    off = rig.step()
    expected_yaw = [raibert_shift([1.0, 0, 0]), np.zeros(3), raibert_shift([0, -5.0, 0]),
                    raibert_shift([1.0, 0, 0]), raibert_shift([1.0, 0, 0]), np.zeros(3)]
    for i, (q, *_rest) in enumerate(cases):
        yaw = np.arctan2(2 * (q[3] * q[2] + q[0] * q[1]), 1 - 2 * (q[1] ** 2 + q[2] ** 2))
        r_rp = rot(quat_mul(quat_axis_angle([0, 0, 1], -yaw), q))  # trunk -> yaw-aligned
        expect = r_rp.T @ expected_yaw[i]
        for leg in (0, 3):
            np.testing.assert_allclose(off[i, leg], expect, atol=2e-6, err_msg=f"case {i} leg {leg}")
        np.testing.assert_array_equal(off[i, [1, 2]], 0.0)
    assert np.linalg.norm(off[0, 0]) == pytest.approx(GAIN * 0.7, abs=1e-6)
    assert np.linalg.norm(off[2, 0]) == pytest.approx(LIMIT, abs=1e-6)
    np.testing.assert_allclose(rig.feet.numpy(), rig.kernel_feet.numpy() + off.reshape(n, NUM_JOINTS), atol=1e-7)


def test_blend_over_swing_and_hold_in_stance(device):
    """From lift-off the offset blends with the swing curve's cosine weight from its lift-off
    value to the current shift; through stance it holds; a masked reset clears it."""
    rig = Rig(device, 2)
    ident = np.tile([0, 0, 0, 1.0], (2, 1))
    surge = np.array([[1.0, 0, 0], [1.0, 0, 0]])
    target = raibert_shift([1.0, 0, 0])
    all_swing = np.ones((2, 4), np.int32)
    rig.set(ident, surge, np.zeros((2, 3)), np.zeros((2, 3)), all_swing, np.full((2, 4), 2.0))
    first = rig.step()[:, 0]  # lift-off from zero, at u = 1: the full shift
    np.testing.assert_allclose(first, np.tile(target, (2, 1)), atol=2e-6)
    # stance, with a different error: held
    rig.set(ident, -3 * surge, np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 4), np.int32), np.full((2, 4), 0.5))
    np.testing.assert_allclose(rig.step()[:, 0], first, atol=2e-6)
    # next swing, a quarter through (s = 0.25), backward error: o0 + u (target' - o0)
    s = 0.25
    u = 0.5 - 0.5 * np.cos(np.pi * s)
    back = raibert_shift([-3.0, 0, 0])
    rig.set(ident, -3 * surge, np.zeros((2, 3)), np.zeros((2, 3)), all_swing, np.full((2, 4), 1.0 + s))
    np.testing.assert_allclose(rig.step()[:, 0], np.tile(target + u * (back - target), (2, 1)), atol=2e-6)
    wp.launch(foothold_reset, dim=(2, 4), inputs=[wp.array([1, 0], dtype=wp.int32, device=device), rig.fb],
              device=device)
    off = rig.fb.offset.numpy()
    np.testing.assert_array_equal(off[0], 0.0)
    assert np.abs(off[1]).max() > 0.01
    np.testing.assert_array_equal(rig.fb.prev_swing.numpy()[0], 0)
