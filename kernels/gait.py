"""Gait generator (SPEC "Gait generator"): per-leg phases from a per-env gait clock.

Every env carries its own gait row, so walk, trot and bound can run side by side in one batch:

    t_swing = t_stance / (1 - r_swing) * r_swing
    t_step  = t_stance + t_swing
    phi_i   = (theta_i + t / t_step) mod 1          in [0, 1)
    swing   <=>  phi_i <= r_swing
    |phi_i| = 1 + phi_i / r_swing                   if swing   -> [1, 2]
            = (phi_i - r_swing) / (1 - r_swing)     if stance  -> (0, 1)

Legs are in the project order FR, FL, RR, RL (``kresl_warp.config.LEG_NAMES``). The normalised
phase is continuous at the stance -> swing switch (both sides equal 1); it equals exactly 1 in
swing only at ``phi == 0``.

The gait clock ``t`` (N,) is advanced by :data:`gait_advance`, which wraps it into
``[0, t_step)`` of its env so float32 never loses resolution over long runs (the phases are
periodic in ``t_step``, so wrapping leaves them unchanged). Keep episode time elsewhere.

All kernels are allocation-free and host-sync-free: safe inside a captured control step.

Runs: ``python -m pytest tests/test_gait.py -q``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import warp as wp

from kresl_warp.config import GAITS, NUM_LEGS, GaitParams

# ----------------------------------------------------------------------------------------------
# Math
# ----------------------------------------------------------------------------------------------


@wp.func
def gait_step_period(t_stance: float, r_swing: float) -> float:
    """Step cycle duration ``t_step = t_stance + t_stance / (1 - r_swing) * r_swing`` [s]."""
    t_swing = t_stance / (1.0 - r_swing) * r_swing
    return t_stance + t_swing


@wp.func
def gait_leg_phase(theta: float, t: float, t_step: float) -> float:
    """Raw leg phase ``(theta + t / t_step) mod 1`` in [0, 1)."""
    x = theta + t / t_step
    phi = x - wp.floor(x)
    if phi >= 1.0:
        phi = phi - 1.0
    if phi < 0.0:
        phi = 0.0
    return phi


@wp.func
def gait_is_swing(phi: float, r_swing: float) -> int:
    """1 when the leg swings (``phi <= r_swing``), else 0."""
    if phi <= r_swing:
        return 1
    return 0


@wp.func
def gait_normalised_phase(phi: float, r_swing: float) -> float:
    """Kernel input phase: ``1 + phi / r_swing`` in swing, ``(phi - r_swing) / (1 - r_swing)``
    in stance."""
    if phi <= r_swing:
        return 1.0 + phi / r_swing
    return (phi - r_swing) / (1.0 - r_swing)


@wp.func
def gait_wrap_clock(t: float, t_step: float) -> float:
    """``t`` wrapped into ``[0, t_step)``."""
    w = t - t_step * wp.floor(t / t_step)
    if w >= t_step:
        w = w - t_step
    if w < 0.0:
        w = 0.0
    return w


# ----------------------------------------------------------------------------------------------
# State
# ----------------------------------------------------------------------------------------------


@wp.struct
class GaitState:
    """Every env's gait: its row (offsets, stance duration, swing ratio), clock and leg phases
    (build with :func:`gait_state`)."""

    theta: wp.array2d[float]
    """Phase offsets of FR, FL, RR, RL. Shape: (num_envs, 4)."""
    t_stance: wp.array[float]
    """Stance duration [s]. Shape: (num_envs,)."""
    r_swing: wp.array[float]
    """Swing ratio in (0, 1). Shape: (num_envs,)."""
    t: wp.array[float]
    """Gait clock [s], in ``[0, t_step)`` (:data:`gait_advance`). Shape: (num_envs,)."""
    phase: wp.array2d[float]
    """Raw leg phase ``phi`` in [0, 1) (:data:`gait_phase`). Shape: (num_envs, 4)."""
    phase_norm: wp.array2d[float]
    """Normalised leg phase, stance (0, 1), swing [1, 2] (:data:`gait_phase`). Shape: (num_envs, 4)."""
    swing: wp.array2d[wp.int32]
    """1 = swing, 0 = stance (:data:`gait_phase`). Shape: (num_envs, 4)."""


# ----------------------------------------------------------------------------------------------
# Kernels
# ----------------------------------------------------------------------------------------------


@wp.kernel
def gait_phase(gait: GaitState):
    """Leg phases of every env at its gait clock: writes ``gait.phase``, ``gait.phase_norm`` and
    ``gait.swing`` from ``gait.t`` and the env's gait row.

    Launch with ``dim=(num_envs, 4)``.
    """
    i, leg = wp.tid()
    r = gait.r_swing[i]
    phi = gait_leg_phase(gait.theta[i, leg], gait.t[i], gait_step_period(gait.t_stance[i], r))
    gait.phase[i, leg] = phi
    gait.phase_norm[i, leg] = gait_normalised_phase(phi, r)
    gait.swing[i, leg] = gait_is_swing(phi, r)


@wp.kernel
def gait_advance(gait: GaitState, dt: float):
    """Advance every gait clock ``gait.t`` by ``dt`` [s] (the 200 Hz control step, 0.005), in
    place, wrapped into ``[0, t_step)`` of its env.

    Launch with ``dim=num_envs``.
    """
    i = wp.tid()
    gait.t[i] = gait_wrap_clock(gait.t[i] + dt, gait_step_period(gait.t_stance[i], gait.r_swing[i]))


@wp.kernel
def gait_reset(t: wp.array[float], mask: wp.array[wp.int32], t0: float):
    """Set the gait clock to ``t0`` for envs with ``mask != 0``; others untouched.

    Launch with ``dim=num_envs``.

    Args:
        t: in/out gait clock [s]. Shape: (num_envs,)
        mask: envs to reset. Shape: (num_envs,), int32
        t0: clock value after reset [s] (usually 0).
    """
    i = wp.tid()
    if mask[i] != 0:
        t[i] = t0


# ----------------------------------------------------------------------------------------------
# Host helpers
# ----------------------------------------------------------------------------------------------


def _as_params(g: str | GaitParams) -> GaitParams:
    if isinstance(g, GaitParams):
        p = g
    elif isinstance(g, str):
        if g not in GAITS:
            raise ValueError(f"unknown gait {g!r}; choose one of {', '.join(GAITS)}")
        p = GAITS[g]
    else:
        raise TypeError(f"gait must be a name or GaitParams, got {type(g).__name__}")
    if len(p.theta) != NUM_LEGS:
        raise ValueError(f"gait theta needs {NUM_LEGS} entries, got {len(p.theta)}")
    if not 0.0 < p.r_swing < 1.0:
        raise ValueError(f"r_swing must lie in (0, 1), got {p.r_swing}")
    if not p.t_stance > 0.0:
        raise ValueError(f"t_stance must be positive, got {p.t_stance}")
    return p


def gait_state(
    names_or_params: str | GaitParams | Sequence[str | GaitParams],
    num_envs: int,
    device: wp.DeviceLike = None,
) -> GaitState:
    """A :class:`GaitState` for ``num_envs`` envs: the gait rows of :func:`gait_arrays`, the clock
    at 0, phases zeroed (run :data:`gait_phase` for them)."""
    theta, t_stance, r_swing = gait_arrays(names_or_params, num_envs, device)
    g = GaitState()
    g.theta, g.t_stance, g.r_swing = theta, t_stance, r_swing
    g.t = wp.zeros(num_envs, dtype=float, device=device)
    g.phase = wp.zeros((num_envs, NUM_LEGS), dtype=float, device=device)
    g.phase_norm = wp.zeros((num_envs, NUM_LEGS), dtype=float, device=device)
    g.swing = wp.zeros((num_envs, NUM_LEGS), dtype=wp.int32, device=device)
    return g


def gait_arrays(
    names_or_params: str | GaitParams | Sequence[str | GaitParams],
    num_envs: int,
    device: wp.DeviceLike = None,
) -> tuple[wp.array, wp.array, wp.array]:
    """Per-env gait parameter arrays for :data:`gait_phase` / :data:`gait_advance`.

    Args:
        names_or_params: one gait (name from ``GAITS`` or a ``GaitParams``) for every env, or a
            sequence of ``num_envs`` of them (one per env, mixing gaits).
        num_envs: number of envs N.
        device: Warp device.

    Returns:
        ``(theta, t_stance, r_swing)``: float32 arrays of shapes (N, 4), (N,), (N,).
    """
    if isinstance(names_or_params, (str, GaitParams)):
        rows = [_as_params(names_or_params)] * num_envs
    else:
        rows = [_as_params(g) for g in names_or_params]
        if len(rows) != num_envs:
            raise ValueError(f"got {len(rows)} gaits for {num_envs} envs")
    theta = np.array([p.theta for p in rows], dtype=np.float32).reshape(num_envs, NUM_LEGS)
    t_stance = np.array([p.t_stance for p in rows], dtype=np.float32).reshape(num_envs)
    r_swing = np.array([p.r_swing for p in rows], dtype=np.float32).reshape(num_envs)
    return (
        wp.array(theta, dtype=float, device=device),
        wp.array(t_stance, dtype=float, device=device),
        wp.array(r_swing, dtype=float, device=device),
    )
