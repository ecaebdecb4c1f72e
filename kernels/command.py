"""Command generator (SPEC / paper Sec. "Command Generator"): velocity commands chasing a target.

Given the base position and orientation of every env and its planar target, produces the command
``(vx, vy, yaw_rate)`` in the base heading frame (x forward, y left, yaw about world z). It runs
inside the 200 Hz control step but only changes the command every ``decimation`` control steps
(20 Hz -> every 10th step), counted per env in a device array, and each component moves by at
most ``max_delta`` (0.005) per update. Clamps: |vx| <= 0.5 m/s, |vy| <= 0.2 m/s,
|yaw rate| <= pi/4 rad/s. A target counts as reached when the planar distance <= d_min (0.5 m).

Chase law (desired command, before rate limiting; gains are fields of ``CommandConfig``). The
robot walks the *line* from the previous target (the episode's start for the first) to the
current one. With the target ``(px, py)`` in the heading frame, ``d = |(px, py)|``, the
cross-track error ``x`` (signed distance of the base from the line, left positive) and the line's
left normal ``n``:

    aim       = (px, py) / d + clamp(-k_cross x, +-cross_max) n      (toward the target, tilted
                                                                      back onto the line)
    e         = atan2(aim_y, aim_x)                                  (heading error of the aim)
    yaw_rate* = sign(e) * min(k_yaw |e|,  sqrt(2 b |e|),  yaw_rate_max)
    u         = min(k_vx d, vx_max, sqrt(arrive_speed^2 + 2 a (d - d_min)))
                * clamp(1 - |e| / turn_angle, 0, 1)
    vx*       = clamp(u cos e + f s_x, +-vx_max),   vy* = clamp(k_vy u sin e + f s_y, +-vy_max)

where ``s = clamp(-k_side x, +-side_max) n`` (heading frame) is the side-step (``k_side`` 3 /s, at
most 0.2 m/s) and ``f = clamp(1 - u / side_fade, 0, 1)`` fades it out with speed (``side_fade``
0.75 m/s).

* *Line following*: the planar velocity points along the aim, which is the bearing to the target
  tilted back toward the line (``k_cross`` 1/m: 0.5 /s at full speed); a base whose heading lags
  or drifts, or that is pushed aside, walks back onto the straight line instead of crabbing off it.
* *Arrival braking*: ``a`` is a fraction of the command's ramp rate ``max_delta * rate_hz``
  (0.1 m/s^2), so the commanded speed can follow the braking curve down to ``arrive_speed`` at
  ``d_min``: the robot arrives slowly enough to turn round instead of overshooting by a metre.
* *Turning in place*: the speed fades to zero as the heading error reaches ``turn_angle`` (45 deg);
  beyond it the robot turns on the spot toward a target behind or beside it.
* *Side-step*: a velocity along the line's normal that acts when the robot is slow, so a robot
  turning on the spot at a U-turn (where the aim tilt has no speed to act on) holds the line too,
  and sets off on it toward the next obstacle. It fades out as the speed grows (``side_fade``):
  the aim tilt and the side-step together overshoot through the command's rate limit.
* *Yaw brake*: the yaw rate can only ramp at 0.1 rad/s^2, so away from the goal heading it is
  capped by the braking law ``sqrt(2 b |e|)`` with ``b = yaw_brake x`` the ramp rate: the rate can
  always be brought to zero by the time the heading error closes (``yaw_brake`` 1 uses the whole
  ramp: ``sqrt(2 b pi)`` ~ 0.79 rad/s reaches the pi/4 clamp).

The desired command is then rate-limited: ``cmd += clamp(cmd* - cmd, +-max_delta)``. It lands
exactly on ``cmd*`` when that is within reach, so a command that starts inside the clamps stays
inside them. The line is per-env state ``line`` (N, 5) = (start x, y, target x, y, valid): every
call compares the target with the line's; a new target starts its line at the previous one (or,
after :data:`command_reset`, at the base).

Pose inputs may be given in three layouts (each a generic-kernel overload, compiled with the
module):
    * ``base_pos`` (N,) ``wp.vec3`` and ``base_quat`` (N,) ``wp.quat``;
    * ``base_pos`` (N, 3) float and ``base_quat`` (N, 4) float (torch views, strided is fine);
    * ``base_pos`` = ``base_quat`` = (N,) ``wp.transform`` (Newton body_q of the bases).
Quaternions are in Newton's / Warp's ``(x, y, z, w)`` order.

All kernels are allocation-free and host-sync-free: safe inside a captured control step.

Success criteria (tests/test_command.py): matches its NumPy twin; never leaves its clamps or
rate limit over long random runs; turns the short way toward a target behind without backing
away; an ideal base driven by it reaches every random target within the bound derived there,
stays on the line under heading drift and lateral bias, and turns round at a U-turn target within
a few decimetres of it (tests/test_eval.py: every plan target of every course in time).

Runs: ``python -m pytest tests/test_command.py -q``.
"""

