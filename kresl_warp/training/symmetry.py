"""Left-right mirror of the residual agent's observation and action, and the mirror-averaged policy.

The A1 is symmetric about its sagittal (x-z) plane. Reflecting a state through that plane
(y -> -y) swaps the right and left legs (FR <-> FL, RR <-> RL), negates the hip abduction angle
(the thigh and calf keep theirs: :func:`~kresl_warp.kernels.ik.leg_fk` of a left leg at
``(-q0, q1, q2)`` is the right leg's foot with y negated), negates every y component of a polar
vector (velocity, commanded velocity, CoM offset, foot residual) and the x and z components of an
axial one (angular velocity, yaw rate, roll). ``mirror_obs`` and ``mirror_action`` are these maps
on the 54 observation floats (:data:`~kresl_warp.envs.observation.OBS_TERMS`) and the 12 foot
residuals (xyz per leg, trunk frame); each is its own inverse. The trot is symmetric only with a
half-period shift (the mirror swaps the diagonal pairs); the agent sees no phase, only contacts,
which the mirror swaps too, so a mirrored sample is a sample of the same task.

Two uses: :func:`augment` is the data-augmentation function of rsl-rl-lib's ``Symmetry``
extension (Mittal et al., "Symmetry considerations for learning task symmetric robot policies",
ICRA 2024), which ``PPOConfig.symmetry`` switches on in training; :class:`MirrorAveraged` makes a
trained policy symmetric at test time, ``pi_sym(o) = (pi(o) + M_a pi(M_o o)) / 2``.
"""

from __future__ import annotations

import functools

import torch

from kresl_warp.envs.observation import OBS_TERMS

LEG_SWAP = (1, 0, 3, 2)
"""Mirror partner of each leg in FR, FL, RR, RL order."""

_JOINT_SIGN = (-1.0, 1.0, 1.0)
"""Per-leg joint signs under the mirror: hip abduction flips, thigh and calf keep."""

_POLAR = (1.0, -1.0, 1.0)
"""A polar vector (velocity, position) under the mirror: y flips."""

_AXIAL = (-1.0, 1.0, -1.0)
"""An axial vector (angular velocity) under the mirror: x and z flip."""


def _legs(per_leg: int, signs: tuple[float, ...]) -> tuple[list[int], list[float]]:
    """(source index, sign) of a 4-leg block of ``per_leg`` floats per leg, mirrored."""
    perm = [LEG_SWAP[k // per_leg] * per_leg + k % per_leg for k in range(4 * per_leg)]
    return perm, [signs[k % per_leg] for k in range(4 * per_leg)]


_TERM_MAPS = {
    "base_lin_vel": (list(range(3)), list(_POLAR)),
    "base_ang_vel": (list(range(3)), list(_AXIAL)),
    "v_cmd": ([0, 1], [1.0, -1.0]),
    "yaw_cmd": ([0], [-1.0]),
    "q": _legs(3, _JOINT_SIGN),
    "qd": _legs(3, _JOINT_SIGN),
    "com": (list(range(3)), list(_POLAR)),
    "pitch": ([0], [1.0]),
    "roll": ([0], [-1.0]),
    "foot_contact": _legs(1, (1.0,)),
    "residual": _legs(3, _POLAR),
}
"""Each observation term's mirror: (source index within the term, sign)."""


def obs_mirror_map() -> tuple[torch.Tensor, torch.Tensor]:
    """(index, sign) with ``mirror(o)[..., k] = sign[k] * o[..., index[k]]`` over the 54 floats."""
    idx, sgn, k = [], [], 0
    for name, n in OBS_TERMS:
        perm, signs = _TERM_MAPS[name]
        if len(perm) != n:
            raise AssertionError(f"mirror of {name}: {len(perm)} entries for {n} floats")
        idx += [k + p for p in perm]
        sgn += signs
        k += n
    return torch.tensor(idx), torch.tensor(sgn)


def action_mirror_map() -> tuple[torch.Tensor, torch.Tensor]:
    """(index, sign) of the 12 foot residuals (xyz per leg, trunk frame) under the mirror."""
    perm, signs = _legs(3, _POLAR)
    return torch.tensor(perm), torch.tensor(signs)


@functools.cache
def _on(kind: str, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """A mirror map (``"obs"`` or ``"action"``) on ``device``, its signs in ``dtype`` (made once)."""
    idx, sgn = obs_mirror_map() if kind == "obs" else action_mirror_map()
    return idx.to(device), sgn.to(device, dtype)


def mirror_obs(obs: torch.Tensor) -> torch.Tensor:
    """The mirrored observation(s). Shape: (..., 54)."""
    idx, sgn = _on("obs", obs.device, obs.dtype)
    return obs[..., idx] * sgn


def mirror_action(action: torch.Tensor) -> torch.Tensor:
    """The mirrored foot residuals. Shape: (..., 12)."""
    idx, sgn = _on("action", action.device, action.dtype)
    return action[..., idx] * sgn


def augment(env=None, obs=None, actions=None):
    """rsl-rl-lib's ``data_augmentation_func``: each given batch followed by its mirror image along
    the batch dimension (every observation group; each is the 54-float observation), or
    None where not given. ``env`` is unused (the mirror depends on the observation layout alone)."""
    if obs is not None:
        obs = torch.cat([obs, obs.apply(mirror_obs)], dim=0)
    if actions is not None:
        actions = torch.cat([actions, mirror_action(actions)], dim=0)
    return obs, actions


class MirrorAveraged(torch.nn.Module):
    """``policy``, made left-right symmetric: the mean of its action and the mirror of its action
    on the mirrored observation. Called as the rsl-rl actor is, ``m(TensorDict({"policy": obs}))``."""

    def __init__(self, policy: torch.nn.Module, key: str = "policy"):
        super().__init__()
        self.policy, self.key = policy, key

    def forward(self, obs_td):
        mirrored = obs_td.clone(recurse=False)
        mirrored[self.key] = mirror_obs(obs_td[self.key])
        return 0.5 * (self.policy(obs_td) + mirror_action(self.policy(mirrored)))
