"""External pushes: a horizontal force at a point of the trunk for a duration.

The force lives in device arrays so a captured graph sees new pushes without re-capture.
``body_f`` is a world-frame spatial vector (force, torque about the body COM).
"""

from __future__ import annotations

import warp as wp


@wp.kernel
def apply_push_kernel(
    push_force: wp.array[wp.vec3],
    push_point: wp.array[wp.vec3],
    push_remaining: wp.array[float],
    trunk_body: wp.array[wp.int32],
    body_q: wp.array[wp.transform],
    body_com: wp.array[wp.vec3],
    dt: float,
    active: int,
    body_f: wp.array[wp.spatial_vector],
):
    """Per substep, dim num_envs: write the push wrench (or zero) on each env's trunk.

    Args:
        push_force: world-frame force [N], shape (num_envs,).
        push_point: application point in trunk coordinates [m], shape (num_envs,).
        push_remaining: seconds of push left, decremented by ``dt``; shape (num_envs,). A push of
            duration T acts for round(T / dt) substeps.
        trunk_body: Newton body index of each env's trunk, shape (num_envs,).
        body_q, body_com: Newton body poses and local COM offsets.
        active: 1 if the force acts in this substep, 0 if only the clock runs (see
            ``PushConfig.substep_stride``).
        body_f: Newton body wrenches (world frame, about the COM).
    """
    e = wp.tid()
    b = trunk_body[e]
    f = wp.vec3(0.0)
    tau = wp.vec3(0.0)
    if push_remaining[e] > 0.5 * dt:
        X = body_q[b]
        r = wp.transform_vector(X, push_point[e] - body_com[b])
        if active != 0:
            f = push_force[e]
            tau = wp.cross(r, f)
        push_remaining[e] = push_remaining[e] - dt
    body_f[b] = wp.spatial_vector(f, tau)


@wp.kernel
def start_push_kernel(
    mask: wp.array[wp.int32],
    force: wp.array[wp.vec3],
    point: wp.array[wp.vec3],
    duration: float,
    push_force: wp.array[wp.vec3],
    push_point: wp.array[wp.vec3],
    push_remaining: wp.array[float],
):
    """Start a push on envs with ``mask[e] != 0``: given world force, trunk point and duration."""
    e = wp.tid()
    if mask[e] != 0:
        push_force[e] = force[e]
        push_point[e] = point[e]
        push_remaining[e] = duration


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
    enabled: wp.array[wp.int32],
    control_dt: float,
    interval_lo: float,
    interval_hi: float,
    force_lo: float,
    force_hi: float,
    duration: float,
    box_center: wp.vec3,
    box_half: wp.vec3,
    trunk_body: wp.array[wp.int32],
    body_q: wp.array[wp.transform],
    next_push: wp.array[float],
    counter: wp.array[wp.int32],
    push_force: wp.array[wp.vec3],
    push_point: wp.array[wp.vec3],
    push_remaining: wp.array[float],
):
    """Per control step, dim num_envs: random pushes every U[interval] s (SPEC).

    Magnitude U[force_lo, force_hi] N, random horizontal direction (world frame), at a uniform
    random point on the trunk box surface, for ``duration`` seconds. ``next_push`` counts down
    the time to the next push; ``counter`` makes each env's random stream advance (graph-safe).
    """
    e = wp.tid()
    if enabled[e] == 0:
        return
    t = next_push[e] - control_dt
    if t <= 0.0:
        c = counter[e]
        counter[e] = c + 1
        state = wp.rand_init(seed, e * 7919 + c * 104729)
        mag = force_lo + (force_hi - force_lo) * wp.randf(state)
        ang = 2.0 * wp.pi * wp.randf(state)
        push_force[e] = wp.vec3(mag * wp.cos(ang), mag * wp.sin(ang), 0.0)
        push_point[e] = box_center + random_point_on_box(state, box_half)
        push_remaining[e] = duration
        t = interval_lo + (interval_hi - interval_lo) * wp.randf(state)
    next_push[e] = t
