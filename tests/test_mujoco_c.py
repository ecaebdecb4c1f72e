"""The MuJoCo C engine (``SimConfig.engine = "mujoco-c"``, issue #26) against MuJoCo-Warp, the
default engine on the same Newton model: the A1 standing on heightfield bumps, walking under the
kernel with pushes, and going limp on the stairs give the same motion within the tolerances below
(two libraries integrating one model: contact points and solver iterations differ a little, so the
trajectories drift apart slowly; the tolerances are a few times what 16 envs show). Physics checks
of the engine on its own (standing 5 s, a push as an impulse) run in tests/test_sim.py.

Runs: ``python -m pytest tests/test_mujoco_c.py -q``
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import warp as wp

import kresl_warp
from kresl_warp.config import SimConfig
from kresl_warp.sim import LaunchGraph, World, host_call, size_for_cpu

KERNEL = Path(kresl_warp.__file__).parent / "pretrained" / "kernel_base.pt"


@wp.kernel
def _affine_kernel(a: wp.array[float], scale: float, shift: float):
    i = wp.tid()
    a[i] = scale * a[i] + shift


@pytest.mark.parametrize("use_graph", [True, False])
def test_host_call_runs_between_the_kernels_of_every_replay(use_graph):
    """x <- 3 (2x + 1) - 1 per call, the tripling a host call between two kernels: captured, the graph
    is split around it and every replay runs all three in order; the first call runs once."""
    a = wp.array(np.arange(4, dtype=np.float32), dtype=float, device="cpu")
    host = a.numpy()  # zero-copy on the CPU
    calls = []

    def triple():
        host[:] *= 3.0
        calls.append(1)

    def fn():
        wp.launch(_affine_kernel, dim=4, inputs=[a, 2.0, 1.0], device="cpu")
        host_call(triple)
        wp.launch(_affine_kernel, dim=4, inputs=[a, 1.0, -1.0], device="cpu")

    graph = LaunchGraph(fn, "cpu", use_graph)
    x = np.arange(4, dtype=np.float64)
    for _ in range(4):
        graph("k")
        x = 3 * (2 * x + 1) - 1
    np.testing.assert_array_equal(a.numpy(), x)
    assert len(calls) == 4
    if use_graph:
        parts = graph.graph("k")
        assert isinstance(parts, tuple) and len(parts) == 3 and parts[1] is triple


def _training_mix_world(engine: str, n: int, seed: int = 0, c_collision: str = "libccd") -> World:
    from kresl_warp.terrains.training_mix import TrainingMix

    terrain = TrainingMix()
    cfg = size_for_cpu(SimConfig(num_envs=n, engine=engine, seed=seed, c_collision=c_collision))
    world = World(cfg, terrain=terrain)
    start = terrain.tile_origins(n, np.random.default_rng(seed))
    start[:, 2] += cfg.init_height
    world.set_start(start)
    world.reset()
    return world


@pytest.mark.parametrize("c_collision", ["libccd", "native"])  # native: what training on the mix uses
def test_standing_on_bumps_matches_mujoco_warp(c_collision):
    """Dropped from 0.30 m onto bumps and Perlin tiles, 2 s under PD: the trunks of the two engines
    end within 2 cm of each other (a drop onto a bump's edge can settle a centimetre apart; most envs
    agree to 5 mm), height within 3 mm, with the same feet down and no body contact; with either of
    C's convex collisions."""
    ends = {}
    for engine in ("mujoco-warp", "mujoco-c"):
        world = _training_mix_world(engine, 8, c_collision=c_collision)
        for _ in range(400):
            world.step()
        ends[engine] = (world.numpy_state()["root_pos"], world.foot_contact.numpy(), world.body_contact.numpy(),
                        int(world.blowup_count.numpy().sum()))
    (pw, fw, bw, nw), (pc, fc, bc, nc) = ends.values()
    assert nw == nc == 0
    apart = np.linalg.norm(pc[:, :2] - pw[:, :2], axis=1)
    assert apart.max() < 0.02 and np.median(apart) < 0.005, apart
    assert np.abs(pc[:, 2] - pw[:, 2]).max() < 3e-3
    np.testing.assert_array_equal(fc, fw)
    assert not bw.any() and not bc.any()


def test_kernel_walks_like_mujoco_warp():
    """The shipped kernel on flat ground holding 0.4 m/s forward for 3 s (it walks at about 0.25 m/s,
    as in MuJoCo-Warp): the two engines cover the same distance (10 % on average, 0.1 m per env),
    keep the same heading (0.05 rad) and nobody falls."""
    from kresl_warp.kernel.controller import KernelController
    from kresl_warp.kernel.model import load_kernel

    model = load_kernel(KERNEL)
    runs = {}
    for engine in ("mujoco-warp", "mujoco-c"):
        world = World(size_for_cpu(SimConfig(num_envs=8, engine=engine)))
        world.set_start(np.array([[0.0, 2.0 * i, 0.3] for i in range(8)], np.float32),
                        np.linspace(-np.pi, np.pi, 8, endpoint=False).astype(np.float32))
        world.reset()
        ctrl = KernelController(world, model)
        for _ in range(100):  # settle on a zero command
            world.step()
        ctrl.set_command(np.tile(np.array([0.4, 0.0, 0.0], np.float32), (8, 1)))
        start = world.numpy_state()["root_pos"].copy()  # (a host view on the CPU)
        for _ in range(600):  # 3 s
            world.step()
        end = world.numpy_state()
        q = end["root_quat"]
        yaw = np.arctan2(2 * (q[:, 3] * q[:, 2] + q[:, 0] * q[:, 1]), 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2))
        runs[engine] = (np.linalg.norm(end["root_pos"][:, :2] - start[:, :2], axis=1), yaw,
                        world.body_contact.numpy(), int(world.blowup_count.numpy().sum()))
    (dw, yw, bw, nw), (dc, yc, bc, nc) = runs.values()
    assert nw == nc == 0 and not bw.any() and not bc.any()
    assert dw.min() > 0.5 and dc.min() > 0.5, (dw, dc)
    assert abs(dc.mean() - dw.mean()) < 0.1 * dw.mean()
    assert np.abs(dc - dw).max() < 0.1
    assert np.abs(np.angle(np.exp(1j * (yc - yw)))).max() < 0.05


