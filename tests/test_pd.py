"""PD kernel against its NumPy twin: SPEC gains, gain scales, feed-forward, torque clamp."""

from __future__ import annotations

import numpy as np
import warp as wp

from kresl_warp.config import PDConfig
from kresl_warp.kernels.pd import pd_kernel
from kresl_warp.kernels.state import JointState, PDTargets, make_struct


def _pd_numpy(q, qd, qt, sp, sd, ff, cfg: PDConfig):
    kp = np.tile(cfg.kp, 4)
    kd = np.tile(cfg.kd, 4)
    return np.clip(sp * kp * (qt - q) - sd * kd * qd + ff, -cfg.torque_limit, cfg.torque_limit)


def test_pd_matches_formula_and_clamps(device):
    rng = np.random.default_rng(0)
    n, cfg = 64, PDConfig()
    q = rng.uniform(-1, 1, (n, 12)).astype(np.float32)
    qd = rng.uniform(-20, 20, (n, 12)).astype(np.float32)
    qt = rng.uniform(-1, 1, (n, 12)).astype(np.float32)
    sp = rng.choice([0.0, 1.0], (n, 12)).astype(np.float32)
    sd = rng.uniform(0, 1, (n, 12)).astype(np.float32)
    ff = rng.uniform(-10, 10, (n, 12)).astype(np.float32)
    # Newton layout: 7 free-joint coordinates then 12 joints per env (6 + 12 velocities)
    jq = np.concatenate([np.zeros((n, 7), np.float32), q], axis=1).ravel()
    jqd = np.concatenate([np.zeros((n, 6), np.float32), qd], axis=1).ravel()
    arr = lambda a, dt=float: wp.array(a, dtype=dt, device=device)  # noqa: E731
    joint_f = wp.zeros(n * 18, dtype=float, device=device)
    tau = wp.zeros((n, 12), dtype=float, device=device)
    q_start = arr(np.arange(n, dtype=np.int32) * 19, wp.int32)
    qd_start = arr(np.arange(n, dtype=np.int32) * 18, wp.int32)
    joints = make_struct(JointState, joint_q=arr(jq), joint_qd=arr(jqd), q_start=q_start, qd_start=qd_start,
                         world_q_start=arr(np.arange(n + 1, dtype=np.int32) * 19, wp.int32),
                         world_qd_start=arr(np.arange(n + 1, dtype=np.int32) * 18, wp.int32))
    targets = make_struct(PDTargets, q_target=arr(qt), kp_scale=arr(sp), kd_scale=arr(sd), tau_ff=arr(ff))
    wp.launch(
        pd_kernel,
        dim=(n, 12),
        inputs=[joints, targets, wp.vec3(*cfg.kp), wp.vec3(*cfg.kd), cfg.torque_limit],
        outputs=[joint_f, tau],
        device=device,
    )
    expected = _pd_numpy(q, qd, qt, sp, sd, ff, cfg)
    np.testing.assert_allclose(tau.numpy(), expected, rtol=1e-5, atol=1e-4)
    jf = joint_f.numpy().reshape(n, 18)
    np.testing.assert_allclose(jf[:, 6:], expected, rtol=1e-5, atol=1e-4)
    assert np.all(jf[:, :6] == 0.0)
    assert np.abs(expected).max() == np.float32(cfg.torque_limit)  # the clamp is exercised


def test_spec_gains():
    cfg = PDConfig()
    assert cfg.kp == (100.0, 100.0, 100.0) and cfg.kd == (1.0, 2.0, 2.0) and cfg.torque_limit == 33.5
