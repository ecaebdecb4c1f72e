"""The shipped kernels (kresl_warp/pretrained) drive the A1 on flat ground on their own
(kernel -> IK -> PD): the paper's kernel analyses as assertions on physics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kresl_warp.analysis import _Runner, heading_velocity
from kresl_warp.kernel.model import load_kernel
from kresl_warp.pretrained import kernel_path

VARIANTS = [v for v in ("base", "ind", "ext") if kernel_path(v).exists()]


@pytest.mark.parametrize("variant", VARIANTS)
def test_shipped_kernel_has_provenance(variant):
    model = load_kernel(str(kernel_path(variant)), "cpu")
    assert model.variant == variant
    info = json.loads(kernel_path(variant).with_suffix(".json").read_text())
    assert info["command"].startswith("kresl fit-kernel") and info["commit"]
    assert info["metrics"]["best_val_l1"] <= 1.2e-3
    assert info["data"]["counts"]["kept_segments"] >= 100


def _hold(controller: str, cmds: np.ndarray, seconds: float, settle: float = 3.0, **kw):
    run = _Runner(controller, len(cmds), "cpu", **kw)
    run.ctrl.set_command(cmds)
    vel, fell = [], np.zeros(len(cmds), bool)
    start = run.world.numpy_state()["root_pos"].copy()
    for k in range(int(seconds / 0.005)):
        run.step()
        fell |= run.fallen()
        if k * 0.005 >= settle:
            vel.append(heading_velocity(run.world.numpy_state()))
    return np.mean(vel, axis=0), fell, run.world.numpy_state()["root_pos"] - start, run


@pytest.mark.skipif("base" not in VARIANTS, reason="no shipped kernel-base")
def test_kernel_base_walks_on_its_own():
    """vx 0.1..0.5 and yaw-rate commands for 20 s: no fall, forward speed grows with the command,
    yaw commands turn the right way."""
    cmds = np.array([[0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0], [0.4, 0, 0], [0.5, 0, 0], [0, 0, 0.5], [0, 0, -0.5]],
                    np.float32)
    mean, fell, _, _ = _hold(str(kernel_path("base")), cmds, 20.0)
    assert not fell.any()
    vx = mean[:5, 0]
    assert np.all(np.diff(vx) > 0.03), vx
    assert np.all(np.abs(vx[:3] - cmds[:3, 0]) < 0.1), vx  # the kernel is slower than the MPC above 0.3 m/s
    assert mean[5, 2] > 0.2 and mean[6, 2] < -0.2, mean[5:, 2]


@pytest.mark.skipif("ind" not in VARIANTS, reason="no shipped kernel-ind")
@pytest.mark.parametrize("gait", ["walk", "bound"])
def test_kernel_ind_drives_unseen_gaits(gait):
    """kernel-ind, fitted on trot only, walks forward 10 s with the SPEC walk and bound phases."""
    _, fell, moved, _ = _hold(str(kernel_path("ind")), np.array([[0.3, 0.0, 0.0]], np.float32), 10.0,
                              gait=gait, t_stance=None)
    assert not fell.any()
    assert moved[0, 0] > 0.25  # forward progress (standing drifts < 2 cm); walk measured 0.35 m, bound 1.85 m


@pytest.mark.skipif("ext" not in VARIANTS, reason="no shipped kernel-ext")
def test_kernel_ext_follows_height_commands():
    from kresl_warp.analysis import ext_following

    res = ext_following(str(kernel_path("ext")), seconds=8.0)
    h = res["ride_height"]["realised_trunk_height"]
    apex = res["step_height"]["realised_foot_apex"]
    assert not any(res["ride_height"]["fell"]) and not any(res["step_height"]["fell"])
    assert np.all(np.diff(h) > 0), h
    assert np.all(np.diff(apex) > 0), apex


def test_shipped_agent_has_provenance():
    """agent.json says the command, commit and training of the shipped agent and what it scored."""
    from kresl_warp.pretrained import agent_path
    from kresl_warp.train import load_policy

    load_policy(agent_path())
    info = json.loads(agent_path().with_suffix(".json").read_text())
    assert info["commit"] and info["command"].split()[:2] in (["kresl", "train"], ["kresl", "average"])
    runs = info.get("sources") or [info]  # an averaged agent: the training run of each of its sources
    assert all(r["env_steps"] > 1_000_000 and r["kernel"].endswith("kernel_base.pt") for r in runs)
    if "sources" in info:
        assert abs(sum(r["weight"] for r in runs) - 1.0) < 1e-6
    courses = info["evaluations"][0]["courses"]
    assert {"tabletop", "seesaw", "sinusoidal", "stairs"} <= set(courses)


def test_ship_agent_summarises_the_run(tmp_path):
    """ship_agent copies the policy and writes its run's numbers up to the policy's iteration: the
    training success episode-weighted (worked out by hand below), the eval's success per course."""
    import torch

    from kresl_warp.config import to_dict
    from kresl_warp.pretrained import ship_agent
    from kresl_warp.train import BEST_POLICY, POLICY_KIND, build_actor, load_policy, preset_config, rsl_rl_config

    cfg = preset_config("fast", num_envs=8)
    run = tmp_path / "run"
    run.mkdir()
    (run / "train.json").write_text(json.dumps({"train": to_dict(cfg), "rsl_rl": rsl_rl_config(cfg)}))
    cols = "iteration,env_steps,wall_s,episodes,success_rate,fall_rate,targets_per_episode,env_steps_per_s,total_steps_per_s"
    rows = ["1,100,1.0,1,1.0,0.0,5,1000,500", "2,200,2.0,3,0.0,1.0,1,3000,1500", "3,300,3.0,0,nan,nan,nan,9,9"]
    (run / "metrics.csv").write_text("\n".join([cols, *rows]) + "\n")
    actor = build_actor(rsl_rl_config(cfg), 54, 12)
    torch.save({"format": POLICY_KIND, "rsl_rl_cfg": rsl_rl_config(cfg), "meta": {"iteration": 2},
                "actor_state_dict": actor.state_dict()}, run / BEST_POLICY)
    ev = tmp_path / "eval.json"
    ev.write_text(json.dumps({
        "meta": {"command": "kresl eval --terrain seesaw", "device": "cpu"},
        "terrains": [{"terrain": "seesaw", "controllers": {"kernel+agent": {"summary": {
            "episodes": 16, "success": [0.5625, 0.5], "targets": [3.5, 1.8], "fall": [0.0625, 0.2]}}}}]}))
    dst = ship_agent(run / BEST_POLICY, run, "kresl train (test)", "cpu", [ev], dst=tmp_path / "agent.pt",
                     stopped_by="test")
    load_policy(dst)
    info = json.loads(dst.with_suffix(".json").read_text())
    assert info["iterations"] == 2 and info["env_steps"] == 200 and info["train_wall_s"] == 2.0  # row 3 is later
    # by hand: 1 episode at 1.0 and 3 at 0.0 -> 0.25; falls 0.75; targets (5 + 3) / 4 = 2
    assert info["training_success_last_100_iterations"] == {
        "episodes": 4, "success_rate": 0.25, "fall_rate": 0.75, "targets_per_episode": 2.0}
    assert info["throughput"]["env_steps_per_s"] == 2000 and info["throughput"]["sim_and_ppo_env_steps_per_s"] == 1000
    assert info["evaluations"][0]["courses"]["seesaw"]["kernel+agent"] == {
        "episodes": 16, "success": 0.5625, "targets": 3.5, "fall": 0.0625}
    assert info["pushes"]["force"] == list(cfg.env.push.force) and info["stopped_by"] == "test"


