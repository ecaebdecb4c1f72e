"""Command generator (SPEC / paper Sec. "Command Generator"): velocity commands chasing a target.

Given the base position and orientation of every env and its planar target, produces the command
``(vx, vy, yaw_rate)`` in the base heading frame (x forward, y left, yaw about world z). It runs
inside the 200 Hz control step but only changes the command every ``decimation`` control steps
(20 Hz -> every 10th step), counted per env in a device array, and each component moves by at
most ``max_delta`` (0.005) per update. Clamps: |vx| <= 0.5 m/s, |vy| <= 0.2 m/s,
|yaw rate| <= pi/4 rad/s. A target counts as reached when the planar distance <= d_min (0.5 m).

Chase law (desired command, before rate limiting). With the target ``(px, py)`` expressed in the
heading frame, ``d = |(px, py)|`` and the heading error ``e = atan2(py, px)`` in (-pi, pi]:

    yaw_rate* = sign(e) * min(k_yaw |e|,  sqrt(2 yaw_brake |e|),  yaw_rate_max)
    c         = max(cos e, 0)                   (0 once the target is abeam)
    u         = min(k_vx d, vx_max) * c         (planar speed toward the target)
    vx*       = u * c = u cos e                 (never negative: turn, don't back away)
    vy*       = clamp(k_vy u sin e, +-vy_max)

The planar velocity ``(vx*, vy*)`` points at the target (up to the vy clamp, which at full
speed binds between 27 and 63 deg of heading error): a base whose heading lags or drifts still
walks the straight line to its target instead of strafing across it. (A lateral term
proportional to the target's lateral offset ``py`` saturates for a far target at a heading error
of a degree, and a policy that under-follows small yaw commands then crabs off the line by
metres; tests/test_command.py.)

The yaw rate is proportional to the heading error near the goal heading. Away from it the rate
is also capped by the braking law ``sqrt(2 a e)``: at the rate limit the yaw rate can only ramp at
``max_delta / update_period`` (0.1 rad/s^2), so a purely proportional law would overshoot by
radians. ``yaw_brake`` is half that ramp rate, so the yaw rate can always be brought to zero by the
time the heading error closes; it also means the chase law tops out at
``sqrt(2 yaw_brake pi)`` ~ 0.56 rad/s, inside the pi/4 clamp (raise ``yaw_brake`` toward the
ramp rate to use more of it, at the price of some overshoot). The cos weights keep the robot
turning almost on the spot toward a target behind or beside it, and let it speed up smoothly as
the target comes into view. The desired command is then rate-limited:
``cmd += clamp(cmd* - cmd, +-max_delta)``. It lands exactly on ``cmd*`` when that is within
reach, so a command that starts inside the clamps stays inside them.

Pose inputs may be given in three layouts (each a generic-kernel overload, compiled with the
module):
    * ``base_pos`` (N,) ``wp.vec3`` and ``base_quat`` (N,) ``wp.quat``;
    * ``base_pos`` (N, 3) float and ``base_quat`` (N, 4) float (torch views, strided is fine);
    * ``base_pos`` = ``base_quat`` = (N,) ``wp.transform`` (Newton body_q of the bases).
Quaternions are in Newton's / Warp's ``(x, y, z, w)`` order.

All kernels are allocation-free and host-sync-free: safe inside a captured control step.

Success criteria (tests/test_command.py): matches its NumPy twin; never leaves its clamps or
rate limit over long random runs; turns the short way toward a target behind without backing
away; an ideal base driven by it reaches every random target within the bound derived there
(~26 s from rest; ~15 s observed).

Runs: ``python -m pytest tests/test_command.py -q``.
"""

from __future__ import annotations

from typing import Any

import warp as wp

from kresl_warp.config import CommandConfig

TARGET_DISTANCE = (2.5, 4.0)
"""Default range of the distance of a newly sampled target from the base [m] (SPEC: >= 2.5 m)."""


@wp.struct
class CommandParams:
    """Command generator constants (build with :func:`command_params`)."""

    decimation: int
    """Control steps per command update (200 Hz / 20 Hz = 10)."""
    max_delta: float
    """Largest change of each component per update."""
    vx_max: float
    vy_max: float
    yaw_rate_max: float
    d_min: float
    """Reached when the planar distance <= d_min [m]."""
    k_yaw: float
    """Yaw-rate gain on the heading error [1/s]."""
    yaw_brake: float
    """Yaw deceleration assumed by the braking cap [rad/s^2]."""
    k_vx: float
    """Forward speed per metre of distance [1/s]."""
    k_vy: float
    """Scale of the lateral component of the velocity toward the target (1: it points at it)."""


