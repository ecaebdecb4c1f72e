"""The MPC expert (the teacher): convex MPC stance forces + Raibert swing, driving a World.

Per 200 Hz control step:

1. device — command generator (chasing each env's target), gait generator, and
   :data:`~kresl_warp.mpc.swing.mpc_pack_kernel` gathering the QP inputs into one array
   (replayed as one captured graph, :class:`~kresl_warp.sim.LaunchGraph`);
2. host — one copy of that array; :func:`~kresl_warp.mpc.stance_forces` for every env, split
   over a pool of worker processes (one PIQP solver per worker and problem shape);
3. device — the forces are copied back and the World's captured step runs
   :data:`~kresl_warp.mpc.swing.swing_stance_kernel` (swing IK targets, stance ``J^T f``
   torques) and 5 x (PD + physics).

No per-env Python runs in the simulation step; the QP loop over envs runs in the workers.

Success criteria (tests/test_expert.py): trot at commanded velocities with mean realised velocity
within 0.05 m/s of the command, no fall; reaches consecutive targets 2.5 m away.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os

import numpy as np
import warp as wp

from kresl_warp.children import exit_with_parent
from kresl_warp.config import RIDE_HEIGHT, STEP_HEIGHT, T_STANCE, TARGET_DISTANCE, CommandConfig
from kresl_warp.config import gait as gait_params
from kresl_warp.pipeline import CommandGait
from kresl_warp.mpc import swing as sw
from kresl_warp.mpc.convex_mpc import stance_forces
from kresl_warp.mpc.rigid_body import a1_rigid_body
from kresl_warp.sim import LaunchGraph


def solve_pack(pack: np.ndarray) -> np.ndarray:
    """QP for every row of a packed state array (num_envs, PACK) -> world-frame ground reaction
    forces (num_envs, 4, 3). Runs in worker processes."""
    n = pack.shape[0]
    body = a1_rigid_body()
    swing = pack[:, sw.OFF_SWING : sw.OFF_SWING + 4] > 0.5
    sched = pack[:, sw.OFF_SCHED : sw.OFF_SCHED + 4 * sw.HORIZON].reshape(n, sw.HORIZON, 4) > 0.5
    cmd = pack[:, sw.OFF_CMD : sw.OFF_CMD + 3]
    ride = pack[:, sw.OFF_RIDE]
    # COM height above the foot-sphere centres that puts the trunk origin at the ride height
    height_des = ride + body.com[2] - sw.FOOT_RADIUS
    f = stance_forces(
        pack[:, sw.OFF_RPY : sw.OFF_RPY + 3],
        pack[:, sw.OFF_V : sw.OFF_V + 3],
        pack[:, sw.OFF_W : sw.OFF_W + 3],
        pack[:, sw.OFF_FEET_COM : sw.OFF_FEET_COM + 12].reshape(n, 4, 3),
        ~swing,
        cmd[:, :2],
        cmd[:, 2],
        height_des,
        contacts_horizon=sched,
    )
    yaw = pack[:, sw.OFF_RPY + 2]
    c, s = np.cos(yaw), np.sin(yaw)
    fw = np.empty_like(f)
    fw[..., 0] = c[:, None] * f[..., 0] - s[:, None] * f[..., 1]
    fw[..., 1] = s[:, None] * f[..., 0] + c[:, None] * f[..., 1]
    fw[..., 2] = f[..., 2]
    return fw


class QPPool:
    """Solves packed QPs over ``workers`` processes (0 or 1: in this process)."""

    def __init__(self, workers: int = 0):
        self.workers = int(workers)
        self._pool = None
        if self.workers > 1:
            # one BLAS thread per worker: multithreaded BLAS in every worker oversubscribes the cores
            os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
            os.environ.setdefault("OMP_NUM_THREADS", "1")
            ctx = mp.get_context("spawn")
            self._pool = cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx,
                                                initializer=exit_with_parent, initargs=(os.getpid(),))

    def __call__(self, pack: np.ndarray) -> np.ndarray:
        if self._pool is None or len(pack) < 2:
            return solve_pack(pack)
        chunks = np.array_split(pack, min(self.workers, len(pack)))
        return np.concatenate(list(self._pool.map(solve_pack, chunks)), axis=0)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None


class MPCExpert:
    """Convex-MPC locomotion for every env of a :class:`~kresl_warp.sim.World`.

    Attributes (device arrays, leading dim num_envs): ``cg`` the
    :class:`~kresl_warp.pipeline.CommandGait` (command, target, phases, swing),
    ``step_height``, ``ride_height``, ``labels`` (kernel labels after the step, (N, 12)) and
    ``pack`` (the QP inputs, see :mod:`kresl_warp.mpc.swing`).
    """

    def __init__(
        self,
        world,
        gait: str = "trot",
        t_stance: float | None = T_STANCE,
        r_swing: float | None = None,
        workers: int = 0,
        seed: int = 0,
        target_range: tuple[float, float] = TARGET_DISTANCE,
        command: CommandConfig | None = None,
    ):
        n, d = world.num_envs, world.device
        self.world = world
        self.gait = gait_params(gait, t_stance=t_stance, r_swing=r_swing)
        self.cg = CommandGait(world, self.gait, seed, target_range, command)
        self.step_height = wp.full(n, STEP_HEIGHT, dtype=float, device=d)
        self.ride_height = wp.full(n, RIDE_HEIGHT, dtype=float, device=d)
        self.forces = wp.zeros((n, 4), dtype=wp.vec3, device=d)
        self.prev_swing = wp.zeros((n, 4), dtype=wp.int32, device=d)
        self.liftoff = wp.zeros((n, 4), dtype=wp.vec3, device=d)
        self.feet_ref = wp.zeros((n, 12), dtype=float, device=d)
        self.legs = sw.LegState()
        """``forces``, ``prev_swing``, ``liftoff``, ``feet_ref`` as one :class:`~kresl_warp.mpc.swing.LegState`."""
        self.legs.forces, self.legs.prev_swing = self.forces, self.prev_swing
        self.legs.liftoff, self.legs.feet_ref = self.liftoff, self.feet_ref
        self.labels = wp.zeros((n, 12), dtype=float, device=d)
        self.pack = wp.zeros((n, sw.PACK), dtype=float, device=d)
        self.com = wp.vec3(*a1_rigid_body().com.tolist())
        self.qp = QPPool(workers)
        world.control_hooks.append(self._hook)
        self._pre_graph = LaunchGraph(self._pre, d, world.cfg.use_graph)
        self._post_graph = LaunchGraph(self._post, d, world.cfg.use_graph)

    # the command/gait state, for readers of the expert
    command = property(lambda self: self.cg.command)
    target = property(lambda self: self.cg.target)
    swing = property(lambda self: self.cg.swing)
    phase_norm = property(lambda self: self.cg.phase_norm)

    # ------------------------------------------------------------------ device launches
    def _pre(self) -> None:
        w, n, d, cg = self.world, self.world.num_envs, self.world.device, self.cg
        cg.launch()
        wp.launch(
            sw.mpc_pack_kernel, dim=n,
            inputs=[w.robot, self.com, cg.gait_state, cg.command, self.step_height, self.ride_height, cg.reached,
                    w.body_contact],
            outputs=[self.pack], device=d,
        )

    def _hook(self) -> None:
        w, n, d, cg = self.world, self.world.num_envs, self.world.device, self.cg
        wp.launch(
            sw.swing_stance_kernel, dim=(n, 4),
            inputs=[w.robot, cg.gait_state, cg.command, self.step_height, self.ride_height, sw.RAIBERT_GAIN],
            outputs=[self.legs, w.pd_targets],
            device=d,
        )

    def _post(self) -> None:
        w = self.world
        wp.launch(sw.label_kernel, dim=(w.num_envs, 4), inputs=[self.cg.swing, self.feet_ref, w.joint_pos],
                  outputs=[self.labels], device=w.device)

    # ------------------------------------------------------------------ public
    def set_command(self, command: np.ndarray | None) -> None:
        """Hold a fixed (num_envs, 3) command (vx, vy, yaw rate) instead of chasing targets;
        ``None`` goes back to the command generator."""
        self.cg.set_command(command)

    def new_targets(self, mask) -> None:
        """Draw new targets (``target_range`` m away, random direction) for masked envs (all if None)."""
        self.cg.new_targets(mask)

    def reset(self, mask) -> None:
        """Reset the masked envs: robot to its start pose, gait clock and command to zero."""
        m = self.cg.reset(mask)
        self.world.reset(m)
        wp.launch(_zero_rows_kernel, dim=self.world.num_envs, inputs=[m], outputs=[self.prev_swing],
                  device=self.world.device)

    def step(self, active: np.ndarray | None = None) -> np.ndarray:
        """One control step; returns the packed QP inputs (host copy) it acted on. ``active``
        (optional, (num_envs,) bool): solve only these envs' QPs; the others get no stance force."""
        self._pre_graph(self.cg.chase)
        pack = self.pack.numpy().copy()  # on cpu, .numpy() aliases the device array
        if active is None or active.all():
            forces = self.qp(pack)
        else:
            forces = np.zeros((len(pack), 4, 3))
            idx = np.flatnonzero(active)
            if idx.size:
                forces[idx] = self.qp(pack[idx])
        self.forces.assign(forces.astype(np.float32))
        self.world.step()
        self._post_graph()
        return pack

    def close(self) -> None:
        self.qp.close()


@wp.kernel
def _zero_rows_kernel(mask: wp.array[wp.int32], a: wp.array2d[wp.int32]):
    i = wp.tid()
    if mask[i] != 0:
        for k in range(a.shape[1]):
            a[i, k] = 0
