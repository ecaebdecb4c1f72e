"""Throughput of the batched world: bare physics against the full control step.

*Bare physics* is Newton alone: ``substeps`` SolverMuJoCo steps per replay with the joint
torques frozen at a standing value. The *full control step* is what every controller in kresl
runs at 200 Hz: command generator (chasing a target) + gait generator + a foot-target source +
IK, then 5 x (PD + push + physics), then contact and blow-up checks, captured as one graph.
Here the foot-target source is :data:`stepping_feet_kernel` (nominal footholds, swing feet lifted
along a half sine): the same launches the kernel controller makes, without the MLP.

Runs: ``kresl bench --device cuda:0 --envs 4096``
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from kresl_warp.config import STAND_Q, SimConfig
from kresl_warp.config import gait as gait_params
from kresl_warp.kernels.gait import GaitState
from kresl_warp.kernels.ik import joint_angles_flat_kernel, leg_fk
from kresl_warp.pipeline import CommandGait


@wp.kernel
def stepping_feet_kernel(
    gait: GaitState,
    command: wp.array2d[float],
    nominal: wp.array[wp.vec3],
    step_height: float,
    feet: wp.array2d[float],
):
    """dim (num_envs, 4): foot targets ``feet`` (num_envs, 12) in the trunk frame — ``nominal``
    footholds (4,) shifted by half a stride of the commanded velocity (``command`` (num_envs, 3)),
    swing feet (``gait``'s phases) lifted by a half sine of ``step_height`` [m]."""
    i, leg = wp.tid()
    p = nominal[leg]
    stride_x = 0.5 * command[i, 0] * gait.t_stance[i]
    stride_y = 0.5 * command[i, 1] * gait.t_stance[i]
    r = gait.r_swing[i]
    phi = gait.phase[i, leg]
    if gait.swing[i, leg] != 0:
        s = phi / r  # 0 -> 1 over the swing
        p = p + wp.vec3((2.0 * s - 1.0) * stride_x, (2.0 * s - 1.0) * stride_y, step_height * wp.sin(wp.pi * s))
    else:
        s = (phi - r) / (1.0 - r)  # 0 -> 1 over the stance
        p = p + wp.vec3((1.0 - 2.0 * s) * stride_x, (1.0 - 2.0 * s) * stride_y, 0.0)
    feet[i, 3 * leg + 0] = p[0]
    feet[i, 3 * leg + 1] = p[1]
    feet[i, 3 * leg + 2] = p[2]


@wp.kernel
def _nominal_feet_kernel(q: wp.array[float], out: wp.array[wp.vec3]):
    leg = wp.tid()
    out[leg] = leg_fk(leg, wp.vec3(q[3 * leg], q[3 * leg + 1], q[3 * leg + 2]))


class SteppingController:
    """Command generator + gait + stepping foot targets + IK as control hooks of a World."""

    def __init__(self, world, gait: str = "trot", step_height: float = 0.08, seed: int = 0):
        n, d = world.num_envs, world.device
        self.world = world
        self.cg = CommandGait(world, gait_params(gait), seed)
        self.feet = wp.zeros((n, 12), dtype=float, device=d)
        self.unreachable = wp.zeros((n, 4), dtype=wp.int32, device=d)
        self.nominal = wp.zeros(4, dtype=wp.vec3, device=d)
        stand = wp.array(np.tile(np.asarray(STAND_Q, np.float32), 4), dtype=float, device=d)
        wp.launch(_nominal_feet_kernel, dim=4, inputs=[stand], outputs=[self.nominal], device=d)
        self.step_height = float(step_height)
        world.control_hooks.append(self.launch)

    def launch(self) -> None:
        w, n, d, cg = self.world, self.world.num_envs, self.world.device, self.cg
        cg.launch()
        cg.new_targets(cg.reached)
        wp.launch(
            stepping_feet_kernel, dim=(n, 4),
            inputs=[cg.gait_state, cg.command, self.nominal, self.step_height],
            outputs=[self.feet], device=d,
        )
        wp.launch(joint_angles_flat_kernel, dim=(n, 4), inputs=[self.feet], outputs=[w.q_target, self.unreachable],
                  device=d)


@dataclass
class BenchResult:
    device: str
    device_name: str
    num_envs: int
    terrain: str
    build_s: float
    compile_s: float
    physics_steps_per_s: float
    """Bare physics: env-physics-steps per second (num_envs x substeps x replays / s)."""
    control_physics_steps_per_s: float
    """Full control step, counted in physics steps (num_envs x substeps x replays / s)."""
    ratio: float
    env_steps_per_s: float
    """Full control steps x num_envs per second (200 Hz env-steps)."""
    gpu_mem_mb: float | None
    blowups: int
    falls: int
    engine: str = "mujoco-warp"
    """The physics library (:attr:`~kresl_warp.config.SimConfig.engine`)."""


def _time_replays(graph_or_fn, seconds: float, device) -> tuple[int, float]:
    """Replay until ``seconds`` have passed (checked every batch); returns (replays, elapsed)."""
    from kresl_warp.sim import replay

    run = (lambda: replay(graph_or_fn)) if not callable(graph_or_fn) else graph_or_fn
    batch, count = 10, 0
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    while True:
        for _ in range(batch):
            run()
        count += batch
        wp.synchronize_device(device)
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return count, elapsed
        batch = min(batch * 2, 1000)


def run_bench(device: str, num_envs: int, seconds: float = 5.0, terrain=None, progress=None,
              engine: str = "mujoco-warp") -> BenchResult:
    """Measure bare physics and full control-step throughput on ``device`` with ``num_envs`` envs
    (physics by ``engine``, :attr:`~kresl_warp.config.SimConfig.engine`)."""
    from kresl_warp.sim import LaunchGraph, World

    wp.config.log_level = wp.LOG_WARNING
    dev = wp.get_device(device)
    t0 = time.perf_counter()
    world = World(SimConfig(num_envs=num_envs, device=device, engine=engine), terrain=terrain)
    build_s = time.perf_counter() - t0
    if terrain is not None:  # start on the course's spawn points, not inside its ground at the origin
        spawn = np.asarray(terrain.spawn_points(), dtype=np.float64)
        start = spawn[np.arange(num_envs) % len(spawn)]
        start[:, 2] += world.cfg.init_height
        world.set_start(start)
        world.reset()
    ctrl = SteppingController(world, gait="trot")

    t0 = time.perf_counter()
    world.step()  # capture (compiles every kernel first)
    wp.synchronize_device(dev)
    compile_s = time.perf_counter() - t0
    for _ in range(100):  # settle onto the feet, walk a little
        world.step()
    if progress:
        progress("full control step")
    replays, el = _time_replays(world.graph, seconds, dev)
    env_steps = replays * num_envs / el
    control_phys = env_steps * world.substeps

    # bare physics: same state, torques frozen at the last PD output
    if progress:
        progress("bare physics")
    if dev.is_cuda or world.cfg.use_graph:
        physics = LaunchGraph(world.physics_step, dev)
        physics()  # warm (one plain run), then capture
        bare = physics.graph()
    else:
        bare = world.physics_step
    replays_b, el_b = _time_replays(bare, seconds, dev)
    phys = replays_b * num_envs * world.substeps / el_b

    mem = None
    if dev.is_cuda:
        mem = wp.get_mempool_used_mem_high(dev) / 2**20 if wp.is_mempool_enabled(dev) else None
    bodies = world.body_contact.numpy()
    del ctrl
    return BenchResult(
        device=str(dev), device_name=dev.name, num_envs=num_envs,
        terrain=getattr(terrain, "name", "flat"), build_s=build_s, compile_s=compile_s,
        physics_steps_per_s=phys, control_physics_steps_per_s=control_phys, ratio=control_phys / phys,
        env_steps_per_s=env_steps, gpu_mem_mb=mem, blowups=int(world.blowup_count.numpy().sum()),
        falls=int(bodies.sum()), engine=engine,
    )

