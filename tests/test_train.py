"""``kresl train`` (kresl_warp/train.py, cli/train.py): presets mapped onto rsl-rl-lib, bad input,
a few PPO iterations with 8 envs on the CPU, Ctrl-C, --resume, ONNX/TorchScript export."""

from __future__ import annotations

import copy
import csv
import io
import json
import math
import os
import signal
from contextlib import redirect_stdout

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from typer.testing import CliRunner

from kresl_warp.cli.app import app
from kresl_warp.errors import BadInput
from kresl_warp.envs import NominalPrior
from kresl_warp.train import (
    CHECKPOINT,
    PPOConfig,
    Trainer,
    load_policy,
    load_train_config,
    parse_steps,
    preset_config,
    rsl_rl_config,
)
from helpers import one_line_error

runner = CliRunner()


@pytest.mark.parametrize("text, steps", [("20M", 20_000_000), ("7.5M", 7_500_000), ("500k", 500_000),
                                         ("20_000", 20_000), ("1G", 10**9), (1234, 1234)])
def test_parse_steps(text, steps):
    assert parse_steps(text) == steps


@pytest.mark.parametrize("text", ["0", "-5M", "lots", "", "nanM"])
def test_parse_steps_rejects(text):
    with pytest.raises(BadInput):
        parse_steps(text)


def test_paper_preset_is_the_spec_ppo():
    cfg = preset_config("paper")
    p = cfg.ppo
    assert cfg.num_envs == 16 and cfg.rollout_steps == 20000  # rollout 20000
    assert cfg.rollout_steps // p.num_mini_batches == 4000  # minibatch 4000
    assert (p.num_learning_epochs, p.learning_rate, p.lr_decay, p.entropy_coef) == (10, 1e-3, 1e-7, 5e-6)
    assert p.schedule == "fixed"
    assert cfg.num_iterations == 1000  # 20M steps
    wide = preset_config("paper", num_envs=4096)
    assert wide.ppo.num_steps_per_env == 5 and wide.ppo.num_mini_batches == 5  # 20480 per rollout
    fast = preset_config("fast")
    assert fast.num_envs == 4096 and fast.ppo.schedule == "adaptive"
    with pytest.raises(BadInput):
        preset_config("slow")


def test_mujoco_c_collision_is_native_on_the_training_mix_only():
    """C's native collision, checked on the training mix (tests/test_mujoco_c.py), is what training
    there uses; any other training terrain and the evaluation world keep libccd, which the sinusoid
    needs (tests/test_mujoco_c.py::test_the_mpc_walks_onto_the_sinusoid_without_a_launch)."""
    from kresl_warp.evaluation.config import eval_world

    for preset in ("paper", "fast"):
        assert preset_config(preset).env.sim.c_collision == "native"
        assert preset_config(preset, terrain="sinusoidal").env.sim.c_collision == "libccd"
    assert eval_world().sim.c_collision == "libccd"


def test_rsl_rl_builds_the_paper_networks():
    """Actor 54-128-128-128-12 and critic 54-128-128-64-1 (the paper's shared 128x2 trunk with a
    128 actor head and a 64 critic head, unshared in rsl-rl)."""
    from rsl_rl.algorithms import PPO

    class FakeEnv:
        num_envs, num_actions, device = 4, 12, "cpu"

    cfg = preset_config("paper", num_envs=4)
    rc = rsl_rl_config(cfg)
    rc["multi_gpu"] = None
    obs = TensorDict({"policy": torch.zeros(4, 54)}, batch_size=[4])
    with redirect_stdout(io.StringIO()):
        alg = PPO.construct_algorithm(obs, FakeEnv(), rc, "cpu")

    def shapes(model):
        return [(m.in_features, m.out_features) for m in model.mlp if isinstance(m, torch.nn.Linear)]

    assert shapes(alg.actor) == [(54, 128), (128, 128), (128, 128), (128, 12)]
    assert shapes(alg.critic) == [(54, 128), (128, 128), (128, 64), (64, 1)]
    assert alg.num_learning_epochs == 10 and alg.entropy_coef == 5e-6 and alg.schedule == "fixed"


# ----------------------------------------------------------------------------------------------
# bad input: one line, exit 2, nothing written
# ----------------------------------------------------------------------------------------------




