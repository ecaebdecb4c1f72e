"""The left-right mirror of the agent's observation and action (kresl_warp/training/symmetry.py)
against the physics it stands for.

Success criteria: the observation kernel run on a robot state and on that state reflected through
the world's x-z plane (positions and linear velocities y -> -y, the rotation S R S, angular
velocity x, z -> -x, -z, right and left legs swapped with the hip abduction negated, the command's
vy and yaw rate negated) gives observations that ``mirror_obs`` maps onto each other to 1e-5;
FK of the mirrored joint angles is FK of the originals with right and left swapped and y negated;
each map is its own inverse; the mirror-averaged policy commutes with the mirror exactly.

Runs: ``python -m pytest tests/test_symmetry.py -q``
"""

from __future__ import annotations

import numpy as np
import torch
import warp as wp
from helpers import robot_view
from tensordict import TensorDict

from kresl_warp import kinematics as kin
from kresl_warp.envs.observation import OBS_DIM, observation_kernel
from kresl_warp.training.symmetry import LEG_SWAP, MirrorAveraged, mirror_action, mirror_obs

N = 64
S = np.array([1.0, -1.0, 1.0])


def _random_q(rng, n):
    q = np.empty((n, 12))
    q[:, 0::3] = rng.uniform(-0.6, 0.6, (n, 4))
    q[:, 1::3] = rng.uniform(0.2, 1.4, (n, 4))
    q[:, 2::3] = rng.uniform(-2.4, -1.0, (n, 4))
    return q


def _mirror_legs(x, signs):
    """(n, 12) per-leg xyz or joint triples, legs swapped and each triple multiplied by ``signs``."""
    x = x.reshape(-1, 4, 3)[:, list(LEG_SWAP)] * np.asarray(signs)
    return x.reshape(-1, 12)


def _quat(yaw, pitch, roll):
    """xyzw quaternion of Z-Y-X Euler angles."""
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    return np.stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], axis=-1)


def _observe(pos, quat, lin, ang, q, qd, cmd, contact, residual):
    d = "cpu"
    tf = wp.array(np.concatenate([pos, quat], 1).astype(np.float32), dtype=wp.transform, device=d)
    vel = wp.array(np.concatenate([lin, ang], 1).astype(np.float32), dtype=wp.spatial_vector, device=d)
    view = robot_view(root_tf=tf, root_vel=vel, joint_pos=wp.array(q.astype(np.float32), device=d),
                      joint_vel=wp.array(qd.astype(np.float32), device=d))
    obs = wp.zeros((len(pos), OBS_DIM), dtype=float, device=d)
    wp.launch(observation_kernel, dim=len(pos), device=d,
              inputs=[view, wp.array(cmd.astype(np.float32), device=d),
                      wp.array(contact.astype(np.int32), device=d), wp.zeros(len(pos), dtype=wp.int32, device=d),
                      wp.array(residual.astype(np.float32), device=d), obs])
    return obs.numpy()


def test_observation_of_the_mirrored_state_is_the_mirrored_observation():
    rng = np.random.default_rng(0)
    yaw, pitch, roll = rng.uniform(-3, 3, N), rng.uniform(-0.4, 0.4, N), rng.uniform(-0.4, 0.4, N)
    pos = rng.uniform(-2, 2, (N, 3))
    lin, ang = rng.normal(0, 0.5, (N, 3)), rng.normal(0, 1.0, (N, 3))
    q, qd = _random_q(rng, N), rng.normal(0, 3, (N, 12))
    cmd = np.column_stack([rng.uniform(-0.5, 0.5, N), rng.uniform(-0.3, 0.3, N), rng.uniform(-0.5, 0.5, N)])
    contact, residual = rng.integers(0, 2, (N, 4)), rng.normal(0, 0.03, (N, 12))

    o = _observe(pos, _quat(yaw, pitch, roll), lin, ang, q, qd, cmd, contact, residual)
    # the same robot reflected through the world's x-z plane
    m = _observe(pos * S, _quat(-yaw, pitch, -roll), lin * S, -ang * S, _mirror_legs(q, (-1, 1, 1)),
                 _mirror_legs(qd, (-1, 1, 1)), cmd * [1, -1, -1], contact[:, list(LEG_SWAP)],
                 _mirror_legs(residual, S))
    np.testing.assert_allclose(mirror_obs(torch.as_tensor(o)).numpy(), m, atol=1e-5)


def test_mirrored_joint_angles_put_the_feet_at_their_mirror_images():
    q = _random_q(np.random.default_rng(1), N)
    feet = kin.foot_positions(q.astype(np.float32))  # (N, 4, 3), trunk frame
    feet_m = kin.foot_positions(_mirror_legs(q, (-1, 1, 1)).astype(np.float32))
    np.testing.assert_allclose(feet_m, feet[:, list(LEG_SWAP)] * S, atol=1e-5)
    # and the action map is this same leg swap with y negated
    r = torch.as_tensor(feet.reshape(N, 12))
    np.testing.assert_allclose(mirror_action(r).numpy(), _mirror_legs(feet.reshape(N, 12), S), atol=0)


def test_each_mirror_is_its_own_inverse():
    o, a = torch.randn(7, OBS_DIM), torch.randn(7, 12)
    assert torch.equal(mirror_obs(mirror_obs(o)), o)
    assert torch.equal(mirror_action(mirror_action(a)), a)
    assert not torch.equal(mirror_obs(o), o)


def test_mirror_averaged_policy_is_symmetric():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(OBS_DIM, 32), torch.nn.ELU(), torch.nn.Linear(32, 12))

    class Actor(torch.nn.Module):  # called as the rsl-rl actor is
        def __init__(self):
            super().__init__()
            self.net = net

        def forward(self, td):
            return self.net(td["policy"])

    sym = MirrorAveraged(Actor())
    o = torch.randn(9, OBS_DIM)
    with torch.no_grad():
        a = sym(TensorDict({"policy": o}, batch_size=[9]))
        b = sym(TensorDict({"policy": mirror_obs(o)}, batch_size=[9]))
        raw = net(o)
    torch.testing.assert_close(mirror_action(b), a, atol=1e-6, rtol=0)
    assert (a - raw).abs().max() > 1e-3  # the plain net is not symmetric: the average changed it
