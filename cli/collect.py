"""``kresl collect``: the MPC expert walks to random targets and logs the kernel's dataset."""

from __future__ import annotations

from pathlib import Path

import typer

from kresl_warp import checks
from kresl_warp import overrides as ov
from kresl_warp.cli.common import check_device, fail, interrupted
from kresl_warp.config import T_STANCE


def collect(
    targets: int = typer.Option(500, help="Targets to reach (kept segments) over all envs"),
    envs: int = typer.Option(16, help="Parallel envs"),
    workers: int = typer.Option(0, help="QP worker processes (0: main process)"),
    gait: str = typer.Option("trot", help="walk | trot | bound"),
    stance: float = typer.Option(T_STANCE, help="Stance duration t_stance \\[s] (0.05 to 1)"),
    variations: str = typer.Option("none", help="none | ext (random step or ride height per target)"),
    seed: int = typer.Option(0),
    out: Path = typer.Option(Path("data/trot"), help="Output folder (dataset.npz + dataset.json)"),
    device: str = typer.Option("cpu", help="Warp device: cpu or cuda:N"),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing dataset in --out"),
    config: Path = ov.config_option(),
    sets: list[str] = ov.set_option(),
    show_config: bool = ov.show_option(),
    ctx: typer.Context = None,
) -> None:
    """Collect the kernel's training data with the convex-MPC expert on flat ground."""
    from kresl_warp.config import GAITS
    from kresl_warp.mpc.collect import CollectConfig, collect as run_collect, write_dataset

    if targets <= 0:
        fail(f"--targets must be > 0, got {targets}")
    if envs <= 0:
        fail(f"--envs must be > 0, got {envs}")
    if workers < 0:
        fail(f"--workers must be >= 0, got {workers}")
    if gait not in GAITS:
        fail(f"unknown gait {gait!r}; choose one of {', '.join(GAITS)}")
    checks.number("--stance", stance, **ov.bounds(CollectConfig, "t_stance"))
    checks.seed(seed)
    if variations not in ("none", "ext"):
        fail(f"--variations must be 'none' or 'ext', got {variations!r}")
    # defaults, --config, the flags given, --set; sim.num_envs/device/seed follow envs/device/seed
    flags = ov.explicit(ctx, targets=targets, envs=envs, workers=workers, gait=gait, stance=stance,
                        variations=variations, seed=seed, device=device)
    flags = {("t_stance" if k == "stance" else k): v for k, v in flags.items()}
    cfg = ov.resolve(CollectConfig(), root="collect", config=config, flags=flags, sets=sets,
                     derived={"sim.num_envs": "collect.envs", "sim.device": "collect.device",
                              "sim.seed": "collect.seed"})
    cfg.device = check_device(cfg.device)
    cfg.sim.num_envs, cfg.sim.device, cfg.sim.seed = cfg.envs, cfg.device, cfg.seed
    if show_config:
        ov.show(cfg)
    targets = cfg.targets
    checks.out_dir(out)
    if (out / "dataset.npz").exists() and not force:
        fail(f"{out / 'dataset.npz'} exists; pass --force to overwrite it")
    checks.memory(f"collect --envs {cfg.envs} --targets {targets}", checks.world_bytes(cfg.envs)
                  + targets * checks.SAMPLES_PER_TARGET * checks.BYTES_PER_SAMPLE, cfg.device)
    checks.remove_stale_temps(out)

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from kresl_warp.config import save_config
    import sys
    import time

    t0, last = time.perf_counter(), [-1]

    def report(done: int, total: int) -> None:
        bar.update(task, completed=done)
        if not sys.stderr.isatty() and done // 25 != last[0]:  # a plain log line where no bar shows
            last[0] = done // 25
            typer.echo(f"collect: {done}/{total} targets, {time.perf_counter() - t0:.0f} s", err=True)

    with Progress(TextColumn("[bold]collect"), BarColumn(), MofNCompleteColumn(), TextColumn("targets"),
                  TimeElapsedColumn()) as bar:
        task = bar.add_task("targets", total=targets)
        data, stats = run_collect(cfg, progress=report)
    if not stats.complete and stats.kept_segments == 0:
        interrupted(f"no target was reached yet; nothing written to {out}")
    write_dataset(out, data, stats, cfg)
    save_config(cfg, out / "collect_config.json")
    if not stats.complete:
        interrupted(f"saved the {stats.kept_segments} of {targets} targets reached ({stats.samples} samples) to "
                    f"{out / 'dataset.npz'}, marked \"complete\": false in dataset.json")
    typer.echo(
        f"{stats.samples} samples ({stats.samples * cfg.sim.control_dt / 3600:.2f} h) from {stats.kept_segments} "
        f"targets; {stats.falls} falls, {stats.timeouts} timeouts, {stats.blowups} blow-ups; "
        f"{stats.wall_s:.0f} s wall -> {out}"
    )