def test_missing_kernel(tmp_path):
    out = tmp_path / "run"
    r = runner.invoke(app, ["train", "--kernel", str(tmp_path / "missing.pt"), "--device", "cpu", "--out", str(out)])
    one_line_error(r, "not found")
    assert not out.exists()


@pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")
def test_torchscript_kernel_is_refused(tmp_path):
    """A TorchScript file as --kernel is refused (loading it would run code from the file)."""
    script = tmp_path / "prior.pt"
    torch.jit.script(NominalPrior()).save(str(script))
    out = tmp_path / "run"
    r = runner.invoke(app, ["train", "--kernel", str(script), "--device", "cpu", "--out", str(out)])
    one_line_error(r, "is not a kresl kernel checkpoint")
    assert "TorchScript" in r.output
    assert not out.exists()


@pytest.mark.parametrize("args, needle", [
    (["--envs", "-1"], "--envs must be > 0"),
    (["--envs", "0"], "--envs must be > 0"),
    (["--steps", "many"], "--steps"),
    (["--preset", "slow"], "unknown preset"),
    (["--device", "tpu"], "unknown device"),
    (["--terrain", "lava"], "unknown terrain"),
    (["--minutes", "0"], "--minutes must be > 0"),
    (["--push-stride", "0"], "--push-stride must be >= 1"),
    (["--gpus", "0"], "--gpus must be >= 1"),
    (["--gpus", "64"], "needs 64 CUDA devices"),
    (["--set", "train.push_curriculum.raise_below=0.6"], "must be below lower_above (0.3)"),
])
def test_bad_options(args, needle, tmp_path, kernel_file):
    out = tmp_path / "run"
    r = runner.invoke(app, ["train", "--kernel", str(kernel_file), "--device", "cpu", "--out", str(out), *args])
    one_line_error(r, needle)
    assert not out.exists()


def test_resume_of_a_foreign_directory(tmp_path, kernel_file):
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "holiday.jpg").write_bytes(b"\xff\xd8 not a run")
    (foreign / CHECKPOINT).write_bytes(b"someone else's file")
    before = {p.name: p.read_bytes() for p in foreign.iterdir()}
    r = runner.invoke(app, ["train", "--kernel", str(kernel_file), "--device", "cpu", "--resume",
                            "--out", str(foreign)])
    one_line_error(r, "is not a kresl train run")
    assert {p.name: p.read_bytes() for p in foreign.iterdir()} == before
    r = runner.invoke(app, ["train", "--device", "cpu", "--resume", "--out", str(tmp_path / "nowhere")])
    one_line_error(r, "does not exist")


def test_fresh_run_refuses_a_non_empty_directory(tmp_path, kernel_file):
    (tmp_path / "notes.txt").write_text("keep me")
    r = runner.invoke(app, ["train", "--kernel", str(kernel_file), "--device", "cpu", "--out", str(tmp_path)])
    one_line_error(r, "pass --resume")
    assert (tmp_path / "notes.txt").read_text() == "keep me"


# ----------------------------------------------------------------------------------------------
# end to end: 2 iterations stopped by Ctrl-C, then --resume for a third
# ----------------------------------------------------------------------------------------------


def _small_config(kernel_file, iterations: int):
    cfg = preset_config("fast", num_envs=8, device="cpu", seed=1, terrain="flat")
    cfg.ppo = PPOConfig(num_steps_per_env=16, num_learning_epochs=2, num_mini_batches=2)
    cfg.total_steps = iterations * cfg.rollout_steps
    cfg.kernel = str(kernel_file)
    return cfg


