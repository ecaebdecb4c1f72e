"""`kresl eval`: the plan crosses each course, the tracker ends episodes as the protocol says,
the push sweep pushes as asked, the MPC reaches a target on flat ground and a push it cannot
absorb knocks it over, and bad input gets one line and exit 2."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from typer.testing import CliRunner

from kresl_warp.cli.app import app
from kresl_warp.evaluation.plan import TIME_PER_TARGET, crossing_targets, protocol_plan
from kresl_warp.evaluation.protocol import PUSH_FORCES, push_plan, summarize
from kresl_warp.evaluation.tracker import BLOWUP, FALL, RUNNING, SUCCESS, TIMEOUT, EpisodeTracker
from kresl_warp.sim import TRUNK_HALF
from kresl_warp.terrains.registry import make_terrain

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


# ---------------------------------------------------------------------------------------------- plan
@pytest.mark.parametrize("name", ["stairs", "seesaw", "sinusoidal"])
def test_plan_crosses_the_obstacle_straight(name):
    """Starts line up before the obstacle (x < its extent); every target is one straight crossing:
    x changes sign, y stays; the robot starts facing its first target."""
    t = make_terrain(name)
    plan = protocol_plan(t, 4)
    xmin, xmax, _, _ = t.bounds()
    sx = plan.starts[:, 0]
    assert np.all(sx < 0.5 * (xmin + xmax))
    xs = np.concatenate([sx[:, None], plan.targets[..., 0]], axis=1)
    assert np.all(np.sign(xs[:, 1:]) != np.sign(xs[:, :-1]))
    np.testing.assert_allclose(plan.targets[..., 1], np.repeat(plan.starts[:, 1:2], 5, axis=1))
    np.testing.assert_allclose(plan.starts[:, 3], 0.0, atol=1e-9)  # straight ahead is +x
    np.testing.assert_allclose(plan.starts[:, 2], t.height_at(plan.starts[:, :2]), atol=1e-9)


def test_plan_tabletop_crosses_the_plate_and_repeats_are_perturbed():
    t = make_terrain("tabletop")
    plan = protocol_plan(t, 16, seed=3)
    # each crossing passes over the plate centre: start and target are point mirrors through it
    np.testing.assert_allclose(plan.targets[:4, 0], -plan.starts[:4, :2], atol=1e-12)
    base = plan.starts[:4]
    for k in range(1, 4):
        rep = plan.starts[4 * k: 4 * k + 4]
        d = np.abs(rep[:, :2] - base[:, :2])
        assert np.all(d <= 0.05 + 1e-12) and np.any(d > 0)
    assert np.all(plan.start_index == np.arange(16) % 4)


@pytest.mark.parametrize("episodes", [1, 5, 8, 15])
def test_shorter_plans_are_the_first_episodes_of_the_protocol(episodes):
    """``--episodes N`` (N <= 16) runs the first N episodes of the 16-episode protocol, so an
    episode seen failing there can be run (or rendered with --video-episode) on its own."""
    t = make_terrain("seesaw")
    full, short = protocol_plan(t, 16, seed=2), protocol_plan(t, episodes, seed=2)
    np.testing.assert_array_equal(short.starts, full.starts[:episodes])
    np.testing.assert_array_equal(short.targets, full.targets[:episodes])
    np.testing.assert_array_equal(short.start_index, full.start_index[:episodes])
    longer = protocol_plan(t, 20, seed=2)
    assert np.all(np.abs(longer.starts[4:, :2] - longer.starts[longer.start_index[4:], :2]) <= 0.05 + 1e-12)


def _ideal_base_times(plan, dt=0.005):
    """Seconds an ideal base (moves exactly as commanded) needs for each target of ``plan``,
    driven by test_command's NumPy twin of the command generator (line state included: each
    target's line starts at the previous one, the first at the start). Shape: (E, K)."""
    from test_command import _p, step_np, yaw_quat

    from kresl_warp.kernels.command import LINE_WIDTH, command_params

    p = _p(command_params())
    e = plan.num_episodes
    x, y, _, yaw = (plan.starts[:, i].astype(np.float64) for i in range(4))
    cmd, phase, line = np.zeros((e, 3)), np.zeros(e, np.int64), np.zeros((e, LINE_WIDTH))
    times = np.zeros((e, plan.num_targets))
    for k in range(plan.num_targets):
        tgt = plan.targets[:, k].astype(np.float64)
        going = np.ones(e, bool)
        step = 0
        while going.any():
            pos = np.column_stack([x, y, np.zeros(e)])
            new, phase_new, line_new, d, _ = step_np(pos, yaw_quat(yaw), tgt, cmd, phase, line, p)
            going &= d > p["d_min"]
            g = going.astype(float)
            cmd = np.where(going[:, None], new, cmd)
            line = np.where(going[:, None], line_new, line)
            phase = np.where(going, phase_new, phase)
            x = x + g * dt * (np.cos(yaw) * cmd[:, 0] - np.sin(yaw) * cmd[:, 1])
            y = y + g * dt * (np.sin(yaw) * cmd[:, 0] + np.cos(yaw) * cmd[:, 1])
            yaw = yaw + g * dt * cmd[:, 2]
            times[:, k] += g * dt
            step += 1
            assert step * dt < 10 * TIME_PER_TARGET
    return times


