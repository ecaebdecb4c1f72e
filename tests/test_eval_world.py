"""`kresl eval --set eval.env...`: the evaluation world's configuration (chase-law gains, fall
test, physics) is settable, reaches every controller's world (in this process and in the
``--jobs`` parts), is written into ``eval.json`` and read back from it; the fields each world's
run sets itself are refused with one line naming the flag to use."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from kresl_warp.cli.app import app
from kresl_warp.config import CommandConfig, PDConfig, SimConfig, to_dict
from kresl_warp.envs.config import FallConfig, RewardConfig
from helpers import one_line_error

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def _show(*args) -> dict:
    r = runner.invoke(app, ["eval", *args, "--show-config"])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)




def test_default_world_is_the_paper_one():
    """Without --set the world is the residual env's SPEC defaults with random pushes off (on the
    CPU, MuJoCo-Warp's buffers sized for it; ``--buffers newton`` leaves them to Newton)."""
    from kresl_warp.sim import CPU_EVAL_NJMAX, size_for_cpu

    env = _show()["env"]
    assert env["command"] == to_dict(CommandConfig())
    assert env["fall"] == to_dict(FallConfig()) and env["reward"] == to_dict(RewardConfig())
    assert env["pd"] == to_dict(PDConfig()) and env["sim"] == to_dict(size_for_cpu(SimConfig(), njmax=CPU_EVAL_NJMAX))
    assert _show("--buffers", "newton")["env"]["sim"] == to_dict(SimConfig())
    assert env["push"]["enabled"] is False and env["gait"] == "trot"


def test_show_config_sets_world_fields():
    env = _show("--set", "eval.env.command.k_cross=2.5", "--set", "fall.min_height=0.2",
                "--set", "env.sim.foot_friction=0.6", "--set", "rise=0.05", "--terrain", "stairs")["env"]
    assert env["command"]["k_cross"] == 2.5 and env["fall"]["min_height"] == 0.2
    assert env["sim"]["foot_friction"] == 0.6
    assert env["command"]["k_yaw"] == CommandConfig().k_yaw  # the rest untouched


@pytest.mark.parametrize("item, needle", [
    ("eval.env.command.k_crosss=1", "env.command has no field 'k_crosss'"),
    ("eval.env.nosuch.x=1", "env has no field 'nosuch'"),
    ("eval.env.command.k_cross=fast", "env.command.k_cross needs a finite number"),
    ("eval.env.fall.max_tilt_deg=500", "env.fall.max_tilt_deg needs a finite number in (0, 180]"),
    ("eval.env.gait=gallop", "env.gait needs one of: walk, trot, bound"),
    ("eval.env.command=1", "env.command is a section"),
    # the fields every world's run sets: the flag to use instead
    ("eval.env.sim.seed=3", "set --seed instead"),
    ("eval.env.seed=3", "set --seed instead"),
    ("sim.num_envs=4", "set --episodes instead"),
    ("eval.env.sim.device=cuda:0", "set --device instead"),
    ("eval.env.terrain=stairs", "set --terrain instead"),
    ("eval.env.terrain_overrides.rise=0.05", "set the terrain parameters (--set KEY=VALUE"),
    ("eval.env.episode_s=10", "set --time-per-target instead"),
    ("eval.env.push.enabled=true", "set --pushes and --push-stride instead"),
    ("eval.env.push.force=400,500", "set --pushes and --push-stride instead"),
    ("eval.env.push.substep_stride=5", "set --push-stride instead"),
    # chase-law ranges
    ("command.side_max=-1", "needs a finite number >= 0"),
    ("command.k_side=nan", "needs a finite number >= 0"),
])
def test_bad_world_sets_are_one_line(item, needle):
    one_line_error(runner.invoke(app, ["eval", "--set", item, "--show-config"]), f"--set {item}", needle)


def test_owned_field_in_a_config_file_is_refused(tmp_path):
    f = tmp_path / "config.json"
    f.write_text(json.dumps({"env": {"sim": {"seed": 5}}}))
    r = runner.invoke(app, ["eval", "--config", str(f), "--show-config"])
    one_line_error(r, f"--config {f}: env.sim.seed follows --seed", "set --seed instead")
    f.write_text(json.dumps({"env": {"command": {"k_cross": 3.0}}}))
    assert _show("--config", str(f))["env"]["command"]["k_cross"] == 3.0
    old = tmp_path / "eval.json"  # an eval.json from before the config was recorded
    old.write_text(json.dumps({"meta": {}, "terrains": [], "push_sweep": None}))
    one_line_error(runner.invoke(app, ["eval", "--config", str(old), "--show-config"]), "records no config")


