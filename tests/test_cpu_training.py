"""CPU training's buffer sizing (issue #26): MuJoCo-Warp's contact and constraint buffers sized for
Warp's CPU device give the same steps as Newton's larger estimate.

Runs: ``python -m pytest tests/test_cpu_training.py -q``
"""

from __future__ import annotations

import numpy as np
import torch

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
    from kresl_warp.envs.config import ResidualEnvConfig
    from kresl_warp.envs.prior import load_prior
    from kresl_warp.envs.residual import ResidualEnv
    from kresl_warp.train import FAST_PUSH_FORCE
    from pathlib import Path

    import kresl_warp

    kernel = Path(kresl_warp.__file__).parent / "pretrained" / "kernel_base.pt"
    prior = load_prior(kernel, "cpu")
    runs = []
    for sized in (False, True):
        sim = SimConfig(num_envs=4, device="cpu", seed=1)
        if sized:
            size_for_cpu(sim)
        cfg = ResidualEnvConfig(sim=sim, terrain="training_mix", seed=1)
        cfg.push.force = FAST_PUSH_FORCE
        env = ResidualEnv(cfg, prior)
        gen = torch.Generator().manual_seed(0)
        obs, rew = [], []
        for _ in range(60):
            o, r, _, _ = env.step(0.3 * torch.randn(4, 12, generator=gen))
            obs.append(o["policy"].clone())
            rew.append(r.clone())
        d = env.world.mjw_data
        runs.append((torch.stack(obs), torch.stack(rew), int(env.world.blowup_count.numpy().sum()),
                     int(d.naconmax), int(d.njmax), int(d.nefc.numpy().max())))
    (o0, r0, b0, nacon0, nj0, _), (o1, r1, b1, nacon1, nj1, nefc1) = runs
    assert (nacon0, nj0) != (nacon1, nj1) and nj1 == CPU_NJMAX and nacon1 == 4 * CPU_NCONMAX
    assert b0 == b1 == 0
    assert 0 < nefc1 < CPU_NJMAX
    np.testing.assert_allclose(o1.numpy(), o0.numpy(), atol=1e-5)
    np.testing.assert_allclose(r1.numpy(), r0.numpy(), atol=1e-5)