def _rows(out):
    with open(out / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_train_interrupt_resume_export(tmp_path, kernel_file):
    out = tmp_path / "run"
    cfg = _small_config(kernel_file, iterations=5)

    def ctrl_c_after_two(trainer, row):
        if row["iteration"] == 2:
            os.kill(os.getpid(), signal.SIGINT)

    lines = []
    result = Trainer(cfg, out, NominalPrior(), command="kresl train (test)", log=lines.append,
                     on_iteration=ctrl_c_after_two).run()
    assert result.interrupted and result.iteration == 2 and result.env_steps == 2 * 128
    assert len(lines) == 2 and lines[0].startswith("it 1/5")
    ckpt = torch.load(out / CHECKPOINT, weights_only=False)
    assert ckpt["iteration"] == 2
    rows = _rows(out)
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    for r in rows:
        for key in ("loss_value", "loss_surrogate", "loss_entropy", "reward_per_step", "env_steps_per_s"):
            assert math.isfinite(float(r[key])), (key, r[key])
    assert load_train_config(out / "train.json").ppo.num_steps_per_env == 16
    assert (out / "tb").is_dir() and any((out / "tb").iterdir())

    # --resume through the CLI: continues at iteration 3 and stops at the 3 iterations asked for
    r = runner.invoke(app, ["train", "--resume", "--out", str(out), "--device", "cpu", "--steps", str(3 * 128)])
    assert r.exit_code == 0, r.output
    assert "it 3/3" in r.output and "it 1/" not in r.output
    ckpt = torch.load(out / CHECKPOINT, weights_only=False)
    assert ckpt["iteration"] == 3 and ckpt["env_steps"] == 3 * 128
    assert len(ckpt["best"]["window"]) == 3  # the success window goes on across the resume
    assert [int(r["iteration"]) for r in _rows(out)] == [1, 2, 3]
    doc = json.loads((out / "train.json").read_text())
    assert doc["train"]["total_steps"] == 3 * 128 and doc["rsl_rl"]["num_steps_per_env"] == 16
    commands = (out / "command.txt").read_text().splitlines()
    assert commands[0] == "kresl train (test)" and commands[1] == "# resumed" and "--resume" in commands[2]
    for name in ("policy.onnx", "policy.pt", "learning_curve.png"):
        assert (out / name).stat().st_size > 0, name
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]

    # a resume resets every env: their episodes start spread over the episode length again, or
    # all would time out together (synchronised, the lengths after one 16-step rollout differ by <= 16)
    spread = []
    cfg4 = load_train_config(out / "train.json")
    cfg4.total_steps = 4 * 128
    Trainer(cfg4, out, NominalPrior(), resume=True, on_iteration=lambda t, row: spread.append(
        int(t.env.episode_length_buf.max() - t.env.episode_length_buf.min()))).run()
    assert spread and spread[0] > 100, spread

    # the exports give the torch policy's actions
    policy = load_policy(out)
    obs = torch.randn(6, 54)
    with torch.no_grad():
        want = policy(TensorDict({"policy": obs}, batch_size=[6])).numpy()
    got_onnx = _run_onnx(out / "policy.onnx", obs.numpy())
    np.testing.assert_allclose(got_onnx, want, rtol=1e-5, atol=1e-5)
    jit = torch.jit.load(str(out / "policy.pt"))
    np.testing.assert_allclose(jit(obs).detach().numpy(), want, rtol=1e-6, atol=1e-6)


def _run_onnx(path, obs: np.ndarray) -> np.ndarray:
    try:
        import onnxruntime as ort
    except ImportError:  # onnx's own reference evaluator is enough for a small MLP
        from onnx.reference import ReferenceEvaluator

        return ReferenceEvaluator(str(path)).run(None, {"obs": obs.astype(np.float32)})[0]
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return sess.run(None, {"obs": obs.astype(np.float32)})[0]


def test_policy_file_round_trip_and_refusals(tmp_path):
    """A slim policy file written from a training checkpoint gives the checkpoint's actions; it
    loads with weights_only=True, and a file holding code (a pickled object) is refused."""
    import pickle

    from tensordict import TensorDict

    from kresl_warp.train import POLICY_KIND, RUN_KIND, _atomic_torch_save, build_actor, load_policy, rsl_rl_config
    from kresl_warp.train import save_policy as _save

    cfg = preset_config("fast", num_envs=8)
    rcfg = rsl_rl_config(cfg)
    actor = build_actor(rcfg, 54, 12)
    ckpt = {"format": RUN_KIND, "rsl_rl_cfg": rcfg, "alg": {"actor_state_dict": actor.state_dict()},
            "iteration": 7, "env_steps": 168, "wall_s": 1.5}
    _atomic_torch_save(ckpt, tmp_path / "checkpoint.pt")
    dst = _save(tmp_path, tmp_path / "agent.pt", {"steps": 1})
    saved = torch.load(dst, weights_only=True)
    assert saved["format"] == POLICY_KIND
    # where the actor came from (what ship_agent reads to stop the run's numbers at its iteration)
    assert saved["meta"] == {"iteration": 7, "env_steps": 168, "wall_s": 1.5, "from": "checkpoint.pt", "steps": 1}
    assert torch.load(_save(dst, tmp_path / "copy.pt"), weights_only=True)["meta"] == saved["meta"]
    obs = TensorDict({"policy": torch.randn(5, 54)}, batch_size=[5])
    torch.testing.assert_close(load_policy(dst)(obs), actor.eval()(obs))

    class Evil:
        def __reduce__(self):
            return (print, ("code ran",))

    bad = tmp_path / "evil.pt"
    with open(bad, "wb") as f:
        pickle.dump({"format": POLICY_KIND, "x": Evil()}, f)
    with pytest.raises(BadInput, match="not a readable checkpoint"):
        load_policy(bad)


