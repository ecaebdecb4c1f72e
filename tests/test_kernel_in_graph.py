"""One kernel evaluator, inside the residual env's captured step (issue #21).

The residual env evaluates its frozen kernel in Warp in the post graph (``Pipeline.evaluate_kernel``
after the command generator and the gait): its foot targets equal the torch ``KernelMLP.forward``
(eval mode) on the env's own command, phases and heights, for every variant, without the torch
module being called during a step; the stand-in ``NominalPrior``'s Warp twin equals its torch
``forward``; any other torch module is refused with a one-line ``BadInput``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp
from torch import nn

from kresl_warp.config import SimConfig
from kresl_warp.envs import NominalPrior, ResidualEnvConfig
from kresl_warp.errors import BadInput
from kresl_warp.kernel.model import KernelMLP
from kresl_warp.kinematics import foot_positions
from kresl_warp.pipeline import KernelEvaluator

N = 4


def _random_kernel(variant: str, seed: int = 0) -> KernelMLP:
    """A small random KernelMLP with non-trivial input and output normalisation, its outputs
    around the stand footholds (so IK stays in the workspace), in eval mode."""
    torch.manual_seed(seed)
    model = KernelMLP(variant, hidden=32, depth=2, dropout=0.1)  # dropout: eval mode must switch it off
    with torch.no_grad():
        model.in_mean.uniform_(-0.2, 0.2)
        model.in_std.uniform_(0.05, 2.0)
        stand = torch.tensor(foot_positions(np.tile([0.0, 0.9, -1.8], 4)).reshape(-1), dtype=torch.float32)
        out = stand if variant != "ind" else stand[:3]
        model.out_mean.copy_(out + torch.empty_like(out).uniform_(-0.01, 0.01))
        model.out_std.uniform_(0.005, 0.02)
    return model.eval()


def _torch_device(device: str) -> str:
    if device.startswith("cuda") and not torch.cuda.is_available():
        pytest.skip("torch has no CUDA here")
    return str(wp.device_to_torch(device))


def _env(device: str, prior, seed: int = 5):
    from kresl_warp.envs.residual import ResidualEnv

    cfg = ResidualEnvConfig(sim=SimConfig(num_envs=N, device=device), terrain="flat", seed=seed)
    return ResidualEnv(cfg, prior)


def _torch_feet(model, env) -> np.ndarray:
    """The reference: the torch module on the env's current kernel inputs."""
    cmd = torch.tensor(env.command.numpy())
    args = (cmd[:, 0:2], cmd[:, 2], torch.tensor(env.phase_norm.numpy()),
            torch.tensor(env.pipe.step_height.numpy()), torch.tensor(env.pipe.ride_height.numpy()))
    with torch.no_grad():
        return model(*args).numpy()


@pytest.mark.parametrize("variant", ["base", "ind", "ext"])
def test_env_kernel_feet_are_the_torch_kernel_in_the_graph(variant, device, monkeypatch):
    tdev = _torch_device(device)
    model = _random_kernel(variant).to(tdev)
    ref_model = _random_kernel(variant)  # an identical copy on the CPU: the reference
    env = _env(device, model)
    assert env.world.cfg.use_graph is False or env._post.graph() is not None
    rng = np.random.default_rng(2)
    env.pipe.step_height.assign(rng.uniform(0.05, 0.18, N).astype(np.float32))
    env.pipe.ride_height.assign(rng.uniform(0.18, 0.28, N).astype(np.float32))

    def not_in_the_step(*a, **k):
        raise AssertionError("the torch kernel must not be called during a step")

    monkeypatch.setattr(model, "forward", not_in_the_step)
    env.reset()  # the first kernel feet, on the new heights
    np.testing.assert_allclose(env.prior_feet.numpy(), _torch_feet(ref_model, env), atol=1e-5, rtol=0)
    previous = env.prior_feet.numpy().copy()
    actions = torch.full((N, 12), 0.3, device=env.device)
    for k in range(12):
        env.step(actions)
        # the step walked on the kernel feet evaluated at the end of the previous step (or reset)
        np.testing.assert_allclose(env.feet.numpy(), previous + env.r_lpf.numpy(), atol=1e-6)
        feet = env.prior_feet.numpy()  # and the post graph evaluated the next step's
        np.testing.assert_allclose(feet, _torch_feet(ref_model, env), atol=1e-5, rtol=0)
        assert np.isfinite(feet).all()
        if k < 3:
            assert np.abs(feet - previous).max() > 1e-6  # evaluated every step, not left stale
        previous = feet.copy()


