"""External pushes (issue 4): the random push schedule follows the SPEC distributions, a push of
known force and point changes the robot's angular momentum about its COM by the impulse r x F.

SPEC (training): horizontal pushes at a random trunk point every U[5, 8] s, U[100, 350] N, 0.3 s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp
from scipy import stats

from kresl_warp.config import PushConfig, SimConfig
from kresl_warp.kernels.push import PushState, apply_push_kernel, push_schedule_kernel
from kresl_warp.kernels.state import TrunkState, make_struct
from kresl_warp.sim import TRUNK_HALF, World

SPEC_INTERVAL = (5.0, 8.0)
SPEC_FORCE = (100.0, 350.0)
SPEC_DURATION = 0.3
KS_P = 1e-3
"""Reject a distribution when the KS test's p-value falls below this (a fixed seed: deterministic)."""


def test_push_config_defaults_are_spec():
    c = PushConfig()
    assert c.interval == SPEC_INTERVAL and c.force == SPEC_FORCE and c.duration == SPEC_DURATION
    assert not c.enabled  # pushes are opt-in (training, push sweep)


# -- the schedule, standalone ----------------------------------------------------------------------
def _run_schedule(device: str, n: int, seconds: float, dt: float, disabled_every: int, seed: int = 7):
    """Replay ``push_schedule_kernel`` for ``seconds`` of control steps on ``n`` envs; every env's
    first push is due on the first step. Returns one record per push (env, step, force, point,
    remaining, drawn interval) and the final counters."""
    c = PushConfig()
    enabled = np.ones(n, np.int32)
    enabled[::disabled_every] = 0
    d = device
    en = wp.array(enabled, dtype=wp.int32, device=d)
    next_push = wp.full(n, 0.5 * dt, dtype=float, device=d)
    counter = wp.zeros(n, dtype=wp.int32, device=d)
    force = wp.zeros(n, dtype=wp.vec3, device=d)
    point = wp.zeros(n, dtype=wp.vec3, device=d)
    remaining = wp.zeros(n, dtype=float, device=d)
    push = make_struct(PushState, enabled=en, next_push=next_push, counter=counter, force=force, point=point,
                       remaining=remaining)
    rec = {k: [] for k in ("env", "step", "force", "point", "remaining", "interval")}
    prev = np.zeros(n, np.int32)
    steps = int(round(seconds / dt))
    for k in range(steps):
        wp.launch(
            push_schedule_kernel, dim=n,
            inputs=[seed, dt, float(c.interval[0]), float(c.interval[1]), float(c.force[0]),
                    float(c.force[1]), float(c.duration), wp.vec3(0.0), wp.vec3(*TRUNK_HALF)],
            outputs=[push], device=d,
        )
        cnt = counter.numpy()
        new = np.flatnonzero(cnt != prev)
        if len(new):
            assert np.all(cnt[new] == prev[new] + 1)
            rec["env"].append(new)
            rec["step"].append(np.full(len(new), k))
            rec["force"].append(force.numpy()[new].copy())
            rec["point"].append(point.numpy()[new].copy())
            rec["remaining"].append(remaining.numpy()[new].copy())
            rec["interval"].append(next_push.numpy()[new].copy())
            prev = cnt.copy()
    out = {k: np.concatenate(v) for k, v in rec.items()}
    return out, counter.numpy(), enabled


