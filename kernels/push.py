"""External pushes: a horizontal force at a point of the trunk for a duration.

The force lives in device arrays (:class:`PushState`) so a captured graph sees new pushes
without re-capture. ``body_f`` is a world-frame spatial vector (force, torque about the body COM).
"""

from __future__ import annotations

import warp as wp

from kresl_warp.kernels.state import TrunkState


@wp.struct
class PushState:
    """Each env's push: the one acting now and the random schedule of the next
    (``World.push_state``)."""

    enabled: wp.array[wp.int32]
    """1 where random pushes are scheduled (:data:`push_schedule_kernel`). Shape: (num_envs,)."""
    next_push: wp.array[float]
    """Seconds to the next scheduled push. Shape: (num_envs,)."""
    counter: wp.array[wp.int32]
    """Scheduled pushes so far (advances each env's random stream). Shape: (num_envs,)."""
    force: wp.array[wp.vec3]
    """World-frame force [N]. Shape: (num_envs,)."""
    point: wp.array[wp.vec3]
    """Application point in trunk coordinates [m]. Shape: (num_envs,)."""
    remaining: wp.array[float]
    """Seconds of push left. Shape: (num_envs,)."""


@wp.kernel
def apply_push_kernel(
    push: PushState,
    trunk: TrunkState,
    dt: float,
    active: int,
    body_f: wp.array[wp.spatial_vector],
):
    """Per substep, dim num_envs: write the push wrench (or zero) on each env's trunk.

    Args:
        push: the pushes (:class:`PushState`); ``remaining`` is decremented by ``dt``, so a push
            of duration T acts for round(T / dt) substeps.
        trunk: trunk bodies, their poses and COM offsets in the substep's state.
        active: 1 if the force acts in this substep, 0 if only the clock runs (see
            ``PushConfig.substep_stride``).
        body_f: Newton body wrenches (world frame, about the COM).
    """
    e = wp.tid()
    b = trunk.body[e]
    f = wp.vec3(0.0)
    tau = wp.vec3(0.0)
    if push.remaining[e] > 0.5 * dt:
        X = trunk.body_q[b]
        r = wp.transform_vector(X, push.point[e] - trunk.body_com[b])
        if active != 0:
            f = push.force[e]
            tau = wp.cross(r, f)
        push.remaining[e] = push.remaining[e] - dt
    body_f[b] = wp.spatial_vector(f, tau)


@wp.kernel
def start_push_kernel(
    mask: wp.array[wp.int32],
    force: wp.array[wp.vec3],
    point: wp.array[wp.vec3],
    duration: float,
    push: PushState,
):
    """Start a push on envs with ``mask[e] != 0``: given world force, trunk point and duration."""
    e = wp.tid()
    if mask[e] != 0:
        push.force[e] = force[e]
        push.point[e] = point[e]
        push.remaining[e] = duration


@wp.func
def random_point_on_box(state: wp.uint32, half: wp.vec3) -> wp.vec3:
    """Uniform random point on the surface of a centred box with half extents ``half``."""
    ax = half[1] * half[2]
    ay = half[0] * half[2]
    az = half[0] * half[1]
    u = wp.randf(state) * (ax + ay + az)
    a = wp.randf(state) * 2.0 - 1.0
    b = wp.randf(state) * 2.0 - 1.0
    s = 1.0
    if wp.randf(state) < 0.5:
        s = -1.0
    p = wp.vec3(s * half[0], a * half[1], b * half[2])
    if u > ax and u <= ax + ay:
        p = wp.vec3(a * half[0], s * half[1], b * half[2])
    elif u > ax + ay:
        p = wp.vec3(a * half[0], b * half[1], s * half[2])
    return p


@wp.kernel
def push_schedule_kernel(
    seed: int,
    control_dt: float,
    interval_lo: float,
    interval_hi: float,
    force_lo: float,
    force_hi: float,
    duration: float,
    box_center: wp.vec3,
    box_half: wp.vec3,
    push: PushState,
):
    """Per control step, dim num_envs: random pushes every U[interval] s (SPEC) where
    ``push.enabled``.

    Magnitude U[force_lo, force_hi] N, random horizontal direction (world frame), at a uniform
    random point on the trunk box surface, for ``duration`` seconds. ``push.next_push`` counts
    down the time to the next push; ``push.counter`` makes each env's random stream advance
    (graph-safe).
    """
    e = wp.tid()
    if push.enabled[e] == 0:
        return
    t = push.next_push[e] - control_dt
    if t <= 0.0:
        c = push.counter[e]
        push.counter[e] = c + 1
        state = wp.rand_init(seed, e * 7919 + c * 104729)
        mag = force_lo + (force_hi - force_lo) * wp.randf(state)
        ang = 2.0 * wp.pi * wp.randf(state)
        push.force[e] = wp.vec3(mag * wp.cos(ang), mag * wp.sin(ang), 0.0)
        push.point[e] = box_center + random_point_on_box(state, box_half)
        push.remaining[e] = duration
        t = interval_lo + (interval_hi - interval_lo) * wp.randf(state)
    push.next_push[e] = t