def command_params(
    cfg: CommandConfig | None = None,
    control_dt: float = 0.005,
    k_yaw: float = 0.5,
    yaw_brake: float | None = None,
    k_vx: float = 1.0,
    k_vy: float = 1.0,
) -> CommandParams:
    """Kernel constants from a :class:`CommandConfig` and the control step.

    Args:
        cfg: rates, limits and d_min (defaults: the SPEC values).
        control_dt: control step [s]; ``1 / (cfg.rate_hz * control_dt)`` must be an integer.
        k_yaw: yaw-rate gain [1/s].
        yaw_brake: braking deceleration of the yaw cap [rad/s^2]; default half the ramp rate
            ``max_delta / update_period``.
        k_vx: speed per metre of distance [1/s].
        k_vy: scale of the lateral velocity component (1 = the velocity points at the target).
    """
    cfg = cfg or CommandConfig()
    ratio = 1.0 / (cfg.rate_hz * control_dt)
    decimation = round(ratio)
    if decimation < 1 or abs(ratio - decimation) > 1e-6 * ratio:
        raise ValueError(
            f"command rate {cfg.rate_hz} Hz is not an integer divisor of the control rate "
            f"{1.0 / control_dt:g} Hz"
        )
    if yaw_brake is None:
        yaw_brake = 0.5 * cfg.max_delta / (decimation * control_dt)
    p = CommandParams()
    p.decimation = int(decimation)
    p.max_delta = float(cfg.max_delta)
    p.vx_max = float(cfg.vx_max)
    p.vy_max = float(cfg.vy_max)
    p.yaw_rate_max = float(cfg.yaw_rate_max)
    p.d_min = float(cfg.d_min)
    p.k_yaw = float(k_yaw)
    p.yaw_brake = float(yaw_brake)
    p.k_vx = float(k_vx)
    p.k_vy = float(k_vy)
    return p


# ----------------------------------------------------------------------------------------------
# Pose access (overloaded on the input layout)
# ----------------------------------------------------------------------------------------------


@wp.func
def _planar_xy(a: wp.array(dtype=wp.vec3), i: int) -> wp.vec2:
    p = a[i]
    return wp.vec2(p[0], p[1])


@wp.func
def _planar_xy(a: wp.array2d(dtype=float), i: int) -> wp.vec2:
    return wp.vec2(a[i, 0], a[i, 1])


@wp.func
def _planar_xy(a: wp.array(dtype=wp.transform), i: int) -> wp.vec2:
    p = wp.transform_get_translation(a[i])
    return wp.vec2(p[0], p[1])


@wp.func
def _base_quat(a: wp.array(dtype=wp.quat), i: int) -> wp.quat:
    return a[i]


@wp.func
def _base_quat(a: wp.array2d(dtype=float), i: int) -> wp.quat:
    return wp.quat(a[i, 0], a[i, 1], a[i, 2], a[i, 3])


@wp.func
def _base_quat(a: wp.array(dtype=wp.transform), i: int) -> wp.quat:
    return wp.transform_get_rotation(a[i])


# ----------------------------------------------------------------------------------------------
# Math
# ----------------------------------------------------------------------------------------------


@wp.func
def quat_yaw(q: wp.quat) -> float:
    """Heading of the body x axis about world z, for ``q = (x, y, z, w)`` [rad]."""
    x = q[0]
    y = q[1]
    z = q[2]
    w = q[3]
    return wp.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@wp.func
def rate_limit(current: float, desired: float, max_delta: float) -> float:
    """Move ``current`` toward ``desired`` by at most ``max_delta`` (onto it when in reach)."""
    diff = desired - current
    if wp.abs(diff) <= max_delta:
        return desired
    if diff > 0.0:
        return current + max_delta
    return current - max_delta


@wp.func
def chase_command(px: float, py: float, p: CommandParams) -> wp.vec3:
    """Desired ``(vx, vy, yaw_rate)`` toward a target at ``(px, py)`` in the heading frame (see the
    module docstring for the law)."""
    d = wp.sqrt(px * px + py * py)
    e = wp.atan2(py, px)
    ae = wp.abs(e)
    wz = wp.min(wp.min(p.k_yaw * ae, wp.sqrt(2.0 * p.yaw_brake * ae)), p.yaw_rate_max)
    if e < 0.0:
        wz = -wz
    vx = 0.0
    vy = 0.0
    if d > 0.0:
        c = wp.max(px / d, 0.0)
        u = wp.min(p.k_vx * d, p.vx_max) * c
        vx = u * c
        vy = wp.clamp(p.k_vy * u * py / d, -p.vy_max, p.vy_max)
    return wp.vec3(vx, vy, wz)


@wp.func
def to_heading_frame(dx: float, dy: float, yaw: float) -> wp.vec2:
    """World planar vector -> heading frame (rotate by ``-yaw``)."""
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    return wp.vec2(c * dx + s * dy, -s * dx + c * dy)


# ----------------------------------------------------------------------------------------------
# Kernels
# ----------------------------------------------------------------------------------------------


