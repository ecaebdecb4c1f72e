"""Residual environment (kresl_warp/envs) and its reward kernel (kernels/reward.py).

The reward kernel against a NumPy twin; spawn and target draws on the training mix; the env on
the CPU (and CUDA when torch has it) with the stand-in kernel: the first observation, the
residual path (clip -> low-pass -> + kernel -> IK), falls, reached targets, time-outs and
blow-ups, reproducible resets.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import warp as wp
from conftest import DEVICES
from helpers import robot_view

from kresl_warp.errors import BadInput
from kresl_warp.config import STAND_Q, SimConfig
from kresl_warp.envs import OBS_DIM, NominalPrior, ResidualEnvConfig, RewardConfig, check_prior, load_prior, obs_slices
from kresl_warp.envs import episode as ep
from kresl_warp.kernels import targets as tg
from kresl_warp.kernels.reward import NUM_TERMS, TERM_NAMES, reward_kernel, reward_params
from kresl_warp.kernels.state import StartPose, make_struct

# ----------------------------------------------------------------------------------------------
# NumPy twin of the reward
# ----------------------------------------------------------------------------------------------


def rotation_np(quat: np.ndarray) -> np.ndarray:
    """(N, 4) xyzw -> (N, 3, 3) body-to-world rotation matrices."""
    x, y, z, w = (quat[:, k] for k in range(4))
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def reward_np(quat, lin, ang, command, distance, fall, reached, cfg: RewardConfig) -> np.ndarray:
    """Weighted terms (N, 7) from rotation matrices (Euler angles read off R, not the quaternion)."""
    r = rotation_np(quat.astype(np.float64))
    yaw = np.arctan2(r[:, 1, 0], r[:, 0, 0])
    pitch = -np.arcsin(np.clip(r[:, 2, 0], -1, 1))
    roll = np.arctan2(r[:, 2, 1], r[:, 2, 2])
    c, s = np.cos(yaw), np.sin(yaw)
    vx = c * lin[:, 0] + s * lin[:, 1]
    vy = -s * lin[:, 0] + c * lin[:, 1]
    g = np.einsum("nji,j->ni", r, np.array([0.0, 0.0, -1.0]))  # R^T (0, 0, -1)

    def rbf(err2, wq):
        return wq[0] * np.exp(-err2 * wq[1])

    return np.stack([
        rbf((command[:, 0] - vx) ** 2 + (command[:, 1] - vy) ** 2, cfg.lin_vel),
        rbf((command[:, 2] - ang[:, 2]) ** 2, cfg.ang_vel),
        rbf(((g - [0.0, 0.0, -1.0]) ** 2).sum(1), cfg.upright),
        rbf(distance**2, cfg.distance),
        rbf(pitch**2 + roll**2, cfg.roll_pitch),
        np.where(fall != 0, cfg.fall_penalty, 0.0),
        np.where(reached != 0, cfg.target_bonus, 0.0),
    ], 1)


def _launch_reward(device, quat, pos, lin, ang, command, distance, fall, reached, cfg=None):
    n = len(quat)
    tf = wp.array(np.concatenate([pos, quat], 1).astype(np.float32), dtype=wp.transform, device=device)
    vel = wp.array(np.concatenate([lin, ang], 1).astype(np.float32), dtype=wp.spatial_vector, device=device)
    _, out = ep.episode_state(n, device)
    out.distance.assign(distance.astype(np.float32))
    out.fall.assign(fall.astype(np.int32))
    out.reached.assign(reached.astype(np.int32))
    wp.launch(
        reward_kernel, dim=n, device=device,
        inputs=[robot_view(root_tf=tf, root_vel=vel), wp.array(command.astype(np.float32), dtype=float, device=device),
                reward_params(cfg)],
        outputs=[out],
    )
    return out.terms.numpy(), out.reward.numpy()


def test_reward_matches_numpy(device):
    rng = np.random.default_rng(0)
    n = 512
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    quat[:n // 2, :2] *= 0.2  # half of them near upright, where the RBFs are not flat
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    lin = rng.normal(scale=0.4, size=(n, 3))
    ang = rng.normal(scale=0.6, size=(n, 3))
    command = rng.uniform([-0.5, -0.2, -0.785], [0.5, 0.2, 0.785], size=(n, 3))
    distance = rng.uniform(0.0, 4.0, n)
    fall = rng.random(n) < 0.1
    reached = rng.random(n) < 0.1
    terms, reward = _launch_reward(device, quat, rng.normal(size=(n, 3)), lin, ang, command, distance, fall, reached)
    ref = reward_np(quat, lin, ang, command, distance, fall, reached, RewardConfig())
    np.testing.assert_allclose(terms, ref, rtol=2e-4, atol=2e-6)
    np.testing.assert_allclose(reward, ref.sum(1), rtol=2e-4, atol=1e-5)


def test_reward_upright_at_rest_on_target_is_the_weight_sum(device):
    """Every RBF at its peak: reward = 0.0076 + 0.0264 + 0.0298 + 0.0169 + 0.0298; plus the
    fall penalty and target bonus when flagged."""
    quat = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, math.sin(0.6), math.cos(0.6)]])  # yaw does not matter
    z3 = np.zeros((2, 3))
    terms, reward = _launch_reward(device, quat, z3, z3, z3, z3, np.zeros(2), np.array([0, 1]), np.array([0, 1]))
    assert reward[0] == pytest.approx(0.1105, abs=1e-6)
    assert reward[1] == pytest.approx(0.1105 - 19.8 + 8.75, abs=1e-5)
    assert TERM_NAMES[5:] == ("fall", "target") and terms[1, 5] == pytest.approx(-19.8) and terms[1, 6] == 8.75


def test_reward_velocity_term_uses_the_heading_frame(device):
    """Walking at the commanded velocity along a rotated heading scores the velocity peak."""
    yaw = 1.1
    quat = np.array([[0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]])
    lin = np.array([[0.4 * math.cos(yaw) - 0.1 * math.sin(yaw), 0.4 * math.sin(yaw) + 0.1 * math.cos(yaw), 0.0]])
    command = np.array([[0.4, 0.1, 0.3]])
    ang = np.array([[0.0, 0.0, 0.3]])
    terms, _ = _launch_reward(device, quat, np.zeros((1, 3)), lin, ang, command, np.ones(1), np.zeros(1), np.zeros(1))
    assert terms[0, 0] == pytest.approx(0.0076, rel=1e-5)
    assert terms[0, 1] == pytest.approx(0.0264, rel=1e-5)


# ----------------------------------------------------------------------------------------------
# Observation layout, prior, spawn plan
# ----------------------------------------------------------------------------------------------


def test_observation_layout_is_the_spec_order():
    s = obs_slices()
    assert OBS_DIM == 54
    assert list(s) == ["base_lin_vel", "base_ang_vel", "v_cmd", "yaw_cmd", "q", "qd", "com", "pitch", "roll",
                       "foot_contact", "residual"]
    assert s["q"] == slice(9, 21) and s["residual"] == slice(42, 54)


@pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")
def test_nominal_prior_and_kernel_checkpoints(tmp_path, monkeypatch, kernel_file, stand_feet):
    """NominalPrior steps in place; load_prior reads fit-kernel checkpoints and refuses the rest."""
    prior = NominalPrior()
    n = 5
    phase = torch.tensor([[0.5, 1.5, 1.5, 0.5]]).repeat(n, 1)
    args = (torch.zeros(n, 2), torch.zeros(n), phase, torch.full((n,), 0.1), torch.full((n,), 0.24))
    out = prior(*args)
    assert out.shape == (n, 12)
    z = out.reshape(n, 4, 3)[0, :, 2]
    assert z[1] - z[0] == pytest.approx(0.1, abs=1e-6)  # mid-swing feet lifted by the step height

    feet = stand_feet
    loaded = load_prior(kernel_file, "cpu")
    assert not loaded.training and not any(p.requires_grad for p in loaded.parameters())
    with torch.no_grad():
        torch.testing.assert_close(loaded(*args), feet.expand(n, 12))
    stance = prior(torch.zeros(1, 2), torch.zeros(1), torch.full((1, 4), 0.5), torch.zeros(1), torch.zeros(1))
    torch.testing.assert_close(stance[0], feet)  # the checkpoint stands where NominalPrior does

    script = tmp_path / "script.pt"
    torch.jit.script(prior).save(str(script))
    def no_jit_load(*a, **k):
        raise AssertionError("torch.jit.load must not be called on a user file")

    monkeypatch.setattr(torch.jit, "load", no_jit_load)
    with pytest.raises(BadInput, match="is not a kresl kernel checkpoint .*TorchScript") as info:
        load_prior(script, "cpu")
    assert "\n" not in str(info.value)
    with pytest.raises(BadInput, match="not found"):
        load_prior(tmp_path / "missing.pt", "cpu")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(BadInput):
        load_prior(tmp_path / "junk.pt", "cpu")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(BadInput, match="not a kresl kernel checkpoint"):
        load_prior(tmp_path / "foreign.pt", "cpu")
    with pytest.raises(BadInput, match=r"\(B, 12\)"):
        check_prior(lambda v, y, p, s, r: torch.zeros(v.shape[0], 3), "cpu")


def test_spawn_and_targets_on_the_training_mix(device):
    """75% of episodes start on a bumps tile, every start is a tile centre with a random heading,
    and targets lie 2.5-4 m away inside the start tile (less the margin)."""
    from kresl_warp.terrains.training_mix import BUMPS, TrainingMix, TrainingMixParams

    mix = TrainingMix(TrainingMixParams(tiles_x=4, tiles_y=4, tile_size=8.0))
    plan = ep.SpawnPlan.for_terrain(mix, margin=0.5)
    assert plan.arena_half == 3.5 and plan.frac_a == 0.75
    n = 4000
    spawn = plan.to_device(device)
    ones = wp.ones(n, dtype=wp.int32, device=device)
    episode, _ = ep.episode_state(n, device)
    index = episode.episode_index
    pos = wp.zeros(n, dtype=wp.vec3, device=device)
    yaw = wp.zeros(n, dtype=float, device=device)
    arena = wp.zeros(n, dtype=wp.vec3, device=device)
    wp.launch(ep.respawn_kernel, dim=n, device=device, inputs=[ones, 7, spawn, 0.3],
              outputs=[episode, make_struct(StartPose, pos=pos, yaw=yaw), arena])
    p = pos.numpy()
    tile = mix.tile_of(p[:, :2])
    np.testing.assert_allclose(p[:, :2], mix.tile_centres[tile, :2], atol=1e-4)
    np.testing.assert_allclose(p[:, 2], mix.tile_centres[tile, 2] + 0.3, atol=1e-5)
    bumps = np.mean(mix.tile_kinds[tile] == BUMPS)
    assert abs(bumps - 0.75) < 0.03, bumps
    y = yaw.numpy()
    assert y.min() >= -math.pi and y.max() <= math.pi and y.std() > 1.5
    assert index.numpy().tolist() == [1] * n

    # robots anywhere in their tile (corners included) get targets inside it
    rng = np.random.default_rng(0)
    robot = p.copy()
    robot[:, :2] += rng.uniform(-3.5, 3.5, size=(n, 2))
    tf = np.zeros((n, 7), np.float32)
    tf[:, :3] = robot
    tf[:, 6] = 1.0
    target = wp.zeros((n, 2), dtype=float, device=device)
    count = wp.zeros(n, dtype=wp.int32, device=device)
    wp.launch(tg.target_kernel, dim=n, device=device,
              inputs=[robot_view(root_tf=wp.array(tf, dtype=wp.transform, device=device)), ones, 3, 2.5, 4.0, 0.0,
                      0.5, arena],
              outputs=[count, target])
    t = target.numpy()
    a = arena.numpy()
    assert np.all(np.abs(t - a[:, :2]) <= 3.5 + 1e-4)
    d = np.linalg.norm(t - robot[:, :2], axis=1)
    assert d.min() >= 2.5 - 1e-4 and d.max() <= 4.0 + 1e-4


def test_uturn_targets_lie_behind(device):
    """With ``uturn_prob`` p, about a fraction p of the new targets lie behind the trunk within the
    spread of straight back (the rest uniform, of which spread/pi more land there too)."""
    n, p, spread = 4000, 0.5, 0.5
    rng = np.random.default_rng(1)
    yaw = rng.uniform(-math.pi, math.pi, n)
    tf = np.zeros((n, 7), np.float32)
    tf[:, 5], tf[:, 6] = np.sin(yaw / 2), np.cos(yaw / 2)
    arena = wp.array(np.tile([0.0, 0.0, 1e6], (n, 1)).astype(np.float32), dtype=wp.vec3, device=device)
    target = wp.zeros((n, 2), dtype=float, device=device)
    wp.launch(tg.target_kernel, dim=n, device=device,
              inputs=[robot_view(root_tf=wp.array(tf, dtype=wp.transform, device=device)),
                      wp.ones(n, dtype=wp.int32, device=device), 5, 2.5, 4.0, p, spread, arena],
              outputs=[wp.zeros(n, dtype=wp.int32, device=device), target])
    t = target.numpy()
    bearing = np.arctan2(t[:, 1], t[:, 0]) - yaw
    off_back = np.abs(np.arctan2(np.sin(bearing - math.pi), np.cos(bearing - math.pi)))
    behind = np.mean(off_back <= spread + 1e-4)
    expected = p + (1 - p) * spread / math.pi
    assert abs(behind - expected) < 0.03, (behind, expected)
    d = np.hypot(t[:, 0], t[:, 1])
    assert d.min() >= 2.5 - 1e-4 and d.max() <= 4.0 + 1e-4


def test_flat_plan_is_unbounded():
    plan = ep.SpawnPlan.for_terrain(None)
    assert plan.points.shape == (1, 3) and plan.arena_half == ep.UNBOUNDED


# ----------------------------------------------------------------------------------------------
# The environment
# ----------------------------------------------------------------------------------------------

N = 8


@pytest.fixture(scope="module", params=DEVICES)
def env(request):
    device = request.param
    if device.startswith("cuda") and not torch.cuda.is_available():
        pytest.skip("torch has no CUDA here")
    from kresl_warp.envs.residual import ResidualEnv

    cfg = ResidualEnvConfig(sim=SimConfig(num_envs=N, device=device), terrain="flat", seed=3)
    return ResidualEnv(cfg, NominalPrior().to(str(wp.device_to_torch(device))))


def _zeros(env):
    return torch.zeros(env.num_envs, 12, device=env.device)


def _set_root(env, k: int, pos=None, quat=None, nan=False):
    w = env.world
    q = w.state_0.joint_q.numpy().reshape(env.num_envs, -1)
    if pos is not None:
        q[k, 0:3] = pos
    if quat is not None:
        q[k, 3:7] = quat
    if nan:
        q[k, 8] = np.nan
    w.state_0.joint_q.assign(q.ravel())


def test_env_is_captured_and_spec_sized(env):
    assert env.num_actions == 12 and env.num_obs == 54
    assert env.max_episode_length == 12000  # 60 s at 200 Hz
    assert env.env_cfg.push.enabled and env.world.push_enabled.numpy().all()
    assert env.world.graph is not None and (env._post.graph() is not None) == env.world.cfg.use_graph


def test_first_observation(env):
    obs = env.reset()["policy"].cpu().numpy()
    s = obs_slices()
    assert obs.shape == (N, 54) and np.isfinite(obs).all()
    np.testing.assert_allclose(obs[:, s["q"]], np.tile(STAND_Q, (N, 4)), atol=1e-6)
    np.testing.assert_allclose(obs[:, s["base_lin_vel"]], 0.0, atol=1e-6)
    np.testing.assert_allclose(obs[:, s["com"]], np.tile([0.0, 0.0, 0.4 * math.cos(0.9)], (N, 1)), atol=1e-5)
    assert (obs[:, s["foot_contact"]] == 0).all() and (obs[:, s["residual"]] == 0).all()
    # the command generator took its first step toward the target: |change| <= 0.005
    assert np.all(np.abs(obs[:, s["v_cmd"]]) <= 0.005 + 1e-7) and np.all(np.abs(obs[:, s["yaw_cmd"]]) <= 0.005 + 1e-7)
    d = np.linalg.norm(env.target.numpy() - env.world.numpy_state()["root_pos"][:, :2], axis=1)
    assert d.min() >= 2.5 - 1e-4 and d.max() <= 4.0 + 1e-4


def test_reset_is_reproducible(env):
    env.reset()
    first = (env.target.numpy().copy(), env.world.reset_yaw.numpy().copy())
    for _ in range(3):
        env.step(_zeros(env))
    env.reset()
    np.testing.assert_array_equal(env.target.numpy(), first[0])
    np.testing.assert_array_equal(env.world.reset_yaw.numpy(), first[1])
    assert np.unique(first[1]).size == N  # every env its own heading


def test_residual_is_clipped_filtered_added_and_solved(env):
    from kresl_warp.kinematics import joint_angles

    env.reset()
    a = torch.zeros(N, 12, device=env.device)
    a[:, 0:4] = 0.5  # 2.5 cm
    a[:, 4:8] = 10.0  # clipped to +5 cm
    a[:, 8] = float("nan")  # ignored
    a[:, 9:12] = -10.0  # clipped to -5 cm
    expect_r = np.array([0.025] * 4 + [0.05] * 4 + [0.0] + [-0.05] * 3)
    for k in range(1, 4):
        kernel = env.prior_feet.numpy().copy()  # evaluated for this step at the end of the last one
        obs, rew, done, _ = env.step(a)
        assert not done.any()
        r = expect_r * (1.0 - 0.9**k)
        np.testing.assert_allclose(env.r_lpf.numpy(), np.tile(r, (N, 1)), atol=1e-6)
        np.testing.assert_allclose(obs["policy"][:, 42:54].cpu().numpy(), np.tile(r, (N, 1)), atol=1e-6)
    feet = env.feet.numpy()
    np.testing.assert_allclose(feet, kernel + env.r_lpf.numpy(), atol=1e-6)
    q, _ = joint_angles(feet)
    np.testing.assert_allclose(env.world.q_target.numpy(), q.reshape(N, 12), atol=1e-5)


def test_walks_without_falling_and_rewards_are_bounded(env):
    env.reset()
    total = torch.zeros(N, device=env.device)
    for _ in range(150):
        obs, rew, done, extras = env.step(_zeros(env))
        total += rew
        assert not done.any()
    assert torch.isfinite(obs["policy"]).all()
    per_step = (total / 150).cpu().numpy()
    assert np.all(per_step > 0.02) and np.all(per_step <= 0.1105 + 1e-6)
    s = env.pop_stats()
    assert s["steps"] == 150 * N and s["episodes"] == 0
    assert s["reward"] == pytest.approx(float(total.sum()), rel=1e-4)
    assert s["reward"] == pytest.approx(sum(s[t] for t in TERM_NAMES), rel=1e-4)


def test_fall_is_penalised_and_reset(env):
    env.reset()
    for _ in range(20):
        env.step(_zeros(env))
    env.pop_stats()
    _set_root(env, 2, quat=[1.0, 0.0, 0.0, 0.0])  # upside down
    obs, rew, done, extras = env.step(_zeros(env))
    assert done.cpu().tolist() == [0, 0, 1, 0, 0, 0, 0, 0]
    assert extras["time_outs"].sum() == 0
    assert env.fall.numpy()[2] == 1 and env.terms.numpy()[2, 5] == pytest.approx(-19.8)
    assert float(rew[2]) < -19.0
    assert env.episode_step.numpy()[2] == 0 and env.episode_step.numpy()[0] == 21
    state = env.world.numpy_state()
    assert state["root_pos"][2, 2] == pytest.approx(0.30, abs=1e-6)  # back at its new start
    np.testing.assert_allclose(obs["policy"][2, 9:21].cpu().numpy(), np.tile(STAND_Q, 4), atol=1e-6)
    s = env.pop_stats()
    assert (s["episodes"], s["falls"], s["successes"], s["timeouts"]) == (1, 1, 0, 0)


def test_reached_target_pays_and_is_redrawn(env):
    env.reset()
    env.step(_zeros(env))
    env.pop_stats()
    xy = env.world.numpy_state()["root_pos"][:, :2]
    t = env.target.numpy()
    t[3] = xy[3]
    env.target.assign(t)
    obs, rew, done, _ = env.step(_zeros(env))
    assert env.reached.numpy().tolist() == [0, 0, 0, 1, 0, 0, 0, 0]
    assert env.terms.numpy()[3, 6] == 8.75 and float(rew[3]) > 8.75
    assert not done.any()
    d = np.linalg.norm(env.target.numpy()[3] - env.world.numpy_state()["root_pos"][3, :2])
    assert 2.5 - 1e-3 <= d <= 4.0 + 1e-3
    assert env.targets_reached.numpy()[3] == 1
    assert env.pop_stats()["target"] == pytest.approx(8.75)


def test_time_out_and_blow_up_truncate(env):
    env.reset()
    env.step(_zeros(env))
    env.pop_stats()
    steps = env.episode_step.numpy()
    steps[4] = env.max_episode_length - 1
    env.episode_step.assign(steps)
    _set_root(env, 5, nan=True)
    obs, rew, done, extras = env.step(_zeros(env))
    assert done.cpu().tolist() == [0, 0, 0, 0, 1, 1, 0, 0]
    assert extras["time_outs"].cpu().tolist() == [0, 0, 0, 0, 1, 1, 0, 0]
    assert env.fall.numpy().sum() == 0
    assert float(rew[5]) == 0.0 and float(rew[4]) > 0.0
    assert torch.isfinite(obs["policy"]).all()
    s = env.pop_stats()
    assert (s["episodes"], s["timeouts"], s["blowups"], s["falls"]) == (2, 1, 1, 0)


def test_episode_length_buf_is_writable(env):
    env.reset()
    env.episode_length_buf = torch.arange(N, dtype=torch.int32)
    assert env.episode_step.numpy().tolist() == list(range(N))
    env.reset()
    assert env.episode_length_buf.sum() == 0


def test_fall_height_is_measured_against_the_feet():
    """A robot standing 0.5 m below where its episode started (a plate tilted away, a step down)
    has not fallen; one whose trunk sits at its feet's height (legs folded up beside it) has, at
    the same trunk height and orientation."""
    import warp as wp

    from kresl_warp.config import STAND_Q
    from kresl_warp.envs import episode as ep
    from kresl_warp.envs.config import FallConfig

    f = FallConfig()
    stand = np.tile(np.asarray(STAND_Q, np.float32), 4)
    folded = np.tile(np.array([0.0, np.pi / 2, -0.3], np.float32), 4)  # thighs horizontal: feet at hip height
    q = wp.array(np.stack([stand, folded]), dtype=float, device="cpu")
    tf = wp.array([wp.transform(wp.vec3(0.0, 0.0, -0.25), wp.quat_identity())] * 2, dtype=wp.transform, device="cpu")
    zeros = wp.zeros(2, dtype=wp.int32, device="cpu")
    target = wp.array(np.full((2, 2), 5.0, np.float32), dtype=float, device="cpu")
    episode, outcome = ep.episode_state(2, "cpu")
    wp.launch(ep.termination_kernel, dim=2,
              inputs=[robot_view(root_tf=tf, joint_pos=q), zeros, zeros, target, 0.5, f.min_height,
                      float(np.cos(np.radians(f.max_tilt_deg))), f.contact_steps, 1000],
              outputs=[episode, outcome], device="cpu")
    assert list(outcome.fall.numpy()) == [0, 1]


def episode_stats_np(done, fall, timeout, blown_up, reached, episode_step, terms, reward, targets_reached):
    """NumPy twin of ``episode_stats_kernel`` on zeroed sums: ``(stats by STAT_NAMES column,
    terms, reward, targets_reached, need_target)`` after one step."""
    terms, reward = terms.copy(), reward.copy()
    terms[blown_up != 0] = 0.0
    reward[blown_up != 0] = 0.0
    n = targets_reached + reached
    end = done != 0
    col = {
        "steps": np.ones(len(done)),
        "reward": reward,
        **{name: terms[:, k] for k, name in enumerate(TERM_NAMES)},
        "episodes": end * 1.0,
        "successes": end & (n > 2) & (fall == 0) & (blown_up == 0),
        "falls": end * fall,
        "timeouts": end * (blown_up == 0) * timeout,
        "blowups": end & (blown_up != 0),
        "episode_targets": end * n,
        "episode_steps": end * episode_step,
    }
    stats = np.stack([np.asarray(col[name], np.float64) for name in ep.STAT_NAMES], 1)
    return stats, terms, reward, n, ((reached != 0) | end).astype(np.int32)


def test_episode_stats_match_numpy(device):
    """Every statistics column is written where STAT_NAMES names it (the kernel indexes columns by
    name), blown-up steps pay nothing, success needs three targets and no fall."""
    rng = np.random.default_rng(3)
    n = 256
    done = (rng.random(n) < 0.5).astype(np.int32)
    fall = done * (rng.random(n) < 0.4).astype(np.int32)
    blown_up = done * (1 - fall) * (rng.random(n) < 0.3).astype(np.int32)
    timeout = done * (1 - fall)
    reached = (rng.random(n) < 0.3).astype(np.int32)
    episode_step = rng.integers(1, 12000, n).astype(np.int32)
    targets_reached = rng.integers(0, 5, n).astype(np.int32)
    terms = rng.normal(size=(n, NUM_TERMS)).astype(np.float32)
    reward = terms.sum(1).astype(np.float32)
    i32 = lambda a: wp.array(a, dtype=wp.int32, device=device)  # noqa: E731
    f32 = lambda a: wp.array(a, dtype=float, device=device)  # noqa: E731
    episode, outcome = ep.episode_state(n, device)
    episode.episode_step, episode.targets_reached = i32(episode_step), i32(targets_reached)
    outcome.done, outcome.fall, outcome.timeout, outcome.reached = i32(done), i32(fall), i32(timeout), i32(reached)
    outcome.terms, outcome.reward = f32(terms), f32(reward)
    terms_w, reward_w, tr_w, need = outcome.terms, outcome.reward, episode.targets_reached, outcome.need_target
    stats = wp.zeros((n, ep.NUM_STATS), dtype=float, device=device)
    wp.launch(ep.episode_stats_kernel, dim=n, device=device, inputs=[i32(blown_up)],
              outputs=[episode, outcome, stats])
    ref = episode_stats_np(done, fall, timeout, blown_up, reached, episode_step, terms, reward, targets_reached)
    assert ep.STAT_NAMES[2:2 + NUM_TERMS] == TERM_NAMES
    np.testing.assert_allclose(stats.numpy(), ref[0], rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(terms_w.numpy(), ref[1])
    np.testing.assert_array_equal(reward_w.numpy(), ref[2])
    np.testing.assert_array_equal(tr_w.numpy(), ref[3])
    np.testing.assert_array_equal(need.numpy(), ref[4])
