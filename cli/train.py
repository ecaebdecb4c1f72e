"""``kresl train``: PPO residual on top of the frozen kernel (see ``kresl_warp/train.py``)."""

from __future__ import annotations

import dataclasses
import shlex
from pathlib import Path

import typer

from kresl_warp import checks
from kresl_warp import overrides as ov
from kresl_warp.cli.common import BadInput, check_device, fail


def _auto_device() -> str:
    import torch
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    return "cuda:0" if wp.is_cuda_available() and torch.cuda.is_available() else "cpu"


def _dist_rank() -> tuple[int, int] | None:
    """(global rank, local rank) inside a torchrun worker with several processes, else None."""
    import os

    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and "LOCAL_RANK" in os.environ:
        return int(os.environ.get("RANK", "0")), int(os.environ["LOCAL_RANK"])
    return None


def _launch_torchrun(gpus: int) -> None:
    """Re-run this ``kresl train`` command under torchrun, one process per GPU, and exit with its code."""
    import os
    import subprocess
    import sys

    import torch

    have = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if have < gpus:
        raise BadInput(f"--gpus {gpus} needs {gpus} CUDA devices; this machine has {have}")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={gpus}",
           "-m", "kresl_warp.cli.app", *sys.argv[1:]]
    env = dict(os.environ, NCCL_NVLS_ENABLE=os.environ.get("NCCL_NVLS_ENABLE", "0"))
    raise typer.Exit(code=subprocess.call(cmd, env=env))


def _resolve(tr, config, sets, *, kernel, steps, envs, device, seed, preset, terrain, push_stride, minutes, init):
    """The new run's TrainConfig: the preset (``--preset``, else the ``--config`` file's, else fast),
    the file, the flags given, then ``--set``; terrain parameters checked against the terrain."""
    name = preset or ov.peek(config, "train", "preset") if config is not None else preset
    name = name if name in tr.PRESETS else "fast"
    base = tr.preset_config(name, num_envs=envs, device=device or _auto_device(), seed=seed or 0,
                            total_steps=steps or 20_000_000, terrain=terrain or "training_mix")
    flags = {"kernel": kernel and str(Path(kernel).resolve()), "total_steps": steps, "env.sim.num_envs": envs,
             "env.sim.device": device, "seed": seed, "env.seed": seed, "env.sim.seed": seed, "preset": preset,
             "env.terrain": terrain, "env.push.substep_stride": push_stride,
             "max_minutes": None if minutes is None else float(minutes), "init_policy": init and str(init)}
    cfg = ov.resolve(base, root="train", config=config, flags={k: v for k, v in flags.items() if v is not None},
                     sets=sets, wrap="train", ignore=("rsl_rl",), terrain_field="env.terrain_overrides")
    from kresl_warp.terrains.registry import make_terrain

    try:
        make_terrain(cfg.env.terrain, cfg.env.terrain_overrides)
    except BadInput as exc:
        fields = [k for k in cfg.env.terrain_overrides if k in {f.name for f in dataclasses.fields(cfg)}]
        hint = f" (a --set key without a dot is a terrain parameter; write train.{fields[0]}=...)" if fields else ""
        raise BadInput(f"{exc}{hint}") from None
    return cfg


