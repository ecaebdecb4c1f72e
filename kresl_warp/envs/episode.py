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
from kresl_warp.kernels.state import EpisodeState, RobotView, StartPose, StepOutcome, make_struct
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


def episode_state(num_envs: int, device) -> tuple[EpisodeState, StepOutcome]:
    """A zeroed :class:`~kresl_warp.kernels.state.EpisodeState` and
    :class:`~kresl_warp.kernels.state.StepOutcome` for ``num_envs`` envs on ``device``."""
    zeros = lambda dtype, shape=num_envs: wp.zeros(shape, dtype=dtype, device=device)  # noqa: E731
    episode = make_struct(EpisodeState, episode_index=zeros(wp.int32), episode_step=zeros(wp.int32),
                          contact_run=zeros(wp.int32), targets_reached=zeros(wp.int32), ground_z=zeros(float))
    outcome = make_struct(StepOutcome, distance=zeros(float), reached=zeros(wp.int32), fall=zeros(wp.int32),
                          timeout=zeros(wp.int32), done=zeros(wp.int32), need_target=zeros(wp.int32),
                          terms=zeros(float, (num_envs, NUM_TERMS)), reward=zeros(float))
    return episode, outcome


@wp.struct
class SpawnPoints:
    """A :class:`SpawnPlan` on the device (:meth:`SpawnPlan.to_device`)."""

    points: wp.array[wp.vec3]
    """Spawn points (x, y, ground z) [m]. Shape: (K,)."""
    pool_a: wp.array[wp.int32]
    """Indices into ``points`` drawn with probability ``frac_a`` (non-empty). Shape: (Ka,)."""
    pool_b: wp.array[wp.int32]
    """Indices into ``points`` drawn otherwise (non-empty). Shape: (Kb,)."""
    frac_a: float
    """Probability of drawing from ``pool_a``."""
    arena_half: float
    """Half side of the square the episode's targets stay in [m]."""


# ----------------------------------------------------------------------------------------------
# Post step
# ----------------------------------------------------------------------------------------------


@wp.kernel
def termination_kernel(
    robot: RobotView,
    body_contact: wp.array[wp.int32],
    blown_up: wp.array[wp.int32],
    target: wp.array2d[float],
    d_min: float,
    min_height: float,
    min_up_z: float,
    contact_steps: int,
    max_steps: int,
    episode: EpisodeState,
    outcome: StepOutcome,
):
    """Falls, time-outs and target distance after the physics. Launch with ``dim=num_envs``.

    fall = trunk origin less than ``min_height`` above its lowest foot centre (forward kinematics
    of ``joint_pos``; measured against the feet, not a ground height, so a plate tilting away or a
    step down is no fall), or trunk z axis' world-z component below ``min_up_z`` (cos of the tilt
    limit), or ``contact_run >= contact_steps``. A blown-up env
    (already reset by the world) ends its episode as a time-out (truncated, not penalised).
    ``episode_step`` counts this step; the episode times out at ``max_steps``.

    Args:
        robot: trunk pose and leg joint angles (the world's views).
        body_contact: trunk or thigh contact (World.body_contact). Shape: (num_envs,), int32
        blown_up: the world reset this env this step. Shape: (num_envs,), int32
        target: planar target (world) [m]. Shape: (num_envs, 2)
        d_min: reach radius [m].
        min_height, min_up_z, contact_steps: fall thresholds (:class:`FallConfig`).
        max_steps: control steps per episode.
        episode: in/out ``contact_run`` (consecutive body-contact steps) and ``episode_step``.
        outcome: out ``distance`` (planar, to the target [m]), ``reached`` (``distance <= d_min``),
            ``fall``, ``timeout``, ``done`` (fall or timeout).
    """
    i = wp.tid()
    tf = robot.root_tf[i]
    p = wp.transform_get_translation(tf)
    up = wp.quat_rotate(wp.transform_get_rotation(tf), wp.vec3(0.0, 0.0, 1.0))
    dx = target[i, 0] - p[0]
    dy = target[i, 1] - p[1]
    d = wp.sqrt(dx * dx + dy * dy)
    step = episode.episode_step[i] + 1
    episode.episode_step[i] = step

    run = int(0)
    if body_contact[i] != 0:
        run = episode.contact_run[i] + 1
    episode.contact_run[i] = run

    z_foot = float(1.0e9)
    for leg in range(4):
        j = 3 * leg
        q = wp.vec3(robot.joint_pos[i, j], robot.joint_pos[i, j + 1], robot.joint_pos[i, j + 2])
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
    outcome.distance[i] = d
    outcome.reached[i] = r
    outcome.fall[i] = f
    outcome.timeout[i] = t
    outcome.done[i] = wp.where(f != 0 or t != 0, 1, 0)