@pytest.mark.parametrize("name", ["tabletop", "seesaw", "sinusoidal", "stairs", "flat"])
def test_time_limit_admits_an_ideal_base(name):
    """The per-target limit leaves room for the command generator's own ramps: an ideal base
    following the commands reaches every target of the plan in at most 70 % of the limit (the
    chase law's arrival braking and turning on the spot cost time: the sinusoid's 8 m U-turn
    crossings take an ideal base ~27 s of the 40), leaving the rest for a robot's lag."""
    plan = protocol_plan(None if name == "flat" else make_terrain(name, {}), 8)
    times = _ideal_base_times(plan)
    print(name, "ideal-base seconds per target (max over episodes):", np.round(times.max(axis=0), 1))
    assert times.max() <= 0.7 * TIME_PER_TARGET, times.max(axis=0)
    assert times.min() > 2.0  # every target is a walk, not a formality


def test_crossing_targets_alternate():
    tg = crossing_targets(np.array([[-2.0, 0.5]]), np.zeros(2), 5)[0]
    np.testing.assert_allclose(tg, [[2, 0.5], [-2, 0.5], [2, 0.5], [-2, 0.5], [2, 0.5]])


# ---------------------------------------------------------------------------------------------- tracker
def test_tracker_end_reasons():
    """Hand-built flag sequences for 5 envs: success after 2 targets, a fall, a time-out after 4
    steps without a target, a blow-up, one still running; reward summed only while running."""
    n, k_targets, limit = 5, 2, 4
    tr = EpisodeTracker(n, "cpu", k_targets, limit)
    seq = {  # step -> (fall, reached, blown_up) per env
        0: ([0, 0, 0, 0, 0], [1, 0, 0, 0, 0], [0, 0, 0, 0, 0]),
        1: ([0, 1, 0, 0, 0], [0, 0, 0, 0, 0], [0, 0, 0, 1, 0]),
        2: ([0, 0, 0, 0, 0], [1, 0, 0, 0, 1], [0, 0, 0, 0, 0]),
        3: ([0, 0, 0, 0, 0], [0, 0, 0, 0, 0], [0, 0, 0, 0, 0]),
    }
    rew = wp.array(np.ones(n, np.float32), dtype=float, device="cpu")
    for step in range(4):
        f, r, b = (wp.array(np.array(x, np.int32), dtype=wp.int32, device="cpu") for x in seq[step])
        tr.update(f, r, b, rew)
    res = tr.results()
    assert list(res["end"]) == [SUCCESS, FALL, TIMEOUT, BLOWUP, RUNNING]
    assert list(res["targets"]) == [2, 0, 0, 0, 1]
    assert list(res["steps"]) == [3, 2, 4, 1, 4]
    np.testing.assert_allclose(res["reward_per_step"], 1.0)
    s = summarize(res)
    assert s["success"][0] == pytest.approx(0.2) and s["fall"][0] == pytest.approx(0.2)
    assert s["ends"] == {"running": 1, "success": 1, "fall": 1, "timeout": 1, "blowup": 1}


