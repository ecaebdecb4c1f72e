"""The frozen kernel (foot-target prior) as the residual environment sees it.

A prior is a torch module with the kernel MLP's signature::

    forward(v_cmd (B, 2), yaw_cmd (B,), phase_norm (B, 4), step_height (B,), ride_height (B,))
        -> feet (B, 12)        trunk-frame foot targets [m], xyz per leg FR, FL, RR, RL

:func:`load_prior` reads one from disk: only a ``kresl fit-kernel`` checkpoint, through the kernel
package's ``load_kernel`` (``torch.load(..., weights_only=True)``), so no code from the file runs;
TorchScript archives and other pickles are refused. :class:`NominalPrior` is an in-process stand-in
for tests and smoke runs (nominal stand footholds, swing feet lifted by a half sine, stride along
the command).

The environment takes one of these two and does not call it: it evaluates the kernel in Warp
inside its captured step (:class:`kresl_warp.pipeline.KernelEvaluator`), a ``KernelMLP``'s weights
copied into Warp arrays, a :class:`NominalPrior` through its Warp twin :data:`nominal_feet_kernel`;
any other module is refused (:class:`BadInput`). The torch ``forward`` stays the reference
(:func:`check_prior`, the tests).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
import warp as wp
from torch import nn

from kresl_warp.errors import BadInput
from kresl_warp.config import RIDE_HEIGHT, STAND_Q, STEP_HEIGHT, T_STANCE


class NominalPrior(nn.Module):
    """Stand-in kernel: stepping in place around the nominal stand footholds.

    Stance feet sit at the stand pose's footholds shifted by ``(1 - 2 s) * stride / 2`` along the
    commanded planar velocity (``s`` = stance progress); swing feet move forward from ``-stride/2``
    to ``+stride/2`` and are lifted by ``step_height * sin(pi s)``. The yaw command is ignored.
    Built in process only: :func:`load_prior` reads fitted kernel checkpoints, not this module.
    The residual env runs it as :data:`nominal_feet_kernel`, the same formula in Warp.
    """

    def __init__(self, t_stance: float = T_STANCE):
        super().__init__()
        from kresl_warp.kinematics import foot_positions

        feet = foot_positions(np.tile(np.asarray(STAND_Q, np.float32), 4)).reshape(4, 3)
        self.register_buffer("nominal", torch.as_tensor(feet, dtype=torch.float32))
        """Stand footholds in the trunk frame [m]. Shape: (4, 3)."""
        self.t_stance = float(t_stance)

    def forward(
        self,
        v_cmd: torch.Tensor,
        yaw_cmd: torch.Tensor,
        phase_norm: torch.Tensor,
        step_height: torch.Tensor,
        ride_height: torch.Tensor,
    ) -> torch.Tensor:
        b = phase_norm.shape[0]
        swing = phase_norm >= 1.0  # (B, 4)
        s_swing = (phase_norm - 1.0).clamp(0.0, 1.0)
        s_stance = phase_norm.clamp(0.0, 1.0)
        shift = torch.where(swing, 2.0 * s_swing - 1.0, 1.0 - 2.0 * s_stance)  # (B, 4) in [-1, 1]
        half_stride = 0.5 * self.t_stance * v_cmd  # (B, 2)
        lift = torch.where(swing, step_height.unsqueeze(1) * torch.sin(math.pi * s_swing), torch.zeros_like(s_swing))
        dx = shift * half_stride[:, 0:1]
        dy = shift * half_stride[:, 1:2]
        delta = torch.stack([dx, dy, lift], dim=2)  # (B, 4, 3)
        return (self.nominal.unsqueeze(0) + delta).reshape(b, 12)


@wp.kernel
def nominal_feet_kernel(
    command: wp.array2d[float],
    phase_norm: wp.array2d[float],
    step_height: wp.array[float],
    nominal: wp.array[float],
    half_stance: float,
    feet: wp.array2d[float],
):
    """:meth:`NominalPrior.forward` in Warp, so the stand-in runs inside the residual env's
    captured step (:class:`~kresl_warp.pipeline.KernelEvaluator`). Launch with ``dim=(num_envs, 4)``.

    Args:
        command: (vx, vy, yaw rate); the yaw rate is ignored. Shape: (num_envs, 3)
        phase_norm: normalised leg phases (stance [0, 1), swing [1, 2]). Shape: (num_envs, 4)
        step_height: swing lift [m]. Shape: (num_envs,)
        nominal: stand footholds, xyz per leg [m] (``NominalPrior.nominal``). Shape: (12,)
        half_stance: half the stance duration [s] (``NominalPrior.t_stance / 2``).
        feet: out, trunk-frame foot targets [m]. Shape: (num_envs, 12)
    """
    i, leg = wp.tid()
    ph = phase_norm[i, leg]
    s_swing = wp.clamp(ph - 1.0, 0.0, 1.0)
    s_stance = wp.clamp(ph, 0.0, 1.0)
    shift = 1.0 - 2.0 * s_stance
    lift = float(0.0)
    if ph >= 1.0:
        shift = 2.0 * s_swing - 1.0
        lift = step_height[i] * wp.sin(wp.pi * s_swing)
    feet[i, 3 * leg + 0] = nominal[3 * leg + 0] + shift * (half_stance * command[i, 0])
    feet[i, 3 * leg + 1] = nominal[3 * leg + 1] + shift * (half_stance * command[i, 1])
    feet[i, 3 * leg + 2] = nominal[3 * leg + 2] + lift


def check_prior(prior: nn.Module, device: str) -> None:
    """Call ``prior`` once on a batch of two; raise :class:`BadInput` unless it returns (2, 12)."""
    dev = torch.device(device)
    z = torch.zeros(2, device=dev)
    try:
        with torch.no_grad():
            out = prior(torch.zeros(2, 2, device=dev), z, torch.full((2, 4), 0.5, device=dev), z + STEP_HEIGHT,
                        z + RIDE_HEIGHT)
    except Exception as exc:  # a foreign module: any failure is bad input
        sig = "(v_cmd, yaw_cmd, phase_norm, step_height, ride_height)"
        raise BadInput(f"the kernel does not take {sig}: {exc}") from None
    if not isinstance(out, torch.Tensor) or tuple(out.shape) != (2, 12):
        shape = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
        raise BadInput(f"the kernel must return foot targets of shape (B, 12), got {shape}")


def _is_torchscript(path: Path) -> bool:
    """Whether ``path`` is a TorchScript archive (a zip holding ``<name>/constants.pkl``).

    Reads only the zip directory; nothing in the file is unpickled or run."""
    from kresl_warp.checks import describe_file

    return describe_file(path) == "a TorchScript archive"


def load_prior(path: str | Path, device: str) -> nn.Module:
    """Load a frozen kernel from ``path`` onto torch ``device``, in eval mode, checked.

    Only ``kresl fit-kernel`` checkpoints are accepted, read by the kernel package's
    ``kresl_warp.kernel.model.load_kernel`` with ``torch.load(..., weights_only=True)``.
    TorchScript archives are refused without being opened by torch (``torch.jit.load`` would run
    code serialized in the file).

    Raises:
        BadInput: the file is missing, a TorchScript archive, unreadable or foreign, or the module
            has the wrong signature (one line).
    """
    from kresl_warp.kernel.model import load_kernel

    from kresl_warp.checks import require_file
    from kresl_warp.kernel.model import KERNEL_EXPECTED

    path = require_file(Path(path), "kernel file", KERNEL_EXPECTED, inside="kernel.pt")
    if _is_torchscript(path):
        raise BadInput(f"{path} is not a kresl kernel checkpoint (a TorchScript archive; only "
                       "`kresl fit-kernel` checkpoints are loaded, since TorchScript runs code from the file)")
    prior = load_kernel(str(path), device)
    prior = prior.to(device).eval()
    for p in prior.parameters():
        p.requires_grad_(False)
    check_prior(prior, device)
    return prior