from __future__ import annotations

from typing import Any

import warp as wp

from kresl_warp.config import CommandConfig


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
    """Speed per metre of distance [1/s]."""
    k_vy: float
    """Scale of the lateral component of the velocity along the aim (1: it points along it)."""
    arrive_speed: float
    """Speed at d_min of the arrival braking curve [m/s]."""
    arrive_decel: float
    """Deceleration of the arrival braking curve [m/s^2]."""
    turn_angle: float
    """Heading error at which the planar speed has faded to zero [rad]."""
    k_cross: float
    """Aim tilt per metre of cross-track error [1/m]."""
    cross_max: float
    """Largest aim tilt (tangent)."""
    k_side: float
    """Side-step speed per metre of cross-track error [1/s]."""
    side_max: float
    """Largest side-step speed [m/s]."""
    side_fade: float
    """Chase speed at which the side-step has faded to zero [m/s] (0: no fading)."""


def command_params(cfg: CommandConfig | None = None, control_dt: float = 0.005) -> CommandParams:
    """Kernel constants from a :class:`CommandConfig` and the control step.

    Args:
        cfg: rates, limits, d_min and the chase-law gains (defaults: ``CommandConfig()``).
        control_dt: control step [s]; ``1 / (cfg.rate_hz * control_dt)`` must be an integer.
    """
    cfg = cfg or CommandConfig()
    ratio = 1.0 / (cfg.rate_hz * control_dt)
    decimation = round(ratio)
    if decimation < 1 or abs(ratio - decimation) > 1e-6 * ratio:
        raise ValueError(
            f"command rate {cfg.rate_hz} Hz is not an integer divisor of the control rate "
            f"{1.0 / control_dt:g} Hz"
        )
    ramp = cfg.max_delta / (decimation * control_dt)
    p = CommandParams()
    for name in CommandParams.vars:  # every constant but the decimation is the config field of its name
        if name != "decimation":
            setattr(p, name, float(getattr(cfg, name)))
    p.decimation = int(decimation)
    # the two decelerations are fractions of the ramp rate in the config, [rad/s^2] and [m/s^2] here
    p.yaw_brake = float(cfg.yaw_brake * ramp)
    p.arrive_decel = float(cfg.arrive_decel * ramp)
    return p


LINE_WIDTH = 5
"""Columns of the per-env line state: start x, y, target x, y, valid (0 after a reset)."""


# ----------------------------------------------------------------------------------------------
# Pose access (overloaded on the input layout)
# ----------------------------------------------------------------------------------------------


@wp.func
def _planar_xy(a: wp.array[wp.vec3], i: int) -> wp.vec2:
    p = a[i]
    return wp.vec2(p[0], p[1])


@wp.func
def _planar_xy(a: wp.array2d[float], i: int) -> wp.vec2:
    return wp.vec2(a[i, 0], a[i, 1])