def test_tracker_keeps_buffer_peaks_of_running_episodes():
    """Constraint rows and world contacts fed step by step: each episode keeps the peaks of the
    steps it ran (an independent running maximum over the steps before its end), and the summary
    their largest beside the capacity."""
    n, steps = 3, 5
    tr = EpisodeTracker(n, "cpu", 9, 100)
    rows = np.array([[4, 9, 2], [30, 7, 5], [8, 40, 6], [50, 3, 70], [1, 1, 1]], np.int32)
    contacts = np.array([10, 25, 18, 60, 5], np.int32)
    falls = np.zeros((steps, n), np.int32)
    falls[1, 1] = 1  # env 1 falls in step 1: its later steps do not count
    falls[2, 0] = 1  # env 0 in step 2
    z = wp.zeros(n, dtype=wp.int32, device="cpu")
    rew = wp.zeros(n, dtype=float, device="cpu")
    for k in range(steps):
        buf = (wp.array(rows[k], dtype=wp.int32, device="cpu"), wp.array(contacts[k:k + 1], dtype=wp.int32,
                                                                               device="cpu"), 64, 512)
        tr.update(wp.array(falls[k], dtype=wp.int32, device="cpu"), z, z, rew, buf)
    res = tr.results()
    last = [2, 1, steps - 1]  # the last step each episode ran (its fall step included)
    assert list(res["rows_peak"]) == [rows[: last[i] + 1, i].max() for i in range(n)] == [30, 9, 70]
    assert list(res["contacts_peak"]) == [contacts[: last[i] + 1].max() for i in range(n)] == [25, 25, 60]
    assert list(res["rows_capacity"]) == [64] * n and list(res["contacts_capacity"]) == [512] * n
    assert summarize(res)["buffers"] == {"rows": [70, 64], "contacts": [60, 512]}


def test_eval_cpu_buffers_give_newtons_episodes(tmp_path, monkeypatch):
    """``kresl eval`` on the CPU sizes MuJoCo-Warp's buffers for it (``--buffers cpu``, the default):
    on the sinusoid, where Newton's estimate is largest, the kernel's episodes are those of
    ``--buffers newton`` to the bit, with smaller buffers that the episodes never filled."""
    monkeypatch.chdir(ROOT)
    runs = {}
    for flag in ([], ["--buffers", "newton"]):
        out = tmp_path / ("newton" if flag else "cpu")
        r = runner.invoke(app, ["eval", "--terrain", "sinusoidal", "--controller", "kernel", "--episodes", "2",
                                "--time-per-target", "1.5", "--out", str(out), *flag])
        assert r.exit_code == 0, r.output
        runs[out.name] = json.loads((out / "eval.json").read_text())
    cpu, newton = (runs[k]["terrains"][0]["controllers"]["kernel"] for k in ("cpu", "newton"))
    for key in ("end", "steps", "targets", "reward_per_step"):
        assert cpu["episodes"][key] == newton["episodes"][key]
    (rows, rows_cap), (contacts, contacts_cap) = cpu["summary"]["buffers"].values()
    (_, rows_cap_n), (_, contacts_cap_n) = newton["summary"]["buffers"].values()
    assert 0 < rows < rows_cap < rows_cap_n and 0 < contacts < contacts_cap < contacts_cap_n
    assert runs["cpu"]["config"]["env"]["sim"]["nconmax"] == 32
    assert runs["newton"]["config"]["env"]["sim"]["nconmax"] is None