@pytest.mark.parametrize("c_collision", ["libccd", "native"])  # native: what training on the mix uses
def test_residual_env_rewards_agree(c_collision):
    """The residual env as training runs it (kernel chasing targets on the training mix, pushes,
    random residuals), 2 s: reward per step and the share of feet on the ground agree within 5 %,
    with either of C's convex collisions."""
    from helpers import training_mix_rollout

    runs = {}
    for engine in ("mujoco-warp", "mujoco-c"):
        sim = size_for_cpu(SimConfig(num_envs=8, device="cpu", seed=1, engine=engine, c_collision=c_collision))
        env, _, rewards, feet = training_mix_rollout(sim, 400)
        runs[engine] = (rewards.mean().item(), feet.mean(), int(env.world.blowup_count.numpy().sum()))
    (rw, fw, bw), (rc, fc, bc) = runs.values()
    assert bw == bc == 0
    assert abs(rc - rw) < 0.05 * abs(rw)
    assert abs(fc - fw) < 0.05 * fw


def test_limp_robot_falls_alike_on_the_stairs():
    """PD off on the stairs course's first steps: the A1 collapses in both engines; the trunk or a
    thigh touches within 50 ms of each other and the trunk comes to rest at the same height (1 cm)."""
    from kresl_warp.terrains.registry import make_terrain

    terrain = make_terrain("stairs", {})
    start = terrain.spawn_points()[:4].astype(np.float32)
    start[:, 2] += 0.3
    out = {}
    for engine in ("mujoco-warp", "mujoco-c"):
        world = World(size_for_cpu(SimConfig(num_envs=4, engine=engine)), terrain=terrain)
        world.set_start(start)
        world.reset()
        world.kp_scale.fill_(0.0)
        world.kd_scale.fill_(0.0)
        first = np.full(4, -1)
        for k in range(300):  # 1.5 s
            world.step()
            hit = world.body_contact.numpy().astype(bool)
            first[(first < 0) & hit] = k
        out[engine] = (first, world.numpy_state()["root_pos"][:, 2])
    (tw, zw), (tc, zc) = out.values()
    assert (tw >= 0).all() and (tc >= 0).all()
    assert np.abs(tc - tw).max() * 0.005 <= 0.05
    assert np.abs(zc - zw).max() < 0.01


def test_the_engine_is_refused_off_the_cpu_and_when_unknown():
    from kresl_warp.cli.common import apply_engine
    from kresl_warp.errors import BadInput

    with pytest.raises(ValueError, match="engine must be one of"):
        World(SimConfig(num_envs=1, engine="bullet"))
    sim = SimConfig()
    with pytest.raises(BadInput, match="CPU only"):
        apply_engine(sim, "mujoco-c", "cuda:0")
    with pytest.raises(BadInput, match="--engine must be one of"):
        apply_engine(sim, "bullet", "cpu")
    apply_engine(sim, "mujoco-c", "cpu")
    assert sim.engine == "mujoco-c"
    assert World(SimConfig(num_envs=1, engine="mujoco-c")).buffers is None


def test_the_mpc_walks_onto_the_sinusoid_without_a_launch():
    """The MPC expert from the sinusoid's first start onto its first wave (7.5 s): in both engines the
    trunk stays below 0.33 m above the ground, the robot walks on without falling, and the two end
    within 5 cm of each other. With Newton's 0.1 mm heightfield base (``HFIELD_BASE``) MuJoCo C threw it to 0.44 m where
    the wave begins (a foot sinking below the thin solid was pushed down); with C's native GJK/EPA
    collision (``SimConfig.c_collision="native"``) the prisms' walls tripped it 6.3 s in."""
    from kresl_warp.envs.config import ResidualEnvConfig
    from kresl_warp.evaluation.protocol import protocol_plan
    from kresl_warp.evaluation.runners import make_runner
    from kresl_warp.terrains.registry import make_terrain

    terrain = make_terrain("sinusoidal", {})
    plan = protocol_plan(terrain, 16, 0).subset(0, 1)
    wave = terrain.grid.bounds()[0]
    ends = []
    for engine in ("mujoco-warp", "mujoco-c"):
        env_cfg = ResidualEnvConfig()
        env_cfg.sim.engine = engine
        size_for_cpu(env_cfg.sim)
        runner = make_runner("mpc", plan, "sinusoidal", terrain, kernel=None, policy=None, device="cpu", seed=0,
                             workers=0, episode_s=60.0, env_cfg=env_cfg)
        peak = 0.0
        try:
            for _ in range(1500):
                runner.step()
                p = runner.world.numpy_state()["root_pos"][0]
                peak = max(peak, float(p[2] - terrain.height_at(p[None, :2])[0]))  # above the ground
            assert not runner.fall.numpy().any()
            assert peak < 0.33, (engine, peak)
            ends.append(runner.world.numpy_state()["root_pos"][0, :2].copy())
            assert ends[-1][0] > wave + 0.25, engine  # on the wave
        finally:
            runner.close()
    assert np.linalg.norm(ends[1] - ends[0]) < 0.05, ends