def test_best_policy_is_the_actor_at_the_best_success_window(tmp_path):
    """``best_policy.pt`` holds the actor of the iteration that closed the best success window
    (episode-weighted over the last ``best_window`` iterations, at least ``best_min_episodes``
    episodes); a later, worse window leaves it alone, and it loads as a policy."""
    from types import SimpleNamespace

    from kresl_warp.train import BEST_POLICY, Trainer, build_actor, rsl_rl_config

    cfg = preset_config("fast", num_envs=8)
    cfg.best_window, cfg.best_min_episodes = 3, 10
    actor = build_actor(rsl_rl_config(cfg), 54, 12)
    trainer = Trainer(cfg, tmp_path, NominalPrior())
    trainer.alg = SimpleNamespace(get_policy=lambda: actor)
    # (episodes, success rate) per iteration; windows of 3 iterations
    history = [(4, 1.0), (4, 1.0), (0, float("nan")), (6, 0.5), (10, 0.9), (10, 0.2), (20, 0.1)]
    marks = {}
    for i, (eps, rate) in enumerate(history, start=1):
        with torch.no_grad():
            actor.mlp[0].bias.fill_(float(i))  # tells the iterations' actors apart
        trainer.iteration = i
        trainer._track_best({"episodes": eps, "success_rate": rate})
        marks[i] = (tmp_path / BEST_POLICY).stat().st_mtime_ns if (tmp_path / BEST_POLICY).exists() else None
    # by hand: iterations 1-3 have 8 episodes (< 10): no best yet; 2-4: (4 + 3) / 10 = 0.7;
    # 3-5: (3 + 9) / 16 = 0.75 (best); 4-6: 14 / 26; 5-7: 13 / 40
    assert marks[3] is None and marks[4] is not None
    saved = torch.load(tmp_path / BEST_POLICY, weights_only=True)
    assert saved["meta"]["iteration"] == 5 and saved["meta"]["window_episodes"] == 16
    assert saved["meta"]["success_window"] == pytest.approx(0.75)
    assert trainer.best_success == pytest.approx(0.75)
    policy = load_policy(tmp_path / BEST_POLICY)
    assert float(policy.mlp[0].bias[0].detach()) == 5.0


def test_critic_warmup_keeps_the_initial_actor(tmp_path, kernel_file):
    """``critic_warmup`` with ``--init``: for that many iterations every PPO update leaves the actor
    (weights, action std, normaliser) as the policy file had it while the critic learns; the
    next update moves the actor. Without ``--init`` the field changes nothing."""
    from kresl_warp.train import _write_policy, build_actor

    cfg = _small_config(kernel_file, iterations=3)
    rcfg = rsl_rl_config(cfg)
    src = _write_policy(tmp_path / "agent.pt", rcfg, build_actor(rcfg, 54, 12).state_dict(), {})
    cfg.init_policy, cfg.critic_warmup = str(src), 2
    init = {k: v.clone() for k, v in load_policy(src).state_dict().items()}
    seen = []

    def snapshot(trainer, row):
        actor = trainer.alg.get_policy().state_dict()
        critic = trainer.alg.critic.state_dict()
        seen.append((all(torch.equal(actor[k].cpu(), init[k]) for k in init),
                     {k: v.detach().clone() for k, v in critic.items()}))

    Trainer(cfg, tmp_path / "run", NominalPrior(), on_iteration=snapshot).run()
    assert [same for same, _ in seen] == [True, True, False]
    first, second = seen[0][1], seen[1][1]
    assert any(not torch.equal(first[k], second[k]) for k in first)  # the critic learned meanwhile