# ---------------------------------------------------------------------------------------------- pushes
def test_push_plan_forces_and_points():
    plan, force, point = push_plan(PUSH_FORCES, 10, seed=0)
    assert plan.num_episodes == 140 and plan.num_targets == 1
    mag = np.linalg.norm(force, axis=1)
    np.testing.assert_allclose(mag, np.repeat(PUSH_FORCES, 10), rtol=1e-12)
    np.testing.assert_allclose(force[:, 2], 0.0)
    # directions cover the circle; points lie on the trunk box surface
    ang = np.arctan2(force[:, 1], force[:, 0])
    assert np.histogram(ang, bins=4, range=(-np.pi, np.pi))[0].min() > 15
    h = np.asarray(TRUNK_HALF)
    on_face = np.isclose(np.abs(point), h, rtol=0, atol=1e-6)  # float32 points
    assert np.all(on_face.any(axis=1)) and np.all(np.abs(point) <= h + 1e-6)


def test_mpc_reaches_target_and_a_huge_push_topples_it():
    """Physics: the MPC walks 3 m to its target on flat ground in under 20 s; pushed with 2500 N
    for 0.3 s (a 750 N s impulse on a 12.5 kg robot, 60 m/s) it falls and does not arrive."""
    from kresl_warp.evaluation.protocol import push_sweep

    sweep = push_sweep(["mpc"], attempts=1, device="cpu", seed=0, kernel=None, policy=None, forces=(0, 2500))
    assert sweep["controllers"]["mpc"]["success"] == [1.0, 0.0]
    assert sweep["controllers"]["mpc"]["fall"] == [0.0, 1.0]
    assert sweep["controllers"]["mpc"]["attempt_success"] == [[True], [False]]
    heading = np.asarray(sweep["push_heading_deg"])
    assert heading.shape == (2, 1) and np.all(np.abs(heading) <= 180.0)


def test_residual_env_follows_the_plan():
    """Plan mode: the env starts at the planned pose and, once a target is reached, chases the
    next planned one (a first target at the start is reached on the first step)."""
    import torch

    from kresl_warp.config import PushConfig, SimConfig
    from kresl_warp.envs.config import ResidualEnvConfig
    from kresl_warp.envs.prior import NominalPrior
    from kresl_warp.envs.residual import ResidualEnv

    starts = np.array([[1.0, -2.0, 0.0, 0.5], [-1.0, 3.0, 0.0, -1.0]], np.float32)
    targets = np.array([[[1.0, -2.0], [4.0, -2.0]], [[5.0, 3.0], [-1.0, 0.0]]], np.float32)
    cfg = ResidualEnvConfig(sim=SimConfig(num_envs=2, device="cpu"), push=PushConfig(enabled=False), terrain="flat")
    env = ResidualEnv(cfg, NominalPrior(), plan=(starts, targets))
    pos = env.world.numpy_state()["root_pos"]
    np.testing.assert_allclose(pos[:, :2], starts[:, :2], atol=1e-5)
    np.testing.assert_allclose(env.target.numpy(), targets[:, 0])
    env.step(torch.zeros(2, 12))
    assert list(env.reached.numpy()) == [1, 0]
    np.testing.assert_allclose(env.target.numpy(), [targets[0, 1], targets[1, 0]])