@wp.kernel
def episode_stats_kernel(
    blown_up: wp.array[wp.int32],
    episode: EpisodeState,
    outcome: StepOutcome,
    stats: wp.array2d[float],
):
    """Accumulate statistics (columns :data:`STAT_NAMES`). Launch with ``dim=num_envs``.

    A blown-up env gets zero reward this step. An episode succeeds with more than two targets
    reached and no fall (blown-up episodes never succeed). ``need_target`` = reached or done.

    Args:
        blown_up: the world reset this env this step. Shape: (num_envs,), int32
        episode: ``episode_step`` (this step included); in/out ``targets_reached``.
        outcome: this step's flags; in/out ``terms`` and ``reward`` (zeroed where blown up);
            out ``need_target``.
        stats: in/out per-env sums. Shape: (num_envs, NUM_STATS)
    """
    i = wp.tid()
    done = outcome.done
    fall = outcome.fall
    terms = outcome.terms
    if blown_up[i] != 0:
        for k in range(_NUM_TERMS):
            terms[i, k] = 0.0
        outcome.reward[i] = 0.0
    stats[i, _STEPS] = stats[i, _STEPS] + 1.0
    stats[i, _REWARD] = stats[i, _REWARD] + outcome.reward[i]
    for k in range(_NUM_TERMS):
        stats[i, _TERMS + k] = stats[i, _TERMS + k] + terms[i, k]
    n = episode.targets_reached[i] + outcome.reached[i]
    episode.targets_reached[i] = n
    if done[i] != 0:
        stats[i, _EPISODES] = stats[i, _EPISODES] + 1.0
        if n > 2 and fall[i] == 0 and blown_up[i] == 0:
            stats[i, _SUCCESSES] = stats[i, _SUCCESSES] + 1.0
        stats[i, _FALLS] = stats[i, _FALLS] + float(fall[i])
        if blown_up[i] != 0:
            stats[i, _BLOWUPS] = stats[i, _BLOWUPS] + 1.0
        else:
            stats[i, _TIMEOUTS] = stats[i, _TIMEOUTS] + float(outcome.timeout[i])
        stats[i, _EPISODE_TARGETS] = stats[i, _EPISODE_TARGETS] + float(n)
        stats[i, _EPISODE_STEPS] = stats[i, _EPISODE_STEPS] + float(episode.episode_step[i])
    outcome.need_target[i] = wp.where(outcome.reached[i] != 0 or done[i] != 0, 1, 0)


@wp.kernel
def clear_episode_kernel(mask: wp.array[wp.int32], episode: EpisodeState):
    """Zero the per-episode counters (``episode_step``, ``targets_reached``, ``contact_run``) where
    ``mask != 0``. Launch with ``dim=num_envs``."""
    i = wp.tid()
    if mask[i] != 0:
        episode.episode_step[i] = 0
        episode.targets_reached[i] = 0
        episode.contact_run[i] = 0


@wp.kernel
def respawn_kernel(
    mask: wp.array[wp.int32],
    seed: int,
    spawn: SpawnPoints,
    init_height: float,
    episode: EpisodeState,
    start: StartPose,
    arena: wp.array[wp.vec3],
):
    """Draw the next episode's start for envs with ``mask != 0``. Launch with ``dim=num_envs``.

    With probability ``spawn.frac_a`` a point of ``spawn.pool_a`` (e.g. bumps tiles), else of
    ``spawn.pool_b`` (Perlin tiles), uniformly; a uniform heading. The start is ``init_height``
    above the point.

    Args:
        mask: envs to respawn. Shape: (num_envs,), int32
        seed: random seed.
        spawn: the terrain's spawn points and pools (:class:`SpawnPoints`).
        init_height: trunk height above the ground at reset [m].
        episode: in/out ``episode_index`` (the draw counter); out ``ground_z`` (ground height at
            the start [m]).
        start: out, the world's reset position and heading.
        arena: out, target square (centre x, centre y, half side ``spawn.arena_half``) [m].
            Shape: (num_envs,)
    """
    i = wp.tid()
    if mask[i] == 0:
        return
    state = wp.rand_init(seed, i)
    state = wp.rand_init(wp.randi(state), episode.episode_index[i])
    episode.episode_index[i] = episode.episode_index[i] + 1
    pool_a = spawn.pool_a
    pool_b = spawn.pool_b
    k = int(0)
    if wp.randf(state) < spawn.frac_a:
        k = pool_a[wp.min(int(wp.randf(state) * float(pool_a.shape[0])), pool_a.shape[0] - 1)]
    else:
        k = pool_b[wp.min(int(wp.randf(state) * float(pool_b.shape[0])), pool_b.shape[0] - 1)]
    pt = spawn.points[k]
    start.pos[i] = wp.vec3(pt[0], pt[1], pt[2] + init_height)
    start.yaw[i] = wp.pi * (2.0 * wp.randf(state) - 1.0)
    episode.ground_z[i] = pt[2]
    arena[i] = wp.vec3(pt[0], pt[1], spawn.arena_half)


@wp.kernel
def plan_respawn_kernel(
    mask: wp.array[wp.int32],
    starts: wp.array[wp.vec4],
    init_height: float,
    episode: EpisodeState,
    start: StartPose,
    arena: wp.array[wp.vec3],
):
    """Evaluation counterpart of :data:`respawn_kernel`: every episode of env ``i`` starts at the
    planned ``starts[i] = (x, y, ground z, yaw)`` (num_envs,), targets unbounded. Launch with
    ``dim=num_envs``."""
    i = wp.tid()
    if mask[i] == 0:
        return
    episode.episode_index[i] = episode.episode_index[i] + 1
    s = starts[i]
    start.pos[i] = wp.vec3(s[0], s[1], s[2] + init_height)
    start.yaw[i] = s[3]
    episode.ground_z[i] = s[2]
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

    def to_device(self, device) -> SpawnPoints:
        """The plan as a :class:`SpawnPoints` of Warp arrays on ``device``."""
        return make_struct(
            SpawnPoints,
            points=wp.array(self.points.astype(np.float32), dtype=wp.vec3, device=device),
            pool_a=wp.array(self.pool_a.astype(np.int32), dtype=wp.int32, device=device),
            pool_b=wp.array(self.pool_b.astype(np.int32), dtype=wp.int32, device=device),
            frac_a=float(self.frac_a),
            arena_half=float(self.arena_half),
        )
