"""The batched world against physics: standing under PD, pushes as impulses, resets, blow-ups."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from kresl_warp.config import SimConfig
from kresl_warp.sim import World


def _momentum(world: World) -> np.ndarray:
    """Total linear momentum of each robot (num_envs, 3), from body COM velocities and masses."""
    n = world.num_envs
    qd = world.state_0.body_qd.numpy().reshape(n, -1, 6)[:, :, :3]
    m = world.model.body_mass.numpy().reshape(n, -1)
    return (m[:, :, None] * qd).sum(axis=1)


def test_model_matches_published_a1(device):
    world = World(SimConfig(num_envs=1, device=device))
    assert world.total_mass == pytest.approx(12.453, abs=1e-3)  # URDF: 4.713 + 4 x (0.696 + 1.013 + 0.166 + 0.06)
    assert world.nq_world == 19 and world.nqd_world == 18


def _engine(device: str, engine: str) -> str:
    if engine == "mujoco-c" and device != "cpu":
        pytest.skip("the MuJoCo C engine runs on the CPU only")
    return engine


@pytest.mark.parametrize("engine", ["mujoco-warp", "mujoco-c"])
def test_stand_16_envs_5s(device, engine):
    """16 envs hold the nominal pose for 5 s: height within 1 cm of its settled value, drift < 2 cm."""
    world = World(SimConfig(num_envs=16, device=device, engine=_engine(device, engine)))
    for _ in range(200):  # settle 1 s from the 0.30 m drop
        world.step()
    settled = world.numpy_state()["root_pos"].copy()
    heights = []
    for _ in range(1000):  # 5 s at 200 Hz
        world.step()
        heights.append(world.numpy_state()["root_pos"][:, 2].copy()) if world.steps % 50 == 0 else None
    end = world.numpy_state()
    assert np.all(np.isfinite(end["root_pos"]))
    assert np.all(np.abs(np.asarray(heights) - settled[:, 2]) < 0.01)
    drift = np.linalg.norm(end["root_pos"][:, :2] - settled[:, :2], axis=1)
    assert np.all(drift < 0.02), drift
    # standing height of the A1 nominal pose: hip 0.2 cos(0.9) + calf 0.2 cos(0.9) + foot r, minus PD sag
    nominal = 0.4 * np.cos(0.9) + 0.02
    assert np.all(np.abs(settled[:, 2] - nominal) < 0.02)
    assert world.foot_contact.numpy().all()
    assert not world.body_contact.numpy().any()
    assert world.blowup_count.numpy().sum() == 0


@pytest.mark.parametrize("engine", ["mujoco-warp", "mujoco-c"])
def test_push_changes_momentum_by_impulse(device, engine):
    """Gravity off: 300 N for 0.3 s changes linear momentum by 90 N s within 5 %, along the push."""
    n = 4
    world = World(SimConfig(num_envs=n, device=device, gravity=0.0, init_height=1.0, engine=_engine(device, engine)))
    world.step()
    p0 = _momentum(world)
    ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    direction = np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], axis=1)
    point = np.tile([0.1, 0.05, 0.0], (n, 1))  # off the COM: a torque too, same linear impulse
    world.push(300.0 * direction, point, duration=0.3)
    for _ in range(80):  # 0.4 s
        world.step()
    dp = _momentum(world) - p0
    assert np.allclose(np.linalg.norm(dp, axis=1), 90.0, rtol=0.05)
    cos = (dp * direction).sum(axis=1) / np.linalg.norm(dp, axis=1)
    assert np.all(cos > 0.999)


def test_reset_mask_and_blowup_recovery(device):
    world = World(SimConfig(num_envs=3, device=device))
    for _ in range(20):
        world.step()
    # corrupt env 1 with NaN: it must be reset and counted, the others untouched
    n = world.num_envs
    q = world.state_0.joint_q.numpy().reshape(n, -1)
    q[1, 8] = np.nan
    world.state_0.joint_q.assign(q.ravel())
    before = world.numpy_state()["root_pos"].copy()
    world.step()
    after = world.numpy_state()
    assert world.blowup_count.numpy().tolist() == [0, 1, 0]
    assert np.all(np.isfinite(after["q"]))
    assert np.allclose(after["root_pos"][[0, 2]], before[[0, 2]], atol=5e-3)
    for _ in range(40):
        world.step()
    assert world.blowup_count.numpy().tolist() == [0, 1, 0]
    # masked reset moves only env 2 to its start pose
    world.set_start(np.array([[0, 0, 0.3], [0, 0, 0.3], [1.0, 2.0, 0.3]]), yaw=np.array([0.0, 0.0, 1.0]))
    mask = wp.array(np.array([0, 0, 1], np.int32), dtype=wp.int32, device=device)
    world.reset(mask)
    s = world.numpy_state()
    assert np.allclose(s["root_pos"][2], [1.0, 2.0, 0.3], atol=1e-6)
    assert np.allclose(s["root_quat"][2], [0, 0, np.sin(0.5), np.cos(0.5)], atol=1e-6)
    assert abs(s["root_pos"][0, 2] - 0.3) > 0.01  # env 0 kept standing where it was


@wp.kernel
def _affine_kernel(a: wp.array[float], scale: float, shift: float):
    i = wp.tid()
    a[i] = scale * a[i] + shift


@pytest.mark.parametrize("use_graph", [True, False])
def test_launch_graph_replays_each_variant_once_per_call(device, use_graph):
    """x <- 2x + 1 per call (key "a") or x <- x - 3 (key "b"): after the sequence the values equal
    the recurrence evaluated by hand, so the first call runs once (not twice) and each key replays
    its own variant."""
    from kresl_warp.sim import LaunchGraph

    a = wp.array(np.arange(4, dtype=np.float32), dtype=float, device=device)
    variant = {"key": "a"}

    def fn():
        scale, shift = (2.0, 1.0) if variant["key"] == "a" else (1.0, -3.0)
        wp.launch(_affine_kernel, dim=4, inputs=[a, scale, shift], device=device)

    graph = LaunchGraph(fn, device, use_graph)
    x = np.arange(4, dtype=np.float64)
    for key in ["a", "a", "b", "a", "b", "b"]:
        variant["key"] = key
        graph(key)
        x = 2 * x + 1 if key == "a" else x - 3
    np.testing.assert_array_equal(a.numpy(), x)


@pytest.mark.parametrize("use_graph", [True, False])
def test_launch_graph_with_save_undoes_its_warm_up(device, use_graph):
    """With ``save`` (the World's control step), the compiling run is undone: every call, the first
    included, changes the state exactly once; :meth:`capture` alone changes nothing."""
    from kresl_warp.sim import LaunchGraph

    a = wp.array(np.arange(4, dtype=np.float32), dtype=float, device=device)

    def save():
        kept = wp.clone(a)
        return lambda: wp.copy(a, kept)

    graph = LaunchGraph(lambda: wp.launch(_affine_kernel, dim=4, inputs=[a, 2.0, 1.0], device=device), device,
                        use_graph, save=save)
    graph.capture("k")
    np.testing.assert_array_equal(a.numpy(), np.arange(4))
    assert graph.graph("k") is not None
    x = np.arange(4, dtype=np.float64)
    for key in ["k", "k", "other", "other"]:
        graph(key)
        x = 2 * x + 1
    np.testing.assert_array_equal(a.numpy(), x)
    assert (graph.graph("other") is not None) == use_graph