def test_ship_average_summarises_each_source_run(tmp_path):
    """ship_average writes, per source of an averaged policy, its weight and its own run's numbers
    up to the source's iteration (worked out by hand), and refuses run folders that do not match."""
    import torch

    from kresl_warp.config import to_dict
    from kresl_warp.pretrained import ship_average
    from kresl_warp.train import POLICY_KIND, build_actor, load_policy, preset_config, rsl_rl_config
    from kresl_warp.training.policy import average_policies

    cols = "iteration,env_steps,wall_s,episodes,success_rate,fall_rate,targets_per_episode,env_steps_per_s,total_steps_per_s"
    files, runs = [], []
    for i, (seed, rows) in enumerate([(0, ["1,100,1.0,2,0.5,0.5,3,1000,500", "2,200,2.0,2,1.0,0.0,5,1000,500"]),
                                      (1, ["1,100,1.0,4,0.25,0.0,2,3000,1500", "2,200,2.0,1,0.0,1.0,1,3000,1500"])]):
        cfg = preset_config("fast", num_envs=8, seed=seed)
        run = tmp_path / f"run{i}"
        run.mkdir()
        (run / "train.json").write_text(json.dumps({"train": to_dict(cfg), "rsl_rl": rsl_rl_config(cfg)}))
        (run / "metrics.csv").write_text("\n".join([cols, *rows]) + "\n")
        torch.manual_seed(seed)
        files.append(tmp_path / f"p{i}.pt")
        torch.save({"format": POLICY_KIND, "rsl_rl_cfg": rsl_rl_config(cfg), "meta": {"iteration": 2 - i},
                    "actor_state_dict": build_actor(rsl_rl_config(cfg), 54, 12).state_dict()}, files[-1])
        runs.append(run)
    soup = average_policies(files, tmp_path / "soup.pt", [3, 1])
    dst = ship_average(soup, runs, "kresl average (test)", dst=tmp_path / "agent.pt")
    load_policy(dst)
    info = json.loads(dst.with_suffix(".json").read_text())
    a, b = info["sources"]
    assert (a["weight"], b["weight"]) == (0.75, 0.25) and (a["seed"], b["seed"]) == (0, 1)
    # source 0 up to iteration 2: (2 x 0.5 + 2 x 1.0) / 4 = 0.75; source 1 up to iteration 1: 0.25
    assert a["iterations"] == 2 and a["training_success_last_100_iterations"]["success_rate"] == 0.75
    assert b["iterations"] == 1 and b["training_success_last_100_iterations"] == {
        "episodes": 4, "success_rate": 0.25, "fall_rate": 0.0, "targets_per_episode": 2.0}
    with pytest.raises(ValueError, match="averages 2 policies; 1 run folders"):
        ship_average(soup, runs[:1], "x", dst=tmp_path / "agent2.pt")