def test_push_schedule_matches_spec_distributions(device):
    """4000 envs, 17 s of 200 Hz control steps (~12k pushes): KS tests on magnitudes, directions,
    intervals and the point on each face; face shares by area; all horizontal, all 0.3 s."""
    wp.config.log_level = wp.LOG_WARNING
    n, dt, seconds = 4000, 0.005, 17.0
    r, counts, enabled = _run_schedule(device, n, seconds, dt, disabled_every=40)

    # disabled envs are never pushed; every enabled env gets its first push on step 0, then 2 or 3 more
    assert np.all(counts[enabled == 0] == 0)
    assert set(np.unique(counts[enabled == 1])) <= {3, 4} and (counts[enabled == 1] == 3).mean() > 0.5
    assert np.all(np.isin(r["env"], np.flatnonzero(enabled)))
    first = np.full(n, 10**9)
    np.minimum.at(first, r["env"], r["step"])
    assert np.all(first[enabled == 1] == 0)
    m = len(r["env"])
    assert m > 11000

    # duration: every push starts with 0.3 s left
    np.testing.assert_allclose(r["remaining"], SPEC_DURATION, rtol=0, atol=1e-7)

    # magnitude ~ U[100, 350] N, direction horizontal (z = 0) and uniform on the circle
    f = r["force"].astype(np.float64)
    assert np.all(f[:, 2] == 0.0)
    mag = np.linalg.norm(f, axis=1)
    lo, hi = SPEC_FORCE
    assert mag.min() >= lo - 1e-3 and mag.max() <= hi + 1e-3
    assert stats.kstest(mag, "uniform", args=(lo, hi - lo)).pvalue > KS_P
    assert mag.mean() == pytest.approx(0.5 * (lo + hi), abs=4 * (hi - lo) / math.sqrt(12 * m))
    ang = np.arctan2(f[:, 1], f[:, 0])
    assert stats.kstest(ang, "uniform", args=(-math.pi, 2 * math.pi)).pvalue > KS_P
    resultant = abs(np.exp(1j * ang).mean())  # Rayleigh: E[R^2] = 1/m for uniform directions
    assert resultant < 3.0 / math.sqrt(m)
    # magnitude and direction independent (one random stream per push)
    assert abs(np.corrcoef(mag, np.cos(ang))[0, 1]) < 4 / math.sqrt(m)
    assert abs(np.corrcoef(mag, np.sin(ang))[0, 1]) < 4 / math.sqrt(m)
    assert len(np.unique(mag)) > 0.99 * m  # envs and pushes do not repeat each other's draws

    # interval ~ U[5, 8] s as drawn, and the next push comes exactly that many control steps later
    ilo, ihi = SPEC_INTERVAL
    drawn = r["interval"].astype(np.float64)
    assert drawn.min() >= ilo - 1e-4 and drawn.max() <= ihi + 1e-4
    assert stats.kstest(drawn, "uniform", args=(ilo, ihi - ilo)).pvalue > KS_P
    order = np.lexsort((r["step"], r["env"]))
    env, step, drawn = r["env"][order], r["step"][order], drawn[order]
    rank = np.arange(len(env)) - np.searchsorted(env, env)  # push index within its env
    # gaps after an env's first and second push: always inside the 17 s window (a third gap is
    # seen only when it is short, a biased sample)
    same = (env[1:] == env[:-1]) & (rank[:-1] < 2)
    gap_s = (step[1:] - step[:-1])[same] * dt
    expected = np.ceil(drawn[:-1][same] / dt - 1e-3) * dt
    assert len(gap_s) == 2 * enabled.sum()
    np.testing.assert_allclose(gap_s, expected, atol=dt + 1e-9)
    assert gap_s.min() >= ilo - dt and gap_s.max() <= ihi + dt
    assert stats.kstest(gap_s, "uniform", args=(ilo, ihi - ilo)).pvalue > KS_P  # 5 ms steps: CDF off < 0.002
    assert gap_s.mean() == pytest.approx(0.5 * (ilo + ihi), abs=4 * (ihi - ilo) / math.sqrt(12 * len(gap_s)) + dt)

    # point: on the trunk box surface, the face chosen by area, uniform on it
    p = r["point"].astype(np.float64)
    h = np.asarray(TRUNK_HALF, dtype=np.float64)
    u = p / h  # in [-1, 1]^3, one coordinate at +-1
    assert np.all(np.abs(u) <= 1.0 + 1e-6)
    on = np.isclose(np.abs(u), 1.0, atol=1e-6)
    assert np.all(on.sum(axis=1) >= 1)
    face = np.argmax(np.abs(u), axis=1)  # 0: +-x faces, 1: +-y, 2: +-z
    area = np.array([h[1] * h[2], h[0] * h[2], h[0] * h[1]])
    share = area / area.sum()
    for k in range(3):
        frac = np.mean(face == k)
        assert frac == pytest.approx(share[k], abs=4 * math.sqrt(share[k] * (1 - share[k]) / m)), (k, frac)
        on_face = u[face == k]
        sign = on_face[:, k] > 0
        assert sign.mean() == pytest.approx(0.5, abs=4 * 0.5 / math.sqrt(len(sign)))
        for j in range(3):
            if j != k:
                assert stats.kstest(on_face[:, j], "uniform", args=(-1.0, 2.0)).pvalue > KS_P, (k, j)


