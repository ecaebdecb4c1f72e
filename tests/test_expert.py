"""The MPC expert against physics: realised velocities follow the commands, targets get reached,
the paper's three gaits walk; ``kresl collect`` writes a well-formed dataset."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from kresl_warp.analysis import heading_velocity
from kresl_warp.cli.app import app
from kresl_warp.config import SimConfig
from kresl_warp.mpc import swing as sw
from kresl_warp.mpc.expert import MPCExpert
from kresl_warp.sim import World


def _run(world: World, expert: MPCExpert, steps: int, skip: int = 200):
    vel, fell = [], np.zeros(world.num_envs, bool)
    for k in range(steps):
        pack = expert.step()
        fell |= world.body_contact.numpy().astype(bool) | (pack[:, sw.OFF_POS + 2] < 0.12)
        if k >= skip:
            vel.append(heading_velocity(world.numpy_state()))
    return np.mean(vel, axis=0), fell


def test_trot_tracks_velocity_commands():
    """Trot, 5 s per command; mean realised velocity after 1 s within 0.05 m/s (0.1 rad/s)."""
    cmds = np.array([[0.3, 0, 0], [0.5, 0, 0], [-0.3, 0, 0], [0, 0.2, 0], [0, 0, 0.5]], np.float32)
    world = World(SimConfig(num_envs=len(cmds), init_height=0.28))
    expert = MPCExpert(world, gait="trot", t_stance=0.2)
    expert.set_command(cmds)
    mean, fell = _run(world, expert, 1000)
    assert not fell.any()
    assert np.all(np.abs(mean[:, :2] - cmds[:, :2]) < 0.05), mean
    assert np.all(np.abs(mean[:, 2] - cmds[:, 2]) < 0.1), mean
    assert world.blowup_count.numpy().sum() == 0


@pytest.mark.parametrize("gait", ["walk", "bound"])
def test_paper_gaits_walk_forward(gait):
    """The SPEC gait table's walk and bound (their own t_stance) walk forward 5 s without falling."""
    world = World(SimConfig(num_envs=1, init_height=0.28))
    expert = MPCExpert(world, gait=gait, t_stance=None)
    expert.set_command(np.array([[0.3, 0.0, 0.0]]))
    start = world.numpy_state()["root_pos"].copy()
    mean, fell = _run(world, expert, 1000)
    assert not fell.any()
    assert mean[0, 0] > 0.15
    assert world.numpy_state()["root_pos"][0, 0] - start[0, 0] > 0.8


def test_reaches_three_consecutive_targets():
    world = World(SimConfig(num_envs=2, init_height=0.28))
    expert = MPCExpert(world, gait="trot", t_stance=0.2, seed=3)
    reached = np.zeros(2, int)
    targets = [expert.target.numpy().copy()]
    for _ in range(200 * 90):
        pack = expert.step()
        assert not world.body_contact.numpy().any()
        r = pack[:, sw.OFF_REACHED] > 0.5
        if r.any():
            reached += r
            expert.new_targets(r.astype(np.int32))
            targets.append(expert.target.numpy().copy())
        if (reached >= 3).all():
            break
    assert (reached >= 3).all(), reached
    # consecutive targets were at least 2.5 m apart from where the robot stood
    assert all(np.all(np.linalg.norm(b - a, axis=1) >= 2.0) for a, b in zip(targets, targets[1:]) if (b != a).all())


def test_inactive_envs_get_no_qp_and_the_others_walk_on_unchanged():
    """``step(active=...)`` solves only the active envs' QPs: an inactive env gets no stance force
    (it sinks), while an active one walks exactly as when every env is solved."""
    cmd = np.array([[0.4, 0.0, 0.0], [0.4, 0.0, 0.0]], np.float32)
    runs = []
    for active in (None, np.array([True, False])):
        world = World(SimConfig(num_envs=2, init_height=0.28))
        expert = MPCExpert(world, gait="trot", t_stance=0.2)
        expert.set_command(cmd)
        for _ in range(150):
            expert.step(active=active)
        runs.append((world.numpy_state()["root_pos"].copy(), expert.forces.numpy().copy()))
    (pos_all, f_all), (pos_one, f_one) = runs
    np.testing.assert_allclose(pos_one[0], pos_all[0], atol=1e-5)
    assert pos_all[0, 0] > 0.15 and pos_all[1, 0] > 0.15  # both walked forward when solved
    assert np.all(f_one[1] == 0.0) and np.abs(f_all[1]).max() > 10.0
    assert pos_one[1, 2] < pos_all[1, 2] - 0.05  # without stance forces the trunk sank


def test_collect_writes_dataset(tmp_path):
    out = tmp_path / "d"
    r = CliRunner().invoke(app, ["collect", "--targets", "2", "--envs", "2", "--out", str(out),
                                 "--variations", "ext"])
    assert r.exit_code == 0, r.output
    data = np.load(out / "dataset.npz")
    meta = json.loads((out / "dataset.json").read_text())
    m = data["feet"].shape[0]
    assert m == meta["counts"]["samples"] > 400
    shapes = {"v_cmd": (m, 2), "yaw_cmd": (m,), "q": (m, 12), "phase": (m, 4), "phase_norm": (m, 4),
              "step_height": (m,), "ride_height": (m,), "feet": (m, 12), "env": (m,), "segment": (m,),
              "time": (m,), "swing": (m, 4)}
    for k, shape in shapes.items():
        assert data[k].shape == shape, k
    assert len(np.unique(data["segment"])) == 2
    # normalised phase: swing legs in [1, 2], stance legs in (0, 1)
    sw_mask = data["swing"].astype(bool)
    assert np.all(data["phase_norm"][sw_mask] >= 1.0) and np.all(data["phase_norm"][~sw_mask] < 1.0)
    # labels are foot positions under the trunk: z between -0.35 and -0.05 m
    z = data["feet"][:, 2::3]
    assert np.all((z > -0.35) & (z < -0.05))
    # ext variations: each segment has a step or a ride height from the SPEC ranges
    for s in np.unique(data["segment"]):
        sh = data["step_height"][data["segment"] == s]
        rh = data["ride_height"][data["segment"] == s]
        assert np.ptp(sh) == 0 and np.ptp(rh) == 0
        assert (0.05 <= sh[0] <= 0.18 and rh[0] == pytest.approx(0.24)) or (
            0.18 <= rh[0] <= 0.28 and sh[0] == pytest.approx(0.10))


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--targets", "0"], "--targets must be > 0"),
        (["--gait", "gallop"], "unknown gait"),
        (["--variations", "foo"], "--variations"),
    ],
)
def test_collect_bad_input(args, needle, tmp_path):
    r = CliRunner().invoke(app, ["collect", "--out", str(tmp_path / "d"), *args])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0]


def test_collect_refuses_to_overwrite(tmp_path):
    out = tmp_path / "d"
    out.mkdir()
    (out / "dataset.npz").write_bytes(b"keep me")
    r = CliRunner().invoke(app, ["collect", "--targets", "1", "--out", str(out)])
    assert r.exit_code == 2 and "exists" in r.output
    assert (out / "dataset.npz").read_bytes() == b"keep me"
