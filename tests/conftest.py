"""Shared fixtures: every device-parameterised test runs on Warp's CPU device, and on CUDA when
one is present (the GPU machine)."""

from __future__ import annotations

import os

import pytest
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
