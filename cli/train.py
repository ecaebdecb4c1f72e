"""``kresl train``: PPO residual on top of the frozen kernel (see ``kresl_warp/train.py``)."""

from __future__ import annotations

import shlex
from pathlib import Path

import typer

from kresl_warp import checks
from kresl_warp.cli.common import BadInput, check_device, fail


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


BUFFERS = ("cpu", "newton")
"""``--buffers``: MuJoCo-Warp's contact and constraint buffers sized for the CPU, or Newton's estimate."""


def train(
    kernel: Path = typer.Option(None, "--kernel", help="Frozen kernel checkpoint (kresl fit-kernel output only; "
                                "TorchScript files are refused); on --resume defaults to the run's own"),
    steps: str = typer.Option(None, "--steps", help="Environment steps to train for, e.g. 20M, 500k (default 20M)"),
    envs: int = typer.Option(None, "--envs", help="Parallel envs (default: paper 16, fast 4096)"),
    device: str = typer.Option(None, "--device", help="Warp device: cpu or cuda:N (default: cuda:0 when present)"),
    seed: int = typer.Option(None, "--seed", help="Random seed (default 0)"),
    out: Path = typer.Option(..., "--out", help="Run directory (new or empty; or an existing run with --resume)"),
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
    procs: int = typer.Option(1, "--procs", help="Train on the CPU in N processes (torchrun ranks, gloo): --envs "
                              "split between them, gradients averaged; Warp's CPU device uses one core per "
                              "process, so N = the free cores"),
    buffers: str = typer.Option(None, "--buffers", help="MuJoCo-Warp contact/constraint buffers: cpu (32 contacts "
                                "and 128 constraint rows per env; default on the CPU, where every slot costs "
                                "time) or newton (Newton's estimate, 128 and 1024; default on GPUs)"),
) -> None:
    """Train the residual agent with PPO (rsl-rl-lib): TensorBoard logs, atomic checkpoints,
    Ctrl-C saves, --resume continues; ONNX + TorchScript policy and a learning curve at the end."""
    from kresl_warp import train as tr

    from kresl_warp.distributed import current_rank, launch

    rank = current_rank()
    try:
        if gpus < 1:
            raise BadInput(f"--gpus must be >= 1, got {gpus}")
        if procs < 1:
            raise BadInput(f"--procs must be >= 1, got {procs}")
        if gpus > 1 and procs > 1:
            raise BadInput("--gpus runs one process per GPU, --procs several on the CPU; pass one of them")
        if buffers is not None and buffers not in BUFFERS:
            raise BadInput(f"--buffers must be one of {', '.join(BUFFERS)}, got {buffers!r}")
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
            checks.number("--minutes", minutes, gt=0, le=1e6)
        if envs is not None and envs <= 0:
            raise BadInput(f"--envs must be > 0, got {envs}")
        if seed is not None:
            checks.seed(seed)
        checks.out_dir(out)
        total = tr.parse_steps(steps) if steps is not None else None
        if preset is not None and preset not in tr.PRESETS:
            raise BadInput(f"unknown preset {preset!r}; choose one of {', '.join(tr.PRESETS)}")
        if terrain is not None:
            from kresl_warp.terrains.registry import make_terrain

            make_terrain(terrain)
        dev = check_device(device if device is not None else _auto_device())
        ranks = max(gpus, procs)
        if rank is not None:  # one torchrun worker: its own GPU, seed and (for rank > 0) scratch folder
            if gpus > 1:
                dev = check_device(f"cuda:{rank.local_rank}")
            if seed is not None or not resume:  # on --resume each rank's train.json has its seed
                seed = (seed or 0) + rank.rank
            if rank.rank > 0:
                out = out / f".rank{rank.rank}"
        if dev.startswith("cuda"):
            import torch

            if not torch.cuda.is_available():
                raise BadInput(f"torch on this machine has no CUDA, so --device {dev} cannot run the policy")
        if init is not None and resume:
            raise BadInput("--init starts a new run from a policy; --resume continues a run's own weights, not both")
        if rank is None or gpus > 1 or resume:  # fresh CPU ranks: the launching process checked --out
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
            cfg.env.sim.device = dev
            if kernel is None:
                kernel = Path(cfg.kernel)
        else:
            if kernel is None:
                raise BadInput("--kernel is required (the frozen kernel file)")
            cfg = tr.preset_config(preset or "fast", num_envs=envs // procs if envs is not None else None, device=dev,
                                   seed=seed or 0, total_steps=total or 20_000_000,
                                   terrain=terrain or "training_mix")
            cfg.ranks = ranks
            if (buffers or ("cpu" if dev == "cpu" else "newton")) == "cpu":
                from kresl_warp.sim import size_for_cpu

                size_for_cpu(cfg.env.sim)
            if init is not None:
                cfg.init_policy = str(tr.check_init_policy(init, cfg).resolve())
        if procs > 1 and rank is None:  # everything checked: re-run this command in each process
            raise typer.Exit(code=launch(procs, cpu=True))
        checks.memory(f"train --envs {cfg.num_envs}", checks.world_bytes(cfg.num_envs)
                      + cfg.rollout_steps * checks.ROLLOUT_BYTES_PER_STEP, dev)
        import warp as wp

        from kresl_warp.envs.prior import load_prior

        prior = load_prior(kernel, str(wp.device_to_torch(dev)))
        cfg.kernel = str(Path(kernel).resolve())
        if minutes is not None:
            cfg.max_minutes = float(minutes)
        if push_stride is not None and not resume:
            cfg.env.push.substep_stride = int(push_stride)
    except BadInput as exc:
        fail(str(exc))

    words = ["kresl", "train", "--kernel", cfg.kernel, "--steps", str(cfg.total_steps), "--envs", str(cfg.num_envs * procs),
             "--device", dev, "--seed", str(cfg.seed), "--out", str(out), "--preset", cfg.preset,
             "--terrain", cfg.env.terrain] + (["--resume"] if resume else []) + (
                 ["--minutes", str(minutes)] if minutes is not None else []) + (
                 ["--init", cfg.init_policy] if cfg.init_policy and not resume else []) + (
                 ["--push-stride", str(push_stride)] if push_stride is not None else []) + (
                 ["--gpus", str(gpus)] if gpus > 1 else []) + (["--procs", str(procs)] if procs > 1 else []) + (
                 ["--buffers", buffers] if buffers is not None else [])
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
        raise typer.Exit(code=130)
    echo(f"done: {result.iteration} iterations, {result.env_steps:,} env steps; policy.onnx, policy.pt and "
         f"learning_curve.png in {out}; evaluate it with `kresl eval --agent {out}`")
