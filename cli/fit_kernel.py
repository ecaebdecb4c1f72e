"""``kresl fit-kernel``: fit the kernel MLP (base | ind | ext) on a ``kresl collect`` dataset.

Writes ``--out/kernel.pt`` (best-validation checkpoint), ``fit_config.json``, ``metrics.json``,
``loss_curve.png``, ``tb/``, ``summary.json`` and, with ``--keep-every K``, ``epochs/epoch_<k>.pt`` (see ``kresl_warp.kernel.fit``).
``--config fit_config.json`` starts from a previous fit's settings; ``--set field=value`` changes any
FitConfig field (``docs/configuration.md``).
"""

from __future__ import annotations

from pathlib import Path

import typer

from kresl_warp import checks
from kresl_warp import overrides as ov
from kresl_warp.cli.common import fail, interrupted, run_guarded

STUDIES = ("targets",)


def fit_kernel(
    variant: str = typer.Option("base", help="Kernel variant: base | ind | ext"),
    data: Path = typer.Option(None, help="Dataset folder written by `kresl collect` (dataset.npz + dataset.json); "
                              "required unless --config gives it"),
    out: Path = typer.Option(None, help="Output folder (refused if it exists, unless --force); required unless "
                             "--show-config"),
    epochs: int = typer.Option(50, help="Training epochs per fit"),
    seed: int = typer.Option(0, help="First training seed (init, dropout, batch order)"),
    seeds: int = typer.Option(1, help="Fits with seeds seed..seed+N-1; reports mean ± std of the best val L1"),
    tune: int = typer.Option(0, help="Optuna trials (LR, decay, width, depth, dropout) before the final fit; 0: off"),
    study: str | None = typer.Option(None, help="'targets': val L1 for 10/25/50/100/200/400 training targets"),
    device: str = typer.Option("cpu", help="torch device: cpu or cuda:N"),
    init: Path | None = typer.Option(None, help="Start from this kernel checkpoint (same variant) instead of fresh weights"),
    lr: float = typer.Option(0.0024, help="Initial learning rate (decays linearly to 0.7x over the run)"),
    keep_every: int = typer.Option(0, help="Also keep every K-th epoch's weights in --out/epochs/ (0: best only)"),
    force: bool = typer.Option(False, "--force", help="Write into an existing --out"),
    config: Path = ov.config_option(),
    sets: list[str] = ov.set_option(),
    show_config: bool = ov.show_option(),
    ctx: typer.Context = None,
) -> None:
    """Fit the kernel (4x256 MLP, L1, batch 200, Adam 0.0024 decaying to 0.7x) on MPC data and
    keep the best-validation checkpoint; validation holds out whole targets (segments)."""
    from kresl_warp.kernel.model import VARIANTS

    if variant not in VARIANTS:
        fail(f"unknown kernel variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    if epochs <= 0:
        fail(f"--epochs must be > 0, got {epochs}")
    if seeds <= 0:
        fail(f"--seeds must be > 0, got {seeds}")
    from kresl_warp.kernel.fit import FitConfig

    checks.number("--lr", lr, **ov.bounds(FitConfig, "lr"))
    checks.seed(seed, count=seeds)
    if keep_every < 0:
        fail(f"--keep-every must be >= 0, got {keep_every}")
    if tune < 0:
        fail(f"--tune must be >= 0, got {tune}")
    if study is not None and study not in STUDIES:
        fail(f"unknown --study {study!r}; choose one of {', '.join(STUDIES)}")
    if tune and study:
        fail("--tune and --study cannot be combined")
    cfg = run_guarded(_config, ctx, config, sets, variant=variant, data=data, epochs=epochs, seed=seed, device=device,
                      init=init, lr=lr, keep_every=keep_every)
    checks.seed(cfg.seed, "fit.seed", count=seeds)  # a --config or --set seed, for all --seeds
    if show_config:
        ov.show(cfg)
    if not cfg.data:
        fail("--data is required (the dataset folder written by `kresl collect`)")
    if cfg.init and not Path(cfg.init).is_file():
        fail(f"--init {cfg.init} is not a file ({checks.describe_file(Path(cfg.init))}); expected a kernel.pt of "
             "`kresl fit-kernel`")
    if cfg.init and (tune or study):
        fail("--init cannot be combined with --tune or --study")
    if out is None:
        fail("--out is required (the output folder)")
    checks.out_dir(out)
    if out.exists() and not force:
        fail(f"{out} exists; pass --force to overwrite it")
    fresh = not out.exists()
    try:
        run_guarded(_run, cfg, out, seeds, tune, study)
    except KeyboardInterrupt:
        kept = sorted(out.rglob("kernel.pt")) if out.is_dir() else []
        interrupted(f"{', '.join(map(str, kept))} hold(s) the best epoch so far (metrics.json: \"complete\": false)"
                    if kept else f"stopped before the first epoch finished; no kernel in {out}")
    except typer.Exit as exc:
        if exc.exit_code == 2 and fresh and out.is_dir():  # refused after it started: leave no partial --out
            import shutil

            shutil.rmtree(out, ignore_errors=True)
        raise


def _clear_earlier_run(out: Path) -> None:
    """``--force`` into an earlier fit: drop its kept epochs (``epochs/epoch_*.pt``, also per seed)
    and the temp files a killed save left, so that what --out holds is this run's."""
    for p in list(out.glob("epochs/epoch_*.pt")) + list(out.glob("seed_*/epochs/epoch_*.pt")):
        p.unlink()
    for d in (out, *out.glob("seed_*")):
        checks.remove_stale_temps(d)


def _config(ctx, config, sets, **flags):
    """The FitConfig: defaults, --config, the flags given, --set."""
    from kresl_warp.kernel import fit as kfit

    given = ov.explicit(ctx, **flags)
    given = {k: "" if v is None else str(v) if isinstance(v, Path) else v for k, v in given.items()}
    return ov.resolve(kfit.FitConfig(), root="fit", config=config, flags=given, sets=sets)


def _run(cfg, out, seeds, tune, study) -> None:
    from rich.console import Console

    from kresl_warp.kernel import fit as kfit
    from kresl_warp.kernel.dataset import load_dataset
    from kresl_warp.kernel.model import resolve_device

    resolve_device(cfg.device)
    if tune:
        kfit.require_optuna()
    ds = load_dataset(Path(cfg.data))
    _clear_earlier_run(out)
    variant = cfg.variant
    console = Console(stderr=True)
    if study == "targets":
        kfit.targets_study_sizes(ds, cfg)  # refuse before writing anything
        table = kfit.run_targets_study(cfg, ds, out, seeds, progress=True)
        for row in table:
            typer.echo(f"{row['targets']:>4} targets: val L1 {row['mean_val_l1']:.3e} ± {row['std_val_l1']:.1e} m")
        typer.echo(f"wrote {out / 'study_targets.md'}")
        return
    if tune:
        cfg, report = kfit.tune(cfg, ds, out, tune, log=lambda m: console.print(m, highlight=False))
        typer.echo(f"tune: best val L1 {report['best_value']:.3e} m with {report['best_params']}")
    s = kfit.fit_seeds(cfg, ds, out, seeds, progress=True)
    spread = f" ± {s['std']:.1e}" if seeds > 1 else ""
    typer.echo(
        f"kernel-{variant}: best val L1 {s['mean']:.3e}{spread} m over {seeds} seed(s) "
        f"(paper {s['paper_val_l1']:.1e}); {s['samples_per_s']:,.0f} samples/s -> {out / 'kernel.pt'}"
    )
    parts = s["best_val_l1_by_part"]
    typer.echo("  val L1 by foot axis [mm]: " + "; ".join(
        f"{name} x {p['x'] * 1e3:.2f} y {p['y'] * 1e3:.2f} z {p['z'] * 1e3:.2f}" for name, p in parts.items()))