def train(
    kernel: Path = typer.Option(None, "--kernel", help="Frozen kernel checkpoint (kresl fit-kernel output only; "
                                "TorchScript files are refused); on --resume defaults to the run's own"),
    steps: str = typer.Option(None, "--steps", help="Environment steps to train for, e.g. 20M, 500k (default 20M)"),
    envs: int = typer.Option(None, "--envs", help="Parallel envs (default: paper 16, fast 4096)"),
    device: str = typer.Option(None, "--device", help="Warp device: cpu or cuda:N (default: cuda:0 when present)"),
    seed: int = typer.Option(None, "--seed", help="Random seed (default 0)"),
    out: Path = typer.Option(None, "--out", help="Run directory (new or empty; or an existing run with --resume); "
                             "required unless --show-config"),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its checkpoint"),
    init: Path = typer.Option(None, "--init", help="Start the actor from this policy file or training checkpoint "
                              "(same preset architecture; critic and optimizer fresh), e.g. to train a shipped "
                              "agent further"),
    preset: str = typer.Option(None, "--preset", help="paper (the SPEC's PPO numbers) or fast (GPU-scaled); "
                               "default fast"),
    terrain: str = typer.Option(None, "--terrain", help="Training terrain (default training_mix)"),
    push_stride: int = typer.Option(None, "--push-stride", help="Training pushes act in every Nth physics "
                                    "substep: 1 = continuously for 0.3 s (the SPEC as written), 5 = once per "
                                    "control step (PyBullet's applyExternalForce semantics); default 1"),
    minutes: float = typer.Option(None, "--minutes", help="Also stop after this many minutes of training "
                                  "(checkpoint and export as at the end)"),
    gpus: int = typer.Option(1, "--gpus", help="Train on N GPUs of this machine: one process per GPU through "
                             "torchrun, --envs envs each, gradients averaged by rsl-rl-lib (NCCL)"),
    config: Path = ov.config_option(),
    sets: list[str] = ov.set_option(terrain=True),
    show_config: bool = ov.show_option(),
) -> None:
    """Train the residual agent with PPO (rsl-rl-lib): TensorBoard logs, atomic checkpoints,
    Ctrl-C saves, --resume continues; ONNX + TorchScript policy and a learning curve at the end."""
    from kresl_warp import train as tr

    rank = _dist_rank()
    kernel_flag = kernel
    try:
        if gpus < 1:
            raise BadInput(f"--gpus must be >= 1, got {gpus}")
        if gpus > 1 and rank is None:
            _launch_torchrun(gpus)  # re-runs this command once per GPU; does not return
        if push_stride is not None and push_stride < 1:
            raise BadInput(f"--push-stride must be >= 1, got {push_stride}")
        if minutes is not None:
            checks.number("--minutes", minutes, **ov.bounds(tr.TrainConfig, "max_minutes"))
        if envs is not None and envs <= 0:
            raise BadInput(f"--envs must be > 0, got {envs}")
        if seed is not None:
            checks.seed(seed)
        total = tr.parse_steps(steps) if steps is not None else None
        if preset is not None and preset not in tr.PRESETS:
            raise BadInput(f"unknown preset {preset!r}; choose one of {', '.join(tr.PRESETS)}")
        if terrain is not None:
            from kresl_warp.terrains.registry import make_terrain

            make_terrain(terrain)
        if out is None and (resume or not show_config):
            raise BadInput("--out is required (the run directory)")
        dev = check_device(device) if device is not None else None
        if init is not None and resume:
            raise BadInput("--init starts a new run from a policy; --resume continues a run's own weights, not both")
        if resume and (config is not None or sets):
            raise BadInput("--resume continues with the run's own train.json; --config and --set start a new run")
        if out is not None and (resume or not show_config):
            checks.out_dir(out)
            tr.check_run_dir(out, resume)
        if resume:
            cfg = tr.load_train_config(out / tr.CONFIG)
            for flag, given, saved in (("--envs", envs, cfg.num_envs), ("--seed", seed, cfg.seed),
                                       ("--preset", preset, cfg.preset), ("--terrain", terrain, cfg.env.terrain)):
                if given is not None and given != saved:
                    raise BadInput(f"--resume: {flag} {given} differs from the run's {saved}; start a new run instead")
            if total is not None:
                cfg.total_steps = total
            cfg.env.sim.device = dev or _auto_device()
            if kernel is None:
                kernel = Path(cfg.kernel)
            if minutes is not None:
                cfg.max_minutes = float(minutes)
        else:
            cfg = _resolve(tr, config, sets, kernel=kernel, steps=total, envs=envs, device=dev, seed=seed,
                           preset=preset, terrain=terrain, push_stride=push_stride, minutes=minutes, init=init)
        if rank is not None:  # one torchrun worker: its own GPU, seed and (for rank > 0) scratch folder
            cfg.env.sim.device = f"cuda:{rank[1]}"
            cfg.seed, cfg.env.seed, cfg.env.sim.seed = (s + rank[0] for s in (cfg.seed, cfg.env.seed, cfg.env.sim.seed))
            if rank[0] > 0:
                out = out / f".rank{rank[0]}"
        dev = cfg.env.sim.device = check_device(cfg.env.sim.device)
        if show_config:
            ov.show({"train": cfg})
        if dev.startswith("cuda"):
            import torch

            if not torch.cuda.is_available():
                raise BadInput(f"torch on this machine has no CUDA, so --device {dev} cannot run the policy")
        if not cfg.kernel and kernel is None:
            raise BadInput("--kernel is required (the frozen kernel file)")
        kernel = Path(kernel if kernel is not None else cfg.kernel)
        if cfg.init_policy and not resume:
            cfg.init_policy = str(tr.check_init_policy(cfg.init_policy, cfg).resolve())
        checks.memory(f"train --envs {cfg.num_envs}", checks.world_bytes(cfg.num_envs)
                      + cfg.rollout_steps * checks.ROLLOUT_BYTES_PER_STEP, dev)
        import warp as wp

        from kresl_warp.envs.prior import load_prior

        prior = load_prior(kernel, str(wp.device_to_torch(dev)))
        cfg.kernel = str(kernel.resolve())
    except BadInput as exc:
        fail(str(exc))

    if config is None:
        words = ["kresl", "train", "--kernel", cfg.kernel, "--steps", str(cfg.total_steps), "--envs",
                 str(cfg.num_envs), "--device", dev, "--seed", str(cfg.seed), "--out", str(out), "--preset",
                 cfg.preset, "--terrain", cfg.env.terrain] + (["--resume"] if resume else []) + (
                     ["--minutes", str(minutes)] if minutes is not None else []) + (
                     ["--init", cfg.init_policy] if cfg.init_policy and not resume else []) + (
                     ["--push-stride", str(push_stride)] if push_stride is not None else [])
    else:  # the file's settings, then only the flags given (a flag not given would override the file)
        given = [("--kernel", kernel_flag and cfg.kernel), ("--steps", steps), ("--envs", envs), ("--device", device),
                 ("--seed", seed), ("--preset", preset), ("--terrain", terrain), ("--minutes", minutes),
                 ("--init", init and cfg.init_policy), ("--push-stride", push_stride)]
        words = ["kresl", "train", "--config", str(Path(config).resolve()), "--out", str(out)] + [
            w for flag, v in given if v is not None for w in (flag, str(v))]
    words += [w for item in sets or [] for w in ("--set", item)]
    typer.echo(tr.config_summary(cfg), err=True)
    trainer = tr.Trainer(cfg, out, prior, resume=resume, command=shlex.join(words),
                         log=lambda line: typer.echo(line, err=True))
    result = trainer.run()
    if result.interrupted:
        typer.echo(f"interrupted: checkpoint saved at iteration {result.iteration} in {out}", err=True)
        raise typer.Exit(code=130)
    typer.echo(f"done: {result.iteration} iterations, {result.env_steps:,} env steps; policy.onnx, policy.pt and "
               f"learning_curve.png in {out}; evaluate it with `kresl eval --agent {out}`", err=True)
