"""The kernel controller: the Warp evaluation of the kernel MLP matches torch for every variant,
and the controller's launches fill PD targets that IK maps back onto the kernel's foot targets."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from kresl_warp.config import SimConfig
from kresl_warp.kernel.controller import KernelController
from kresl_warp.kernel.model import KernelMLP
from kresl_warp.kinematics import foot_positions
from kresl_warp.sim import World


def _random_kernel(variant: str, seed: int = 0, hidden: int = 32, depth: int = 2) -> KernelMLP:
    torch.manual_seed(seed)
    model = KernelMLP(variant, hidden=hidden, depth=depth)
    with torch.no_grad():
        model.in_mean.uniform_(-0.1, 0.1)
        model.in_std.uniform_(0.5, 2.0)
        # outputs around the stand footholds so IK stays in the workspace
        stand = torch.tensor(foot_positions(np.tile([0.0, 0.9, -1.8], 4)).reshape(-1), dtype=torch.float32)
        model.out_mean.copy_(stand if variant != "ind" else stand[:3])
        model.out_std.fill_(0.01)
    return model.eval()


@pytest.mark.parametrize(("variant", "n", "hidden"),
                         [("base", 5, 32), ("ind", 5, 32), ("ext", 5, 32), ("base", 70, 100), ("ind", 17, 72)])
def test_warp_mlp_matches_torch(variant, n, hidden, device):
    """Batches and widths off the tiles' sizes (70 rows: the 32-row tiles, 68 of ind; 100 and 72 hidden
    units: partial 32-wide input slices and 64-wide output blocks) give torch's forward too."""
    model = _random_kernel(variant, hidden=hidden, depth=2 if hidden == 32 else 3)
    world = World(SimConfig(num_envs=n, device=device))
    ctrl = KernelController(world, model, gait="trot")
    rng = np.random.default_rng(1)
    cmd = rng.uniform(-0.3, 0.3, (n, 3)).astype(np.float32)
    ctrl.set_command(cmd)
    ctrl.step_height.assign(rng.uniform(0.05, 0.18, n).astype(np.float32))
    ctrl.ride_height.assign(rng.uniform(0.18, 0.28, n).astype(np.float32))
    for _ in range(7):
        world.step()
    feet = ctrl.feet.numpy()
    with torch.no_grad():
        ref = model(torch.tensor(cmd[:, :2]), torch.tensor(cmd[:, 2]), torch.tensor(ctrl.phase_norm.numpy()),
                    torch.tensor(ctrl.step_height.numpy()), torch.tensor(ctrl.ride_height.numpy())).numpy()
    np.testing.assert_allclose(feet, ref, atol=1e-5)
    # IK of the kernel's targets: FK of the PD targets gives the reachable targets back
    ok = ~ctrl.unreachable.numpy().astype(bool)
    if variant != "ind":  # (the random ind kernel puts every leg near FR's foothold)
        assert ok.all()
    fk = foot_positions(world.q_target.numpy()).reshape(n, 4, 3)
    np.testing.assert_allclose(fk[ok], feet.reshape(n, 4, 3)[ok], atol=1e-4)


@pytest.mark.parametrize("host_dense", [True, False])
def test_cpu_mlp_layers_match_torch_inside_a_captured_graph(host_dense):
    """On the CPU the dense layers run as torch host calls (``host_dense``, the default) or as the
    tiled Warp layers; replayed from a captured graph on changing inputs, both give torch's forward."""
    import warp as wp

    from kresl_warp.pipeline import WarpMLP
    from kresl_warp.sim import LaunchGraph

    model = _random_kernel("base", hidden=100, depth=3)
    n = 40
    mlp = WarpMLP(model, n, "cpu", host_dense=host_dense)
    assert mlp.host_dense == host_dense
    rows = wp.zeros((n, model.in_dim), dtype=float, device="cpu")
    graph = LaunchGraph(lambda: mlp.launch(rows), "cpu")
    rng = np.random.default_rng(3)
    for _ in range(3):
        x = rng.uniform(-0.5, 0.5, (n, model.in_dim)).astype(np.float32)
        rows.assign(x)
        graph()
        t = torch.as_tensor(x)
        with torch.no_grad():
            ref = model(t[:, 0:2], t[:, 2], t[:, 3:7], t[:, 0], t[:, 0]).numpy()
        np.testing.assert_allclose(mlp.y.numpy(), ref, atol=1e-5)
