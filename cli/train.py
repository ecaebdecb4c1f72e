"""``kresl train``: PPO residual on top of the frozen kernel (see ``kresl_warp/train.py``)."""

from __future__ import annotations

import dataclasses
import shlex
from pathlib import Path

import typer

from kresl_warp import checks
from kresl_warp import overrides as ov
from kresl_warp.cli.common import ENGINE_HELP, apply_engine, check_buffers, check_device, check_engine, fail, size_buffers
from kresl_warp.errors import INTERRUPTED_EXIT, BadInput


def _auto_device() -> str:
    import torch
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    return "cuda:0" if wp.is_cuda_available() and torch.cuda.is_available() else "cpu"


def _launch_torchrun(gpus: int) -> None:
    """Re-run this ``kresl train`` command under torchrun, one process per GPU, and exit with its code."""
    import torch

    from kresl_warp.distributed import launch

    have = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if have < gpus:
        raise BadInput(f"--gpus {gpus} needs {gpus} CUDA devices; this machine has {have}")
    raise typer.Exit(code=launch(gpus, cpu=False))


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
    from kresl_warp.training.curriculum import check_thresholds

    check_thresholds(cfg.push_curriculum)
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
    procs: int = typer.Option(1, "--procs", help="Train on the CPU in N processes (torchrun ranks, gloo): --envs "
                              "split between them, gradients averaged; Warp's CPU device uses one core per "
                              "process, so N = the free cores"),
    buffers: str = typer.Option(None, "--buffers", help="MuJoCo-Warp contact/constraint buffers: cpu (32 contacts "
                                "and 128 constraint rows per env; default on the CPU, where every slot costs "
                                "time) or newton (Newton's estimate, 128 and 1024; default on GPUs)"),
    engine: str = typer.Option(None, "--engine", help=ENGINE_HELP),
) -> None:
    """Train the residual agent with PPO (rsl-rl-lib): TensorBoard logs, atomic checkpoints,
    Ctrl-C saves, --resume continues; ONNX + TorchScript policy and a learning curve at the end."""
    from kresl_warp import train as tr

    from kresl_warp.distributed import current_rank, launch

    rank = current_rank()
    kernel_flag = kernel
    try:
        if gpus < 1:
            raise BadInput(f"--gpus must be >= 1, got {gpus}")
        if procs < 1:
            raise BadInput(f"--procs must be >= 1, got {procs}")
        if gpus > 1 and procs > 1:
            raise BadInput("--gpus runs one process per GPU, --procs several on the CPU; pass one of them")
        check_buffers(buffers)
        check_engine(engine)
        if procs > 1:
            if device is not None and device != "cpu":
                raise BadInput(f"--procs trains on the CPU; for GPUs use --gpus (got --device {device})")
            device = "cpu"
            if envs is not None and envs % procs != 0:
                raise BadInput(f"--envs {envs} does not split into --procs {procs} equal parts")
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
        if rank is not None and rank.rank > 0:  # a torchrun worker of rank > 0 writes into a scratch folder
            out = out / f".rank{rank.rank}"
            if resume and seed is not None:  # each rank's train.json has its own seed (seed + rank)
                seed += rank.rank
        # fresh CPU ranks: the launching process checked --out
        if out is not None and (resume or not show_config) and (rank is None or gpus > 1 or resume):
            checks.out_dir(out)
            tr.check_run_dir(out, resume)
        if resume:
            cfg = tr.load_train_config(out / tr.CONFIG)
            if (procs > 1 or (cfg.ranks > 1 and cfg.env.sim.device == "cpu")) and cfg.ranks != procs:
                raise BadInput(f"--resume: the run trained with --procs {cfg.ranks}; pass --procs {cfg.ranks}")
            if procs > 1 and rank is None:
                for r in range(1, procs):
                    tr.check_run_dir(out / f".rank{r}", True)
            for flag, given, saved in (("--envs", envs, cfg.num_envs * procs), ("--seed", seed, cfg.seed),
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
            cfg = _resolve(tr, config, sets, kernel=kernel, steps=total,
                           envs=envs // procs if envs is not None else None, device=dev, seed=seed, preset=preset,
                           terrain=terrain, push_stride=push_stride, minutes=minutes, init=init)
            cfg.ranks = max(gpus, procs)
            if procs > 1 and cfg.env.sim.device != "cpu":
                raise BadInput(f"--procs trains on the CPU; the config's env.sim.device is {cfg.env.sim.device}")
            size_buffers(cfg.env.sim, buffers, cfg.env.sim.device)  # fills only what the config leaves to Newton
            if rank is not None:  # one torchrun worker of a new run: seed + rank (on --resume its train.json's)
                cfg.seed, cfg.env.seed, cfg.env.sim.seed = (s + rank.rank
                                                            for s in (cfg.seed, cfg.env.seed, cfg.env.sim.seed))
        if rank is not None and gpus > 1:  # one torchrun worker per GPU: its own GPU
            cfg.env.sim.device = f"cuda:{rank.local_rank}"
        dev = cfg.env.sim.device = check_device(cfg.env.sim.device)
        apply_engine(cfg.env.sim, engine, dev)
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
        import warp as wp

        from kresl_warp.envs.prior import load_prior

        prior = load_prior(kernel, str(wp.device_to_torch(dev)))  # a missing or corrupt kernel: one line
        if procs > 1 and rank is None:  # everything checked: re-run this command in each process
            raise typer.Exit(code=launch(procs, cpu=True))
        checks.memory(f"train --envs {cfg.num_envs}", checks.world_bytes(cfg.num_envs)
                      + cfg.rollout_steps * checks.ROLLOUT_BYTES_PER_STEP, dev)
        cfg.kernel = str(kernel.resolve())
    except BadInput as exc:
        fail(str(exc))

    if config is None:
        words = ["kresl", "train", "--kernel", cfg.kernel, "--steps", str(cfg.total_steps), "--envs",
                 str(cfg.num_envs * procs), "--device", dev, "--seed", str(cfg.seed), "--out", str(out), "--preset",
                 cfg.preset, "--terrain", cfg.env.terrain] + (["--resume"] if resume else []) + (
                     ["--minutes", str(minutes)] if minutes is not None else []) + (
                     ["--init", cfg.init_policy] if cfg.init_policy and not resume else []) + (
                     ["--push-stride", str(push_stride)] if push_stride is not None else []) + (
                     ["--gpus", str(gpus)] if gpus > 1 else []) + (["--procs", str(procs)] if procs > 1 else []) + (
                     ["--buffers", buffers] if buffers is not None else []) + (
                     ["--engine", engine] if engine is not None else [])
    else:  # the file's settings, then only the flags given (a flag not given would override the file)
        given = [("--kernel", kernel_flag and cfg.kernel), ("--steps", steps), ("--envs", envs), ("--device", device),
                 ("--seed", seed), ("--preset", preset), ("--terrain", terrain), ("--minutes", minutes),
                 ("--init", init and cfg.init_policy), ("--push-stride", push_stride),
                 ("--gpus", gpus if gpus > 1 else None), ("--procs", procs if procs > 1 else None),
                 ("--buffers", buffers), ("--engine", engine)]
        words = ["kresl", "train", "--config", str(Path(config).resolve()), "--out", str(out)] + [
            w for flag, v in given if v is not None for w in (flag, str(v))]
    words += [w for item in sets or [] for w in ("--set", item)]
    quiet = rank is not None and rank.rank > 0  # rank 0 speaks for all ranks

    def echo(line: str) -> None:
        if not quiet:
            typer.echo(line, err=True)

    echo(tr.config_summary(cfg))
    trainer = tr.Trainer(cfg, out, prior, resume=resume, command=shlex.join(words), log=echo)
    try:
        result = trainer.run()
    finally:
        if rank is not None:
            from kresl_warp.distributed import shutdown

            shutdown()
    if result.interrupted:
        echo(f"interrupted: checkpoint saved at iteration {result.iteration} in {out}")
        raise typer.Exit(code=INTERRUPTED_EXIT)
    echo(f"done: {result.iteration} iterations, {result.env_steps:,} env steps; policy.onnx, policy.pt and "
         f"learning_curve.png in {out}; evaluate it with `kresl eval --agent {out}`")
