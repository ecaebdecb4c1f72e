"""CPU training's buffer sizing (issue #26): MuJoCo-Warp's contact and constraint buffers sized for
Warp's CPU device give the same steps as Newton's larger estimate.

Runs: ``python -m pytest tests/test_cpu_training.py -q``
"""

from __future__ import annotations

import numpy as np

from kresl_warp.config import SimConfig
from kresl_warp.sim import CPU_EVAL_NJMAX, CPU_NCONMAX, CPU_NJMAX, size_for_cpu


def test_size_for_cpu_fills_only_what_newton_would_size():
    cfg = size_for_cpu(SimConfig())
    assert (cfg.nconmax, cfg.njmax) == (CPU_NCONMAX, CPU_NJMAX)
    cfg = size_for_cpu(SimConfig(nconmax=64, njmax=None))
    assert (cfg.nconmax, cfg.njmax) == (64, CPU_NJMAX)
    assert SimConfig().nconmax is None and SimConfig().njmax is None  # the default is unchanged
    assert size_for_cpu(SimConfig(), njmax=CPU_EVAL_NJMAX).njmax == CPU_EVAL_NJMAX  # evaluation's rows


def test_sized_buffers_walk_the_training_mix_like_newtons():
    """The kernel walking on the heightfield tiles of the training mix, with pushes: 60 control
    steps with Newton's buffers and with the CPU's give the same observations and rewards."""
    from helpers import training_mix_rollout

    runs = []
    for sized in (False, True):
        sim = SimConfig(num_envs=4, device="cpu", seed=1)
        if sized:
            size_for_cpu(sim)
        env, obs, rew, _ = training_mix_rollout(sim, 60)
        d = env.world.mjw_data
        runs.append((obs, rew, int(env.world.blowup_count.numpy().sum()),
                     int(d.naconmax), int(d.njmax), int(d.nefc.numpy().max())))
    (o0, r0, b0, nacon0, nj0, _), (o1, r1, b1, nacon1, nj1, nefc1) = runs
    assert (nacon0, nj0) != (nacon1, nj1) and nj1 == CPU_NJMAX and nacon1 == 4 * CPU_NCONMAX
    assert b0 == b1 == 0
    assert 0 < nefc1 < CPU_NJMAX
    np.testing.assert_allclose(o1.numpy(), o0.numpy(), atol=1e-5)
    np.testing.assert_allclose(r1.numpy(), r0.numpy(), atol=1e-5)
