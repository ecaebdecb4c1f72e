"""Per-step and per-episode logic of the residual environment, as Warp kernels.

One environment step is two captured graphs (see :mod:`kresl_warp.envs.residual`):

1. the world's control step, whose control hook is :data:`residual_feet_kernel`
   (clip -> low-pass filter -> add to the kernel's feet -> IK -> PD targets), then PD + physics;
2. the environment's post step: :data:`termination_kernel` (falls, time-outs, target distance),
   the reward (``kernels/reward.py``), :data:`episode_stats_kernel`, :data:`clear_episode_kernel`,
   :data:`respawn_kernel` + world reset for finished episodes, :data:`target_kernel` for reached
   targets and new episodes, the command generator, the gait clock, the observation.

Every random draw is counter based (``wp.rand_init(seed, env)`` re-seeded by a per-env counter),
so a replayed graph draws new numbers each step and a run is reproducible from its seed.

:class:`SpawnPlan` turns a terrain into the device arrays :data:`respawn_kernel` samples from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from kresl_warp.kernels.command import quat_yaw
from kresl_warp.kernels.ik import leg_fk, leg_ik
from kresl_warp.kernels.lpf import lpf_update

STAT_NAMES = (
    "steps",
    "reward",
    "lin_vel",
    "ang_vel",
    "upright",
    "distance",
    "roll_pitch",
    "fall",
    "target",
    "episodes",
    "successes",
    "falls",
    "timeouts",
    "blowups",
    "episode_targets",
    "episode_steps",
)
"""Columns of the per-env statistics accumulator: per-step sums (steps, reward and its seven
terms), then per finished episode (count, successes, falls, time-outs, blow-ups, targets, steps)."""

NUM_STATS = len(STAT_NAMES)

UNBOUNDED = 1.0e6
"""Arena half-size meaning "no bound" [m]."""


# ----------------------------------------------------------------------------------------------
# Control hook (inside the world's captured control step)
# ----------------------------------------------------------------------------------------------


@wp.kernel
def residual_feet_kernel(
    actions: wp.array2d(dtype=float),
    scale: float,
    clip: float,
    alpha: float,
    prior_feet: wp.array2d(dtype=float),
    r_lpf: wp.array2d(dtype=float),
    feet: wp.array2d(dtype=float),
    q_target: wp.array2d(dtype=float),
    unreachable: wp.array2d(dtype=wp.int32),
):
    """Residual -> foot targets -> joint targets. Launch with ``dim=(num_envs, 4)``.

    ``r = clip(scale * a, +-clip)`` (a non-finite action counts as 0), ``r_lpf = alpha r +
    (1 - alpha) r_lpf``, ``feet = prior_feet + r_lpf``, then IK into ``q_target``.

    Args:
        actions: policy actions. Shape: (num_envs, 12)
        scale: residual per unit action [m].
        clip: residual bound [m].
        alpha: low-pass coefficient.
        prior_feet: the frozen kernel's trunk-frame foot targets [m]. Shape: (num_envs, 12)
        r_lpf: in/out filtered residual [m]. Shape: (num_envs, 12)
        feet: out, final foot targets [m]. Shape: (num_envs, 12)
        q_target: out, PD joint targets [rad]. Shape: (num_envs, 12)
        unreachable: out, 1 where IK clamped the target. Shape: (num_envs, 4), int32
    """
    i, leg = wp.tid()
    p = wp.vec3(0.0)
    for k in range(3):
        j = 3 * leg + k
        a = actions[i, j]
        if not wp.isfinite(a):
            a = 0.0
        r = wp.clamp(scale * a, -clip, clip)
        f = lpf_update(r, r_lpf[i, j], alpha)
        r_lpf[i, j] = f
        x = prior_feet[i, j] + f
        feet[i, j] = x
        p[k] = x
    qj, flag = leg_ik(leg, p)
    for k in range(3):
        q_target[i, 3 * leg + k] = qj[k]
    unreachable[i, leg] = wp.int32(flag)


# ----------------------------------------------------------------------------------------------
# Post step
# ----------------------------------------------------------------------------------------------


@wp.kernel
def termination_kernel(
    root_tf: wp.array(dtype=wp.transform),
    joint_pos: wp.array2d(dtype=float),
    body_contact: wp.array(dtype=wp.int32),
    blown_up: wp.array(dtype=wp.int32),
    target: wp.array2d(dtype=float),
    d_min: float,
    min_height: float,
    min_up_z: float,
    contact_steps: int,
    max_steps: int,
    contact_run: wp.array(dtype=wp.int32),
    episode_step: wp.array(dtype=wp.int32),
    distance: wp.array(dtype=float),
    reached: wp.array(dtype=wp.int32),
    fall: wp.array(dtype=wp.int32),
    timeout: wp.array(dtype=wp.int32),
    done: wp.array(dtype=wp.int32),
):
    """Falls, time-outs and target distance after the physics. Launch with ``dim=num_envs``.

    fall = trunk origin less than ``min_height`` above its lowest foot centre (forward kinematics
    of ``joint_pos``; measured against the feet, not a ground height, so a plate tilting away or a
    step down is no fall), or trunk z axis' world-z component below ``min_up_z`` (cos of the tilt
    limit), or ``contact_run >= contact_steps``. A blown-up env
    (already reset by the world) ends its episode as a time-out (truncated, not penalised).
    ``episode_step`` counts this step; the episode times out at ``max_steps``.

    Args:
        root_tf: trunk pose. Shape: (num_envs,)
        joint_pos: leg joint angles. Shape: (num_envs, 12)
        body_contact: trunk or thigh contact (World.body_contact). Shape: (num_envs,), int32
        blown_up: the world reset this env this step. Shape: (num_envs,), int32
        target: planar target (world) [m]. Shape: (num_envs, 2)
        d_min: reach radius [m].
        min_height, min_up_z, contact_steps: fall thresholds (:class:`FallConfig`).
        max_steps: control steps per episode.
        contact_run: in/out consecutive body-contact steps. Shape: (num_envs,), int32
        episode_step: in/out steps into the episode. Shape: (num_envs,), int32
        distance: out, planar distance to the target [m]. Shape: (num_envs,)
        reached: out, 1 when ``distance <= d_min``. Shape: (num_envs,), int32
        fall, timeout, done: out flags (done = fall or timeout). Shape: (num_envs,), int32
    """
    i = wp.tid()
    tf = root_tf[i]
    p = wp.transform_get_translation(tf)
    up = wp.quat_rotate(wp.transform_get_rotation(tf), wp.vec3(0.0, 0.0, 1.0))
    dx = target[i, 0] - p[0]
    dy = target[i, 1] - p[1]
    d = wp.sqrt(dx * dx + dy * dy)
    step = episode_step[i] + 1
    episode_step[i] = step

    run = int(0)
    if body_contact[i] != 0:
        run = contact_run[i] + 1
    contact_run[i] = run

    z_foot = float(1.0e9)
    for leg in range(4):
        q = wp.vec3(joint_pos[i, 3 * leg], joint_pos[i, 3 * leg + 1], joint_pos[i, 3 * leg + 2])
        z_foot = wp.min(z_foot, wp.transform_point(tf, leg_fk(leg, q))[2])

    f = int(0)
    t = int(0)
    r = int(0)
    if blown_up[i] != 0:
        t = 1
    else:
        if p[2] - z_foot < min_height or up[2] < min_up_z or run >= contact_steps:
            f = 1
        elif step >= max_steps:
            t = 1
        if d <= d_min:
            r = 1
    distance[i] = d
    reached[i] = r
    fall[i] = f
    timeout[i] = t
    if f != 0 or t != 0:
        done[i] = 1
    else:
        done[i] = 0


@wp.kernel
def episode_stats_kernel(
    done: wp.array(dtype=wp.int32),
    fall: wp.array(dtype=wp.int32),
    timeout: wp.array(dtype=wp.int32),
    blown_up: wp.array(dtype=wp.int32),
    reached: wp.array(dtype=wp.int32),
    episode_step: wp.array(dtype=wp.int32),
    terms: wp.array2d(dtype=float),
    reward: wp.array(dtype=float),
    targets_reached: wp.array(dtype=wp.int32),
    need_target: wp.array(dtype=wp.int32),
    stats: wp.array2d(dtype=float),
):
    """Accumulate statistics (columns :data:`STAT_NAMES`). Launch with ``dim=num_envs``.

    A blown-up env gets zero reward this step. An episode succeeds with more than two targets
    reached and no fall (blown-up episodes never succeed). ``need_target`` = reached or done.

    Args:
        done, fall, timeout, blown_up, reached: this step's flags. Shape: (num_envs,), int32
        episode_step: steps into the episode, this one included. Shape: (num_envs,), int32
        terms: in/out reward terms. Shape: (num_envs, 7)
        reward: in/out reward. Shape: (num_envs,)
        targets_reached: in/out targets reached this episode. Shape: (num_envs,), int32
        need_target: out, draw a new target. Shape: (num_envs,), int32
        stats: in/out per-env sums. Shape: (num_envs, NUM_STATS)
    """
    i = wp.tid()
    if blown_up[i] != 0:
        for k in range(7):
            terms[i, k] = 0.0
        reward[i] = 0.0
    stats[i, 0] = stats[i, 0] + 1.0
    stats[i, 1] = stats[i, 1] + reward[i]
    for k in range(7):
        stats[i, 2 + k] = stats[i, 2 + k] + terms[i, k]
    n = targets_reached[i] + reached[i]
    targets_reached[i] = n
    if done[i] != 0:
        stats[i, 9] = stats[i, 9] + 1.0
        if n > 2 and fall[i] == 0 and blown_up[i] == 0:
            stats[i, 10] = stats[i, 10] + 1.0
        stats[i, 11] = stats[i, 11] + float(fall[i])
        if blown_up[i] != 0:
            stats[i, 13] = stats[i, 13] + 1.0
        else:
            stats[i, 12] = stats[i, 12] + float(timeout[i])
        stats[i, 14] = stats[i, 14] + float(n)
        stats[i, 15] = stats[i, 15] + float(episode_step[i])
    if reached[i] != 0 or done[i] != 0:
        need_target[i] = 1
    else:
        need_target[i] = 0


@wp.kernel
def clear_episode_kernel(
    mask: wp.array(dtype=wp.int32),
    episode_step: wp.array(dtype=wp.int32),
    targets_reached: wp.array(dtype=wp.int32),
    contact_run: wp.array(dtype=wp.int32),
):
    """Zero the per-episode counters where ``mask != 0``. Launch with ``dim=num_envs``."""
    i = wp.tid()
    if mask[i] != 0:
        episode_step[i] = 0
        targets_reached[i] = 0
        contact_run[i] = 0


@wp.kernel
def respawn_kernel(
    mask: wp.array(dtype=wp.int32),
    seed: int,
    points: wp.array(dtype=wp.vec3),
    pool_a: wp.array(dtype=wp.int32),
    pool_b: wp.array(dtype=wp.int32),
    frac_a: float,
    arena_half: float,
    init_height: float,
    episode_index: wp.array(dtype=wp.int32),
    reset_pos: wp.array(dtype=wp.vec3),
    reset_yaw: wp.array(dtype=float),
    ground_z: wp.array(dtype=float),
    arena: wp.array(dtype=wp.vec3),
):
    """Draw the next episode's start for envs with ``mask != 0``. Launch with ``dim=num_envs``.

    With probability ``frac_a`` a point of ``pool_a`` (e.g. bumps tiles), else of ``pool_b``
    (Perlin tiles), uniformly; a uniform heading. The start is ``init_height`` above the point.

    Args:
        mask: envs to respawn. Shape: (num_envs,), int32
        seed: random seed.
        points: spawn points (x, y, ground z) [m]. Shape: (K,)
        pool_a, pool_b: indices into ``points`` (non-empty). Shapes: (Ka,), (Kb,), int32
        frac_a: probability of drawing from ``pool_a``.
        arena_half: half side of the square the episode's targets stay in [m].
        init_height: trunk height above the ground at reset [m].
        episode_index: in/out episodes started per env (the draw counter). Shape: (num_envs,), int32
        reset_pos: out, the world's reset position. Shape: (num_envs,)
        reset_yaw: out, the world's reset heading [rad]. Shape: (num_envs,)
        ground_z: out, ground height at the start [m]. Shape: (num_envs,)
        arena: out, target square (centre x, centre y, half side) [m]. Shape: (num_envs,)
    """
    i = wp.tid()
    if mask[i] == 0:
        return
    state = wp.rand_init(seed, i)
    state = wp.rand_init(wp.randi(state), episode_index[i])
    episode_index[i] = episode_index[i] + 1
    k = int(0)
    if wp.randf(state) < frac_a:
        k = pool_a[wp.min(int(wp.randf(state) * float(pool_a.shape[0])), pool_a.shape[0] - 1)]
    else:
        k = pool_b[wp.min(int(wp.randf(state) * float(pool_b.shape[0])), pool_b.shape[0] - 1)]
    pt = points[k]
    reset_pos[i] = wp.vec3(pt[0], pt[1], pt[2] + init_height)
    reset_yaw[i] = wp.pi * (2.0 * wp.randf(state) - 1.0)
    ground_z[i] = pt[2]
    arena[i] = wp.vec3(pt[0], pt[1], arena_half)


@wp.func
def _inside(x: float, y: float, box: wp.vec3) -> bool:
    return wp.abs(x - box[0]) <= box[2] and wp.abs(y - box[1]) <= box[2]


@wp.kernel
def target_kernel(
    root_tf: wp.array(dtype=wp.transform),
    mask: wp.array(dtype=wp.int32),
    seed: int,
    r_min: float,
    r_max: float,
    uturn_prob: float,
    uturn_spread: float,
    arena: wp.array(dtype=wp.vec3),
    sample_count: wp.array(dtype=wp.int32),
    target: wp.array2d(dtype=float),
):
    """New planar targets where ``mask != 0``: uniform direction (or, with probability
    ``uturn_prob``, behind the trunk within ``+-uturn_spread`` of straight back: a U-turn as the
    courses make them), distance U[r_min, r_max] from the trunk, redrawn (up to 8 times, uniform)
    until inside the env's arena square; if none lands inside, ``r_min`` toward the arena centre.
    Launch with ``dim=num_envs``.

    Args:
        root_tf: trunk pose. Shape: (num_envs,)
        mask: envs that get a new target. Shape: (num_envs,), int32
        seed: random seed.
        r_min, r_max: distance range [m].
        uturn_prob: probability that the first draw is a U-turn (0: every draw uniform, and the
            random stream is the one without the option).
        uturn_spread: half width of the U-turn's direction window [rad].
        arena: (centre x, centre y, half side) [m]. Shape: (num_envs,)
        sample_count: in/out targets drawn per env (the draw counter). Shape: (num_envs,), int32
        target: out, planar target (world) [m]. Shape: (num_envs, 2)
    """
    i = wp.tid()
    if mask[i] == 0:
        return
    state = wp.rand_init(seed, i)
    state = wp.rand_init(wp.randi(state), sample_count[i])
    sample_count[i] = sample_count[i] + 1
    p = wp.transform_get_translation(root_tf[i])
    box = arena[i]
    found = int(0)
    tx = float(0.0)
    ty = float(0.0)
    uturn = int(0)
    if uturn_prob > 0.0:
        if wp.randf(state) < uturn_prob:
            uturn = 1
    for attempt in range(8):
        ang = 2.0 * wp.pi * wp.randf(state)
        if attempt == 0 and uturn == 1:
            ang = quat_yaw(wp.transform_get_rotation(root_tf[i])) + wp.pi + uturn_spread * (2.0 * wp.randf(state) - 1.0)
        r = r_min + (r_max - r_min) * wp.randf(state)
        x = p[0] + r * wp.cos(ang)
        y = p[1] + r * wp.sin(ang)
        if found == 0 and _inside(x, y, box):
            tx = x
            ty = y
            found = 1
    if found == 0:
        dx = box[0] - p[0]
        dy = box[1] - p[1]
        d = wp.sqrt(dx * dx + dy * dy)
        if d > 1.0e-6:
            tx = p[0] + r_min * dx / d
            ty = p[1] + r_min * dy / d
        else:
            tx = p[0] + r_min
            ty = p[1]
    target[i, 0] = tx
    target[i, 1] = ty


@wp.kernel
def plan_respawn_kernel(
    mask: wp.array(dtype=wp.int32),
    starts: wp.array(dtype=wp.vec4),
    init_height: float,
    episode_index: wp.array(dtype=wp.int32),
    reset_pos: wp.array(dtype=wp.vec3),
    reset_yaw: wp.array(dtype=float),
    ground_z: wp.array(dtype=float),
    arena: wp.array(dtype=wp.vec3),
):
    """Evaluation counterpart of :data:`respawn_kernel`: every episode of env ``i`` starts at the
    planned ``starts[i] = (x, y, ground z, yaw)``, targets unbounded. Launch with ``dim=num_envs``."""
    i = wp.tid()
    if mask[i] == 0:
        return
    episode_index[i] = episode_index[i] + 1
    s = starts[i]
    reset_pos[i] = wp.vec3(s[0], s[1], s[2] + init_height)
    reset_yaw[i] = s[3]
    ground_z[i] = s[2]
    arena[i] = wp.vec3(s[0], s[1], UNBOUNDED)


@wp.kernel
def plan_target_kernel(
    mask: wp.array(dtype=wp.int32),
    targets_reached: wp.array(dtype=wp.int32),
    plan: wp.array3d(dtype=float),
    target: wp.array2d(dtype=float),
):
    """Evaluation counterpart of :data:`target_kernel`: the next planned target,
    ``plan[i, min(targets_reached[i], K - 1)]``, where ``mask != 0``. Launch with ``dim=num_envs``.

    Args:
        mask: envs that get a new target. Shape: (num_envs,), int32
        targets_reached: targets reached so far in the episode. Shape: (num_envs,), int32
        plan: planned targets (world xy) [m]. Shape: (num_envs, K, 2)
        target: out, planar target [m]. Shape: (num_envs, 2)
    """
    i = wp.tid()
    if mask[i] == 0:
        return
    k = wp.min(targets_reached[i], plan.shape[1] - 1)
    target[i, 0] = plan[i, k, 0]
    target[i, 1] = plan[i, k, 1]


# ----------------------------------------------------------------------------------------------
# Host side: where episodes start
# ----------------------------------------------------------------------------------------------


@dataclass
class SpawnPlan:
    """Spawn points of a terrain and how :data:`respawn_kernel` draws from them."""

    points: np.ndarray
    """Spawn points (x, y, ground z) [m]. Shape: (K, 3)."""
    pool_a: np.ndarray
    """Indices drawn with probability ``frac_a`` (bumps tiles of the training mix). Shape: (Ka,)."""
    pool_b: np.ndarray
    """Indices drawn otherwise (Perlin and ramps tiles). Shape: (Kb,)."""
    frac_a: float
    arena_half: float
    """Half side of the square around the spawn point that targets stay in [m]."""

    @classmethod
    def for_terrain(cls, terrain, margin: float = 0.5) -> SpawnPlan:
        """The plan of ``terrain``: ``None`` (flat plane) spawns at the origin, unbounded; a
        :class:`~kresl_warp.terrains.TrainingMix` draws a bumps tile with probability
        ``bumps_share``, else a Perlin or ramps tile, targets inside the tile less ``margin``; any other
        terrain draws one of its ``spawn_points()`` uniformly, unbounded."""
        from kresl_warp.terrains.training_mix import BUMPS, TrainingMix

        if terrain is None:
            pts = np.zeros((1, 3))
            return cls(pts, np.zeros(1, np.int32), np.zeros(1, np.int32), 1.0, UNBOUNDED)
        if isinstance(terrain, TrainingMix):
            pts = np.asarray(terrain.tile_centres, dtype=np.float64)
            kinds = terrain.tile_kinds
            everything = np.arange(len(pts), dtype=np.int32)
            a = np.flatnonzero(kinds == BUMPS).astype(np.int32)
            b = np.flatnonzero(kinds != BUMPS).astype(np.int32)
            half = max(0.5 * terrain.params.tile_size - margin, 0.0)
            return cls(pts, a if len(a) else everything, b if len(b) else everything,
                       float(terrain.bumps_share), half)
        pts = np.asarray(terrain.spawn_points(), dtype=np.float64).reshape(-1, 3)
        everything = np.arange(len(pts), dtype=np.int32)
        return cls(pts, everything, everything, 1.0, UNBOUNDED)

    def to_device(self, device) -> tuple[wp.array, wp.array, wp.array]:
        """``(points, pool_a, pool_b)`` as Warp arrays on ``device``."""
        return (
            wp.array(self.points.astype(np.float32), dtype=wp.vec3, device=device),
            wp.array(self.pool_a.astype(np.int32), dtype=wp.int32, device=device),
            wp.array(self.pool_b.astype(np.int32), dtype=wp.int32, device=device),
        )