def test_world_set_reaches_the_run_and_eval_json_reproduces_it(tmp_path, monkeypatch):
    """A fall test no robot can pass (trunk 1 m above its feet) ends the episode at the first step
    as a fall; eval.json records the world, and ``--config eval.json`` resolves to the same config."""
    monkeypatch.chdir(ROOT)
    out = tmp_path / "e"
    r = runner.invoke(app, ["eval", "--terrain", "flat", "--controller", "kernel", "--episodes", "1",
                            "--time-per-target", "0.5", "--jobs", "1", "--set", "eval.env.fall.min_height=1.0",
                            "--out", str(out)])
    assert r.exit_code == 0, r.output
    data = json.loads((out / "eval.json").read_text())
    kernel = data["terrains"][0]["controllers"]["kernel"]
    assert kernel["summary"]["fall"][0] == 1.0 and kernel["episodes"]["steps"] == [1]
    assert data["config"]["env"]["fall"]["min_height"] == 1.0
    assert _show("--config", str(out / "eval.json")) == data["config"]


def test_jobs_parts_get_the_same_world(tmp_path, monkeypatch):
    """With --jobs every world runs as its own ``kresl eval``: the MPC part and the kernel part both
    use the world config given (both fall at once), and a part's command carries it."""
    from kresl_warp.evaluation.jobs import unit_command

    args = dict(push_stride=1, episodes=1, attempts=1, time_per_target=0.5, kernel="k.pt", agent=None, device="cpu",
                seed=0, sets=["rise=0.05"], world=["eval.env.fall.min_height=1.0"])
    for unit in (("stairs", "kernel"), ("pushes", "mpc")):
        cmd = unit_command(unit, args, tmp_path / "d")
        assert [cmd[i + 1] for i, w in enumerate(cmd) if w == "--set"][-1] == "eval.env.fall.min_height=1.0"
    monkeypatch.chdir(ROOT)
    out = tmp_path / "e"
    r = runner.invoke(app, ["eval", "--terrain", "flat", "--controller", "mpc,kernel", "--episodes", "1",
                            "--time-per-target", "0.5", "--jobs", "2", "--workers", "0", "--separate",
                            "--set", "fall.min_height=1.0", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "started flat mpc" in r.output and "started flat kernel" in r.output
    ctrls = json.loads((out / "eval.json").read_text())["terrains"][0]["controllers"]
    for name in ("mpc", "kernel"):
        assert ctrls[name]["summary"]["fall"][0] == 1.0 and ctrls[name]["episodes"]["steps"] == [1], name


def test_every_runner_builds_its_world_from_the_config():
    """The MPC and the kernel worlds get the config's chase-law gains and physics; the per-run
    fields (batch, seed, pushes) stay the protocol's; the config given is not changed."""
    from kresl_warp.envs.prior import NominalPrior
    from kresl_warp.evaluation.config import eval_world
    from kresl_warp.evaluation.plan import protocol_plan
    from kresl_warp.evaluation.runners import make_runner

    cfg = eval_world()
    cfg.command.k_cross, cfg.sim.foot_friction, cfg.fall.contact_steps = 2.5, 0.6, 3
    plan = protocol_plan(None, 2, 0)
    for group in (["mpc"], ["kernel"]):
        r = make_runner(group, plan, "flat", None, kernel=NominalPrior(), policy=None, device="cpu", seed=7,
                        workers=0, episode_s=20.0, env_cfg=cfg)
        try:
            cg = r.expert.cg if group == ["mpc"] else r.env.cg
            assert cg.command_cfg.k_cross == 2.5
            assert r.world.cfg.foot_friction == 0.6 and r.world.num_envs == 2 and r.world.cfg.seed == 7
        finally:
            r.close()
    assert cfg.sim.num_envs == SimConfig().num_envs and cfg.sim.seed == 0  # not changed


def test_changed_world_fields_pass_on_as_sets_exactly():
    """What a ``--jobs`` part is given: the ``--set`` items of every changed field, which resolve
    back to the very same world (floats to the bit, tuples, none, booleans, strings)."""
    from kresl_warp import overrides as ov
    from kresl_warp.evaluation.config import WORLD_DERIVED, EvalConfig, eval_world

    cfg = eval_world()
    assert ov.diff_sets(cfg, eval_world(), "eval.env.") == []
    cfg.command.k_cross, cfg.sim.nconmax, cfg.sim.use_graph = 0.1 + 0.2, 64, False
    cfg.reward.lin_vel, cfg.gait, cfg.fall.contact_steps = (0.01, 1e-7), "walk", 3
    items = ov.diff_sets(cfg, eval_world(), "eval.env.")
    assert len(items) == 6
    back = ov.resolve(EvalConfig(), root="eval", sets=items,
                      derived=WORLD_DERIVED).env
    assert back == cfg
