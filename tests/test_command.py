"""Command generator (kernels/command.py): NumPy twin, clamps and rate limit over long random runs,
turning toward a target behind, and reaching targets with an ideal (kinematic) base."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import warp as wp
from helpers import robot_view

from kresl_warp.config import TARGET_DISTANCE, CommandConfig
from kresl_warp.kernels.command import (
    LINE_WIDTH,
    CommandParams,
    command_params,
    command_reset,
    command_step,
)
from kresl_warp.kernels.targets import UNBOUNDED, target_kernel

DT = 0.005
"""Control step (200 Hz) [s]."""
CFG = CommandConfig()
LIMITS = np.array([CFG.vx_max, CFG.vy_max, CFG.yaw_rate_max])
EPS = 1e-6
"""float32 slack on clamps and rate limit."""


# ----------------------------------------------------------------------------------------------
# NumPy twin (float64)
# ----------------------------------------------------------------------------------------------


def _p(params):
    return {k: getattr(params, k) for k in (
        "decimation", "max_delta", "vx_max", "vy_max", "yaw_rate_max", "d_min",
        "k_yaw", "yaw_brake", "k_vx", "k_vy", "arrive_speed", "arrive_decel", "turn_angle",
        "k_cross", "cross_max", "k_side", "side_max", "side_fade")}


def yaw_np(q):
    x, y, z, w = q.T
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def chase_np(px, py, tx, ty, p, sx=0.0, sy=0.0):
    """Desired (vx, vy, yaw_rate) (N, 3) for targets at (px, py), aim tilts (tx, ty) and side-steps
    (sx, sy), all in the heading frame."""
    d = np.hypot(px, py)
    safe = np.where(d > 0, d, 1.0)
    ax = tx + np.where(d > 0, px / safe, 0.0)
    ay = ty + np.where(d > 0, py / safe, 0.0)
    e = np.arctan2(ay, ax)
    ae = np.abs(e)
    wz = np.sign(e) * np.minimum.reduce([p["k_yaw"] * ae, np.sqrt(2 * p["yaw_brake"] * ae),
                                         np.full_like(ae, p["yaw_rate_max"])])
    brake = np.sqrt(p["arrive_speed"] ** 2 + 2 * p["arrive_decel"] * np.maximum(d - p["d_min"], 0.0))
    u = np.minimum.reduce([p["k_vx"] * d, np.full_like(d, p["vx_max"]), brake])
    u = u * np.clip(1.0 - ae / p["turn_angle"], 0.0, 1.0)
    f = np.clip(1.0 - u / p["side_fade"], 0.0, 1.0) if p["side_fade"] > 0 else 1.0
    vx = np.clip(u * np.cos(e) + f * sx, -p["vx_max"], p["vx_max"])
    vy = np.clip(p["k_vy"] * u * np.sin(e) + f * sy, -p["vy_max"], p["vy_max"])
    return np.stack([vx, vy, wz], 1)


def line_np(xy, target, line):
    """The line after one call: (N, 5) start x, y, target x, y, valid."""
    line = line.copy()
    fresh = line[:, 4] == 0
    moved = ~fresh & np.any(line[:, 2:4] != target, axis=1)
    line[moved, 0:2] = line[moved, 2:4]
    line[fresh, 0:2] = xy[fresh]
    line[:, 2:4] = target
    line[:, 4] = 1.0
    return line


def toward_line_np(xy, line, p, gain="k_cross", limit="cross_max"):
    """World-frame ``clamp(-gain x, +-limit) n`` back onto the line (N, 2): the aim tilt, or with
    ``k_side``/``side_max`` the side-step velocity (the kernel's ``toward_line``)."""
    lvec = line[:, 2:4] - line[:, 0:2]
    length = np.hypot(*lvec.T)
    ok = length >= 1e-6
    n = np.stack([-lvec[:, 1], lvec[:, 0]], 1) / np.where(ok, length, 1.0)[:, None]
    x = np.sum(n * (xy - line[:, 0:2]), axis=1)
    k = np.clip(-p[gain] * x, -p[limit], p[limit])
    return np.where(ok[:, None], k[:, None] * n, 0.0)


def rate_limit_np(cur, des, delta):
    diff = des - cur
    return np.where(np.abs(diff) <= delta, des, cur + np.sign(diff) * delta)


def to_heading_np(v, yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]


def step_np(pos, quat, target, cmd, phase, line, p):
    """One command_step: returns (cmd, phase, line, distance, reached)."""
    xy = pos[:, :2]
    line = line_np(xy, target, line)
    d = np.hypot(*(target - xy).T)
    yaw = yaw_np(quat)
    px, py = to_heading_np(target - xy, yaw)
    tx, ty = to_heading_np(toward_line_np(xy, line, p), yaw)
    sx, sy = to_heading_np(toward_line_np(xy, line, p, "k_side", "side_max"), yaw)
    new = rate_limit_np(cmd, chase_np(px, py, tx, ty, p, sx, sy), p["max_delta"])
    new = np.where((phase == 0)[:, None], new, cmd)
    return new, (phase + 1) % p["decimation"], line, d, (d <= p["d_min"]).astype(np.int32)


P_DEFAULT = _p(command_params(CFG, control_dt=DT))


def heading_error_np(pos, yaw, target):
    b = np.arctan2(target[:, 1] - pos[:, 1], target[:, 0] - pos[:, 0])
    return np.arctan2(np.sin(b - yaw), np.cos(b - yaw))


def random_quat(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def yaw_quat(yaw):
    z = np.zeros_like(yaw)
    return np.stack([z, z, np.sin(yaw / 2), np.cos(yaw / 2)], 1)


def sample_targets(pose_np, mask, seed, count, target, device):
    """The one target sampler (kernels/targets.py) with no arena and no U-turns, as the
    controllers' own chase uses it. ``pose_np``: (n, 7) position + xyzw quaternion."""
    root_tf = wp.array(np.asarray(pose_np, np.float32), dtype=wp.transform, device=device)
    launch_targets(robot_view(root_tf=root_tf), unbounded_arena(len(pose_np), device), mask, seed, count, target)


def unbounded_arena(n, device):
    return wp.array(np.tile(np.array([0.0, 0.0, UNBOUNDED], np.float32), (n, 1)), dtype=wp.vec3, device=device)


def launch_targets(view, arena, mask, seed, count, target):
    """Launch only (no host copies, no allocation), so it can run inside a CUDA graph capture."""
    wp.launch(target_kernel, target.shape[0], device=target.device,
              inputs=[view, mask, seed, TARGET_DISTANCE[0], TARGET_DISTANCE[1], 0.0, 0.0, arena, count, target])


# ----------------------------------------------------------------------------------------------
# A batch of envs on the device, driven by an ideal holonomic base integrated in NumPy
# ----------------------------------------------------------------------------------------------


class Batch:
    """Device arrays of the command generator for n envs with planar poses kept in NumPy."""

    def __init__(self, n, device, pos, yaw, target=None, cmd=None, seed=0, cfg=CFG):
        self.n, self.device, self.seed = n, device, seed
        self.params = command_params(cfg, control_dt=DT)
        self.xy = np.array(pos, np.float64)
        self.yaw = np.array(yaw, np.float64)
        self.pos = wp.zeros((n, 3), dtype=float, device=device)
        self.quat = wp.zeros((n, 4), dtype=float, device=device)
        self.target = wp.zeros((n, 2), dtype=float, device=device)
        if target is not None:
            self.target.assign(np.asarray(target, np.float32))
        self.command = wp.zeros((n, 3), dtype=float, device=device)
        if cmd is not None:
            self.command.assign(np.asarray(cmd, np.float32))
        self.phase = wp.zeros(n, dtype=wp.int32, device=device)
        self.line = wp.zeros((n, LINE_WIDTH), dtype=float, device=device)
        self.distance = wp.zeros(n, dtype=float, device=device)
        self.reached = wp.zeros(n, dtype=wp.int32, device=device)
        self.count = wp.zeros(n, dtype=wp.int32, device=device)
        # the sampler reads the pose as a RobotView of transforms, kept beside pos/quat
        self.root_tf = wp.zeros(n, dtype=wp.transform, device=device)
        self.view, self.arena = robot_view(root_tf=self.root_tf), unbounded_arena(n, device)
        self.push_pose()

    def push_pose(self):
        p = np.zeros((self.n, 3), np.float32)
        p[:, :2] = self.xy
        q = yaw_quat(self.yaw).astype(np.float32)
        self.pos.assign(p)
        self.quat.assign(q)
        self.root_tf.assign(np.concatenate([p, q], axis=1))

    def command_step(self):
        wp.launch(command_step, self.n, device=self.device,
                  inputs=[self.pos, self.quat, self.target, self.params, self.command,
                          self.phase, self.line, self.distance, self.reached])

    def sample(self, mask):
        """New targets where ``mask``, from the pose last pushed (device-side only: capturable)."""
        launch_targets(self.view, self.arena, mask, self.seed, self.count, self.target)

    def integrate(self, cmd):
        """Ideal base: body-frame (vx, vy) and yaw rate applied exactly for one control step."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        self.xy[:, 0] += DT * (c * cmd[:, 0] - s * cmd[:, 1])
        self.xy[:, 1] += DT * (s * cmd[:, 0] + c * cmd[:, 1])
        self.yaw = np.arctan2(np.sin(self.yaw + DT * cmd[:, 2]), np.cos(self.yaw + DT * cmd[:, 2]))
        self.push_pose()


def _check_limits(prev, cmd, update):
    assert np.all(np.abs(cmd) <= LIMITS + EPS), "clamp exceeded"
    step = np.abs(cmd - prev)
    assert np.all(step <= CFG.max_delta + EPS), "rate limit exceeded"
    if not update:
        assert np.all(step == 0.0), "command changed between 20 Hz updates"


# ----------------------------------------------------------------------------------------------
# Tests
# ----------------------------------------------------------------------------------------------


def test_params_from_config():
    p = command_params(CFG, control_dt=DT)
    assert p.decimation == 10
    ramp = CFG.max_delta * CFG.rate_hz  # 0.1 per second
    assert p.yaw_brake == pytest.approx(CFG.yaw_brake * ramp)
    assert p.arrive_decel == pytest.approx(CFG.arrive_decel * ramp)
    q = command_params(CommandConfig(k_cross=0.25, turn_angle=1.0), control_dt=DT)
    assert (q.k_cross, q.turn_angle) == (pytest.approx(0.25), pytest.approx(1.0))
    # every other constant is the config field of its name, whatever its value
    changed = CommandConfig(**{f.name: 1.25 * getattr(CFG, f.name) for f in dataclasses.fields(CFG)
                               if f.name != "rate_hz"})
    r = command_params(changed, control_dt=DT)
    for name in CommandParams.vars:
        if name not in ("decimation", "yaw_brake", "arrive_decel"):
            assert getattr(r, name) == pytest.approx(getattr(changed, name)), name
    assert r.yaw_brake == pytest.approx(changed.yaw_brake * changed.max_delta * changed.rate_hz)
    with pytest.raises(ValueError):
        command_params(CommandConfig(rate_hz=30.0), control_dt=DT)


@pytest.mark.parametrize("cfg", [CFG, CommandConfig(k_side=0.0), CommandConfig(k_side=5.0, side_max=0.15, side_fade=0.0)],
                         ids=["default", "no-side-step", "side-step-unfaded"])
def test_matches_numpy_twin(device, cfg):
    rng = np.random.default_rng(0)
    n = 4000
    pos = rng.uniform(-5, 5, (n, 3))
    quat = random_quat(rng, n)
    target = pos[:, :2] + rng.uniform(-4, 4, (n, 2))
    cmd = rng.uniform(-1, 1, (n, 3)) * LIMITS
    phase = rng.integers(0, 10, n).astype(np.int32)
    # Lines: a third not yet set (after a reset), a third on this target, a third on an old one.
    kind = np.arange(n) % 3
    line = np.zeros((n, LINE_WIDTH))
    line[:, 0:2] = pos[:, :2] + rng.uniform(-3, 3, (n, 2))
    line[:, 2:4] = np.where((kind == 1)[:, None], target, target + rng.uniform(-2, 2, (n, 2)))
    line[:, 4] = (kind != 0).astype(float)
    line = line.astype(np.float32).astype(np.float64)
    target = target.astype(np.float32).astype(np.float64)
    line[kind == 1, 2:4] = target[kind == 1]
    # Keep clear of the +-pi aim cut, where float32 and float64 may pick opposite turns.
    yaw = yaw_np(quat)
    lref = line_np(pos[:, :2], target, line)
    aim = (target - pos[:, :2]) / np.hypot(*(target - pos[:, :2]).T)[:, None] + toward_line_np(pos[:, :2], lref, P_DEFAULT)
    b = np.arctan2(aim[:, 1], aim[:, 0]) - yaw
    e = np.arctan2(np.sin(b), np.cos(b))
    keep = np.abs(np.abs(e) - math.pi) > 1e-3
    pos, quat, target, cmd, phase, line = (a[keep] for a in (pos, quat, target, cmd, phase, line))
    n = len(pos)

    params = command_params(cfg, control_dt=DT)

    def arr(a, dtype=float):
        np_dtype = np.float32 if dtype is float else np.int32
        return wp.array(np.asarray(a, np_dtype), dtype=dtype, device=device)

    w_cmd, w_phase, w_line = arr(cmd), arr(phase, wp.int32), arr(line)
    w_d, w_r = wp.zeros(n, dtype=float, device=device), wp.zeros(n, dtype=wp.int32, device=device)
    wp.launch(command_step, n, device=device,
              inputs=[arr(pos), arr(quat), arr(target), params, w_cmd, w_phase, w_line, w_d, w_r])
    ref_cmd, ref_phase, ref_line, ref_d, ref_r = step_np(pos, quat, target, cmd, phase, line, _p(params))
    np.testing.assert_allclose(w_cmd.numpy(), ref_cmd, atol=1e-5)
    np.testing.assert_allclose(w_line.numpy(), ref_line, atol=1e-5)
    np.testing.assert_array_equal(w_phase.numpy(), ref_phase)
    np.testing.assert_allclose(w_d.numpy(), ref_d, atol=1e-5)
    clear = np.abs(ref_d - CFG.d_min) > 1e-4
    np.testing.assert_array_equal(w_r.numpy()[clear], ref_r[clear])
    assert (ref_phase == 1).sum() > 100 and ref_r.sum() > 10


def test_pose_layouts_agree(device):
    """vec3/quat arrays, strided (N, 3)/(N, 4) float views and wp.transform give the same result."""
    rng = np.random.default_rng(1)
    n = 64
    root = np.zeros((n, 13), np.float32)  # e.g. a torch root state [p, q, v, w]
    root[:, :3] = rng.uniform(-3, 3, (n, 3))
    root[:, 3:7] = random_quat(rng, n)
    target = wp.array(rng.uniform(-3, 3, (n, 2)).astype(np.float32), dtype=float, device=device)
    params = command_params(CFG, control_dt=DT)
    root_wp = wp.array(root, dtype=float, device=device)
    layouts = [
        (root_wp[:, 0:3], root_wp[:, 3:7]),
        (wp.array(root[:, :3], dtype=wp.vec3, device=device),
         wp.array(root[:, 3:7], dtype=wp.quat, device=device)),
    ]
    tf = wp.array(np.ascontiguousarray(root[:, :7]), dtype=wp.transform, device=device)
    layouts.append((tf, tf))
    outs = []
    for pos, quat in layouts:
        cmd = wp.zeros((n, 3), dtype=float, device=device)
        d = wp.zeros(n, dtype=float, device=device)
        wp.launch(command_step, n, device=device,
                  inputs=[pos, quat, target, params, cmd,
                          wp.zeros(n, dtype=wp.int32, device=device),
                          wp.zeros((n, LINE_WIDTH), dtype=float, device=device), d,
                          wp.zeros(n, dtype=wp.int32, device=device)])
        outs.append((cmd.numpy().copy(), d.numpy().copy()))
    assert np.abs(outs[0][0]).max() > 0
    for cmd, d in outs[1:]:
        np.testing.assert_array_equal(cmd, outs[0][0])
        np.testing.assert_array_equal(d, outs[0][1])


def test_updates_at_20hz_and_reset(device):
    rng = np.random.default_rng(2)
    n = 16
    b = Batch(n, device, rng.uniform(-1, 1, (n, 2)), rng.uniform(-3, 3, n),
              target=rng.uniform(-5, 5, (n, 2)))
    changed = []
    prev = b.command.numpy().copy()
    for _ in range(25):
        b.command_step()
        cmd = b.command.numpy().copy()
        changed.append(bool(np.any(cmd != prev)))
        prev = cmd
    assert [k for k, c in enumerate(changed) if c] == [0, 10, 20]
    np.testing.assert_array_equal(b.phase.numpy(), np.full(n, 5))

    mask = np.zeros(n, np.int32)
    mask[::3] = 1
    before = b.command.numpy().copy()
    np.testing.assert_array_equal(b.line.numpy()[:, 4], 1.0)
    wp.launch(command_reset, n, device=device,
              inputs=[wp.array(mask, dtype=wp.int32, device=device), b.command, b.phase, b.line])
    after = b.command.numpy().copy()
    np.testing.assert_array_equal(after[mask == 1], 0.0)
    np.testing.assert_array_equal(after[mask == 0], before[mask == 0])
    np.testing.assert_array_equal(b.phase.numpy(), np.where(mask == 1, 0, 5))
    np.testing.assert_array_equal(b.line.numpy()[:, 4], 1 - mask)  # a reset line restarts at the base


def test_clamps_and_rate_limit_random_run(device):
    """6 000 steps in which the base teleports to a random pose with a new random target after
    random holds of 1 to 1 200 steps: the command never leaves its clamps, never moves by more than
    max_delta per update, never changes between updates, and covers the range: vy nears the most
    the law asks for both ways, vx nears its clamp (it is negative only by the side-step, at most
    side_max, toward a line behind the base), the yaw rate nears min(braking cap sqrt(2 yaw_brake
    pi), pi/4 clamp) both ways."""
    rng = np.random.default_rng(3)
    n = 256
    b = Batch(n, device, np.zeros((n, 2)), np.zeros(n))
    hold = np.zeros(n, int)
    prev = b.command.numpy().copy()
    hi = np.full(3, -np.inf)
    lo = np.full(3, np.inf)
    for k in range(6000):
        jump = hold <= 0
        if jump.any():
            m = int(jump.sum())
            b.xy[jump] = rng.uniform(-10, 10, (m, 2))
            b.yaw[jump] = rng.uniform(-np.pi, np.pi, m)
            tgt = b.target.numpy().copy()
            tgt[jump] = rng.uniform(-10, 10, (m, 2))
            b.target.assign(tgt)
            b.push_pose()
            hold[jump] = rng.integers(1, 1200, m)
        hold -= 1
        b.command_step()
        cmd = b.command.numpy().copy()
        _check_limits(prev, cmd, update=(k % 10 == 0))
        hi = np.maximum(hi, cmd.max(axis=0))
        lo = np.minimum(lo, cmd.min(axis=0))
        prev = cmd
    cap = min(math.sqrt(2.0 * b.params.yaw_brake * math.pi), CFG.yaw_rate_max)
    assert lo[0] >= -CFG.side_max - EPS and hi[0] > 0.8 * CFG.vx_max, (lo, hi)
    # vy's reach is the law's: the speed fades to 0 at turn_angle, so |vy| <= max_e vx_max (1 - e/turn) sin e,
    # plus the side-step
    e = np.linspace(0.0, CFG.turn_angle, 2001)
    vy_top = min(CFG.vy_max, float(np.max(CFG.vx_max * (1 - e / CFG.turn_angle) * np.sin(e))) + CFG.side_max)
    assert hi[1] > 0.9 * vy_top and lo[1] < -0.9 * vy_top, (lo, hi, vy_top)
    assert hi[2] > 0.9 * cap and lo[2] < -0.9 * cap, (lo, hi, cap)


@pytest.mark.parametrize("moving", [False, True])
def test_turns_toward_target_behind(device, moving):
    """Target 3 m straight behind (slightly to either side): the robot yaws the short way, keeps
    its forward speed at zero (from rest) or only bleeds it off (moving) while the target is behind
    its shoulder, and does not back away."""
    rng = np.random.default_rng(4)
    n = 64
    yaw = rng.uniform(-np.pi, np.pi, n)
    offset = rng.uniform(0.05, 0.5, n) * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    bearing = yaw + np.pi - offset  # heading error e0 = pi - offset: sign(e0) = sign(offset)
    target = 3.0 * np.stack([np.cos(bearing), np.sin(bearing)], 1)
    cmd0 = np.tile([CFG.vx_max, 0.0, 0.0], (n, 1)) if moving else None
    b = Batch(n, device, np.zeros((n, 2)), yaw, target=target, cmd=cmd0)
    e0 = heading_error_np(b.xy, b.yaw, target)
    assert np.all(np.sign(e0) == np.sign(offset))
    prev = b.command.numpy().copy()
    d0 = np.hypot(*(target - b.xy).T)
    behind = np.ones(n, bool)
    closest = d0.copy()
    for k in range(int(40.0 / DT)):  # the protocol's time per target
        b.command_step()
        cmd = b.command.numpy().copy()
        _check_limits(prev, cmd, update=(k % 10 == 0))
        # While the target is behind the shoulder: no forward gain, turn the short way.
        e = heading_error_np(b.xy, b.yaw, target)
        behind &= np.abs(e) > np.pi / 2
        if behind.any():
            assert np.all(cmd[behind, 0] <= prev[behind, 0] + EPS)
            if not moving:
                assert np.all(cmd[behind, 0] == 0.0) and np.all(cmd[behind, 1] == 0.0)
            assert np.all(cmd[behind, 2] * np.sign(e0[behind]) >= 0.0)
        prev = cmd
        b.integrate(cmd)
        if not moving:  # from rest it never moves away from the target
            assert np.all(np.hypot(*(target - b.xy).T) <= d0 + 1e-6)
        closest = np.minimum(closest, np.hypot(*(target - b.xy).T))
    assert not behind.any(), "still facing away after 40 s"
    assert np.all(closest <= CFG.d_min), "turned, but did not then walk to the target"


def test_velocity_points_at_target(device):
    """On its line (here from the base's start), the settled planar velocity points at the target:
    its angle in the heading frame equals the bearing e = atan2(py, px), and its size is the
    arrival-braked speed min(k_vx d, vx_max, sqrt(v_a^2 + 2 a (d - d_min))) faded by
    (1 - |e| / turn_angle); beyond turn_angle it is zero (turning in place)."""
    rng = np.random.default_rng(8)
    n = 2000
    d = rng.uniform(0.6, 20.0, n)
    e = rng.uniform(-np.radians(80), np.radians(80), n)
    target = np.stack([d * np.cos(e), d * np.sin(e)], 1)
    b = Batch(n, device, np.zeros((n, 2)), np.zeros(n), target=target)
    for _ in range(1200):  # 120 updates of at most 0.005: every component settles on its target
        b.command_step()
    cmd = b.command.numpy()
    a = CFG.arrive_decel * CFG.max_delta * CFG.rate_hz
    speed = np.minimum.reduce([d, np.full(n, CFG.vx_max), np.sqrt(CFG.arrive_speed ** 2 + 2 * a * (d - CFG.d_min))])
    speed *= np.clip(1 - np.abs(e) / CFG.turn_angle, 0, 1)
    np.testing.assert_allclose(np.hypot(cmd[:, 0], cmd[:, 1]), speed, atol=2e-3)
    moving = speed > 0.02
    assert moving.sum() > n // 3 and (~moving).sum() > n // 4
    np.testing.assert_allclose(np.arctan2(cmd[moving, 1], cmd[moving, 0]), e[moving], atol=2e-2)


def test_arrives_slowly_and_turns_round_tightly(device):
    """U-turns as the courses have them: targets 5 m ahead, back at the start, ahead again, for an
    ideal base. It arrives at each target at about the arrival speed (the braking curve, not the
    0.5 m/s cruise), overshoots the turning point by less than 0.3 m, swings less than 0.2 m off
    the line and walks back on it (within 5 cm at the midpoint)."""
    plan = np.array([[5.0, 0.0], [0.0, 0.0], [5.0, 0.0]])
    n = 1
    b = Batch(n, device, np.zeros((n, 2)), np.zeros(n), target=plan[:1])
    k_target, arrival, xs, ys = 0, [], [], []
    for k in range(int(120.0 / DT)):
        b.command_step()
        if b.reached.numpy()[0]:
            arrival.append(float(np.hypot(*b.command.numpy()[0, :2])))
            k_target += 1
            if k_target == len(plan):
                break
            b.target.assign(plan[k_target:k_target + 1].astype(np.float32))
            b.command_step()
        b.integrate(b.command.numpy().astype(np.float64))
        xs.append(b.xy[0, 0])
        ys.append(b.xy[0, 1])
    assert k_target == len(plan), "did not reach every target"
    xs, ys = np.array(xs), np.array(ys)
    assert max(arrival) <= CFG.arrive_speed + 0.03, arrival
    assert xs.max() - 5.0 < 0.3, xs.max()
    assert np.abs(ys).max() < 0.2, np.abs(ys).max()
    k = int(np.argmax(xs))
    mid = k + int(np.flatnonzero(xs[k:] < 2.5)[0])
    assert abs(ys[mid]) < 0.05, ys[mid]


def test_side_step_holds_the_line_through_a_turn_on_the_spot(device):
    """A base that slides sideways while it turns (its world velocity gains 0.05 m/s along +y per
    rad/s of yaw rate, as a trotting robot's turn on the spot does) walks to a target 5 m ahead and
    back. Without the side-step the turn at the far target carries it off the line (the aim tilt
    needs speed to act, and there is none while it turns); with ``k_side`` it stays within
    ``slide / k_side`` of the line through the turn and is back on it before the start."""
    plan = np.array([[5.0, 0.0], [0.0, 0.0]])
    slide = 0.05
    worst = {}
    for k_side in (0.0, 3.0):
        cfg = dataclasses.replace(CFG, k_side=k_side, side_max=0.15)
        b = Batch(1, device, np.zeros((1, 2)), np.zeros(1), target=plan[:1], cfg=cfg)
        k_target, ys, turned = 0, [], None
        for k in range(int(120.0 / DT)):
            b.command_step()
            if b.reached.numpy()[0]:
                k_target += 1
                if k_target == len(plan):
                    break
                b.target.assign(plan[k_target:k_target + 1].astype(np.float32))
                b.command_step()
                turned = len(ys)
            cmd = b.command.numpy().astype(np.float64)
            b.integrate(cmd)
            b.xy[0, 1] += DT * slide * abs(cmd[0, 2])
            b.push_pose()
            ys.append(b.xy[0, 1])
        assert k_target == len(plan), f"k_side={k_side}: did not reach every target"
        ys = np.abs(np.array(ys[turned:]))
        worst[k_side] = (ys.max(), ys[-1])
    assert worst[0.0][0] > 0.1, worst  # the slide alone: 0.05 m per rad turned, 0.16 m for pi
    assert worst[3.0][0] < slide * CFG.yaw_rate_max / 3.0 + 0.03, worst
    assert worst[3.0][1] < 0.02, worst


@pytest.mark.parametrize("drift", [0.03, -0.05])
def test_cross_track_feedback_holds_the_line(device, drift):
    """A base that crabs sideways (its lateral velocity is the command plus ``drift`` m/s, as a
    policy with a lateral bias does) and a base pushed 0.6 m off its line both walk back onto the
    straight line to a target 20 m ahead: the offset settles within drift / (k_cross v) of it, and
    the pushed one does not swing through the line."""
    n = 2
    b = Batch(n, device, np.zeros((n, 2)), np.zeros(n), target=np.tile([20.0, 0.0], (n, 1)))
    ys = []
    for k in range(int(60.0 / DT)):
        b.command_step()
        if b.reached.numpy().all():
            break
        cmd = b.command.numpy().astype(np.float64)
        cmd[0, 1] += drift
        if k == int(10.0 / DT):
            b.xy[1, 1] += 0.6  # a push
            b.push_pose()
        b.integrate(cmd)
        ys.append(b.xy[:, 1].copy())
    ys = np.array(ys)
    after = int(15.0 / DT)
    bound = abs(drift) / (CFG.k_cross * CFG.vx_max)
    assert np.abs(ys[after:, 0]).max() < 1.5 * bound + 0.01, (np.abs(ys[after:, 0]).max(), bound)
    assert abs(ys[int(20.0 / DT), 1]) < 0.1 and abs(ys[-1, 1]) < 0.03
    # and without swinging through: the side-step fades out at speed (unfaded it overshoots 0.22 m)
    assert ys[int(10.0 / DT):, 1].min() > -0.05, ys[int(10.0 / DT):, 1].min()


@pytest.mark.parametrize("bias", [0.01, -0.02])
def test_straight_path_under_heading_drift(device, bias):
    """A base whose heading drifts (its yaw rate is the command plus ``bias`` rad/s, as a policy
    that ignores small yaw commands does) walks to a target 20 m ahead along the straight line:
    the commanded velocity keeps pointing at the target, so the base is never more than 5 cm off
    the line, although its heading ends several degrees off. (A strafe law that saturates vy for
    any lateral offset of the far target would carry it 1.4 m off at 0.01 rad/s.)"""
    n = 4
    b = Batch(n, device, np.zeros((n, 2)), np.zeros(n), target=np.tile([20.0, 0.0], (n, 1)))
    worst = 0.0
    for k in range(int(60.0 / DT)):
        b.command_step()
        if b.reached.numpy().all():
            break
        cmd = b.command.numpy().astype(np.float64)
        cmd[:, 2] += bias
        b.integrate(cmd)
        worst = max(worst, float(np.abs(b.xy[:, 1]).max()))
    assert b.reached.numpy().all(), "did not reach the target"
    assert abs(np.degrees(b.yaw).mean()) > 0.5  # the heading did drift
    assert worst < 0.05, worst


def _ramps():
    """(a, b, c): the command's ramp rate, the yaw brake's and the arrival brake's decelerations."""
    a = CFG.max_delta * CFG.rate_hz
    return a, CFG.yaw_brake * a, CFG.arrive_decel * a


def _braked_walk_time(distance: float) -> float:
    """Time to cover ``distance`` beyond d_min at the arrival-braking curve's speed (capped at
    vx_max): the integral of dx / min(vx_max, sqrt(v_a^2 + 2 c x)), in closed form."""
    _, _, c = _ramps()
    va, vm = CFG.arrive_speed, CFG.vx_max
    x_cap = (vm * vm - va * va) / (2.0 * c)  # where the curve reaches vx_max
    x = min(distance, x_cap)
    return (math.sqrt(va * va + 2.0 * c * x) - va) / c + max(distance - x_cap, 0.0) / vm


def _time_bounds():
    """Worst-case time to reach a target from rest (T1) and with a carried-over command (T2).

    Every component ramps at most a = max_delta * rate_hz = 0.1 per second; the yaw braking cap
    decelerates at b = yaw_brake a. Turning the largest heading error pi from rest at a then
    braking at b peaks at r = sqrt(2 pi a b / (a + b)) (<= pi/4) and takes r/a + r/b. Until the
    aim is within turn_angle of the heading the base does not translate. Then the speed ramps up
    at a (losing at most vx_max / a against the braking curve) and follows the arrival-braking
    curve over the rest of the distance (:func:`_braked_walk_time`). The aim's cross-track tilt
    bends the path back onto the line from the previous target, which lies within d_min of the
    start: allow 2 d_min more at half the cruise speed. A carried-over command is the arrival
    speed (braked), which takes arrive_speed / a to bleed off and as long again to walk back.
    """
    a, b, _ = _ramps()
    r = min(math.sqrt(2.0 * math.pi * a * b / (a + b)), CFG.yaw_rate_max)
    t_turn = r / a + r / b + (math.pi - r * r / (2 * a) - r * r / (2 * b)) / r
    t_walk = CFG.vx_max / a + _braked_walk_time(TARGET_DISTANCE[1] - CFG.d_min)
    t_line = 2.0 * CFG.d_min / (0.5 * CFG.vx_max)
    t1 = t_turn + t_walk + t_line + 1.0 / CFG.rate_hz
    t2 = t1 + 2.0 * CFG.arrive_speed / a
    return t1, t2


def _peak_speed(distance: float) -> float:
    """Top speed from rest over ``distance`` beyond d_min: ramp up at a, brake at c down to v_a,
    v^2 / 2a + (v^2 - v_a^2) / 2c = distance (capped at vx_max)."""
    a, _, c = _ramps()
    v2 = (distance + CFG.arrive_speed ** 2 / (2 * c)) / (1 / (2 * a) + 1 / (2 * c))
    return min(math.sqrt(v2), CFG.vx_max)


def test_reaches_targets_kinematic(device):
    """256 envs with random headings chase 3 consecutive random targets (drawn by
    the one target sampler) with an ideal base: every one is reached within the derived bound."""
    t1, t2 = _time_bounds()
    rng = np.random.default_rng(5)
    n, goals = 256, 3
    b = Batch(n, device, rng.uniform(-2, 2, (n, 2)), rng.uniform(-np.pi, np.pi, n), seed=11)
    b.sample(wp.ones(n, dtype=wp.int32, device=device))
    d_start = np.hypot(*(b.target.numpy() - b.xy).T)
    assert np.all((d_start >= TARGET_DISTANCE[0] - 1e-4) & (d_start <= TARGET_DISTANCE[1] + 1e-4))

    reached_at = [[] for _ in range(n)]
    vx_top = 0.0
    prev = b.command.numpy().copy()
    k = 0
    while min(len(r) for r in reached_at) < goals:
        t = k * DT
        assert t <= t1 + (goals - 1) * t2, "ran out of time"
        b.command_step()
        reached = b.reached.numpy().copy()
        for i in np.flatnonzero(reached):
            reached_at[i].append(t)
        if reached.any():
            b.sample(b.reached)  # new targets exactly where reached, on the device
        cmd = b.command.numpy().copy()
        _check_limits(prev, cmd, update=(k % 10 == 0))
        vx_top = max(vx_top, float(cmd[:, 0].max()))
        prev = cmd
        b.integrate(cmd)
        k += 1
    # runs up to the top speed the ramps allow on the farthest target once lined up
    assert vx_top == pytest.approx(_peak_speed(TARGET_DISTANCE[1] - CFG.d_min), rel=0.03)
    first = np.array([r[0] for r in reached_at])
    gaps = np.array([np.diff(r[:goals]) for r in reached_at])
    print(f"first {first.max():.1f} s (bound {t1:.1f}), gaps {gaps.max():.1f} s (bound {t2:.1f})")
    assert first.max() <= t1, (first.max(), t1)
    assert gaps.max() <= t2, (gaps.max(), t2)
    np.testing.assert_array_equal(b.count.numpy() >= goals + 1, True)


def test_sample_targets(device):
    rng = np.random.default_rng(6)
    n = 4000
    pos_np = rng.uniform(-5, 5, (n, 3)).astype(np.float32)
    pose = np.concatenate([pos_np, np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))], axis=1)
    mask_np = (rng.random(n) < 0.5).astype(np.int32)
    mask = wp.array(mask_np, dtype=wp.int32, device=device)
    old = np.full((n, 2), 123.0, np.float32)

    def draw(seed, count_np):
        target = wp.array(old, dtype=float, device=device)
        count = wp.array(count_np, dtype=wp.int32, device=device)
        sample_targets(pose, mask, seed, count, target, device)
        return target.numpy().copy(), count.numpy().copy()

    zeros = np.zeros(n, np.int32)
    tgt, count = draw(7, zeros)
    m = mask_np == 1
    np.testing.assert_array_equal(tgt[~m], old[~m])
    np.testing.assert_array_equal(count, mask_np)
    rel = tgt[m] - pos_np[m, :2]
    dist = np.hypot(*rel.T)
    assert dist.min() >= TARGET_DISTANCE[0] - 1e-4 and dist.max() <= TARGET_DISTANCE[1] + 1e-4
    hist, _ = np.histogram(np.arctan2(rel[:, 1], rel[:, 0]), bins=8, range=(-np.pi, np.pi))
    assert np.all(np.abs(hist / hist.mean() - 1.0) < 0.2), hist
    # Deterministic in (seed, env, count); a new count or seed gives a new draw.
    np.testing.assert_array_equal(draw(7, zeros)[0], tgt)
    assert np.all(np.any(draw(7, zeros + 1)[0][m] != tgt[m], axis=1))
    assert np.all(np.any(draw(8, zeros)[0][m] != tgt[m], axis=1))


def test_graph_capture(device):
    """command_step + resampling where reached, captured once and replayed == run eagerly."""
    rng = np.random.default_rng(7)
    n = 32
    pos0, yaw0 = rng.uniform(-1, 1, (n, 2)), rng.uniform(-3, 3, n)
    target0 = pos0 + rng.uniform(-0.6, 0.6, (n, 2))  # some start reached

    def make():
        return Batch(n, device, pos0, yaw0, target=target0, seed=3)

    def step(b):
        b.command_step()
        b.sample(b.reached)

    eager, graph = make(), make()
    step(make())  # load the modules before capture
    with wp.ScopedCapture(device=device) as cap:
        step(graph)
    graph = _copy_state(graph, make())
    for _ in range(25):
        step(eager)
        wp.capture_launch(cap.graph)
    for name in ("command", "phase", "line", "target", "count", "distance", "reached"):
        np.testing.assert_array_equal(getattr(graph, name).numpy(), getattr(eager, name).numpy())
    assert eager.count.numpy().sum() > 0


def _copy_state(dst, src):
    """Copy src's initial device state into dst's (captured) arrays, in place."""
    for name in ("pos", "quat", "root_tf", "target", "command", "phase", "line", "distance", "reached", "count"):
        wp.copy(getattr(dst, name), getattr(src, name))
    return dst


def test_a_command_held_after_the_capture_is_the_one_applied(device):
    """``set_command`` after the control step was captured: the held command is what the gait sees
    from the next step on (the step is captured again without the generator), and ``None`` hands the
    command back to the generator, which moves it from there by at most ``max_delta`` per update."""
    from kresl_warp.config import SimConfig
    from kresl_warp.config import gait as gait_params
    from kresl_warp.pipeline import CommandGait
    from kresl_warp.sim import World

    world = World(SimConfig(num_envs=2, device=device))
    cg = CommandGait(world, gait_params("trot"))
    world.control_hooks.append(cg.launch)
    for _ in range(3):
        world.step()
    held = np.array([[0.3, -0.1, 0.2], [0.0, 0.0, -0.4]], np.float32)
    cg.set_command(held)
    for _ in range(25):  # past two 20 Hz updates of the generator
        world.step()
        np.testing.assert_array_equal(cg.command.numpy(), held)
    cg.set_command(None)
    for _ in range(round(1.0 / (CommandConfig().rate_hz * world.cfg.control_dt))):  # one update at 20 Hz
        world.step()
    moved = np.abs(cg.command.numpy() - held)
    assert 0.0 < moved.max() <= CommandConfig().max_delta + 1e-6
