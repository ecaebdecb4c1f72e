"""``kresl collect``: the MPC expert walks to random targets and logs the kernel's dataset."""

from __future__ import annotations

from pathlib import Path

import typer

from kresl_warp import checks
from kresl_warp.cli.common import check_device, fail, interrupted


def collect(
    targets: int = typer.Option(500, help="Targets to reach (kept segments) over all envs"),
    envs: int = typer.Option(16, help="Parallel envs"),
    workers: int = typer.Option(0, help="QP worker processes (0: main process)"),
    gait: str = typer.Option("trot", help="walk | trot | bound"),
    stance: float = typer.Option(0.2, help="Stance duration t_stance \\[s] (0.05 to 1)"),
    variations: str = typer.Option("none", help="none | ext (random step or ride height per target)"),
    seed: int = typer.Option(0),
    out: Path = typer.Option(Path("data/trot"), help="Output folder (dataset.npz + dataset.json)"),
    device: str = typer.Option("cpu", help="Warp device: cpu or cuda:N"),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing dataset in --out"),
) -> None:
    """Collect the kernel's training data with the convex-MPC expert on flat ground."""
    from kresl_warp.config import GAITS

    if targets <= 0:
        fail(f"--targets must be > 0, got {targets}")
    if envs <= 0:
        fail(f"--envs must be > 0, got {envs}")
    if workers < 0:
        fail(f"--workers must be >= 0, got {workers}")
    if gait not in GAITS:
        fail(f"unknown gait {gait!r}; choose one of {', '.join(GAITS)}")
    checks.number("--stance", stance, ge=0.05, le=1.0)
    checks.seed(seed)
    if variations not in ("none", "ext"):
        fail(f"--variations must be 'none' or 'ext', got {variations!r}")
    checks.out_dir(out)
    if (out / "dataset.npz").exists() and not force:
        fail(f"{out / 'dataset.npz'} exists; pass --force to overwrite it")
    device = check_device(device)
    checks.memory(f"collect --envs {envs} --targets {targets}", checks.world_bytes(envs)
                  + targets * checks.SAMPLES_PER_TARGET * checks.BYTES_PER_SAMPLE, device)
    checks.remove_stale_temps(out)

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from kresl_warp.config import save_config
    from kresl_warp.mpc.collect import CollectConfig, collect as run_collect, write_dataset

    cfg = CollectConfig(targets=targets, envs=envs, workers=workers, gait=gait, t_stance=stance,
                        variations=variations, seed=seed, device=device)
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