def test_push_lasts_its_duration(device):
    """``apply_push_kernel`` writes the wrench for round(0.3 s / 1 ms) = 300 substeps, then zero."""
    d = device
    dt = 0.001
    force = wp.array(np.array([[120.0, -50.0, 0.0]], np.float32), dtype=wp.vec3, device=d)
    point = wp.array(np.array([[0.1, 0.0, 0.05]], np.float32), dtype=wp.vec3, device=d)
    remaining = wp.full(1, SPEC_DURATION, dtype=float, device=d)
    trunk = wp.zeros(1, dtype=wp.int32, device=d)
    body_q = wp.array(np.array([[0, 0, 0.3, 0, 0, 0, 1]], np.float32), dtype=wp.transform, device=d)
    com = wp.array(np.array([[0.01, 0.0, 0.0]], np.float32), dtype=wp.vec3, device=d)
    body_f = wp.zeros(1, dtype=wp.spatial_vector, device=d)
    idle = wp.zeros(1, dtype=wp.int32, device=d)  # the schedule's arrays, unused here
    push = make_struct(PushState, enabled=idle, next_push=wp.zeros(1, dtype=float, device=d), counter=idle,
                       force=force, point=point, remaining=remaining)
    trunks = make_struct(TrunkState, body=trunk, body_q=body_q, body_com=com)
    active = []
    for _ in range(400):
        wp.launch(apply_push_kernel, dim=1, inputs=[push, trunks, dt, 1], outputs=[body_f], device=d)
        active.append(np.abs(body_f.numpy()[0]).sum() > 0)
    assert sum(active) == 300 and all(active[:300])
    # the wrench is the force at the point: torque about the COM = (point - com) x force
    remaining.assign(np.array([SPEC_DURATION], np.float32))
    wp.launch(apply_push_kernel, dim=1, inputs=[push, trunks, dt, 1], outputs=[body_f], device=d)
    w = body_f.numpy()[0]
    np.testing.assert_allclose(w[:3], [120.0, -50.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(w[3:], np.cross([0.09, 0.0, 0.05], [120.0, -50.0, 0.0]), rtol=1e-5, atol=1e-6)


def test_world_schedules_pushes_in_its_graph(device):
    """With ``PushConfig(enabled=True)`` the captured control step draws pushes when they are due."""
    wp.config.log_level = wp.LOG_WARNING
    n = 4
    world = World(SimConfig(num_envs=n, device=device, gravity=0.0, init_height=1.0), push=PushConfig(enabled=True))
    first = world.next_push.numpy()
    assert np.all((first >= 5.0) & (first <= 8.0))
    world.step()  # capture; nothing due yet
    assert np.all(world.push_counter.numpy() == 0)
    world.next_push.assign(np.array([0.001, 10.0, 0.001, 10.0], np.float32))  # due now for envs 0 and 2
    world.step()
    assert world.push_counter.numpy().tolist() == [1, 0, 1, 0]
    f = world.push_force.numpy()[[0, 2]]
    assert np.all(f[:, 2] == 0.0)
    assert np.all((np.linalg.norm(f, axis=1) >= 100.0) & (np.linalg.norm(f, axis=1) <= 350.0))
    # one control step of the 0.3 s push has passed (5 substeps of 1 ms)
    np.testing.assert_allclose(world.push_remaining.numpy()[[0, 2]], SPEC_DURATION - 0.005, atol=1e-6)
    nxt = world.next_push.numpy()[[0, 2]]
    assert np.all((nxt >= 5.0) & (nxt <= 8.0))


# -- the angular impulse of a push -----------------------------------------------------------------
def _rot(q_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrices of quaternions (x, y, z, w). Shape: (..., 4) -> (..., 3, 3)."""
    x, y, z, w = (q_xyzw[..., i] for i in range(4))
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _com_and_angular_momentum(world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per robot: system COM (n, 3), linear momentum (n, 3) and angular momentum about the system
    COM (n, 3), from body poses, COM velocities (Newton: body_qd[:3] is the COM's), masses, local
    COM offsets and local inertias about the COM."""
    n = world.num_envs
    bq = world.state_0.body_q.numpy().reshape(n, -1, 7).astype(np.float64)
    bqd = world.state_0.body_qd.numpy().reshape(n, -1, 6).astype(np.float64)
    m = world.model.body_mass.numpy().reshape(n, -1).astype(np.float64)
    com_local = world.model.body_com.numpy().reshape(n, -1, 3).astype(np.float64)
    inertia = world.model.body_inertia.numpy().reshape(n, -1, 3, 3).astype(np.float64)
    R = _rot(bq[..., 3:7])
    c_i = bq[..., :3] + np.einsum("nbij,nbj->nbi", R, com_local)
    v, w = bqd[..., :3], bqd[..., 3:]
    mass = m.sum(axis=1)
    c = (m[..., None] * c_i).sum(axis=1) / mass[:, None]
    p = (m[..., None] * v).sum(axis=1)
    i_world = R @ inertia @ np.swapaxes(R, -1, -2)
    spin = np.einsum("nbij,nbj->nbi", i_world, w)
    orbit = np.cross(c_i - c[:, None, :], m[..., None] * v)
    return c, p, (spin + orbit).sum(axis=1)


def _push_point_world(world: World, point: np.ndarray) -> np.ndarray:
    """World position of the trunk-frame push point per env, (n, 3)."""
    n = world.num_envs
    tf = world.state_0.joint_q.numpy().reshape(n, world.nq_world)[:, :7].astype(np.float64)
    return tf[:, :3] + np.einsum("nij,nj->ni", _rot(tf[:, 3:7]), point)


def test_push_off_com_changes_angular_momentum_by_r_cross_f(device):
    """Gravity off, the robot floating 1 m up (no contacts): a push F at trunk point p for T changes
    the angular momentum about the robot's COM by int (x_p - c) x F dt (= r x F T for the small
    motion here) within 5 %, and the linear momentum by F T."""
    wp.config.log_level = wp.LOG_WARNING
    n = 4
    world = World(SimConfig(num_envs=n, device=device, gravity=0.0, init_height=1.0))
    for _ in range(4):
        world.step()
    _, p0, l0 = _com_and_angular_momentum(world)
    hx, hy, hz = TRUNK_HALF
    point = np.array([[hx, 0.05, 0.03], [-0.1, hy, -0.02], [0.05, -hy, hz], [-hx, -0.06, -hz]], np.float64)
    ang = np.array([0.3, 2.0, -1.2, 4.0])
    force = 20.0 * np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], axis=1)
    force[3, 2] = 12.0  # World.push takes any world-frame force; one with a vertical part
    duration = 0.05  # 50 substeps = 10 control steps; the trunk turns < 1 deg meanwhile
    world.push(force, point, duration=duration)
    c, _, _ = _com_and_angular_momentum(world)
    r_start = r_prev = _push_point_world(world, point) - c
    impulse = np.zeros((n, 3))
    steps = int(round(duration / world.cfg.control_dt))
    for _ in range(steps):  # trapezoid over the control steps of the push
        world.step()
        c, _, _ = _com_and_angular_momentum(world)
        r_now = _push_point_world(world, point) - c
        impulse += 0.5 * np.cross(r_prev + r_now, force) * world.cfg.control_dt
        r_prev = r_now
    assert np.all(world.push_remaining.numpy() < 0.5 * world.dt)  # the push is over
    for _ in range(6):  # free flight: momenta stay put
        world.step()
    _, p1, l1 = _com_and_angular_momentum(world)
    dl = l1 - l0
    rel = np.linalg.norm(dl - impulse, axis=1) / np.linalg.norm(impulse, axis=1)
    assert np.all(rel < 0.05), (rel, dl, impulse)
    # the textbook impulse, r x F T with r from the COM to the point at the start, within 5 % too
    textbook = np.cross(r_start, force) * duration
    rel0 = np.linalg.norm(dl - textbook, axis=1) / np.linalg.norm(textbook, axis=1)
    assert np.all(rel0 < 0.05), (rel0, dl, textbook)
    np.testing.assert_allclose(p1 - p0, force * duration, rtol=0.05, atol=0.05 * 20.0 * duration)
    assert world.blowup_count.numpy().sum() == 0


def test_push_substep_stride_scales_the_impulse(device):
    """``substep_stride=5`` (the force in one physics substep per control step, PyBullet's
    ``applyExternalForce`` called each control step): the linear momentum changes by F T / 5."""
    wp.config.log_level = wp.LOG_WARNING
    n = 2
    world = World(SimConfig(num_envs=n, device=device, gravity=0.0, init_height=1.0),
                  push=PushConfig(substep_stride=5))
    for _ in range(4):
        world.step()
    _, p0, _ = _com_and_angular_momentum(world)
    force = np.array([[30.0, 0.0, 0.0], [0.0, -20.0, 0.0]])
    duration = 0.05
    world.push(force, None, duration=duration)
    for _ in range(int(round(duration / world.cfg.control_dt)) + 4):
        world.step()
    _, p1, _ = _com_and_angular_momentum(world)
    np.testing.assert_allclose(p1 - p0, force * duration / 5, rtol=0.03, atol=0.03 * 30.0 * duration / 5)