# ---------------------------------------------------------------------------------------------- CLI
@pytest.mark.parametrize(
    "args, needle",
    [
        (["--terrain", "moon"], "unknown terrain"),
        (["--terrain", "training_mix"], "unknown terrain"),
        (["--controller", "pid"], "unknown controller"),
        (["--episodes", "0"], "--episodes must be >= 1"),
        (["--terrain", "stairs", "--set", "colour=red"], "colour"),
        (["--terrain", "stairs", "--controller", "kernel+agent", "--agent", "missing.pt"], "not found"),
        (["--terrain", "stairs", "--controller", "kernel", "--kernel", "missing.pt"], "not found"),
        (["--terrain", "stairs", "--video", "x.gif"], ".mp4"),
        (["--terrain", "stairs,moon"], "unknown terrain 'moon'"),
        (["--terrain", ","], "--terrain names nothing"),
        (["--controller", "mpc,pid"], "unknown controller 'pid'"),
        (["--terrain", "stairs", "--video", "x.mp4", "--together"], "--video records one world"),
        (["--terrain", "stairs", "--video", "x.mp4", "--jobs", "2"], "--video records in this process"),
        (["--terrain", "stairs", "--video", "x.mp4", "--video-episode", "16"], "--video-episode must be in [0, 16)"),
        (["--terrain", "stairs", "--video", "x.mp4", "--episodes", "4", "--video-episode", "-1"], "in [0, 4)"),
        (["--terrain", "stairs", "--video-episode", "2"], "give --video too"),
        (["--terrain", "stairs", "--jobs", "0"], "--jobs must be >= 1"),
        (["--terrain", "stairs", "--episode-range", "3:20"], "not within the 16 episodes"),
        (["--terrain", "stairs", "--episode-range", "a"], "FIRST:STOP"),
        (["--terrain", "stairs", "--buffers", "big"], "--buffers must be one of"),
        (["--terrain", "stairs", "--engine", "bullet"], "--engine must be one of"),
        (["--terrain", "stairs", "--set", "env.sim.engine=bullet"], "env.sim.engine needs one of"),
    ],
)
def test_eval_bad_input(args, needle, tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    out = tmp_path / "e"
    r = runner.invoke(app, ["eval", *args, "--out", str(out)])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], r.output
    assert not out.exists()


def test_eval_corrupt_agent_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    bad = tmp_path / "agent.pt"
    bad.write_bytes(b"not a checkpoint")
    r = runner.invoke(app, ["eval", "--terrain", "flat", "--controller", "kernel+agent", "--agent", str(bad),
                            "--out", str(tmp_path / "e")])
    assert r.exit_code == 2 and "not a readable checkpoint" in r.output


