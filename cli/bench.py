"""``kresl bench``: throughput of the batched world (bare physics vs full control step)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import typer

from kresl_warp import checks
from kresl_warp.cli.common import ENGINE_HELP, apply_engine, check_device, fail, run_guarded


def bench(
    device: str = typer.Option("cpu", help="Warp device: cpu or cuda:N"),
    envs: list[int] = typer.Option([16], "--envs", help="Number of envs (repeat for several sizes)"),
    seconds: float = typer.Option(3.0, help="Timed seconds per measurement"),
    terrain: str = typer.Option("flat", help="Terrain to stand on (see `kresl terrain list`)"),
    out: Path = typer.Option(None, help="Write the results as JSON here"),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --out file"),
    engine: str = typer.Option("mujoco-warp", "--engine", help=ENGINE_HELP),
) -> None:
    """Bare physics steps/s (Newton alone) and full control steps/s (command generator + gait +
    IK + 5x PD/physics), their ratio, env-steps/s, GPU memory and compile time."""
    for n in envs:
        if n <= 0:
            fail(f"--envs must be > 0, got {n}")
    checks.number("--seconds", seconds, gt=0, le=3600)
    if out is not None:
        checks.out_file(out, force)
    device = check_device(device)
    from kresl_warp.config import SimConfig

    run_guarded(apply_engine, SimConfig(), engine, device)
    checks.memory(f"bench --envs {max(envs)}", checks.world_bytes(max(envs)), device)
    terrain_obj = None
    if terrain != "flat":
        from kresl_warp.terrains.registry import make_terrain

        terrain_obj = make_terrain(terrain)

    from rich.console import Console
    from rich.table import Table

    from kresl_warp.bench import run_bench

    console = Console(stderr=True)
    from kresl_warp.config import atomic_write_text

    results = []
    for n in envs:
        with console.status(f"[bold]bench {n} envs on {device}[/]") as status:
            r = run_bench(device, n, seconds, terrain=terrain_obj, engine=engine,
                          progress=lambda m: status.update(f"{n} envs: {m}"))
        results.append(r)
        if out is not None:  # as they come: a Ctrl-C or a crash keeps the sizes measured so far
            atomic_write_text(out, json.dumps([dataclasses.asdict(r) for r in results], indent=2) + "\n")

    table = Table(title=f"kresl bench — {results[0].device_name} ({device}), terrain {terrain}, {engine}")
    for col in ("envs", "physics steps/s", "control (phys steps/s)", "ratio", "env-steps/s", "GPU MB", "build s",
                "compile s", "blow-ups", "falls"):
        table.add_column(col, justify="right")
    for r in results:
        table.add_row(
            str(r.num_envs), f"{r.physics_steps_per_s:,.0f}", f"{r.control_physics_steps_per_s:,.0f}",
            f"{r.ratio:.2f}", f"{r.env_steps_per_s:,.0f}", "-" if r.gpu_mem_mb is None else f"{r.gpu_mem_mb:,.0f}",
            f"{r.build_s:.1f}", f"{r.compile_s:.1f}", str(r.blowups), str(r.falls),
        )
    Console(width=150).print(table)
