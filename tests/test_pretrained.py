"""The shipped kernels (kresl_warp/pretrained) drive the A1 on flat ground on their own
(kernel -> IK -> PD): the paper's kernel analyses as assertions on physics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kresl_warp.analysis import _Runner, heading_velocity
from kresl_warp.kernel.model import load_kernel
from kresl_warp.pretrained import kernel_path

VARIANTS = [v for v in ("base", "ind", "ext") if kernel_path(v).exists()]


@pytest.mark.parametrize("variant", VARIANTS)
def test_shipped_kernel_has_provenance(variant):
    model = load_kernel(str(kernel_path(variant)), "cpu")
    assert model.variant == variant
    info = json.loads(kernel_path(variant).with_suffix(".json").read_text())
    assert info["command"].startswith("kresl fit-kernel") and info["commit"]
    assert info["metrics"]["best_val_l1"] <= 1.2e-3
    assert info["data"]["counts"]["kept_segments"] >= 100


def _hold(controller: str, cmds: np.ndarray, seconds: float, settle: float = 3.0, **kw):
    run = _Runner(controller, len(cmds), "cpu", **kw)
    run.ctrl.set_command(cmds)
    vel, fell = [], np.zeros(len(cmds), bool)
    start = run.world.numpy_state()["root_pos"].copy()
    for k in range(int(seconds / 0.005)):
        run.step()
        fell |= run.fallen()
        if k * 0.005 >= settle:
            vel.append(heading_velocity(run.world.numpy_state()))
    return np.mean(vel, axis=0), fell, run.world.numpy_state()["root_pos"] - start, run


@pytest.mark.skipif("base" not in VARIANTS, reason="no shipped kernel-base")
def test_kernel_base_walks_on_its_own():
    """vx 0.1..0.5 and yaw-rate commands for 20 s: no fall, forward speed grows with the command,
    yaw commands turn the right way."""
    cmds = np.array([[0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0], [0.4, 0, 0], [0.5, 0, 0], [0, 0, 0.5], [0, 0, -0.5]],
                    np.float32)
    mean, fell, _, _ = _hold(str(kernel_path("base")), cmds, 20.0)
    assert not fell.any()
    vx = mean[:5, 0]
    assert np.all(np.diff(vx) > 0.03), vx
    assert np.all(np.abs(vx[:3] - cmds[:3, 0]) < 0.1), vx  # the kernel is slower than the MPC above 0.3 m/s
    assert mean[5, 2] > 0.2 and mean[6, 2] < -0.2, mean[5:, 2]


@pytest.mark.skipif("ind" not in VARIANTS, reason="no shipped kernel-ind")
@pytest.mark.parametrize("gait", ["walk", "bound"])
def test_kernel_ind_drives_unseen_gaits(gait):
    """kernel-ind, fitted on trot only, walks forward 10 s with the SPEC walk and bound phases."""
    _, fell, moved, _ = _hold(str(kernel_path("ind")), np.array([[0.3, 0.0, 0.0]], np.float32), 10.0,
                              gait=gait, t_stance=None)
    assert not fell.any()
    assert moved[0, 0] > 0.25  # forward progress (standing drifts < 2 cm); walk measured 0.35 m, bound 1.85 m


@pytest.mark.skipif("ext" not in VARIANTS, reason="no shipped kernel-ext")
def test_kernel_ext_follows_height_commands():
    from kresl_warp.analysis import ext_following

    res = ext_following(str(kernel_path("ext")), seconds=8.0)
    h = res["ride_height"]["realised_trunk_height"]
    apex = res["step_height"]["realised_foot_apex"]
    assert not any(res["ride_height"]["fell"]) and not any(res["step_height"]["fell"])
    assert np.all(np.diff(h) > 0), h
    assert np.all(np.diff(apex) > 0), apex
