"""Issue #24 (hardening), at the CLI: every refusal is exit code 2 with one ``error:`` line, no
traceback, and leaves every earlier output byte for byte as it was; Ctrl-C saves and says what."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from kresl_warp import checks
from kresl_warp.cli.app import app
from kresl_warp.errors import BadInput

ROOT = Path(__file__).resolve().parents[1]
KERNEL = ROOT / "kresl_warp" / "pretrained" / "kernel_base.pt"
runner = CliRunner()


def md5s(*roots: Path) -> dict[str, str]:
    """md5 of every file under ``roots`` (files or folders)."""
    out = {}
    for root in roots:
        for f in sorted(root.rglob("*")) if root.is_dir() else [root]:
            if f.is_file():
                out[str(f)] = hashlib.md5(f.read_bytes()).hexdigest()
    return out


def out_for(args: list[str], tmp_path: Path) -> Path:
    """A new ``--out`` for ``kresl ARGS``: a mesh file for ``terrain``, else a folder."""
    return tmp_path / ("p.glb" if "terrain" in args else "o")


def earlier(tmp_path: Path) -> Path:
    """A folder of earlier outputs that no refused command may touch."""
    d = tmp_path / "earlier"
    d.mkdir(exist_ok=True)
    (d / "eval.json").write_text('{"earlier": true}\n')
    (d / "dataset.npz").write_bytes(b"earlier bytes")
    return d


def refused(args: list[str], needle: str, *keep: Path, env: dict | None = None) -> str:
    """Run ``kresl ARGS``; assert exit 2, exactly one ``error:`` line holding ``needle``, no
    traceback, and the md5 of every file under ``keep`` unchanged. Returns the error line."""
    before = md5s(*keep)
    r = runner.invoke(app, args, env=env)
    errors = [ln for ln in r.output.splitlines() if ln.startswith("error: ")]
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    assert len(errors) == 1 and needle in errors[0], r.output
    assert "Traceback" not in r.output
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit), r.exception
    assert md5s(*keep) == before
    return errors[0]


def refused_into_a_new_out(args: list[str], needle: str, tmp_path: Path) -> None:
    """:func:`refused` beside earlier outputs, into a new ``--out`` that must not appear."""
    out = out_for(args, tmp_path)
    refused([*args, "--out", str(out)], needle, earlier(tmp_path))
    assert not out.exists()


# ------------------------------------------------------------------ #21 item 3: errors in the core
def test_core_never_imports_the_cli():
    from kresl_warp.cli import common

    assert common.BadInput is BadInput and issubclass(BadInput, ValueError)
    for f in list((ROOT / "kresl_warp").rglob("*.py")) + list((ROOT / "terrains").rglob("*.py")) + \
            list((ROOT / "kernels").rglob("*.py")):
        if "cli" in f.relative_to(ROOT).parts[:2]:
            continue
        assert not re.search(r"^\s*(from|import)\s+(kresl_warp\.cli|\.+cli\b)", f.read_text(), re.M), f


# ------------------------------------------------------------------ 1. memory estimates
@pytest.mark.parametrize("args", [
    ["bench", "--envs", "100000000", "--device", "cpu", "--seconds", "1"],
    ["collect", "--targets", "2", "--envs", "100000000"],
    ["eval", "--terrain", "flat", "--controller", "kernel", "--episodes", "100000000"],
    ["terrain", "export", "perlin", "--set", "resolution=0.0001"],
])
def test_requests_that_cannot_fit_are_refused_with_the_estimate(args, tmp_path):
    refused_into_a_new_out(args, "of memory, more than the", tmp_path)


@pytest.mark.parametrize("args", [
    ["bench", "--envs", "64", "--seconds", "1"],
    ["collect", "--targets", "2", "--envs", "4"],
    ["eval", "--terrain", "flat", "--controller", "kernel", "--episodes", "16"],
    ["terrain", "export", "perlin"],
    ["train", "--kernel", str(KERNEL), "--envs", "64", "--device", "cpu"],
])
def test_memory_limit_env_var_lowers_the_limit(args, tmp_path):
    e, out = earlier(tmp_path), out_for(args, tmp_path)
    line = refused([*args, "--out", str(out)], "needs about", e, env={checks.MEMORY_LIMIT_ENV: "1000000"})
    assert checks.MEMORY_LIMIT_ENV in line and "977 KiB" in line
    assert not out.exists()


def test_memory_helper(monkeypatch):
    monkeypatch.setenv(checks.MEMORY_LIMIT_ENV, "2048")
    checks.memory("a small thing", 2000)
    with pytest.raises(BadInput, match=r"a big thing needs about 2.93 KiB of memory, more than the 2 KiB"):
        checks.memory("a big thing", 3000)
    monkeypatch.setenv(checks.MEMORY_LIMIT_ENV, "lots")
    with pytest.raises(BadInput, match="must be a number of bytes"):
        checks.memory("x", 1)


# ------------------------------------------------------------------ 2. non-finite numbers
@pytest.mark.parametrize("args, needle", [
    (["bench", "--seconds", "inf"], "--seconds must be a finite number"),
    (["bench", "--seconds", "nan"], "--seconds must be a finite number"),
    (["collect", "--stance", "inf"], "--stance must be a finite number"),
    (["collect", "--stance", "0.001"], "--stance must be >= 0.05"),
    (["train", "--kernel", str(KERNEL), "--minutes", "nan"], "--minutes must be a finite number"),
    (["eval", "--time-per-target", "nan"], "--time-per-target must be a finite number"),
    (["eval", "--time-per-target", "inf"], "--time-per-target must be a finite number"),
    (["fit-kernel", "--data", "d", "--lr", "inf"], "--lr must be a finite number"),
    (["fit-kernel", "--data", "d", "--lr", "nan"], "--lr must be a finite number"),
    (["analyze", "velocity", "--mpc", "--seconds", "inf"], "--seconds must be a finite number"),
    (["terrain", "export", "perlin", "--set", "amplitude=inf"], "needs a finite number"),
    (["terrain", "export", "perlin", "--set", "resolution=nan"], "needs a finite number"),
])
def test_non_finite_numbers_are_refused(args, needle, tmp_path):
    refused_into_a_new_out(args, needle, tmp_path)


# ------------------------------------------------------------------ 3. seeds
@pytest.mark.parametrize("args, needle", [
    (["collect", "--seed", "-1"], "--seed must be an integer in [0, 4294967295], got -1"),
    (["train", "--kernel", str(KERNEL), "--seed", "-1"], "--seed must be an integer in [0, 4294967295], got -1"),
    (["eval", "--seed", "-1"], "--seed must be an integer in [0, 4294967295], got -1"),
    (["fit-kernel", "--data", "d", "--seed", "-1"], "--seed must be an integer in [0, 4294967295], got -1"),
    (["fit-kernel", "--data", "d", "--seed", "4294967295", "--seeds", "2"], "--seed must be an integer in [0, 4294967294]"),
    (["terrain", "export", "perlin", "--set", "seed=-1"], "perlin: seed must be an integer in [0, 4294967295]"),
])
def test_negative_seeds_are_refused_by_one_rule(args, needle, tmp_path):
    refused_into_a_new_out(args, needle, tmp_path)


# ------------------------------------------------------------------ 4. outputs checked up front
@pytest.fixture
def a_file(tmp_path) -> Path:
    f = tmp_path / "a_file"
    f.write_text("earlier\n")
    return f


@pytest.mark.parametrize("args", [
    ["collect", "--targets", "1", "--envs", "1"],
    ["bench", "--envs", "1"],
    ["eval", "--terrain", "flat", "--controller", "kernel", "--episodes", "1"],
    ["fit-kernel", "--data", "d"],
    ["train", "--kernel", str(KERNEL), "--envs", "1", "--device", "cpu"],
    ["analyze", "velocity", "--mpc"],
    ["terrain", "export", "flat"],
])
def test_a_file_as_parent_of_out_is_refused(args, a_file, tmp_path):
    e = earlier(tmp_path)
    name = "x.glb" if "terrain" in args else "x.json" if "bench" in args else "x"
    refused([*args, "--out", str(a_file / name)], "is a file, not a folder", e, a_file)


@pytest.mark.parametrize("args, needle", [
    (["collect", "--targets", "1"], "is a file; give a folder"),
    (["eval", "--terrain", "flat"], "is a file; give a folder"),
    (["train", "--kernel", str(KERNEL)], "is a file; give a folder"),
])
def test_a_file_where_a_folder_goes_is_refused(args, needle, a_file, tmp_path):
    refused([*args, "--out", str(a_file)], needle, a_file)


@pytest.mark.parametrize("args", [["bench", "--envs", "1"], ["terrain", "export", "flat"]])
def test_a_folder_where_a_file_goes_is_refused(args, tmp_path):
    folder = tmp_path / ("x.glb" if "terrain" in args else "x.json")
    folder.mkdir()
    (folder / "earlier.txt").write_text("earlier\n")
    refused([*args, "--out", str(folder)], "is a folder; give a file name", folder)


def test_read_only_place_is_refused_before_the_run(tmp_path, monkeypatch):
    def read_only(*a, **k):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(checks.tempfile, "mkstemp", read_only)
    e = earlier(tmp_path)
    refused(["bench", "--envs", "1", "--out", str(tmp_path / "b.json")], "Read-only file system", e)
    refused(["collect", "--targets", "1", "--out", str(tmp_path / "c")], "Read-only file system", e)
    assert not (tmp_path / "c").exists()


# ------------------------------------------------------------------ 5. corrupt checkpoint on --resume
def _run_dir(tmp_path: Path, checkpoint: bytes) -> Path:
    import json

    from kresl_warp.config import to_dict
    from kresl_warp.train import CHECKPOINT, CONFIG, preset_config

    run = tmp_path / "run"
    run.mkdir()
    cfg = preset_config("fast", num_envs=2, device="cpu")
    cfg.kernel = str(KERNEL)
    (run / CONFIG).write_text(json.dumps({"train": to_dict(cfg), "rsl_rl": {}}))
    (run / CHECKPOINT).write_bytes(checkpoint)
    (run / "metrics.csv").write_text("iteration\n1\n")
    return run


def _real_checkpoint_bytes(tmp_path: Path) -> bytes:
    from kresl_warp.train import RUN_KIND

    p = tmp_path / "full.pt"
    torch.save({"format": RUN_KIND, "alg": {"w": torch.randn(4000)}, "iteration": 1}, p)
    return p.read_bytes()


@pytest.mark.parametrize("make, needle", [
    (lambda tmp: _real_checkpoint_bytes(tmp)[:5000], "is not a readable checkpoint: it is a truncated zip archive"),
    (lambda tmp: KERNEL.read_bytes(), "is not a kresl train checkpoint or policy file"),
    (lambda tmp: b"", "not a readable checkpoint: it is an empty file"),
])
def test_resume_from_a_corrupt_checkpoint_is_refused_up_front(make, needle, tmp_path):
    run = _run_dir(tmp_path, make(tmp_path))
    stale = run / ".checkpoint.pt.k3x9q2ab.tmp.pt"
    stale.write_bytes(b"")
    keep = md5s(run)
    keep.pop(str(stale))
    refused(["train", "--resume", "--out", str(run), "--device", "cpu"], needle)
    assert md5s(run) == keep  # the earlier files as they were; the killed save's 0-byte temp is gone
    assert not stale.exists()


# ------------------------------------------------------------------ 6. no silent overwrites
def test_eval_refuses_an_earlier_evaluation_without_force(tmp_path):
    out = tmp_path / "e"
    out.mkdir()
    for name in ("eval.json", "eval.md", "trajectories_flat.npz"):
        (out / name).write_text(f"earlier {name}\n")
    refused(["eval", "--terrain", "flat", "--controller", "kernel", "--episodes", "1", "--out", str(out)],
            "holds an earlier evaluation (eval.json, eval.md, trajectories_flat.npz); pass --force", out)


def test_eval_video_and_bench_out_refuse_existing_files(tmp_path):
    video, js = tmp_path / "v.mp4", tmp_path / "b.json"
    video.write_bytes(b"earlier video")
    js.write_text("[]\n")
    refused(["eval", "--terrain", "flat", "--controller", "kernel", "--episodes", "1", "--out",
             str(tmp_path / "e"), "--video", str(video)], f"{video} exists; pass --force", video, js)
    assert not (tmp_path / "e").exists()
    refused(["bench", "--envs", "1", "--out", str(js)], f"{js} exists; pass --force", video, js)


# ------------------------------------------------------------------ 7. Ctrl-C and killed saves
class _FakeArray:
    def __init__(self, a):
        self.a = a

    def numpy(self):
        return self.a

    def assign(self, a):
        self.a[:] = a


class _FakeWorld:
    """Stands in for :class:`kresl_warp.sim.World` (no physics: the collect loop is under test)."""

    def __init__(self, sim):
        self.body_contact = _FakeArray(np.zeros(sim.num_envs, np.int32))
        self.blowup_count = _FakeArray(np.zeros(sim.num_envs, np.int32))


class _FakeExpert:
    """Reaches a target every 3rd step in every env; Ctrl-C at step ``stop``."""

    stop = 8

    def __init__(self, world, **kw):
        from kresl_warp.mpc import swing as sw

        self.sw, self.k, n = sw, 0, len(world.body_contact.a)
        self.labels = _FakeArray(np.zeros((n, 12), np.float32))
        self.step_height = _FakeArray(np.zeros(n, np.float32))
        self.ride_height = _FakeArray(np.zeros(n, np.float32))
        self.n = n

    def step(self):
        self.k += 1
        if self.k == self.stop:
            raise KeyboardInterrupt
        pack = np.zeros((self.n, self.sw.PACK), np.float32)
        pack[:, self.sw.OFF_POS + 2] = 0.28
        pack[:, self.sw.OFF_REACHED] = float(self.k % 3 == 0)
        return pack

    def new_targets(self, mask):
        pass

    def reset(self, mask):
        pass

    def close(self):
        pass


def test_collect_ctrl_c_saves_a_partial_dataset_marked_incomplete(tmp_path, monkeypatch):
    import json

    import kresl_warp.mpc.collect as mc
    import kresl_warp.sim as sim
    from kresl_warp.kernel.dataset import load_dataset

    monkeypatch.setattr(sim, "World", _FakeWorld)
    monkeypatch.setattr(mc, "MPCExpert", _FakeExpert)
    out = tmp_path / "c"
    out.mkdir()
    stale = out / ".dataset.npz.q8w7e6r5.tmp.npz"
    stale.write_bytes(b"")
    r = runner.invoke(app, ["collect", "--targets", "100", "--envs", "2", "--out", str(out)])
    assert r.exit_code == 130, r.output
    lines = [ln for ln in r.output.splitlines() if ln.startswith("interrupted: ")]
    assert len(lines) == 1 and "saved the 4 of 100 targets reached" in lines[0] and "Traceback" not in r.output
    meta = json.loads((out / "dataset.json").read_text())
    assert meta["complete"] is False and meta["counts"]["kept_segments"] == 4
    assert load_dataset(out).num_segments == 4
    assert not stale.exists()


def test_collect_ctrl_c_before_any_target_writes_nothing(tmp_path, monkeypatch):
    import kresl_warp.mpc.collect as mc
    import kresl_warp.sim as sim

    monkeypatch.setattr(sim, "World", _FakeWorld)
    monkeypatch.setattr(_FakeExpert, "stop", 2)
    monkeypatch.setattr(mc, "MPCExpert", _FakeExpert)
    r = runner.invoke(app, ["collect", "--targets", "5", "--envs", "2", "--out", str(tmp_path / "c")])
    assert r.exit_code == 130 and "interrupted: no target was reached yet; nothing written" in r.output
    assert not (tmp_path / "c" / "dataset.npz").exists()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    from test_kernel_fit import make_arrays

    from kresl_warp.kernel import dataset as kds

    path = tmp_path_factory.mktemp("data") / "ds"
    kds.save_dataset(path, make_arrays(8, 40), {"config": {}})
    return path


def test_fit_kernel_ctrl_c_says_what_was_saved(dataset, tmp_path, monkeypatch):
    from kresl_warp.kernel import fit as kfit
    from kresl_warp.kernel.model import load_kernel

    def epoch(self, epoch, *a):
        if epoch == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(kfit._Reporter, "epoch", epoch)
    out = tmp_path / "k"
    r = runner.invoke(app, ["fit-kernel", "--data", str(dataset), "--out", str(out), "--epochs", "3"])
    assert r.exit_code == 130, r.output
    lines = [ln for ln in r.output.splitlines() if ln.startswith("interrupted: ")]
    assert len(lines) == 1 and "kernel.pt hold(s) the best epoch so far" in lines[0]
    load_kernel(out / "kernel.pt")


def test_fit_kernel_force_clears_stale_epochs_and_lr_inf_leaves_no_out(dataset, tmp_path):
    out = tmp_path / "k"
    (out / "epochs").mkdir(parents=True)
    (out / "epochs" / "epoch_099.pt").write_bytes(b"from an earlier run")
    (out / ".kernel.pt.a1b2c3d4.tmp.pt").write_bytes(b"")
    r = runner.invoke(app, ["fit-kernel", "--data", str(dataset), "--out", str(out), "--epochs", "1", "--force",
                            "--keep-every", "1"])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (out / "epochs").iterdir()) == ["epoch_001.pt"]
    assert not (out / ".kernel.pt.a1b2c3d4.tmp.pt").exists()
    refused(["fit-kernel", "--data", str(dataset), "--out", str(tmp_path / "new"), "--lr", "inf"], "--lr", out)
    assert not (tmp_path / "new").exists()


def test_eval_ctrl_c_says_what_was_saved(tmp_path, monkeypatch):
    import kresl_warp.cli.evaluate as ev

    def stop(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(ev, "_run_eval", stop)
    out = tmp_path / "e"
    args = ["eval", "--terrain", "flat", "--controller", "kernel", "--episodes", "1", "--out", str(out)]
    r = runner.invoke(app, args)
    assert r.exit_code == 130 and "interrupted: nothing saved" in r.output, r.output
    part = out / ".parts" / "flat__kernel"
    part.mkdir(parents=True)
    (part / "eval.json").write_text("{}")
    r = runner.invoke(app, args)
    assert r.exit_code == 130 and "interrupted: 1 finished world(s) kept" in r.output, r.output


# ------------------------------------------------------------------ 8. the policy files of kresl train
@pytest.fixture(scope="module")
def train_run(tmp_path_factory) -> Path:
    """A run folder as ``kresl train`` leaves it: checkpoint.pt, checkpoints/, best_policy.pt,
    policy.pt (TorchScript) and policy.onnx, with an untrained fast-preset actor."""
    from kresl_warp.train import (BEST_POLICY, CHECKPOINT, RUN_KIND, _write_policy, build_actor, preset_config,
                                  rsl_rl_config)

    run = tmp_path_factory.mktemp("run")
    rsl = rsl_rl_config(preset_config("fast", num_envs=2))
    actor = build_actor(rsl, 54, 12)
    state = {"format": RUN_KIND, "rsl_rl_cfg": rsl, "alg": {"actor_state_dict": actor.state_dict()}}
    torch.save(state, run / CHECKPOINT)
    (run / "checkpoints").mkdir()
    torch.save(state, run / "checkpoints" / "iter_000050.pt")
    _write_policy(run / BEST_POLICY, rsl, actor.state_dict(), {})
    torch.jit.script(actor.as_jit().eval()).save(str(run / "policy.pt"))
    (run / "policy.onnx").write_bytes(b"\x08\x08\x12\x07pytorch\x1a\x052.4.0")
    return run


def test_every_weights_file_of_a_run_loads_as_a_policy(train_run):
    from kresl_warp.train import load_policy

    for p in (train_run, train_run / "checkpoint.pt", train_run / "checkpoints" / "iter_000050.pt",
              train_run / "best_policy.pt"):
        assert load_policy(p).training is False


@pytest.mark.parametrize("name, kind", [("policy.pt", "a TorchScript archive"), ("policy.onnx", "an ONNX model")])
def test_eval_names_the_file_to_pass_for_a_deployment_export(train_run, tmp_path, name, kind):
    line = refused(["eval", "--terrain", "flat", "--controller", "kernel+agent", "--episodes", "1",
                    "--agent", str(train_run / name), "--out", str(tmp_path / "e")], kind, train_run)
    assert f"pass {train_run} (or {train_run / 'best_policy.pt'})" in line
    alone = tmp_path / name
    alone.write_bytes((train_run / name).read_bytes())
    line = refused(["eval", "--terrain", "flat", "--controller", "kernel+agent", "--episodes", "1",
                    "--agent", str(alone), "--out", str(tmp_path / "e")], kind, train_run)
    assert "best_policy.pt" in line and "checkpoint.pt" in line
    assert not (tmp_path / "e").exists()


# ------------------------------------------------------------------ 9. small things
def test_version():
    from importlib import metadata

    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output.startswith("kresl ")
    try:
        assert r.output.strip() == f"kresl {metadata.version('kresl')}"
    except metadata.PackageNotFoundError:
        pass


def test_help_texts():
    wide = {"COLUMNS": "250"}
    assert "t_stance [s]" in runner.invoke(app, ["collect", "--help"], env=wide).output
    assert "train a shipped agent further" in runner.invoke(app, ["train", "--help"], env=wide).output
    for cmd in ("gaits", "ext"):
        text = runner.invoke(app, ["analyze", cmd, "--help"], env=wide).output
        for line in text.splitlines():
            if re.match(r"\W*--(kernel|seconds|device|out)\b", line):
                assert re.search(r">\s+\w", line) or re.search(r"(PATH|FLOAT|TEXT)\s+\w", line), line


def test_files_of_the_wrong_kind_say_what_they_are(tmp_path):
    text_pt = tmp_path / "kernel.pt"
    text_pt.write_text("hello\n")
    folder = tmp_path / "kfolder"
    folder.mkdir()
    (folder / "kernel.pt").write_bytes(KERNEL.read_bytes())
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "dataset.npz").write_text("not an archive\n")
    (ds / "dataset.json").write_text("{}")
    e = earlier(tmp_path)
    base = ["eval", "--terrain", "flat", "--controller", "kernel", "--episodes", "1", "--out", str(tmp_path / "e")]
    refused([*base, "--kernel", str(text_pt)], "is not a readable kernel checkpoint: it is a text file; expected "
            "the kernel.pt that `kresl fit-kernel` writes", e)
    refused([*base, "--kernel", str(folder)], f"is a folder, not a file; expected the kernel.pt that `kresl "
            f"fit-kernel` writes; pass {folder / 'kernel.pt'}", e)
    refused(["fit-kernel", "--data", str(ds), "--out", str(tmp_path / "k")],
            "dataset.npz: cannot read (a text file, not the NumPy .npz archive that `kresl collect` writes)", e)
    refused(["analyze", "gaits", "--kernel", str(text_pt), "--out", str(tmp_path / "a")], "it is a text file", e)
    assert not (tmp_path / "e").exists() and not (tmp_path / "k").exists()
