"""Every config field from the command line and from a file (issue #25; ``kresl_warp/overrides.py``).

``--set section.field=value`` parsed by the field's type, refusals in one line with exit 2,
``--show-config`` layering defaults < preset < ``--config`` file < flags < ``--set``, and a
training run reproduced from the ``train.json`` it wrote (same weights)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from kresl_warp import overrides as ov
from kresl_warp.cli.app import app
from kresl_warp.errors import BadInput
from kresl_warp.config import CommandConfig, PushConfig
from kresl_warp.envs.config import ResidualEnvConfig
from kresl_warp.kernel.fit import FitConfig
from kresl_warp.mpc.collect import CollectConfig
from kresl_warp.train import PAPER_ROLLOUT, PPOConfig, TrainConfig, preset_config
from helpers import one_line_error

runner = CliRunner()


# ----------------------------------------------------------------------------------------------
# the generic layer on a small config of its own
# ----------------------------------------------------------------------------------------------


@dataclass
class Inner:
    rate: float = field(default=0.5, metadata={"ge": 0, "le": 1})
    count: int = field(default=3, metadata={"gt": 0})
    span: tuple[float, float] = field(default=(1.0, 2.0), metadata={"ordered": True})
    layers: tuple[int, ...] = (64, 64)
    mode: Literal["a", "b"] = "a"
    pick: str = field(default="x", metadata={"choices": ("x", "y")})


@dataclass
class Outer:
    flag: bool = False
    name: str = "n"
    limit: int | None = None
    inner: Inner = field(default_factory=Inner)
    extra: dict[str, str] = field(default_factory=dict)


def _set(*items):
    return ov.resolve(Outer(), root="top", sets=list(items))


@pytest.mark.parametrize("item, path, want", [
    ("flag=true", ("flag",), True), ("flag=off", ("flag",), False), ("flag=1", ("flag",), True),
    ("name=hello world", ("name",), "hello world"),
    ("limit=7", ("limit",), 7), ("limit=none", ("limit",), None), ("limit=1e3", ("limit",), 1000),
    ("inner.rate=0.25", ("inner", "rate"), 0.25), ("inner.rate=1", ("inner", "rate"), 1.0),
    ("inner.count=20_000", ("inner", "count"), 20000),
    ("inner.span=0.5,3", ("inner", "span"), (0.5, 3.0)), ("inner.span=[0.5, 3]", ("inner", "span"), (0.5, 3.0)),
    ("inner.layers=32,32,16", ("inner", "layers"), (32, 32, 16)), ("inner.layers=[]", ("inner", "layers"), ()),
    ("inner.mode=b", ("inner", "mode"), "b"), ("inner.pick=y", ("inner", "pick"), "y"),
    ("top.flag=yes", ("flag",), True),  # the root may be named
    ("extra.key=v", ("extra",), {"key": "v"}),  # a dict field takes one key
])
def test_set_parses_each_type(item, path, want):
    cfg = _set(item)
    got = cfg
    for name in path:
        got = getattr(got, name)
    assert got == want and type(got) is type(want)
    assert Outer() == Outer()  # the base is not changed
    assert ov.resolve(Outer(), root="top").inner.rate == Inner().rate


@pytest.mark.parametrize("item, needle", [
    ("nope.rate=1", "top has no field or section 'nope'; fields: flag, name, limit, inner, extra"),
    ("inner.rat=1", "inner has no field 'rat'; choose from: rate, count, span, layers, mode, pick"),
    ("inner=1", "inner is a section"),
    ("inner.rate=abc", "inner.rate needs a finite number in [0, 1], got 'abc'"),
    ("inner.rate=nan", "inner.rate needs a finite number in [0, 1], got 'nan'"),
    ("inner.rate=inf", "inner.rate needs a finite number"),
    ("inner.rate=1.5", "inner.rate needs a finite number in [0, 1], got 1.5"),
    ("inner.count=0", "inner.count needs an integer > 0, got 0"),
    ("inner.count=2.5", "inner.count needs an integer > 0, got '2.5'"),
    ("inner.span=1", "inner.span needs 2 numbers as a,b"),
    ("inner.span=3,1", "not decreasing"),
    ("inner.span=1,nan", "inner.span needs 2 numbers"),
    ("inner.mode=c", "inner.mode needs one of: a, b, got 'c'"),
    ("inner.pick=z", "inner.pick needs one of: x, y, got 'z'"),
    ("flag=maybe", "top.flag needs true or false, got 'maybe'"),
    ("limit=many", "top.limit needs an integer or none"),
    ("flag", "--set expects key=value"),
])
def test_set_refusals_name_the_field(item, needle):
    with pytest.raises(BadInput) as exc:
        _set(item)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg
    assert msg.startswith(f"--set {item}") or "expects key=value" in msg


def test_file_layer_checks_types_and_refuses_unknown_keys(tmp_path):
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"limit": 4, "inner": {"span": [0, 5], "count": 2.0}, "extra": {"k": 1}}))
    cfg = ov.resolve(Outer(), root="top", config=good)
    assert cfg.limit == 4 and cfg.inner.span == (0.0, 5.0) and cfg.inner.count == 2 and cfg.extra == {"k": "1"}
    assert cfg.inner.rate == Inner().rate  # a partial file leaves the rest alone
    for doc, needle in (({"inner": {"rat": 1}}, "inner has no field 'rat'"),
                        ({"bogus": 1}, "the top level has no field 'bogus'"),
                        ({"inner": {"rate": "0.5"}}, "inner.rate needs a finite number"),
                        ({"inner": {"count": True}}, "inner.count needs an integer"),
                        ({"inner": 3}, "inner needs a JSON object")):
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps(doc))
        with pytest.raises(BadInput, match=needle):
            ov.resolve(Outer(), root="top", config=bad)
    bad.write_text('{"inner": {"rate": NaN}}')  # Python's json reads NaN
    with pytest.raises(BadInput, match="inner.rate needs a finite number"):
        ov.resolve(Outer(), root="top", config=bad)


def test_sections_are_found_by_their_own_name():
    """``command.d_min`` is ``env.command.d_min`` in a TrainConfig: any field added to a section
    (CommandConfig's chase-law gains) is settable without the module knowing it."""
    cfg = ov.resolve(TrainConfig(), root="train", sets=["command.d_min=0.4", "env.command.vx_max=0.3",
                                                        "ppo.gamma=0.95", "reward.lin_vel=0.01,20",
                                                        "train.seed=3"])
    assert cfg.env.command.d_min == 0.4 and cfg.env.command.vx_max == 0.3
    assert cfg.ppo.gamma == 0.95 and cfg.env.reward.lin_vel == (0.01, 20.0) and cfg.seed == 3
    import dataclasses

    for f in dataclasses.fields(CommandConfig):  # every field of the section, whatever it holds
        value = getattr(CommandConfig(), f.name)
        if isinstance(value, float):
            got = ov.resolve(TrainConfig(), root="train", sets=[f"command.{f.name}={value + 0.125}"])
            assert getattr(got.env.command, f.name) == value + 0.125


# ----------------------------------------------------------------------------------------------
# the commands: one error line, exit 2, no traceback
# ----------------------------------------------------------------------------------------------




BAD_SETS = [
    ("nosuch.x=1", "has no field or section 'nosuch'"),
    ("{sec}.nosuch=1", "has no field", "'nosuch'"),
    ("{int}=abc", "needs an integer", "{int}"),
    ("{float}=nan", "needs a finite number", "{float}"),
    ("{float}=inf", "needs a finite number", "{float}"),
    ("{int}=0", "> 0, got 0", "{int}"),
]
COMMANDS = {
    # command: (section with a field, an int field > 0, a float field)
    "train": ("ppo", "ppo.num_learning_epochs", "ppo.gamma"),
    "eval": ("eval", "eval.episodes", "eval.time_per_target"),
    "collect": ("sim", "sim.substeps", "sim.physics_dt"),
    "fit-kernel": ("fit", "fit.epochs", "fit.lr"),
}


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize("bad", BAD_SETS, ids=[b[0] for b in BAD_SETS])
def test_bad_set_is_one_line_exit_2(command, bad, tmp_path):
    sec, int_f, float_f = COMMANDS[command]
    fill = lambda s: s.format(sec=sec, int=int_f, float=float_f)  # noqa: E731
    item, needles = fill(bad[0]), [fill(n) for n in bad[1:]]
    r = runner.invoke(app, [command, "--set", item, "--show-config"])
    one_line_error(r, f"--set {item}", *needles)


@pytest.mark.parametrize("item, needle", [
    ("ppo.gamma=0", "ppo.gamma needs a finite number in (0, 1], got 0.0"),
    ("ppo.gamma=1.01", "in (0, 1]"),
    ("ppo.lam=-0.1", "ppo.lam needs a finite number in [0, 1]"),
    ("lpf.alpha=2", "env.lpf.alpha needs a finite number in (0, 1]"),
    ("push.force=350,100", "env.push.force needs 2 numbers"),
    ("ppo.schedule=cosine", "ppo.schedule needs one of: fixed, adaptive"),
    ("ppo.activation=relu6", "ppo.activation needs one of: elu"),
    ("env.gait=gallop", "env.gait needs one of: walk, trot, bound"),
    ("sim.num_envs=-4", "env.sim.num_envs needs an integer > 0"),
    ("train.seed=-1", "train.seed needs an integer in [0, 4294967295], got -1"),  # the one seed rule (checks.seed)
    ("env.sim=1", "env.sim is a section"),
    ("rise=0.05", "training_mix has no parameter 'rise'"),  # no dot: the terrain's
    ("total_steps=5", "write train.total_steps"),
])
def test_train_ranges_and_choices(item, needle):
    r = runner.invoke(app, ["train", "--set", item, "--show-config"])
    one_line_error(r, needle)


def test_eval_terrain_set_keeps_working():
    r = runner.invoke(app, ["eval", "--terrain", "stairs", "--controller", "mpc", "--set", "rise=0.05",
                            "--set", "eval.episodes=4", "--show-config"])
    assert r.exit_code == 0, r.output
    cfg = json.loads(r.stdout)
    assert cfg["terrain_overrides"] == {"rise": "0.05"} and cfg["episodes"] == 4
    one_line_error(runner.invoke(app, ["eval", "--terrain", "stairs", "--set", "colour=red", "--show-config"]),
                    "stairs has no parameter 'colour'")
    one_line_error(runner.invoke(app, ["eval", "--terrain", "stairs", "--set", "rise=-1", "--show-config"]),
                    "rise must be > 0")


def test_bad_config_files_are_one_line(tmp_path):
    f = tmp_path / "train.json"
    for text, needle in (("{not json", "is not JSON"),
                         (json.dumps({"ppo": {}}), "not a kresl train configuration"),
                         (json.dumps({"train": {}, "extra": 1}), "unknown top-level key 'extra'"),
                         (json.dumps({"train": {"ppo": {"gama": 0.9}}}), "ppo has no field 'gama'"),
                         (json.dumps({"train": {"ppo": {"gamma": "high"}}}), "ppo.gamma needs a finite number"),
                         ('{"train": {"ppo": {"gamma": Infinity}}}', "ppo.gamma needs a finite number"),
                         (json.dumps({"train": {"kind": "kresl-eval"}}), "train.kind needs one of: kresl-train")):
        f.write_text(text)
        one_line_error(runner.invoke(app, ["train", "--config", str(f), "--show-config"]), f"--config {f}", needle)
    one_line_error(runner.invoke(app, ["train", "--config", str(tmp_path / "missing.json"), "--show-config"]),
                    "--config")
    f.write_text(json.dumps({"episodes": 0}))
    one_line_error(runner.invoke(app, ["eval", "--config", str(f), "--show-config"]), "eval.episodes needs")
    f.write_text(json.dumps({"sim": {"substeps": 0}}))
    one_line_error(runner.invoke(app, ["collect", "--config", str(f), "--show-config"]), "sim.substeps needs")
    f.write_text(json.dumps({"dropout": 1.0}))
    one_line_error(runner.invoke(app, ["fit-kernel", "--config", str(f), "--show-config"]), "fit.dropout needs")


# ----------------------------------------------------------------------------------------------
# --show-config: defaults < preset < file < flags < --set
# ----------------------------------------------------------------------------------------------


def _show(*args) -> dict:
    r = runner.invoke(app, [*args, "--show-config"])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def test_train_show_config_layers_in_order(tmp_path):
    d, paper = PPOConfig(), preset_config("paper", num_envs=8)
    # what each layer changes differs from the one below it
    assert paper.ppo.num_learning_epochs != d.num_learning_epochs and paper.ppo.activation != d.activation
    f = tmp_path / "partial.json"
    f.write_text(json.dumps({"train": {"seed": 5, "ppo": {"gamma": 0.9, "lam": 0.9, "activation": "elu"},
                                       "env": {"sim": {"num_envs": 32}, "push": {"duration": 0.2}}}}))
    got = _show("train", "--preset", "paper", "--config", str(f), "--envs", "8", "--device", "cpu",
                "--seed", "3", "--set", "ppo.lam=0.8", "--set", "train.seed=4", "--set", "command.vx_max=0.4")
    t = got["train"]
    # defaults: nothing above touches them
    assert t["env"]["command"]["d_min"] == CommandConfig().d_min
    assert t["env"]["push"]["interval"] == list(PushConfig().interval)
    assert t["env"]["t_stance"] == ResidualEnvConfig().t_stance
    # preset over defaults (the paper preset's PPO numbers, its rollout for --envs 8)
    assert t["preset"] == "paper" and t["random_episode_start"] is False
    assert t["ppo"]["num_learning_epochs"] == paper.ppo.num_learning_epochs == 10
    assert t["ppo"]["num_steps_per_env"] == paper.ppo.num_steps_per_env == round(PAPER_ROLLOUT / 8)
    assert t["ppo"]["schedule"] == "fixed" and t["ppo"]["lr_decay"] == paper.ppo.lr_decay
    # file over preset
    assert t["ppo"]["gamma"] == 0.9 and t["ppo"]["activation"] == "elu" and t["env"]["push"]["duration"] == 0.2
    # flags over file: --envs 8 (file 32), --seed 3 sets the three seeds (file: train.seed 5)
    assert t["env"]["sim"]["num_envs"] == 8 and t["env"]["seed"] == 3 and t["env"]["sim"]["seed"] == 3
    # --set over file and flags
    assert t["ppo"]["lam"] == 0.8 and t["seed"] == 4 and t["env"]["command"]["vx_max"] == 0.4
    # the printed config is what --config reads back
    f2 = tmp_path / "shown.json"
    f2.write_text(json.dumps(got))
    assert _show("train", "--config", str(f2)) == got


def test_train_show_config_of_the_fast_preset_is_the_preset():
    from kresl_warp.sim import size_for_cpu

    t = _show("train", "--preset", "fast", "--device", "cpu")["train"]
    want = preset_config("fast", device="cpu")
    size_for_cpu(want.env.sim)  # on the CPU the contact/constraint buffers are sized for it (issue #26)
    want = json.loads(ov.render({"train": want}))["train"]
    assert t == want
    assert t["env"]["sim"]["num_envs"] == 4096 and t["ppo"]["num_steps_per_env"] == PPOConfig().num_steps_per_env


def test_collect_fit_eval_show_config_layers(tmp_path):
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"targets": 50, "envs": 8, "sim": {"foot_friction": 0.6, "substeps": 4}}))
    c = _show("collect", "--config", str(f), "--envs", "4", "--set", "sim.substeps=10")
    assert c["targets"] == 50 and c["envs"] == 4 and c["sim"]["num_envs"] == 4  # flag over file; sim follows
    assert c["sim"]["foot_friction"] == 0.6 and c["sim"]["substeps"] == 10
    assert c["sim"]["init_height"] == CollectConfig().sim.init_height and c["gait"] == CollectConfig().gait
    one_line_error(runner.invoke(app, ["collect", "--set", "sim.num_envs=3", "--show-config"]),
                    "sim.num_envs follows collect.envs")

    f.write_text(json.dumps({"epochs": 7, "lr": 0.01, "depth": 2}))
    k = _show("fit-kernel", "--config", str(f), "--lr", "0.002", "--set", "depth=3", "--set", "fit.hidden=64")
    assert (k["epochs"], k["lr"], k["depth"], k["hidden"]) == (7, 0.002, 3, 64)
    assert k["batch_size"] == FitConfig().batch_size and k["dropout"] == FitConfig().dropout

    f.write_text(json.dumps({"episodes": 6, "time_per_target": 12.0, "terrain": "stairs"}))
    e = _show("eval", "--config", str(f), "--controller", "mpc", "--time-per-target", "9",
              "--set", "eval.episodes=5")
    assert (e["terrain"], e["controller"], e["episodes"], e["time_per_target"]) == ("stairs", "mpc", 5, 9.0)