def test_init_starts_the_actor_from_a_policy_file(tmp_path, kernel_file):
    """``--init``: the new run's actor gives the policy file's actions before any update (a fresh
    run's does not), the run records the file in train.json and command.txt, and a missing file, an
    actor of another architecture, or --init with --resume are refused in one line."""
    from kresl_warp.train import _write_policy, build_actor

    cfg = _small_config(kernel_file, iterations=1)
    rcfg = rsl_rl_config(cfg)
    actor = build_actor(rcfg, 54, 12)
    with torch.no_grad():
        for p in actor.parameters():
            p.normal_(0.0, 0.3)  # far from a fresh init (whose last layer is scaled by 0.01)
    src = _write_policy(tmp_path / "agent.pt", rcfg, actor.state_dict(), {})
    obs = TensorDict({"policy": torch.randn(7, 54)}, batch_size=[7])
    with torch.no_grad():
        want = load_policy(src)(obs)
    for init, same in ((str(src), True), ("", False)):
        cfg.init_policy = init
        trainer = Trainer(cfg, tmp_path / f"run{int(same)}", NominalPrior())
        trainer._build()
        with torch.no_grad():
            got = copy.deepcopy(trainer.alg.get_policy()).eval()(obs)
        assert torch.allclose(got, want) == same

    base = ["train", "--kernel", str(kernel_file), "--device", "cpu", "--preset", "fast", "--terrain", "flat",
            "--envs", "8", "--steps", "100"]
    out = tmp_path / "cli"
    r = runner.invoke(app, [*base, "--init", str(src), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "train.json").read_text())["train"]["init_policy"] == str(src.resolve())
    assert f"--init {src.resolve()}" in (out / "command.txt").read_text()

    paper = preset_config("paper", num_envs=8)
    other = _write_policy(tmp_path / "paper.pt", rsl_rl_config(paper), build_actor(rsl_rl_config(paper), 54, 12)
                          .state_dict(), {})
    for args, needle in (([str(tmp_path / "missing.pt")], "does not exist"),
                         ([str(other)], "differs from the fast preset's"),
                         ([str(src), "--resume"], "not both")):
        bad = tmp_path / "bad"
        r = runner.invoke(app, [*base, "--out", str(bad), "--init", *args])
        one_line_error(r, needle)
        assert not bad.exists()


def test_mirror_loss_makes_the_actor_symmetric(tmp_path, kernel_file):
    """``ppo.symmetry``: with the mirror loss the PPO update pulls the actor towards left-right
    symmetry (its action on a mirrored observation closer to its mirrored action than the same
    run's without it, from the same start), ``loss_symmetry`` is logged, and augmentation runs;
    ``"off"`` (the paper) passes no ``symmetry_cfg`` to rsl-rl-lib."""
    from kresl_warp.training.symmetry import mirror_action, mirror_obs

    gaps = {}
    for mode in ("off", "loss", "augment"):
        cfg = _small_config(kernel_file, iterations=4)
        cfg.ppo.symmetry, cfg.ppo.mirror_loss_coeff = mode, 100.0
        cfg.ppo.output_gain, cfg.ppo.schedule = 1.0, "fixed"  # a fresh actor far from symmetric
        assert (rsl_rl_config(cfg)["algorithm"]["symmetry_cfg"] is None) == (mode == "off")
        trainer = Trainer(cfg, tmp_path / mode, NominalPrior())
        trainer.run()
        obs = trainer.env.get_observations()  # states the run visits
        actor = load_policy(tmp_path / mode)
        with torch.no_grad():
            a = actor(obs)
            b = actor(TensorDict({"policy": mirror_obs(obs["policy"])}, batch_size=obs.batch_size))
        gaps[mode] = float((mirror_action(b) - a).pow(2).mean())
        logged = [float(r["loss_symmetry"]) for r in _rows(tmp_path / mode)]
        assert all(math.isnan(v) for v in logged) == (mode == "off")
    assert gaps["loss"] < 0.5 * gaps["off"], gaps
