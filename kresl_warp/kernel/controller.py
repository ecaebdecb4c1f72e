"""The kernel as a controller (paper Fig. 1: command generator -> gait generator -> kernel ->
[+ LPF residual] -> IK -> PD), batched on the simulation device inside the captured control step.

The frozen :class:`~kresl_warp.kernel.model.KernelMLP` is copied into Warp arrays and evaluated by
:mod:`kresl_warp.kernels.mlp`, so a control step has no torch call and no host sync. Any gait
runs (per-env gait parameters; kernel-ind takes per-leg phases), and kernel-ext takes step- and
ride-height commands. An optional residual (num_envs, 12) [m] — the PPO agent's filtered output —
is added to the kernel's foot targets before IK.

Success criteria (tests/test_kernel_controller.py): the Warp MLP matches torch; a kernel fitted on
MPC data walks forward at the commanded speeds without falling.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from kresl_warp.config import CommandConfig
from kresl_warp.config import gait as gait_params
from kresl_warp.kernels.command import TARGET_DISTANCE
from kresl_warp.kernels.ik import joint_angles_flat_kernel
from kresl_warp.kernels.mlp import dense_kernel, denormalise_kernel, normalise_kernel
from kresl_warp.locomotion import CommandGait

_VARIANT_CODE = {"base": 0, "ind": 1, "ext": 2}


@wp.kernel
def kernel_features_kernel(
    variant: int,
    command: wp.array2d[float],
    phase_norm: wp.array2d[float],
    step_height: wp.array[float],
    ride_height: wp.array[float],
    rows: wp.array2d[float],
):
    """dim num_envs: raw network input rows (the layout of kresl_warp.kernel.model.kernel_features):
    base (N, 7) = v_cmd, yaw, phases; ext (N, 9) = base + step, ride; ind (4N, 8) = v_cmd, yaw,
    one phase, one-hot leg (row 4 i + leg)."""
    i = wp.tid()
    if variant == 1:
        for leg in range(4):
            r = 4 * i + leg
            rows[r, 0] = command[i, 0]
            rows[r, 1] = command[i, 1]
            rows[r, 2] = command[i, 2]
            rows[r, 3] = phase_norm[i, leg]
            for k in range(4):
                rows[r, 4 + k] = 0.0
            rows[r, 4 + leg] = 1.0
    else:
        rows[i, 0] = command[i, 0]
        rows[i, 1] = command[i, 1]
        rows[i, 2] = command[i, 2]
        for leg in range(4):
            rows[i, 3 + leg] = phase_norm[i, leg]
        if variant == 2:
            rows[i, 7] = step_height[i]
            rows[i, 8] = ride_height[i]


@wp.kernel
def _add_residual_kernel(feet: wp.array2d[float], residual: wp.array2d[float], out: wp.array2d[float]):
    i, j = wp.tid()
    out[i, j] = feet[i, j] + residual[i, j]


class WarpMLP:
    """A frozen KernelMLP as Warp arrays, evaluated with one launch per layer."""

    def __init__(self, model, rows: int, device):
        import torch

        self.device = device
        self.rows = rows
        linears = [m for m in model.net if isinstance(m, torch.nn.Linear)]
        to = lambda t: wp.array(t.detach().cpu().numpy().astype(np.float32), dtype=float, device=device)  # noqa: E731
        self.weights = [to(m.weight) for m in linears]
        self.biases = [to(m.bias) for m in linears]
        self.in_mean, self.in_std = to(model.in_mean), to(model.in_std)
        self.out_mean, self.out_std = to(model.out_mean), to(model.out_std)
        self.x = wp.zeros((rows, model.in_dim), dtype=float, device=device)
        self.h = [wp.zeros((rows, w.shape[0]), dtype=float, device=device) for w in self.weights]
        self.y = wp.zeros((rows, model.out_dim), dtype=float, device=device)

    def launch(self, rows_in: wp.array) -> wp.array:
        """Evaluate on raw rows (rows, in_dim); returns the (rows, out_dim) output array [m]."""
        d = self.device
        wp.launch(normalise_kernel, dim=rows_in.shape, inputs=[rows_in, self.in_mean, self.in_std], outputs=[self.x],
                  device=d)
        x = self.x
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            wp.launch(dense_kernel, dim=(self.rows, w.shape[0]), inputs=[x, w, b, 0 if k == last else 1],
                      outputs=[self.h[k]], device=d)
            x = self.h[k]
        wp.launch(denormalise_kernel, dim=self.y.shape, inputs=[x, self.out_mean, self.out_std], outputs=[self.y],
                  device=d)
        return self.y


class KernelController:
    """Drives every env of a World with the kernel: command generator, gait, kernel, IK.

    Attributes (device arrays): ``cg`` the :class:`~kresl_warp.locomotion.CommandGait` (command,
    target, phases, swing); ``step_height``/``ride_height`` (N,); ``feet`` (N, 12) kernel foot
    targets (trunk frame) plus ``residual`` (N, 12), which is added before IK.
    """

    def __init__(self, world, model, gait: str = "trot", t_stance: float | None = 0.2, r_swing: float | None = None,
                 seed: int = 0, target_range: tuple[float, float] = TARGET_DISTANCE, step_height: float = 0.10,
                 ride_height: float = 0.24, command: CommandConfig | None = None):
        n, d = world.num_envs, world.device
        self.world, self.model = world, model
        self.variant = model.variant
        self.cg = CommandGait(world, gait_params(gait, t_stance=t_stance, r_swing=r_swing), seed, target_range,
                             command)
        self.step_height = wp.full(n, step_height, dtype=float, device=d)
        self.ride_height = wp.full(n, ride_height, dtype=float, device=d)
        self.residual = wp.zeros((n, 12), dtype=float, device=d)
        self.feet = wp.zeros((n, 12), dtype=float, device=d)
        self.unreachable = wp.zeros((n, 4), dtype=wp.int32, device=d)
        rows = 4 * n if self.variant == "ind" else n
        self.rows = wp.zeros((rows, model.in_dim), dtype=float, device=d)
        self.mlp = WarpMLP(model, rows, d)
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
        """The per-control-step launches (a World control hook, captured with the step)."""
        w, n, d = self.world, self.world.num_envs, self.world.device
        self.cg.launch()
        wp.launch(kernel_features_kernel, dim=n,
                  inputs=[_VARIANT_CODE[self.variant], self.cg.command, self.cg.phase_norm, self.step_height,
                          self.ride_height], outputs=[self.rows], device=d)
        y = self.mlp.launch(self.rows)
        wp.launch(_add_residual_kernel, dim=(n, 12), inputs=[y.reshape((n, 12)), self.residual], outputs=[self.feet],
                  device=d)
        wp.launch(joint_angles_flat_kernel, dim=(n, 4), inputs=[self.feet], outputs=[w.q_target, self.unreachable],
                  device=d)

    def reset(self, mask) -> None:
        """Masked envs back to their start pose, gait clock (and chased command) to zero."""
        self.world.reset(self.cg.reset(mask))