def test_eval_writes_tables_and_pictures(tmp_path, monkeypatch):
    """A short kernel-only run on the seesaw: JSON with the plan and per-episode results, a
    markdown table, a trajectory PNG; earlier files are replaced only when the run completes."""
    monkeypatch.chdir(ROOT)
    out = tmp_path / "e"
    r = runner.invoke(app, ["eval", "--terrain", "seesaw", "--controller", "kernel", "--episodes", "2",
                            "--time-per-target", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    data = json.loads((out / "eval.json").read_text())
    res = data["terrains"][0]
    assert res["terrain"] == "seesaw" and len(res["plan"]["starts"]) == 2
    s = res["controllers"]["kernel"]["summary"]
    assert s["episodes"] == 2 and sum(s["ends"].values()) == 2 and s["ends"]["running"] == 0
    assert "| seesaw | kernel |" in (out / "eval.md").read_text()
    assert (out / "trajectories_seesaw.png").stat().st_size > 10_000


def test_eval_jobs_match_one_process(tmp_path, monkeypatch):
    """``--jobs`` runs every (terrain or push sweep, controller) pair as its own process: the merged
    tables, trajectories and pictures equal those of the same run in one process; a part finished by
    an interrupted earlier run of the same command is kept, one of another command is rerun."""
    monkeypatch.chdir(ROOT)
    common = ["eval", "--terrain", "flat", "--pushes", "--controller", "all", "--episodes", "2", "--attempts", "1",
              "--time-per-target", "0.5", "--workers", "0", "--push-stride", "5"]
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    r = runner.invoke(app, common + ["--jobs", "1", "--out", str(serial)])
    assert r.exit_code == 0, r.output
    a = json.loads((serial / "eval.json").read_text())
    # as if an earlier --jobs run had been cut off: a finished kernel part with the same command and
    # weights (kept, so its marked reward comes through), and an mpc part of another command (rerun)
    from kresl_warp.evaluation.jobs import part_dir, unit_command, unit_stamp
    from kresl_warp.pretrained import agent_path, kernel_path

    from kresl_warp import overrides as ov
    from kresl_warp.evaluation.config import eval_world
    from kresl_warp.sim import CPU_EVAL_NJMAX, size_for_cpu

    world = eval_world()
    size_for_cpu(world.sim, njmax=CPU_EVAL_NJMAX)  # what the CLI passes on to every part on the CPU
    args = dict(push_stride=5, episodes=2, attempts=1, time_per_target=0.5, kernel=kernel_path("base"),
                agent=agent_path(), device="cpu", seed=0, sets=None,
                world=ov.diff_sets(world, eval_world(), "eval.env."))
    for ctrl, stamp_of in (("kernel", "same"), ("mpc", "other")):
        d = part_dir(parallel, ("flat", ctrl))
        d.mkdir(parents=True)
        cmd = unit_command(("flat", ctrl), args, d)
        t = a["terrains"][0]
        c = json.loads(json.dumps(t["controllers"][ctrl]))
        c["summary"]["reward_per_step"] = [123.0, 0.0]
        (d / "eval.json").write_text(json.dumps({"meta": {}, "terrains": [{**t, "controllers": {ctrl: c}}],
                                                 "push_sweep": None}))
        shutil.copy(serial / "trajectories_flat.npz", d / "trajectories_flat.npz")
        (d / "unit.json").write_text(unit_stamp(cmd if stamp_of == "same" else cmd + ["--set", "x=1"], args, ctrl))
    r = runner.invoke(app, common + ["--jobs", "3", "--out", str(parallel)])
    assert r.exit_code == 0, r.output
    assert "kept flat kernel" in r.output and "kept flat mpc" not in r.output
    b = json.loads((parallel / "eval.json").read_text())
    assert b["terrains"][0]["controllers"]["kernel"]["summary"]["reward_per_step"] == [123.0, 0.0]
    assert b["terrains"][0]["controllers"]["mpc"]["summary"]["reward_per_step"][0] < 1.0
    assert list(b["terrains"][0]["controllers"]) == ["mpc", "kernel", "kernel+agent"]
    def same(x, y):
        assert sorted(x) == sorted(y)
        for k, v in x.items():
            if isinstance(v, list) and v and isinstance(v[0], (int, float)):
                np.testing.assert_allclose(y[k], v, rtol=1e-5, atol=1e-6)
            else:
                assert y[k] == v, k

    for name, c in a["terrains"][0]["controllers"].items():
        same(c["episodes"], b["terrains"][0]["controllers"][name]["episodes"])
    for name, c in a["push_sweep"]["controllers"].items():
        same(c, b["push_sweep"]["controllers"][name])
    from kresl_warp.evaluation.protocol import load_trajectories

    ta, tb = load_trajectories(serial / "trajectories_flat.npz"), load_trajectories(parallel / "trajectories_flat.npz")
    assert sorted(tb) == sorted(ta) and all(np.allclose(ta[k], tb[k], atol=1e-5) for k in ta)
    assert (parallel / "trajectories_flat.png").stat().st_size > 10_000
    assert (parallel / "push_sweep.png").stat().st_size > 10_000
    assert not (parallel / ".parts").exists()


def test_mpc_shards_merge_into_the_one_process_run(tmp_path, monkeypatch):
    """An MPC course run split into episode shards (``--jobs`` on a machine with one QP core per
    run) gives the episodes, summary and per-episode paths of the same run in one process."""
    import kresl_warp.evaluation.jobs as ev

    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(ev, "MIN_SHARD_EPISODES", 1)
    common = ["eval", "--terrain", "stairs", "--controller", "mpc,kernel", "--episodes", "3",
              "--time-per-target", "0.6", "--workers", "0"]
    r = runner.invoke(app, common + ["--jobs", "1", "--out", str(tmp_path / "one")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, common + ["--jobs", "3", "--out", str(tmp_path / "shards")])
    assert r.exit_code == 0, r.output
    assert all(f"started stairs mpc {k}:{k + 1}" in r.output for k in range(3)), r.output
    a, b = (json.loads((tmp_path / n / "eval.json").read_text())["terrains"][0] for n in ("one", "shards"))
    assert b["plan"] == a["plan"] and "episode_range" not in b and list(b["controllers"]) == ["mpc", "kernel"]
    for c in ("mpc", "kernel"):
        ea, eb = a["controllers"][c]["episodes"], b["controllers"][c]["episodes"]
        assert ea["end"] == eb["end"] and ea["steps"] == eb["steps"]
        np.testing.assert_allclose(eb["reward_per_step"], ea["reward_per_step"], rtol=1e-5)
        sa, sb = a["controllers"][c]["summary"], b["controllers"][c]["summary"]
        assert sb["episodes"] == 3 and sb["ends"] == sa["ends"]
        np.testing.assert_allclose(sb["reward_per_step"], sa["reward_per_step"], rtol=1e-5, atol=1e-8)
    from kresl_warp.evaluation.protocol import TRAJ_EVERY, load_trajectories

    ta, tb = (load_trajectories(tmp_path / n / "trajectories_stairs.npz")["mpc"] for n in ("one", "shards"))
    assert tb.shape[1] == 3
    for e, steps in enumerate(a["controllers"]["mpc"]["episodes"]["steps"]):
        t = steps // TRAJ_EVERY + 1
        assert np.abs(ta[t - 1, e] - ta[0, e]).max() > 0.01  # it walked
        np.testing.assert_allclose(tb[:t, e], ta[:t, e], atol=1e-5)


def test_shard_units_split_only_single_core_mpc_runs():
    from kresl_warp.evaluation.jobs import shard_units

    units = [("pushes", "mpc"), ("stairs", "mpc"), ("stairs", "kernel"), ("seesaw", "mpc")]
    share = {("pushes", "mpc"): 1, ("stairs", "mpc"): 1, ("stairs", "kernel"): 0, ("seesaw", "mpc"): 4}
    assert shard_units(units, share, jobs=2, episodes=16) == [
        ("pushes", "mpc"), ("stairs", "mpc", "0:8"), ("stairs", "mpc", "8:16"), ("stairs", "kernel"), ("seesaw", "mpc")]
    assert shard_units(units, share, jobs=3, episodes=10)[1:3] == [("stairs", "mpc", "0:5"), ("stairs", "mpc", "5:10")]
    assert shard_units(units, share, jobs=1, episodes=16) == units
    assert shard_units(units, share, jobs=4, episodes=7) == units  # 4 episodes at least per shard


def test_progress_file_reports_every_bar_finished(tmp_path, monkeypatch):
    """The hidden ``--progress-file`` (what a ``--jobs`` parent reads to draw its bars) holds each
    progress bar as [done, total], every one of them full once the run has ended."""
    monkeypatch.chdir(ROOT)
    prog = tmp_path / "progress.json"
    r = runner.invoke(app, ["eval", "--terrain", "flat", "--controller", "kernel", "--episodes", "1",
                            "--time-per-target", "0.2", "--progress-file", str(prog), "--out", str(tmp_path / "e")])
    assert r.exit_code == 0, r.output
    bars = json.loads(prog.read_text())
    assert len(bars) == 1 and all(k == total > 0 for k, total in bars.values()), bars


def test_default_jobs_one_process_per_core_on_cpu(monkeypatch):
    """Without --jobs, the CPU runs one world per core (at most 8); CUDA and --video stay in one
    process."""
    import kresl_warp.evaluation.jobs as ev

    monkeypatch.setattr(ev.os, "cpu_count", lambda: 2)
    assert ev.default_jobs("cpu", video=False) == 2
    assert ev.default_jobs("cpu", video=True) == 1
    assert ev.default_jobs("cuda:0", video=False) == 1
    monkeypatch.setattr(ev.os, "cpu_count", lambda: 64)
    assert ev.default_jobs("cpu", video=False) == ev.MAX_AUTO_JOBS == 8
    monkeypatch.setattr(ev.os, "cpu_count", lambda: None)
    assert ev.default_jobs("cpu", video=False) == 1


def test_jobs_give_mpc_parts_enough_qp_workers():
    """Every MPC part gets workers for its QPs in chunks of at least four, capped at --workers; the
    other parts, and --workers 0, get none (QPs in the process)."""
    from kresl_warp.evaluation.jobs import mpc_workers

    units = [("stairs", "mpc"), ("stairs", "kernel"), ("pushes", "mpc"), ("pushes", "kernel+agent")]
    args = dict(episodes=16, attempts=10)
    assert mpc_workers(units, 15, args) == {("stairs", "mpc"): 4, ("stairs", "kernel"): 0, ("pushes", "mpc"): 15,
                                            ("pushes", "kernel+agent"): 0}
    assert mpc_workers(units, 2, dict(episodes=3, attempts=1)) == {("stairs", "mpc"): 1, ("stairs", "kernel"): 0,
                                                                   ("pushes", "mpc"): 2, ("pushes", "kernel+agent"): 0}
    assert set(mpc_workers(units, 0, args).values()) == {0}
    # all courses in one world: the MPC one holds 16 episodes of each of its two courses
    both = [("tabletop,stairs", "mpc"), ("tabletop,stairs", "kernel,kernel+agent")]
    assert mpc_workers(both, 15, args) == {both[0]: 8, both[1]: 0}


def test_units_are_the_worlds_of_a_run():
    from kresl_warp.evaluation.jobs import eval_units

    ctrls = ["mpc", "kernel", "kernel+agent"]
    # together: the kernel controllers' courses in one world, the MPC's one world per course
    assert eval_units(["stairs", "flat"], ctrls, True, together=True) == [
        ("stairs", "mpc"), ("flat", "mpc"), ("stairs,flat", "kernel,kernel+agent"), ("pushes", "mpc"),
        ("pushes", "kernel,kernel+agent")]
    assert eval_units(["stairs"], ["kernel+agent", "mpc"], False, together=False) == [
        ("stairs", "kernel+agent"), ("stairs", "mpc")]
    assert eval_units(["stairs"], ["kernel+agent", "mpc"], False, together=False) == \
        eval_units(["stairs"], ["kernel+agent", "mpc"], False, together=True)  # one course: the same
    assert len(eval_units(["stairs", "flat"], ctrls, True, together=False)) == 9


def _descendants(pid: int) -> set[int]:
    """Every live descendant of process ``pid`` (Linux: each process's parent from /proc)."""
    parent = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parent[int(stat.parent.name)] = int(fields[1])
    out, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parent.items() if p in frontier} - out
        out |= frontier
    return out


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process parents from /proc")
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_eval_jobs_kill_stops_every_part(tmp_path, sig):
    """``kill`` of a ``kresl eval --jobs`` run stops its part processes and their QP workers with
    it, instead of leaving them running as orphans: SIGTERM through the run's clean-up, SIGKILL
    (no clean-up) through each child's watch on its parent (``kresl_warp.children``)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "ev"
    # the push sweep's MPC part (140 episodes) outlasts the test by far
    cmd = [sys.executable, "-m", "kresl_warp.cli.app", "eval", "--terrain", "flat", "--pushes", "--controller",
           "mpc,kernel", "--episodes", "2", "--workers", "2", "--jobs", "2", "--out", str(out)]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        kids: set[int] = set()
        deadline = time.time() + 120
        # both parts running, the MPC part with its QP workers: parent -> 2 parts -> >= 1 worker
        while time.time() < deadline and p.poll() is None:
            kids = _descendants(p.pid)
            if len(kids) >= 3:
                break
            time.sleep(0.5)
        assert p.poll() is None and len(kids) >= 3, "the parts did not start"
        p.send_signal(getattr(signal, sig))
        assert p.wait(timeout=60) != 0
        deadline = time.time() + 30
        while time.time() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.5)
        left = [k for k in kids if _alive(k)]
        assert not left, f"processes left running after {sig}: {left}"
    finally:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