@wp.func
def _planar_xy(a: wp.array[wp.transform], i: int) -> wp.vec2:
    p = wp.transform_get_translation(a[i])
    return wp.vec2(p[0], p[1])


@wp.func
def _base_quat(a: wp.array[wp.quat], i: int) -> wp.quat:
    return a[i]


@wp.func
def _base_quat(a: wp.array2d[float], i: int) -> wp.quat:
    return wp.quat(a[i, 0], a[i, 1], a[i, 2], a[i, 3])


@wp.func
def _base_quat(a: wp.array[wp.transform], i: int) -> wp.quat:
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
def yaw_frame(q: wp.quat) -> wp.quat:
    """The heading-only rotation of ``q`` (its yaw about world z, no roll or pitch)."""
    return wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), quat_yaw(q))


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
def chase_command(
    px: float, py: float, tx: float, ty: float, sx: float, sy: float, p: CommandParams
) -> wp.vec3:
    """Desired ``(vx, vy, yaw_rate)`` toward a target at ``(px, py)`` in the heading frame, with the
    cross-track tilt ``(tx, ty)`` added to the aim and the side-step ``(sx, sy)`` to the velocity
    (both heading frame; see the module docstring)."""
    d = wp.sqrt(px * px + py * py)
    ax = tx
    ay = ty
    if d > 0.0:
        ax = ax + px / d
        ay = ay + py / d
    e = wp.atan2(ay, ax)
    ae = wp.abs(e)
    wz = wp.min(wp.min(p.k_yaw * ae, wp.sqrt(2.0 * p.yaw_brake * ae)), p.yaw_rate_max)
    if e < 0.0:
        wz = -wz
    brake = wp.sqrt(p.arrive_speed * p.arrive_speed + 2.0 * p.arrive_decel * wp.max(d - p.d_min, 0.0))
    u = wp.min(wp.min(p.k_vx * d, p.vx_max), brake) * wp.clamp(1.0 - ae / p.turn_angle, 0.0, 1.0)
    fade = float(1.0)
    if p.side_fade > 0.0:
        fade = wp.clamp(1.0 - u / p.side_fade, 0.0, 1.0)
    vx = wp.clamp(u * wp.cos(e) + fade * sx, -p.vx_max, p.vx_max)
    vy = wp.clamp(p.k_vy * u * wp.sin(e) + fade * sy, -p.vy_max, p.vy_max)
    return wp.vec3(vx, vy, wz)


@wp.func
def line_offset(bx: float, by: float, sx: float, sy: float, gx: float, gy: float) -> wp.vec3:
    """``(x, n_x, n_y)`` for a base at ``(bx, by)`` and the line from ``(sx, sy)`` to ``(gx, gy)``:
    its signed distance ``x`` from the line (left of it positive) and the line's left normal ``n``
    (world frame); all zero for a degenerate line."""
    lx = gx - sx
    ly = gy - sy
    length = wp.sqrt(lx * lx + ly * ly)
    if length < 1.0e-6:
        return wp.vec3(0.0, 0.0, 0.0)
    nx = -ly / length
    ny = lx / length
    return wp.vec3(nx * (bx - sx) + ny * (by - sy), nx, ny)


