"""Shared fixtures: every device-parameterised test runs on Warp's CPU device, and on CUDA when
one is present (the GPU machine); a stand-in kernel checkpoint."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
import warp as wp

wp.config.log_level = wp.LOG_WARNING
wp.init()


def _devices() -> list[str]:
    wanted = os.environ.get("KRESL_TEST_DEVICES")
    if wanted:
        return [d.strip() for d in wanted.split(",") if d.strip()]
    devs = ["cpu"]
    if wp.is_cuda_available():
        devs.append("cuda:0")
    return devs


DEVICES = _devices()


@pytest.fixture(params=DEVICES)
def device(request) -> str:
    """A Warp device name: 'cpu', plus 'cuda:0' where CUDA is available."""
    return request.param


@pytest.fixture(scope="session")
def stand_feet() -> torch.Tensor:
    """The 12 foot coordinates of the nominal stand (``STAND_Q`` on every leg)."""
    from kresl_warp.config import STAND_Q
    from kresl_warp.kinematics import foot_positions

    return torch.as_tensor(foot_positions(np.tile(np.asarray(STAND_Q, np.float32), 4)).reshape(12),
                           dtype=torch.float32)


@pytest.fixture(scope="module")
def kernel_file(tmp_path_factory, stand_feet):
    """A real ``kresl fit-kernel`` checkpoint whose output is the nominal stand feet."""
    from kresl_warp.kernel.model import KernelMLP, save_kernel

    path = tmp_path_factory.mktemp("kernel") / "stand.pt"
    model = KernelMLP("base", hidden=16, depth=1)
    with torch.no_grad():
        model.net[-1].weight.zero_()
        model.net[-1].bias.zero_()
        model.out_mean.copy_(stand_feet)
        model.out_std.fill_(1e-3)
    save_kernel(model, path)
    return path