@pytest.mark.parametrize("t_stance", [0.3, 0.27])
def test_nominal_prior_warp_twin_matches_forward(t_stance, device):
    n = 64
    rng = np.random.default_rng(4)
    cmd = rng.uniform(-1.0, 1.0, (n, 3)).astype(np.float32)
    phase = rng.uniform(-0.2, 2.2, (n, 4)).astype(np.float32)
    phase[:6] = [[0.0, 1.0, 2.0, 0.999], [1.0, 0.0, 1.5, 0.5], [2.0, 2.0, 0.0, 1.0],
                 [0.25, 1.25, 1.75, 0.75], [1.0 - 1e-7, 1.0 + 1e-7, 0.5, 1.5], [1.5, 1.5, 1.5, 1.5]]
    step_h = rng.uniform(0.0, 0.2, n).astype(np.float32)
    ride_h = rng.uniform(0.18, 0.3, n).astype(np.float32)
    prior = NominalPrior(t_stance=t_stance)
    ev = KernelEvaluator(prior, n, device)
    assert ev.kind == "nominal"
    a = lambda x: wp.array(x, dtype=float, device=device)  # noqa: E731
    ev.launch(a(cmd), a(phase), a(step_h), a(ride_h))
    with torch.no_grad():
        ref = prior(torch.tensor(cmd[:, :2]), torch.tensor(cmd[:, 2]), torch.tensor(phase), torch.tensor(step_h),
                    torch.tensor(ride_h)).numpy()
    np.testing.assert_allclose(ev.feet.numpy(), ref, atol=1e-6, rtol=0)


def test_env_with_the_nominal_prior_evaluates_it_in_the_graph(device, monkeypatch):
    tdev = _torch_device(device)
    prior = NominalPrior().to(tdev)
    reference = NominalPrior()
    env = _env(device, prior, seed=9)
    monkeypatch.setattr(prior, "forward", lambda *a, **k: pytest.fail("the torch prior ran in the step"))
    actions = torch.zeros(N, 12, device=env.device)
    for _ in range(25):
        env.step(actions)
        np.testing.assert_allclose(env.prior_feet.numpy(), _torch_feet(reference, env), atol=1e-6, rtol=0)
    assert (env.phase_norm.numpy() >= 1.0).any()  # swing legs were compared too


class _Foreign(nn.Module):
    """The kernel's signature and output shape, but neither a KernelMLP nor a NominalPrior."""

    def forward(self, v_cmd, yaw_cmd, phase_norm, step_height, ride_height):
        return torch.zeros(phase_norm.shape[0], 12)


@pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")
@pytest.mark.parametrize("make", [_Foreign, lambda: torch.jit.script(NominalPrior())], ids=["module", "torchscript"])
def test_foreign_torch_module_is_refused(make):
    from kresl_warp.envs.prior import check_prior

    foreign = make()
    check_prior(foreign, "cpu")  # a valid prior signature: refused only because the graph cannot run it
    with pytest.raises(BadInput) as info:
        _env("cpu", foreign)
    msg = str(info.value)
    assert "\n" not in msg
    assert "only fit-kernel checkpoints (KernelMLP) or NominalPrior can be evaluated in the graph" in msg
    with pytest.raises(BadInput):
        KernelEvaluator(foreign, N, "cpu")