# ----------------------------------------------------------------------------------------------
# a run reproduced from the config it wrote
# ----------------------------------------------------------------------------------------------


def _weights(run):
    alg = torch.load(run / "checkpoint.pt", weights_only=False)["alg"]
    return {f"{part}.{k}": v for part in ("actor_state_dict", "critic_state_dict") for k, v in alg[part].items()}


def test_train_from_its_written_config_gives_the_same_weights(tmp_path, kernel_file):
    """Two PPO iterations from flags and --set; then ``--config`` of the train.json it wrote (and
    nothing else): the same resolved config and bit-identical actor and critic weights."""
    first, second = tmp_path / "flags", tmp_path / "file"
    r = runner.invoke(app, ["train", "--kernel", str(kernel_file), "--device", "cpu", "--preset", "fast",
                            "--terrain", "flat", "--envs", "4", "--steps", "64", "--seed", "7", "--out", str(first),
                            "--set", "ppo.num_steps_per_env=8", "--set", "ppo.num_learning_epochs=2",
                            "--set", "ppo.num_mini_batches=2", "--set", "ppo.gamma=0.97",
                            "--set", "ppo.entropy_coef=0.001", "--set", "push.force=50,100",
                            "--set", "spawn_radius=1.5"])
    assert r.exit_code == 0, r.output
    assert "it 2/2" in r.output
    written = json.loads((first / "train.json").read_text())
    t = written["train"]
    assert t["ppo"]["gamma"] == 0.97 and t["ppo"]["num_steps_per_env"] == 8 and t["env"]["push"]["force"] == [50, 100]
    assert t["env"]["terrain_overrides"] == {"spawn_radius": "1.5"} and t["seed"] == 7
    assert written["rsl_rl"]["algorithm"]["gamma"] == 0.97
    assert not [p for p in first.iterdir() if ".tmp" in p.name]
    # what --show-config says the file resolves to is the file
    assert _show("train", "--config", str(first / "train.json"))["train"] == t

    r = runner.invoke(app, ["train", "--config", str(first / "train.json"), "--out", str(second)])
    assert r.exit_code == 0, r.output
    assert json.loads((second / "train.json").read_text()) == written
    a, b = _weights(first), _weights(second)
    assert sorted(a) == sorted(b) and len(a) > 4
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert "--config" in (second / "command.txt").read_text()
    # --resume keeps the run's own settings
    r = runner.invoke(app, ["train", "--resume", "--out", str(second), "--set", "ppo.gamma=0.5"])
    one_line_error(r, "--resume continues with the run's own train.json")
