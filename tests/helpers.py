"""Assertions shared by the CLI tests (imported as ``helpers``: pytest puts ``tests/`` on the path)."""


def one_line_error(result, *needles: str) -> str:
    """A Typer ``CliRunner`` result of refused input: exit code 2, exactly one output line, an
    ``error:`` line holding every one of ``needles``, and no traceback. Returns that line."""
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert "Traceback" not in result.output
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def robot_view(root_tf=None, root_vel=None, joint_pos=None, joint_vel=None):
    """A :class:`~kresl_warp.kernels.state.RobotView` over the given Warp arrays (all on one device,
    leading dim num_envs); the ones left out are zeros."""
    import warp as wp

    from kresl_warp.kernels.state import RobotView, make_struct

    given = next(a for a in (root_tf, root_vel, joint_pos, joint_vel) if a is not None)
    n, d = given.shape[0], given.device
    return make_struct(
        RobotView,
        root_tf=root_tf if root_tf is not None else wp.zeros(n, dtype=wp.transform, device=d),
        root_vel=root_vel if root_vel is not None else wp.zeros(n, dtype=wp.spatial_vector, device=d),
        joint_pos=joint_pos if joint_pos is not None else wp.zeros((n, 12), dtype=float, device=d),
        joint_vel=joint_vel if joint_vel is not None else wp.zeros((n, 12), dtype=float, device=d),
    )


def training_mix_rollout(sim, steps: int, residual_scale: float = 0.3):
    """The residual env as training runs it — the shipped kernel chasing targets on the training mix
    with the fast preset's pushes — stepped ``steps`` times with seeded random residuals of
    ``residual_scale``. ``sim``: its :class:`~kresl_warp.config.SimConfig` (num_envs, engine, buffers).
    Returns the env and per step the policy observations, rewards and share of feet down."""
    from pathlib import Path

    import numpy as np
    import torch

    import kresl_warp
    from kresl_warp.envs.config import ResidualEnvConfig
    from kresl_warp.envs.prior import load_prior
    from kresl_warp.envs.residual import ResidualEnv
    from kresl_warp.train import FAST_PUSH_FORCE

    prior = load_prior(Path(kresl_warp.__file__).parent / "pretrained" / "kernel_base.pt", "cpu")
    cfg = ResidualEnvConfig(sim=sim, terrain="training_mix", seed=sim.seed)
    cfg.push.force = FAST_PUSH_FORCE
    env = ResidualEnv(cfg, prior)
    gen = torch.Generator().manual_seed(0)
    obs, rewards, feet = [], [], []
    for _ in range(steps):
        o, r, _, _ = env.step(residual_scale * torch.randn(sim.num_envs, 12, generator=gen))
        obs.append(o["policy"].clone())
        rewards.append(r.clone())
        feet.append(float(np.mean(env.world.foot_contact.numpy())))
    return env, torch.stack(obs), torch.stack(rewards), np.asarray(feet)
