"""The kernel as a controller (paper Fig. 1: command generator -> gait generator -> kernel ->
[+ LPF residual] -> IK -> PD), batched on the simulation device inside the captured control step.

A thin front of :class:`kresl_warp.pipeline.Pipeline`: the frozen
:class:`~kresl_warp.kernel.model.KernelMLP` is copied into Warp arrays and evaluated by the
pipeline's :class:`~kresl_warp.pipeline.KernelEvaluator`, so a control step has no torch call and
no host sync. Any gait
runs (per-env gait parameters; kernel-ind takes per-leg phases), and kernel-ext takes step- and
ride-height commands. An optional residual (num_envs, 12) [m] — the PPO agent's filtered output —
is added to the kernel's foot targets before IK.

Success criteria (tests/test_kernel_controller.py): the Warp MLP matches torch; a kernel fitted on
MPC data walks forward at the commanded speeds without falling.
"""

from __future__ import annotations

import numpy as np

from kresl_warp.config import RIDE_HEIGHT, STEP_HEIGHT, T_STANCE, TARGET_DISTANCE, CommandConfig
from kresl_warp.config import gait as gait_params
from kresl_warp.pipeline import Pipeline


class KernelController:
    """Drives every env of a World with the kernel: command generator, gait, kernel, IK.

    Attributes (device arrays): ``cg`` the :class:`~kresl_warp.pipeline.CommandGait` (command,
    target, phases, swing); ``step_height``/``ride_height`` (N,); ``feet`` (N, 12) kernel foot
    targets (trunk frame) plus ``residual`` (N, 12), which is added before IK.
    """

    def __init__(self, world, model, gait: str = "trot", t_stance: float | None = T_STANCE, r_swing: float | None = None,
                 seed: int = 0, target_range: tuple[float, float] = TARGET_DISTANCE, step_height: float = STEP_HEIGHT,
                 ride_height: float = RIDE_HEIGHT, command: CommandConfig | None = None):
        self.world, self.model = world, model
        self.variant = model.variant
        self.pipe = Pipeline(world, gait_params(gait, t_stance=t_stance, r_swing=r_swing), model, seed=seed,
                             target_range=target_range, command=command, step_height=step_height,
                             ride_height=ride_height)
        self.cg = self.pipe.cg
        self.step_height, self.ride_height = self.pipe.step_height, self.pipe.ride_height
        self.residual = self.pipe.actions
        self.feet = self.pipe.feet
        self.unreachable = self.pipe.unreachable
        self.mlp = self.pipe.kernel.mlp
        world.control_hooks.append(self.launch)

    # the command/gait state, for readers of the controller
    command = property(lambda self: self.cg.command)
    phase_norm = property(lambda self: self.cg.phase_norm)
    swing = property(lambda self: self.cg.swing)
    target = property(lambda self: self.cg.target)

    def set_command(self, command: np.ndarray | None) -> None:
        """Hold a fixed (num_envs, 3) command instead of chasing targets (None: chase again)."""
        self.cg.set_command(command)

    def new_targets(self, mask) -> None:
        self.cg.new_targets(mask)

    def launch(self) -> None:
        """The per-control-step launches (a World control hook, captured with the step): the
        whole pipeline, command generator to IK."""
        self.pipe.launch()

    def reset(self, mask) -> None:
        """Masked envs back to their start pose, gait clock (and chased command) to zero."""
        self.world.reset(self.cg.reset(mask))