@wp.func
def toward_line(offset: wp.vec3, gain: float, limit: float) -> wp.vec2:
    """``clamp(-gain x, +-limit) n`` for ``offset = (x, n_x, n_y)`` of :func:`line_offset`: the
    cross-track aim tilt (``k_cross``, ``cross_max``) or side-step velocity (``k_side``, ``side_max``),
    world frame."""
    k = wp.clamp(-gain * offset[0], -limit, limit)
    return wp.vec2(k * offset[1], k * offset[2])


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
    target: wp.array2d[float],
    params: CommandParams,
    command: wp.array2d[float],
    step_phase: wp.array[wp.int32],
    line: wp.array2d[float],
    distance: wp.array[float],
    reached: wp.array[wp.int32],
):
    """One control step of the command generator. Launch with ``dim=num_envs`` every control step.

    Every call brings the line up to date (a new target starts its line at the line's old target,
    or at the base when the line is not valid) and writes ``distance`` and ``reached``; the command
    is updated (chase law, clamp, rate limit) only on calls where ``step_phase == 0``;
    ``step_phase`` then counts on modulo ``params.decimation``.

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
        line: in/out (start x, y, target x, y, valid) of the line being walked [m].
            Shape: (num_envs, LINE_WIDTH)
        distance: out, planar distance to the target [m]. Shape: (num_envs,)
        reached: out, 1 when ``distance <= d_min``. Shape: (num_envs,), int32
    """
    i = wp.tid()
    xy = _planar_xy(base_pos, i)
    gx = target[i, 0]
    gy = target[i, 1]
    if line[i, 4] == 0.0:
        line[i, 0] = xy[0]
        line[i, 1] = xy[1]
        line[i, 2] = gx
        line[i, 3] = gy
        line[i, 4] = 1.0
    elif line[i, 2] != gx or line[i, 3] != gy:
        line[i, 0] = line[i, 2]
        line[i, 1] = line[i, 3]
        line[i, 2] = gx
        line[i, 3] = gy
    dx = gx - xy[0]
    dy = gy - xy[1]
    d = wp.sqrt(dx * dx + dy * dy)
    distance[i] = d
    if d <= params.d_min:
        reached[i] = 1
    else:
        reached[i] = 0

    k = step_phase[i]
    if k == 0:
        yaw = quat_yaw(_base_quat(base_quat, i))
        local = to_heading_frame(dx, dy, yaw)
        offset = line_offset(xy[0], xy[1], line[i, 0], line[i, 1], gx, gy)
        tilt = toward_line(offset, params.k_cross, params.cross_max)
        tilt = to_heading_frame(tilt[0], tilt[1], yaw)
        side = toward_line(offset, params.k_side, params.side_max)
        side = to_heading_frame(side[0], side[1], yaw)
        des = chase_command(local[0], local[1], tilt[0], tilt[1], side[0], side[1], params)
        command[i, 0] = rate_limit(command[i, 0], des[0], params.max_delta)
        command[i, 1] = rate_limit(command[i, 1], des[1], params.max_delta)
        command[i, 2] = rate_limit(command[i, 2], des[2], params.max_delta)
    k = k + 1
    if k >= params.decimation:
        k = 0
    step_phase[i] = k


@wp.kernel
def command_reset(
    mask: wp.array[wp.int32],
    command: wp.array2d[float],
    step_phase: wp.array[wp.int32],
    line: wp.array2d[float],
):
    """Zero the command, restart the update counter (next call updates) and drop the line (the
    next call starts it at the base) where ``mask != 0``. Launch with ``dim=num_envs``.

    Args:
        mask: envs to reset. Shape: (num_envs,), int32
        command: in/out command. Shape: (num_envs, 3)
        step_phase: in/out update counter. Shape: (num_envs,), int32
        line: in/out line state. Shape: (num_envs, LINE_WIDTH)
    """
    i = wp.tid()
    if mask[i] != 0:
        command[i, 0] = 0.0
        command[i, 1] = 0.0
        command[i, 2] = 0.0
        step_phase[i] = 0
        line[i, 4] = 0.0


# The three pose layouts, compiled with the module (no implicit overload build mid-capture).
_VEC = {"base_pos": wp.array[wp.vec3], "base_quat": wp.array[wp.quat]}
_FLT = {"base_pos": wp.array2d[float], "base_quat": wp.array2d[float]}
_TRF = {"base_pos": wp.array[wp.transform], "base_quat": wp.array[wp.transform]}
for _types in (_VEC, _FLT, _TRF):
    wp.overload(command_step, _types)
del _types
