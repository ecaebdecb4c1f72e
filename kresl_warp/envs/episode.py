"""Per-step and per-episode logic of the residual environment, as Warp kernels.

One environment step is two captured graphs (see :mod:`kresl_warp.envs.residual`):

1. the world's control step, whose control hook is the pipeline's residual + IK
   (:meth:`kresl_warp.pipeline.Pipeline.act`), then PD + physics;
2. the environment's post step: :data:`termination_kernel` (falls, time-outs, target distance),
   the reward (``kernels/reward.py``), :data:`episode_stats_kernel`, :data:`clear_episode_kernel`,
   :data:`respawn_kernel` + world reset for finished episodes, the pipeline's target sampler for
   reached targets and new episodes, its command generator and gait clock, the observation.

Every random draw is counter based (``wp.rand_init(seed, env)`` re-seeded by a per-env counter),
so a replayed graph draws new numbers each step and a run is reproducible from its seed.

:class:`SpawnPlan` turns a terrain into the device arrays :data:`respawn_kernel` samples from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from kresl_warp.kernels.ik import leg_fk
from kresl_warp.kernels.reward import NUM_TERMS, TERM_NAMES
from kresl_warp.kernels.targets import UNBOUNDED

STAT_NAMES = (
    "steps",
    "reward",
    *TERM_NAMES,
    "episodes",
    "successes",
    "falls",
    "timeouts",
    "blowups",
    "episode_targets",
    "episode_steps",
)
"""Columns of the per-env statistics accumulator: per-step sums (steps, reward and its seven
terms, ``kernels.reward.TERM_NAMES``), then per finished episode (count, successes, falls,
time-outs, blow-ups, targets, steps)."""

NUM_STATS = len(STAT_NAMES)

# the columns :data:`episode_stats_kernel` writes, by name (never by a literal index)
_STEPS = wp.constant(STAT_NAMES.index("steps"))
_REWARD = wp.constant(STAT_NAMES.index("reward"))
_TERMS = wp.constant(STAT_NAMES.index(TERM_NAMES[0]))
"""First of the ``NUM_TERMS`` reward-term columns (in ``TERM_NAMES`` order)."""
_EPISODES = wp.constant(STAT_NAMES.index("episodes"))
_SUCCESSES = wp.constant(STAT_NAMES.index("successes"))
_FALLS = wp.constant(STAT_NAMES.index("falls"))
_TIMEOUTS = wp.constant(STAT_NAMES.index("timeouts"))
_BLOWUPS = wp.constant(STAT_NAMES.index("blowups"))
_EPISODE_TARGETS = wp.constant(STAT_NAMES.index("episode_targets"))
_EPISODE_STEPS = wp.constant(STAT_NAMES.index("episode_steps"))
_NUM_TERMS = wp.constant(NUM_TERMS)


# ----------------------------------------------------------------------------------------------
# Post step
# ----------------------------------------------------------------------------------------------


@wp.kernel
def termination_kernel(
    root_tf: wp.array[wp.transform],
    joint_pos: wp.array2d[float],
    body_contact: wp.array[wp.int32],
    blown_up: wp.array[wp.int32],
    target: wp.array2d[float],
    d_min: float,
    min_height: float,
    min_up_z: float,
    contact_steps: int,
    max_steps: int,
    contact_run: wp.array[wp.int32],
    episode_step: wp.array[wp.int32],
    distance: wp.array[float],
    reached: wp.array[wp.int32],
    fall: wp.array[wp.int32],
    timeout: wp.array[wp.int32],
    done: wp.array[wp.int32],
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
    done[i] = wp.where(f != 0 or t != 0, 1, 0)


@wp.kernel
def episode_stats_kernel(
    done: wp.array[wp.int32],
    fall: wp.array[wp.int32],
    timeout: wp.array[wp.int32],
    blown_up: wp.array[wp.int32],
    reached: wp.array[wp.int32],
    episode_step: wp.array[wp.int32],
    terms: wp.array2d[float],
    reward: wp.array[float],
    targets_reached: wp.array[wp.int32],
    need_target: wp.array[wp.int32],
    stats: wp.array2d[float],
):
    """Accumulate statistics (columns :data:`STAT_NAMES`). Launch with ``dim=num_envs``.

    A blown-up env gets zero reward this step. An episode succeeds with more than two targets
    reached and no fall (blown-up episodes never succeed). ``need_target`` = reached or done.

    Args:
        done, fall, timeout, blown_up, reached: this step's flags. Shape: (num_envs,), int32
        episode_step: steps into the episode, this one included. Shape: (num_envs,), int32
        terms: in/out reward terms. Shape: (num_envs, NUM_TERMS)
        reward: in/out reward. Shape: (num_envs,)
        targets_reached: in/out targets reached this episode. Shape: (num_envs,), int32
        need_target: out, draw a new target. Shape: (num_envs,), int32
        stats: in/out per-env sums. Shape: (num_envs, NUM_STATS)
    """
    i = wp.tid()
    if blown_up[i] != 0:
        for k in range(_NUM_TERMS):
            terms[i, k] = 0.0
        reward[i] = 0.0
    stats[i, _STEPS] = stats[i, _STEPS] + 1.0
    stats[i, _REWARD] = stats[i, _REWARD] + reward[i]
    for k in range(_NUM_TERMS):
        stats[i, _TERMS + k] = stats[i, _TERMS + k] + terms[i, k]
    n = targets_reached[i] + reached[i]
    targets_reached[i] = n
    if done[i] != 0:
        stats[i, _EPISODES] = stats[i, _EPISODES] + 1.0
        if n > 2 and fall[i] == 0 and blown_up[i] == 0:
            stats[i, _SUCCESSES] = stats[i, _SUCCESSES] + 1.0
        stats[i, _FALLS] = stats[i, _FALLS] + float(fall[i])
        if blown_up[i] != 0:
            stats[i, _BLOWUPS] = stats[i, _BLOWUPS] + 1.0
        else:
            stats[i, _TIMEOUTS] = stats[i, _TIMEOUTS] + float(timeout[i])
        stats[i, _EPISODE_TARGETS] = stats[i, _EPISODE_TARGETS] + float(n)
        stats[i, _EPISODE_STEPS] = stats[i, _EPISODE_STEPS] + float(episode_step[i])
    need_target[i] = wp.where(reached[i] != 0 or done[i] != 0, 1, 0)


@wp.kernel
def clear_episode_kernel(
    mask: wp.array[wp.int32],
    episode_step: wp.array[wp.int32],
    targets_reached: wp.array[wp.int32],
    contact_run: wp.array[wp.int32],
):
    """Zero the per-episode counters where ``mask != 0``. Launch with ``dim=num_envs``."""
    i = wp.tid()
    if mask[i] != 0:
        episode_step[i] = 0
        targets_reached[i] = 0
        contact_run[i] = 0


@wp.kernel
def respawn_kernel(
    mask: wp.array[wp.int32],
    seed: int,
    points: wp.array[wp.vec3],
    pool_a: wp.array[wp.int32],
    pool_b: wp.array[wp.int32],
    frac_a: float,
    arena_half: float,
    init_height: float,
    episode_index: wp.array[wp.int32],
    reset_pos: wp.array[wp.vec3],
    reset_yaw: wp.array[float],
    ground_z: wp.array[float],
    arena: wp.array[wp.vec3],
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


@wp.kernel
def plan_respawn_kernel(
    mask: wp.array[wp.int32],
    starts: wp.array[wp.vec4],
    init_height: float,
    episode_index: wp.array[wp.int32],
    reset_pos: wp.array[wp.vec3],
    reset_yaw: wp.array[float],
    ground_z: wp.array[float],
    arena: wp.array[wp.vec3],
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
