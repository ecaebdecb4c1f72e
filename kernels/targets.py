"""Target sampling: the one place new planar targets come from (training, the controllers' own
chase, evaluation plans).

:data:`target_kernel` draws a target per masked env: a uniform direction (or a U-turn behind the
trunk), distance U[r_min, r_max], kept inside the env's arena square (:data:`UNBOUNDED`: no square).
The draw depends only on ``(seed, env, sample_count[env])``, so a replayed graph draws new numbers
each call and a run is reproducible from its seed. :data:`plan_target_kernel` is the evaluation
counterpart: the next target of a fixed plan.
"""

from __future__ import annotations

import warp as wp

from kresl_warp.kernels.command import quat_yaw
from kresl_warp.kernels.state import RobotView

UNBOUNDED = 1.0e6
"""Arena half-size meaning "no bound" [m]."""
DRAWS = wp.constant(8)
"""Candidates :data:`target_kernel` draws for each new target (all of them, so the random stream
does not depend on the arena; the first inside the arena is kept)."""


@wp.func
def _inside(x: float, y: float, box: wp.vec3) -> bool:
    return wp.abs(x - box[0]) <= box[2] and wp.abs(y - box[1]) <= box[2]


@wp.kernel
def target_kernel(
    robot: RobotView,
    mask: wp.array[wp.int32],
    seed: int,
    r_min: float,
    r_max: float,
    uturn_prob: float,
    uturn_spread: float,
    arena: wp.array[wp.vec3],
    sample_count: wp.array[wp.int32],
    target: wp.array2d[float],
):
    """New planar targets where ``mask != 0``: uniform direction (or, with probability
    ``uturn_prob``, behind the trunk within ``+-uturn_spread`` of straight back: a U-turn as the
    courses make them), distance U[r_min, r_max] from the trunk, redrawn (up to :data:`DRAWS`
    times, uniform) until inside the env's arena square; if none lands inside, ``r_min`` toward the
    arena centre. Launch with ``dim=num_envs``.

    Args:
        robot: the world's views; reads the trunk pose ``root_tf``.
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
    root_tf = robot.root_tf
    p = wp.transform_get_translation(root_tf[i])
    box = arena[i]
    found = int(0)
    tx = float(0.0)
    ty = float(0.0)
    uturn = int(0)
    if uturn_prob > 0.0:
        if wp.randf(state) < uturn_prob:
            uturn = 1
    for attempt in range(DRAWS):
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
def plan_target_kernel(
    mask: wp.array[wp.int32],
    targets_reached: wp.array[wp.int32],
    plan: wp.array3d[float],
    target: wp.array2d[float],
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
