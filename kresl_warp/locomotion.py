"""The first two boxes of the paper's Fig. 1 for every env: command generator and gait generator.

:class:`CommandGait` owns their device state and launches; the controllers (MPC expert, kernel,
kernel + residual, the benchmark's stepper) build on it, so each of them only adds its own box.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from kresl_warp.config import CommandConfig, GaitParams
from kresl_warp.kernels import command as cmd_k
from kresl_warp.kernels import gait as gait_k


def as_mask(mask, device) -> wp.array:
    """An env mask (num_envs,) as a Warp int32 array on ``device`` (numpy, list or wp.array in)."""
    if isinstance(mask, wp.array):
        return mask
    return wp.array(np.asarray(mask, dtype=np.int32), dtype=wp.int32, device=device)


class CommandGait:
    """Command generator chasing per-env targets (or a held command) + per-env gait clocks.

    Attributes (device arrays, leading dim num_envs): ``command`` (N, 3) vx, vy, yaw rate in the
    heading frame; ``target`` (N, 2); ``line`` (N, 5) the line being walked (kernels/command.py);
    ``distance``, ``reached`` (N,); ``t`` gait clock (N,);
    ``theta`` (N, 4), ``t_stance``, ``r_swing`` (N,); ``phase``, ``phase_norm``, ``swing`` (N, 4).
    """

    def __init__(self, world, gait: GaitParams, seed: int = 0, target_range: tuple[float, float] = cmd_k.TARGET_DISTANCE,
                 command: CommandConfig | None = None):
        n, d = world.num_envs, world.device
        self.world = world
        self.gait = gait
        self.seed = int(seed)
        self.target_range = (float(target_range[0]), float(target_range[1]))
        self.theta, self.t_stance, self.r_swing = gait_k.gait_arrays(gait, n, d)
        self.t = wp.zeros(n, dtype=float, device=d)
        self.phase = wp.zeros((n, 4), dtype=float, device=d)
        self.phase_norm = wp.zeros((n, 4), dtype=float, device=d)
        self.swing = wp.zeros((n, 4), dtype=wp.int32, device=d)
        self.command = wp.zeros((n, 3), dtype=float, device=d)
        self.step_phase = wp.zeros(n, dtype=wp.int32, device=d)
        self.line = wp.zeros((n, cmd_k.LINE_WIDTH), dtype=float, device=d)
        self.distance = wp.zeros(n, dtype=float, device=d)
        self.reached = wp.zeros(n, dtype=wp.int32, device=d)
        self.target = wp.zeros((n, 2), dtype=float, device=d)
        self.sample_count = wp.zeros(n, dtype=wp.int32, device=d)
        self.command_cfg = command or CommandConfig()
        self.params = cmd_k.command_params(self.command_cfg, control_dt=world.cfg.control_dt)
        self.chase = True
        """Whether the command generator runs (False while a fixed command is held)."""
        self.new_targets(None)

    def set_command(self, command: np.ndarray | None) -> None:
        """Hold a fixed (num_envs, 3) command instead of chasing targets; None chases again."""
        if command is None:
            self.chase = True
            return
        self.chase = False
        self.command.assign(np.asarray(command, dtype=np.float32).reshape(self.world.num_envs, 3))

    def new_targets(self, mask) -> None:
        """New targets ``target_range`` m away in a random direction for masked envs (all if None)."""
        w = self.world
        m = w._all if mask is None else as_mask(mask, w.device)
        wp.launch(cmd_k.command_sample_targets, dim=w.num_envs,
                  inputs=[w.root_tf, m, self.seed, self.target_range[0], self.target_range[1]],
                  outputs=[self.sample_count, self.target], device=w.device)

    def launch(self) -> None:
        """One control step: command generator (when chasing), gait clock and phases."""
        w, n, d = self.world, self.world.num_envs, self.world.device
        if self.chase:
            wp.launch(cmd_k.command_step, dim=n, inputs=[w.root_tf, w.root_tf, self.target, self.params],
                      outputs=[self.command, self.step_phase, self.line, self.distance, self.reached], device=d)
        wp.launch(gait_k.gait_advance, dim=n, inputs=[self.t, self.t_stance, self.r_swing, w.cfg.control_dt], device=d)
        wp.launch(gait_k.gait_phase, dim=(n, 4), inputs=[self.t, self.theta, self.t_stance, self.r_swing],
                  outputs=[self.phase, self.phase_norm, self.swing], device=d)

    def reset(self, mask) -> wp.array:
        """Gait clock (and, when chasing, the command) back to zero for masked envs; returns the mask."""
        w = self.world
        m = as_mask(mask, w.device)
        wp.launch(gait_k.gait_reset, dim=w.num_envs, inputs=[self.t, m, 0.0], device=w.device)
        if self.chase:
            wp.launch(cmd_k.command_reset, dim=w.num_envs, inputs=[m], outputs=[self.command, self.step_phase, self.line],
                      device=w.device)
        return m
