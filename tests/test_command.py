"""Command generator (kernels/command.py): NumPy twin, clamps and rate limit over long random runs,
turning toward a target behind, and reaching targets with an ideal (kinematic) base."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from kresl_warp.config import CommandConfig
from kresl_warp.kernels.command import (
    TARGET_DISTANCE,
    command_params,
    command_reset,
    command_sample_targets,
    command_step,
)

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
        "k_yaw", "yaw_brake", "k_vx", "k_vy")}


def yaw_np(q):
    x, y, z, w = q.T
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def chase_np(px, py, p):
    """Desired (vx, vy, yaw_rate) (N, 3) for targets at (px, py) in the heading frame."""
    d = np.hypot(px, py)
    e = np.arctan2(py, px)
    ae = np.abs(e)
    wz = np.sign(e) * np.minimum.reduce([p["k_yaw"] * ae, np.sqrt(2 * p["yaw_brake"] * ae),
                                         np.full_like(ae, p["yaw_rate_max"])])
    safe = np.where(d > 0, d, 1.0)
    c = np.where(d > 0, np.maximum(px / safe, 0.0), 0.0)
    u = np.minimum(p["k_vx"] * d, p["vx_max"]) * c
    vx = u * c
    vy = np.where(d > 0, np.clip(p["k_vy"] * u * py / safe, -p["vy_max"], p["vy_max"]), 0.0)
    return np.stack([vx, vy, wz], 1)


def rate_limit_np(cur, des, delta):
    diff = des - cur
    return np.where(np.abs(diff) <= delta, des, cur + np.sign(diff) * delta)


def step_np(pos, quat, target, cmd, phase, p):
    """One command_step: returns (cmd, phase, distance, reached)."""
    dx = target[:, 0] - pos[:, 0]
    dy = target[:, 1] - pos[:, 1]
    d = np.hypot(dx, dy)
    yaw = yaw_np(quat)
    px = np.cos(yaw) * dx + np.sin(yaw) * dy
    py = -np.sin(yaw) * dx + np.cos(yaw) * dy
    new = rate_limit_np(cmd, chase_np(px, py, p), p["max_delta"])
    new = np.where((phase == 0)[:, None], new, cmd)
    return new, (phase + 1) % p["decimation"], d, (d <= p["d_min"]).astype(np.int32)


def heading_error_np(pos, yaw, target):
    b = np.arctan2(target[:, 1] - pos[:, 1], target[:, 0] - pos[:, 0])
    return np.arctan2(np.sin(b - yaw), np.cos(b - yaw))


def random_quat(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def yaw_quat(yaw):
    z = np.zeros_like(yaw)
    return np.stack([z, z, np.sin(yaw / 2), np.cos(yaw / 2)], 1)


# ----------------------------------------------------------------------------------------------
# A batch of envs on the device, driven by an ideal holonomic base integrated in NumPy
# ----------------------------------------------------------------------------------------------


class Batch:
    """Device arrays of the command generator for n envs with planar poses kept in NumPy."""

    def __init__(self, n, device, pos, yaw, target=None, cmd=None, seed=0):
        self.n, self.device, self.seed = n, device, seed
        self.params = command_params(CFG, control_dt=DT)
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
        self.distance = wp.zeros(n, dtype=float, device=device)
        self.reached = wp.zeros(n, dtype=wp.int32, device=device)
        self.count = wp.zeros(n, dtype=wp.int32, device=device)
        self.push_pose()

    def push_pose(self):
        p = np.zeros((self.n, 3), np.float32)
        p[:, :2] = self.xy
        self.pos.assign(p)
        self.quat.assign(yaw_quat(self.yaw).astype(np.float32))

    def command_step(self):
        wp.launch(command_step, self.n, device=self.device,
                  inputs=[self.pos, self.quat, self.target, self.params, self.command,
                          self.phase, self.distance, self.reached])

    def sample(self, mask):
        wp.launch(command_sample_targets, self.n, device=self.device,
                  inputs=[self.pos, mask, self.seed, TARGET_DISTANCE[0], TARGET_DISTANCE[1],
                          self.count, self.target])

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
    assert p.yaw_brake == pytest.approx(0.5 * CFG.max_delta * CFG.rate_hz)
    with pytest.raises(ValueError):
        command_params(CommandConfig(rate_hz=30.0), control_dt=DT)


def test_matches_numpy_twin(device):
    rng = np.random.default_rng(0)
    n = 4000
    pos = rng.uniform(-5, 5, (n, 3))
    quat = random_quat(rng, n)
    target = pos[:, :2] + rng.uniform(-4, 4, (n, 2))
    cmd = rng.uniform(-1, 1, (n, 3)) * LIMITS
    phase = rng.integers(0, 10, n).astype(np.int32)
    # Keep clear of the +-pi heading-error cut, where float32 and float64 may pick opposite turns.
    e = heading_error_np(pos, yaw_np(quat), target)
    keep = np.abs(np.abs(e) - math.pi) > 1e-3
    pos, quat, target, cmd, phase = pos[keep], quat[keep], target[keep], cmd[keep], phase[keep]
    n = len(pos)

    params = command_params(CFG, control_dt=DT)

    def arr(a, dtype=float):
        np_dtype = np.float32 if dtype is float else np.int32
        return wp.array(np.asarray(a, np_dtype), dtype=dtype, device=device)

    w_cmd, w_phase = arr(cmd), arr(phase, wp.int32)
    w_d, w_r = wp.zeros(n, dtype=float, device=device), wp.zeros(n, dtype=wp.int32, device=device)
    wp.launch(command_step, n, device=device,
              inputs=[arr(pos), arr(quat), arr(target), params, w_cmd, w_phase, w_d, w_r])
    ref_cmd, ref_phase, ref_d, ref_r = step_np(pos, quat, target, cmd, phase, _p(params))
    np.testing.assert_allclose(w_cmd.numpy(), ref_cmd, atol=1e-5)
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
                          wp.zeros(n, dtype=wp.int32, device=device), d,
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
    wp.launch(command_reset, n, device=device,
              inputs=[wp.array(mask, dtype=wp.int32, device=device), b.command, b.phase])
    after = b.command.numpy().copy()
    np.testing.assert_array_equal(after[mask == 1], 0.0)
    np.testing.assert_array_equal(after[mask == 0], before[mask == 0])
    np.testing.assert_array_equal(b.phase.numpy(), np.where(mask == 1, 0, 5))


def test_clamps_and_rate_limit_random_run(device):
    """6 000 steps in which the base teleports to a random pose with a new random target after
    random holds of 1 to 1 200 steps: the command never leaves its clamps, never moves by more than
    max_delta per update, never changes between updates, and covers the range: vy nears both its
    clamps, vx nears its clamp (it is never negative), the yaw rate nears the braking cap
    sqrt(2 yaw_brake pi) ~ 0.56 rad/s (inside the pi/4 clamp) both ways."""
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
    cap = math.sqrt(2.0 * b.params.yaw_brake * math.pi)
    assert lo[0] >= 0.0 and hi[0] > 0.8 * CFG.vx_max, (lo, hi)
    assert hi[1] > 0.9 * CFG.vy_max and lo[1] < -0.9 * CFG.vy_max, (lo, hi)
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
    for k in range(int(20.0 / DT)):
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
    assert not behind.any(), "still facing away after 20 s"
    assert np.all(closest <= CFG.d_min), "turned, but did not then walk to the target"


def test_velocity_points_at_target(device):
    """Wherever vy is inside its clamp, the desired planar velocity points at the target: its
    angle in the heading frame equals the bearing e = atan2(py, px) (targets within 80 deg of the
    heading, so vx > 0), and its size is min(k_vx d, vx_max) cos e."""
    rng = np.random.default_rng(8)
    n = 2000
    d = rng.uniform(0.6, 20.0, n)
    e = rng.uniform(-np.radians(80), np.radians(80), n)
    target = np.stack([d * np.cos(e), d * np.sin(e)], 1)
    b = Batch(n, device, np.zeros((n, 2)), np.zeros(n), target=target)
    for _ in range(1200):  # 120 updates of at most 0.005: every component settles on its target
        b.command_step()
    cmd = b.command.numpy()
    inside = np.abs(cmd[:, 1]) < 0.99 * CFG.vy_max
    assert inside.sum() > n // 3
    np.testing.assert_allclose(np.arctan2(cmd[inside, 1], cmd[inside, 0]), e[inside], atol=2e-3)
    speed = np.minimum(d, CFG.vx_max) * np.cos(e)
    np.testing.assert_allclose(np.hypot(cmd[inside, 0], cmd[inside, 1]), speed[inside], atol=2e-3)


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


def _time_bounds():
    """Worst-case time to reach a target from rest (T1) and with a carried-over command (T2).

    Every component ramps at most a = max_delta * rate_hz = 0.1 per second; the yaw braking cap
    decelerates at b = yaw_brake = a / 2. Turning the largest heading error pi from rest at a
    then braking at b peaks at r = sqrt(2 pi a b / (a + b)) (< pi/4) and takes r/a + r/b. Until
    the target is within 90 deg of the heading the base does not translate; after that every
    commanded velocity points toward the target. Then it needs vx_max / a to reach full speed and
    (r_max - d_min) / vx_max to cover the rest of the distance at it. A carried-over forward speed
    takes another vx_max / a to bleed off, moving at most vx_max^2 / (2 a) the wrong way, which
    costs vx_max / (2 a) to walk back.
    """
    a = CFG.max_delta * CFG.rate_hz
    b = 0.5 * a
    r = math.sqrt(2.0 * math.pi * a * b / (a + b))
    assert r < CFG.yaw_rate_max
    t_turn = r / a + r / b
    t1 = t_turn + CFG.vx_max / a + (TARGET_DISTANCE[1] - CFG.d_min) / CFG.vx_max + 1.0 / CFG.rate_hz
    t2 = t1 + CFG.vx_max / a + CFG.vx_max / (2.0 * a)
    return t1, t2


def test_reaches_targets_kinematic(device):
    """256 envs with random headings chase 3 consecutive random targets (drawn by
    command_sample_targets) with an ideal base: every one is reached within the derived bound."""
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
    assert vx_top == pytest.approx(CFG.vx_max)  # runs at full speed once lined up
    first = np.array([r[0] for r in reached_at])
    gaps = np.array([np.diff(r[:goals]) for r in reached_at])
    assert first.max() <= t1, (first.max(), t1)
    assert gaps.max() <= t2, (gaps.max(), t2)
    np.testing.assert_array_equal(b.count.numpy() >= goals + 1, True)


def test_sample_targets(device):
    rng = np.random.default_rng(6)
    n = 4000
    pos_np = rng.uniform(-5, 5, (n, 3)).astype(np.float32)
    pos = wp.array(pos_np, dtype=wp.vec3, device=device)
    mask_np = (rng.random(n) < 0.5).astype(np.int32)
    mask = wp.array(mask_np, dtype=wp.int32, device=device)
    old = np.full((n, 2), 123.0, np.float32)

    def draw(seed, count_np):
        target = wp.array(old, dtype=float, device=device)
        count = wp.array(count_np, dtype=wp.int32, device=device)
        wp.launch(command_sample_targets, n, device=device,
                  inputs=[pos, mask, seed, TARGET_DISTANCE[0], TARGET_DISTANCE[1], count, target])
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
    for name in ("command", "phase", "target", "count", "distance", "reached"):
        np.testing.assert_array_equal(getattr(graph, name).numpy(), getattr(eager, name).numpy())
    assert eager.count.numpy().sum() > 0


def _copy_state(dst, src):
    """Copy src's initial device state into dst's (captured) arrays, in place."""
    for name in ("pos", "quat", "target", "command", "phase", "distance", "reached", "count"):
        wp.copy(getattr(dst, name), getattr(src, name))
    return dst
