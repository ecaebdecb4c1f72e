"""The device state the step path's kernels share, as Warp structs.

Each struct groups arrays that always travel together. It is built once by the object owning
the arrays (:class:`~kresl_warp.sim.World`, the residual env, the evaluation runners) and passed
whole to every kernel that needs any of them; a captured graph holds it by value, so its arrays
are never reallocated afterwards (they are assigned, copied into, or zeroed in place).

* :class:`JointState`: the robots' generalized coordinates in one Newton state, and where each
  env's lie (``World.joints``, one per state: the substeps alternate ``state_0`` and ``state_1``).
* :class:`TrunkState`: the trunk bodies' poses in one Newton state (``World.trunks``, likewise).
* :class:`PDTargets`: what the PD controller tracks (``World.pd_targets``).
* :class:`RobotView`: trunk pose, velocity and leg joints, zero-copy views of ``state_0``
  (``World.robot``).
* :class:`StartPose`: where :meth:`World.reset` puts an env (``World.start``).
* :class:`EpisodeState`, :class:`StepOutcome`: the per-env episode bookkeeping carried over
  steps, and what one step did (``kresl_warp.envs.episode``).
"""

from __future__ import annotations

import warp as wp


@wp.struct
class JointState:
    """Newton's flat joint coordinates of one state and each env's place in them."""

    joint_q: wp.array[float]
    """Generalized coordinates of all worlds (one Newton state's ``joint_q``)."""
    joint_qd: wp.array[float]
    """Generalized velocities of all worlds (the same state's ``joint_qd``)."""
    q_start: wp.array[wp.int32]
    """Index of each env's robot free joint in ``joint_q`` (7 entries: position, quaternion xyzw),
    the 12 leg joints following. Shape: (num_envs,)."""
    qd_start: wp.array[wp.int32]
    """Index of each env's robot free joint in ``joint_qd`` (6 entries: linear, angular), the 12
    leg joints following. Shape: (num_envs,)."""
    world_q_start: wp.array[wp.int32]
    """World ``e`` (robot and moving terrain parts) spans ``joint_q[world_q_start[e]:world_q_start[e + 1]]``.
    Shape: (num_envs + 1,)."""
    world_qd_start: wp.array[wp.int32]
    """World ``e`` spans ``joint_qd[world_qd_start[e]:world_qd_start[e + 1]]``. Shape: (num_envs + 1,)."""


@wp.struct
class TrunkState:
    """The trunk body of each env in one Newton state."""

    body: wp.array[wp.int32]
    """Newton body index of each env's trunk. Shape: (num_envs,)."""
    body_q: wp.array[wp.transform]
    """Body poses of all worlds (one Newton state's ``body_q``)."""
    body_com: wp.array[wp.vec3]
    """Body centres of mass in body coordinates (the model's ``body_com``)."""


@wp.struct
class PDTargets:
    """What the PD kernel tracks, per env and joint: ``tau = sp Kp (q* - q) - sd Kd qd + tau_ff``."""

    q_target: wp.array2d[float]
    """Joint targets q* [rad]. Shape: (num_envs, 12)."""
    kp_scale: wp.array2d[float]
    """Scale ``sp`` of Kp (1 = SPEC gain). Shape: (num_envs, 12)."""
    kd_scale: wp.array2d[float]
    """Scale ``sd`` of Kd (1 = SPEC gain). Shape: (num_envs, 12)."""
    tau_ff: wp.array2d[float]
    """Feed-forward torques added before the clamp [N m]. Shape: (num_envs, 12)."""


@wp.struct
class RobotView:
    """Trunk and legs of every env: strided zero-copy views of the world's ``state_0``."""

    root_tf: wp.array[wp.transform]
    """Trunk pose ``[p, q_xyzw]`` (world). Shape: (num_envs,)."""
    root_vel: wp.array[wp.spatial_vector]
    """Trunk (COM linear, angular) velocity, world frame. Shape: (num_envs,)."""
    joint_pos: wp.array2d[float]
    """Leg joint angles q [rad]. Shape: (num_envs, 12)."""
    joint_vel: wp.array2d[float]
    """Leg joint velocities qd [rad/s]. Shape: (num_envs, 12)."""


@wp.struct
class StartPose:
    """Where a reset puts each env."""

    pos: wp.array[wp.vec3]
    """Trunk origin (world) [m]. Shape: (num_envs,)."""
    yaw: wp.array[float]
    """Heading [rad]. Shape: (num_envs,)."""


@wp.struct
class EpisodeState:
    """Per-env episode bookkeeping carried from step to step."""

    episode_index: wp.array[wp.int32]
    """Episodes started per env (the respawn draw counter). Shape: (num_envs,)."""
    episode_step: wp.array[wp.int32]
    """Control steps into the episode, this one included. Shape: (num_envs,)."""
    contact_run: wp.array[wp.int32]
    """Consecutive steps with trunk or thigh contact. Shape: (num_envs,)."""
    targets_reached: wp.array[wp.int32]
    """Targets reached in the episode. Shape: (num_envs,)."""
    ground_z: wp.array[float]
    """Ground height at the episode's start [m]. Shape: (num_envs,)."""


@wp.struct
class StepOutcome:
    """What one control step did to each env's episode: the fall test's flags, then the reward."""

    distance: wp.array[float]
    """Planar distance to the target after the step [m]. Shape: (num_envs,)."""
    reached: wp.array[wp.int32]
    """1 where the target was reached this step. Shape: (num_envs,)."""
    fall: wp.array[wp.int32]
    """1 where the robot fell this step. Shape: (num_envs,)."""
    timeout: wp.array[wp.int32]
    """1 where the episode was truncated this step (time-out or blow-up). Shape: (num_envs,)."""
    done: wp.array[wp.int32]
    """1 where the episode ended this step (fall or time-out). Shape: (num_envs,)."""
    need_target: wp.array[wp.int32]
    """1 where a new target is to be drawn (reached or done). Shape: (num_envs,)."""
    terms: wp.array2d[float]
    """Weighted reward terms (``kernels.reward.TERM_NAMES``). Shape: (num_envs, 7)."""
    reward: wp.array[float]
    """Reward of the step. Shape: (num_envs,)."""


def make_struct(cls, **arrays):
    """An instance of the Warp struct ``cls`` with its fields set from ``arrays`` (all of them)."""
    s = cls()
    missing = set(cls.vars) - set(arrays)
    if missing:
        raise TypeError(f"{cls.key}: no array for {', '.join(sorted(missing))}")
    for name, a in arrays.items():
        setattr(s, name, a)
    return s