@wp.kernel
def command_step(
    base_pos: Any,
    base_quat: Any,
    target: wp.array2d(dtype=float),
    params: CommandParams,
    command: wp.array2d(dtype=float),
    step_phase: wp.array(dtype=wp.int32),
    distance: wp.array(dtype=float),
    reached: wp.array(dtype=wp.int32),
):
    """One control step of the command generator. Launch with ``dim=num_envs`` every control step.

    Every call writes ``distance`` and ``reached``; the command is updated (chase law, clamp, rate
    limit) only on calls where ``step_phase == 0``; ``step_phase`` then counts on modulo
    ``params.decimation``.

    Args:
        base_pos: base position, see the module docstring. Shape: (num_envs,) vec3 |
            (num_envs, 3) float | (num_envs,) transform
        base_quat: base orientation (x, y, z, w). Shape: (num_envs,) quat | (num_envs, 4) float |
            (num_envs,) transform
        target: planar target (x, y) in the world [m]. Shape: (num_envs, 2)
        params: :class:`CommandParams`.
        command: in/out ``(vx, vy, yaw_rate)`` in the heading frame. Shape: (num_envs, 3)
        step_phase: in/out control steps since the last update, modulo decimation.
            Shape: (num_envs,), int32
        distance: out, planar distance to the target [m]. Shape: (num_envs,)
        reached: out, 1 when ``distance <= d_min``. Shape: (num_envs,), int32
    """
    i = wp.tid()
    xy = _planar_xy(base_pos, i)
    dx = target[i, 0] - xy[0]
    dy = target[i, 1] - xy[1]
    d = wp.sqrt(dx * dx + dy * dy)
    distance[i] = d
    if d <= params.d_min:
        reached[i] = 1
    else:
        reached[i] = 0

    k = step_phase[i]
    if k == 0:
        local = to_heading_frame(dx, dy, quat_yaw(_base_quat(base_quat, i)))
        des = chase_command(local[0], local[1], params)
        command[i, 0] = rate_limit(command[i, 0], des[0], params.max_delta)
        command[i, 1] = rate_limit(command[i, 1], des[1], params.max_delta)
        command[i, 2] = rate_limit(command[i, 2], des[2], params.max_delta)
    k = k + 1
    if k >= params.decimation:
        k = 0
    step_phase[i] = k


@wp.kernel
def command_reset(
    mask: wp.array(dtype=wp.int32),
    command: wp.array2d(dtype=float),
    step_phase: wp.array(dtype=wp.int32),
):
    """Zero the command and restart the update counter (next call updates) where ``mask != 0``.

    Launch with ``dim=num_envs``.

    Args:
        mask: envs to reset. Shape: (num_envs,), int32
        command: in/out command. Shape: (num_envs, 3)
        step_phase: in/out update counter. Shape: (num_envs,), int32
    """
    i = wp.tid()
    if mask[i] != 0:
        command[i, 0] = 0.0
        command[i, 1] = 0.0
        command[i, 2] = 0.0
        step_phase[i] = 0


@wp.kernel
def command_sample_targets(
    base_pos: Any,
    mask: wp.array(dtype=wp.int32),
    seed: int,
    r_min: float,
    r_max: float,
    sample_count: wp.array(dtype=wp.int32),
    target: wp.array2d(dtype=float),
):
    """New targets for envs with ``mask != 0``: uniform direction, distance in [r_min, r_max]
    from the current base position. Launch with ``dim=num_envs``.

    Deterministic: the draw depends only on ``(seed, env index, sample_count[env])``, and
    ``sample_count`` is incremented for every sampled env (so pass e.g. the ``reached`` flags as
    the mask each step).

    Args:
        base_pos: base position (layouts as in :data:`command_step`).
        mask: envs that get a new target. Shape: (num_envs,), int32
        seed: random seed.
        r_min, r_max: distance range [m] (default :data:`TARGET_DISTANCE`).
        sample_count: in/out per-env number of targets drawn so far. Shape: (num_envs,), int32
        target: out, planar target (x, y) [m]. Shape: (num_envs, 2)
    """
    i = wp.tid()
    if mask[i] == 0:
        return
    state = wp.rand_init(seed, i)
    state = wp.rand_init(wp.randi(state), sample_count[i])
    angle = 2.0 * wp.pi * wp.randf(state)
    r = r_min + (r_max - r_min) * wp.randf(state)
    xy = _planar_xy(base_pos, i)
    target[i, 0] = xy[0] + r * wp.cos(angle)
    target[i, 1] = xy[1] + r * wp.sin(angle)
    sample_count[i] = sample_count[i] + 1


# The three pose layouts, compiled with the module (no implicit overload build mid-capture).
_VEC = {"base_pos": wp.array(dtype=wp.vec3), "base_quat": wp.array(dtype=wp.quat)}
_FLT = {"base_pos": wp.array2d(dtype=float), "base_quat": wp.array2d(dtype=float)}
_TRF = {"base_pos": wp.array(dtype=wp.transform), "base_quat": wp.array(dtype=wp.transform)}
for _types in (_VEC, _FLT, _TRF):
    wp.overload(command_step, _types)
    wp.overload(command_sample_targets, {"base_pos": _types["base_pos"]})
del _types
