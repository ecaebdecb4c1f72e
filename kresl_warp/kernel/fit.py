"""Fitting the kernel on MPC data (SPEC "Kernel"): training loop, seeds, Optuna, data-size study.

Training: L1 loss on normalised labels, batch 200 network rows, Adam at LR 0.0024 decayed
linearly (per step) to 0.7 of it over the run, dropout 5e-6; after every epoch the validation
L1 is measured in metres (un-normalised) and the best epoch's weights are kept.

Outputs of one fit in ``out/``::

    kernel.pt         best-validation checkpoint (``model.load_kernel``)
    fit_config.json   the FitConfig (``kresl_warp.config.load_config(FitConfig, ...)``)
    metrics.json      train / val L1 per epoch [m], best val L1 (and, for the best weights, by foot
                      axis for stance and swing feet: ``val_l1_by_part``), split sizes, throughput
    loss_curve.png    train and val L1 per epoch (log scale), paper value dashed
    epochs/           with ``keep_every`` K: every K-th epoch's weights, ``epoch_<k>.pt``
    tb/               tensorboard scalars (train/l1, val/l1, lr)
    summary.json      best val L1 over seeds: values, mean, std (ddof 1), best seed

With several seeds each fit goes to ``out/seed_<s>/`` and ``out/kernel.pt`` is the best seed's.
``tune`` writes ``out/tune.json``; ``run_targets_study`` writes ``out/targets_<n>/`` and
``out/study_targets.{json,md}``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
import torch.nn.functional as F

from kresl_warp.errors import BadInput
from kresl_warp.config import SEED, atomic_write_text, save_config, to_dict
from kresl_warp.kernel.dataset import KernelDataset, split_by_segments, subsample_targets, torch_columns
from kresl_warp.kernel.model import (
    VARIANTS,
    KernelMLP,
    check_variant,
    count_parameters,
    feet_to_rows,
    kernel_features,
    load_kernel,
    resolve_device,
    save_kernel,
)

PAPER_VAL_L1 = {"base": 6.2e-4, "ind": 7.2e-4, "ext": 7.1e-4}
"""The paper's mean best validation L1 per variant [m]."""
TARGET_STUDY_SIZES = (10, 25, 50, 100, 200, 400)
"""Numbers of training targets of the data-size study."""
PAPER_TARGET_STUDY = {10: 1e-3, 25: 9.1e-4, 50: 8.4e-4, 100: 7.7e-4, 200: 6.7e-4, 400: 6.2e-4}
"""The paper's kernel-base validation L1 per number of targets [m]."""


class Diverged(BadInput):
    """The validation L1 was never finite (e.g. a learning rate far too high)."""


@dataclass
class FitConfig:
    """One kernel fit, with the paper's hyper-parameters as defaults."""

    variant: str = field(default="base", metadata={"choices": VARIANTS})
    """'base' | 'ind' | 'ext'."""
    epochs: int = field(default=50, metadata={"gt": 0})
    """Passes over the training split (not fixed by the paper)."""
    batch_size: int = field(default=200, metadata={"gt": 0})
    """Network rows per step (ind: one row per leg)."""
    lr: float = field(default=0.0024, metadata={"gt": 0, "le": 1})
    """Initial Adam learning rate."""
    lr_final_ratio: float = field(default=0.7, metadata={"gt": 0, "le": 1})
    """The LR decays linearly per step to ``lr * lr_final_ratio`` at the last step."""
    hidden: int = field(default=256, metadata={"gt": 0})
    """Units per hidden layer."""
    depth: int = field(default=4, metadata={"gt": 0})
    """Hidden layers."""
    dropout: float = field(default=5e-6, metadata={"ge": 0, "lt": 1})
    """Dropout after every hidden ReLU."""
    val_fraction: float = field(default=0.2, metadata={"gt": 0, "lt": 1})
    """Share of segments (targets) held out for validation."""
    split_seed: int = field(default=0, metadata=SEED)
    """Seeds the validation split and the target subsample, so seeds vary the training only."""
    num_targets: int | None = field(default=None, metadata={"gt": 0})
    """Keep only this many training segments (data-size study); None keeps all."""
    seed: int = field(default=0, metadata=SEED)
    """Seeds weight init, dropout and batch order."""
    device: str = "cpu"
    """torch device: 'cpu' or 'cuda:N'."""
    eval_batch: int = field(default=65536, metadata={"gt": 0})
    """Rows per forward pass when evaluating."""
    cpu_threads: int = field(default=1, metadata={"gt": 0})
    """torch intra-op threads while fitting on the CPU: a 200-row batch gains nothing from more,
    and OpenMP spinning makes more threads many times slower on a busy machine."""
    data: str = ""
    """Dataset folder (bookkeeping)."""
    init: str = ""
    """Start from this kernel checkpoint's weights and normalisation instead of a fresh network
    (same variant and width/depth): to train a finished fit on, e.g. at a lower ``lr``."""
    keep_every: int = field(default=0, metadata={"ge": 0})
    """Also keep the weights of every K-th epoch as ``out/epochs/epoch_<k>.pt`` (0: only the best),
    for choosing among epochs by a closed-loop check after the fit."""

    def check(self) -> None:
        """Raise :class:`BadInput` (one line) on an invalid value."""
        check_variant(self.variant)
        for name in ("epochs", "batch_size", "hidden", "depth", "eval_batch", "cpu_threads"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) > 0):
                raise BadInput(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if not self.lr > 0:
            raise BadInput(f"lr must be > 0, got {self.lr}")
        if not 0 < self.lr_final_ratio <= 1.0:
            raise BadInput(f"lr_final_ratio must be in (0, 1], got {self.lr_final_ratio}")
        if not 0 <= self.dropout < 1:
            raise BadInput(f"dropout must be in [0, 1), got {self.dropout}")
        if not (isinstance(self.keep_every, int) and self.keep_every >= 0):
            raise BadInput(f"keep_every must be an integer >= 0, got {self.keep_every!r}")
        if self.num_targets is not None and self.num_targets <= 0:
            raise BadInput(f"num_targets must be > 0, got {self.num_targets}")


@dataclass
class FitResult:
    """What one fit returns; ``model`` holds the best-validation weights, in eval mode."""

    model: KernelMLP
    best_val_l1: float
    """Best validation L1 [m] (mean absolute error per coordinate)."""
    best_epoch: int
    """1-based epoch of ``best_val_l1``."""
    train_l1: list[float] = field(default_factory=list)
    """Per epoch, mean over the epoch's batches, dropout on [m]."""
    val_l1: list[float] = field(default_factory=list)
    """Per epoch, after the epoch [m]."""
    metrics: dict[str, Any] = field(default_factory=dict)
    """The content of metrics.json."""


def _errors(model: KernelMLP, xn: torch.Tensor, yn: torch.Tensor, chunk: int):
    """Absolute errors in label units [m] of normalised rows ``xn`` against ``yn``, ``chunk`` rows
    at a time, with the model in eval mode and no gradients: yields ``(first row, errors)``."""
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            for i in range(0, xn.shape[0], chunk):
                yield i, ((model.net(xn[i : i + chunk]) - yn[i : i + chunk]).abs() * model.out_std).double()
    finally:
        model.train(was_training)


def _evaluate(model: KernelMLP, xn: torch.Tensor, yn: torch.Tensor, chunk: int) -> float:
    """Mean absolute error in label units [m] of normalised rows ``xn`` against ``yn``."""
    total = torch.zeros((), dtype=torch.float64, device=xn.device)
    for _, err in _errors(model, xn, yn, chunk):
        total += err.sum()
    return float(total) / (xn.shape[0] * yn.shape[1])


def _breakdown(model: KernelMLP, xn: torch.Tensor, yn: torch.Tensor, swing: torch.Tensor, chunk: int) -> dict:
    """Validation L1 [m] by foot axis, separately for stance and swing feet: where the error lives.
    ``swing``: (rows, legs per row) bool, legs per row = 4 for base/ext (outputs leg-major xyz), 1
    for ind. Returns ``{"stance" | "swing": {"x", "y", "z", "feet"}}``."""
    sums = torch.zeros((2, 3), dtype=torch.float64, device=xn.device)
    counts = torch.zeros(2, dtype=torch.float64, device=xn.device)
    for i, err in _errors(model, xn, yn, chunk):
        err = err.reshape(-1, 3)
        m = swing[i : i + chunk].reshape(-1)
        for k, mask in enumerate((~m, m)):
            sums[k] += err[mask].sum(dim=0)
            counts[k] += mask.sum()
    out = {}
    for k, name in enumerate(("stance", "swing")):
        x, y, z = (sums[k] / counts[k].clamp(min=1.0)).tolist()
        out[name] = {"x": x, "y": y, "z": z, "feet": int(counts[k])}
    return out


class _Reporter:
    """Progress of one fit: a rich bar on a terminal, one line per epoch otherwise, or nothing."""

    def __init__(self, enabled: bool, label: str):
        self.enabled = enabled
        self.label = label
        self._progress = None
        self._task = None
        if not enabled:
            return
        from rich.console import Console

        self.console = Console(stderr=True)
        if self.console.is_terminal:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self._progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(bar_width=24),
                MofNCompleteColumn(),
                TextColumn("{task.fields[info]}"),
                TimeRemainingColumn(),
                console=self.console,
                transient=False,
            )

    def start(self, total_steps: int) -> None:
        if self._progress is not None:
            self._progress.start()
            self._task = self._progress.add_task(self.label, total=total_steps, info="")

    def advance(self, n: int) -> None:
        if self._progress is not None:
            self._progress.advance(self._task, n)

    def epoch(self, epoch: int, epochs: int, train: float, val: float, best: float) -> None:
        if self._progress is not None:
            self._progress.update(self._task, info=f"ep {epoch}/{epochs} val {val:.2e} best {best:.2e} m")
        elif self.enabled:
            info = f"epoch {epoch}/{epochs} train {train:.3e} val {val:.3e} best {best:.3e} m"
            self.console.print(f"{self.label}: {info}", highlight=False)

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()


def _plot_loss_curve(path: Path, metrics: dict) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ep = metrics["epoch"]
    ax.plot(ep, metrics["train_l1"], label="train L1")
    ax.plot(ep, metrics["val_l1"], label="validation L1")
    ax.axhline(metrics["paper_val_l1"], ls="--", c="gray", label=f"paper val {metrics['paper_val_l1']:.1e}")
    ax.plot([metrics["best_epoch"]], [metrics["best_val_l1"]], "o", c="C1", label="best")
    ax.set_yscale("log")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_xlabel("epoch")
    ax.set_ylabel("L1 per coordinate [m]")
    ax.set_title(f"kernel-{metrics['variant']}: best val {metrics['best_val_l1']:.3e} m")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    os.replace(tmp, path)


def _write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2) + "\n")


def fit(
    cfg: FitConfig,
    data: KernelDataset,
    out: str | os.PathLike | None = None,
    *,
    progress: bool = False,
    trial: Any = None,
) -> FitResult:
    """Fit one kernel; write its outputs to ``out`` (none when ``out`` is None).

    ``trial`` is an Optuna trial: the validation L1 is reported each epoch and the fit stops
    with ``optuna.TrialPruned`` when the pruner says so."""
    cfg.check()
    dev = resolve_device(cfg.device)
    threads = torch.get_num_threads()
    if dev.type == "cpu":
        torch.set_num_threads(cfg.cpu_threads)
    try:
        return _fit(cfg, dev, data, out, progress, trial)
    finally:
        torch.set_num_threads(threads)


def _fit(cfg: FitConfig, dev: torch.device, data: KernelDataset, out, progress: bool, trial) -> FitResult:
    out = None if out is None else Path(out)
    wall0 = time.perf_counter()
    torch.manual_seed(cfg.seed)

    seg = data["segment"]
    train_idx, val_idx = split_by_segments(seg, cfg.val_fraction, cfg.split_seed)
    if cfg.num_targets is not None:
        train_idx = subsample_targets(seg, train_idx, cfg.num_targets, cfg.split_seed)
    shared = set(np.unique(seg[train_idx]).tolist()) & set(np.unique(seg[val_idx]).tolist())
    assert not shared, "a segment is in both splits"

    model = KernelMLP(cfg.variant, cfg.hidden, cfg.depth, cfg.dropout)
    if cfg.init:
        start = load_kernel(cfg.init, "cpu")
        if (start.variant, start.hidden, start.depth) != (cfg.variant, cfg.hidden, cfg.depth):
            raise BadInput(f"--init {cfg.init} is kernel-{start.variant} {start.depth}x{start.hidden}; this fit is "
                           f"kernel-{cfg.variant} {cfg.depth}x{cfg.hidden}")
        model.load_state_dict(start.state_dict())
    rows = {}
    for split, idx in (("train", train_idx), ("val", val_idx)):
        c = torch_columns(data, idx)
        x = kernel_features(cfg.variant, c["v_cmd"], c["yaw_cmd"], c["phase_norm"], c["step_height"], c["ride_height"])
        rows[split] = (x, feet_to_rows(cfg.variant, c["feet"]))
        if split == "val":
            swing_va = (c["phase_norm"] >= 1.0).reshape(-1, 1 if cfg.variant == "ind" else 4).to(dev)
    if not cfg.init:  # a started network keeps the normalisation it was trained with
        model.set_normalization(*rows["train"])
    model.to(dev)
    xn_tr, yn_tr = (model.normalize_inputs(rows["train"][0].to(dev)), model.normalize_labels(rows["train"][1].to(dev)))
    xn_va, yn_va = (model.normalize_inputs(rows["val"][0].to(dev)), model.normalize_labels(rows["val"][1].to(dev)))
    del rows

    n, out_dim, bs = xn_tr.shape[0], yn_tr.shape[1], cfg.batch_size
    steps_per_epoch = math.ceil(n / bs)
    total_steps = cfg.epochs * steps_per_epoch
    rows_per_sample = 4 if cfg.variant == "ind" else 1
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    gen = torch.Generator(device=dev)
    gen.manual_seed(cfg.seed)

    writer = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        save_config(cfg, out / "fit_config.json")
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(out / "tb"))

    metrics: dict[str, Any] = {
        "variant": cfg.variant,
        "units": "m",
        "complete": False,
        "epochs": cfg.epochs,
        "epoch": [],
        "train_l1": [],
        "val_l1": [],
        "lr": [],
        "val_l1_initial": _evaluate(model, xn_va, yn_va, cfg.eval_batch),
        "best_val_l1": math.inf,
        "best_epoch": 0,
        "paper_val_l1": PAPER_VAL_L1[cfg.variant],
        "train_samples": int(train_idx.shape[0]),
        "val_samples": int(val_idx.shape[0]),
        "train_rows": int(n),
        "train_segments": int(np.unique(seg[train_idx]).shape[0]),
        "val_segments": int(np.unique(seg[val_idx]).shape[0]),
        "steps_per_epoch": steps_per_epoch,
        "num_parameters": count_parameters(model),
        "device": str(dev),
        "seed": cfg.seed,
    }
    meta = {
        "fit_config": to_dict(cfg),
        "dataset": {"path": cfg.data, "samples": data.num_samples, "segments": data.num_segments},
    }
    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    reporter = _Reporter(progress, f"kernel-{cfg.variant} seed {cfg.seed}")
    reporter.start(total_steps)
    tick = max(1, steps_per_epoch // 50)
    train_s = 0.0
    step = 0
    try:
        for epoch in range(1, cfg.epochs + 1):
            model.train()
            t0 = time.perf_counter()
            perm = torch.randperm(n, generator=gen, device=dev)
            abs_sum = torch.zeros((), dtype=torch.float64, device=dev)
            for k in range(steps_per_epoch):
                lr = cfg.lr * (1.0 - (1.0 - cfg.lr_final_ratio) * step / max(1, total_steps - 1))
                for group in opt.param_groups:
                    group["lr"] = lr
                idx = perm[k * bs : (k + 1) * bs]
                yb = yn_tr[idx]
                pred = model.net(xn_tr[idx])
                loss = F.l1_loss(pred, yb)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                with torch.no_grad():
                    abs_sum += ((pred - yb).abs() * model.out_std).sum(dtype=torch.float64)
                step += 1
                if k % tick == tick - 1:
                    reporter.advance(tick)
            reporter.advance(steps_per_epoch % tick)
            train_l1 = float(abs_sum) / (n * out_dim)  # float() syncs the device
            train_s += time.perf_counter() - t0
            val_l1 = _evaluate(model, xn_va, yn_va, cfg.eval_batch)
            improved = val_l1 < metrics["best_val_l1"]
            if improved:
                metrics["best_val_l1"], metrics["best_epoch"] = val_l1, epoch
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            for key, value in (("epoch", epoch), ("train_l1", train_l1), ("val_l1", val_l1), ("lr", lr)):
                metrics[key].append(value)
            metrics["train_s"] = train_s
            metrics["rows_per_s"] = epoch * n / train_s
            metrics["samples_per_s"] = metrics["rows_per_s"] / rows_per_sample
            reporter.epoch(epoch, cfg.epochs, train_l1, val_l1, metrics["best_val_l1"])
            if out is not None:
                writer.add_scalar("train/l1", train_l1, epoch)
                writer.add_scalar("val/l1", val_l1, epoch)
                writer.add_scalar("lr", lr, epoch)
                if improved:
                    model.meta = {**meta, "best_val_l1": val_l1, "best_epoch": epoch}
                    save_kernel(model, out / "kernel.pt")
                if cfg.keep_every and epoch % cfg.keep_every == 0:
                    model.meta = {**meta, "epoch": epoch, "val_l1": val_l1}
                    (out / "epochs").mkdir(exist_ok=True)
                    save_kernel(model, out / "epochs" / f"epoch_{epoch:03d}.pt")
                metrics["wall_s"] = time.perf_counter() - wall0
                _write_json(out / "metrics.json", metrics)
            if trial is not None:
                import optuna

                trial.report(val_l1, epoch)
                if trial.should_prune():
                    raise optuna.TrialPruned()
    finally:
        reporter.close()
        if writer is not None:
            writer.close()

    if metrics["best_epoch"] == 0:
        raise Diverged(f"kernel-{cfg.variant} fit diverged: the validation L1 was never finite (lr {cfg.lr:g})")
    model.load_state_dict(best_state)
    model.meta = {**meta, "best_val_l1": metrics["best_val_l1"], "best_epoch": metrics["best_epoch"]}
    model.eval()
    metrics["val_l1_by_part"] = _breakdown(model, xn_va, yn_va, swing_va, cfg.eval_batch)
    metrics["complete"] = True
    metrics["wall_s"] = time.perf_counter() - wall0
    if out is not None:
        _write_json(out / "metrics.json", metrics)
        _plot_loss_curve(out / "loss_curve.png", metrics)
    return FitResult(
        model, metrics["best_val_l1"], metrics["best_epoch"], metrics["train_l1"], metrics["val_l1"], metrics
    )


def _mean_std(values: list[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), (float(a.std(ddof=1)) if a.shape[0] > 1 else 0.0)


def fit_seeds(
    cfg: FitConfig,
    data: KernelDataset,
    out: str | os.PathLike | None,
    seeds: int = 1,
    *,
    progress: bool = False,
) -> dict[str, Any]:
    """Fit ``seeds`` kernels (seeds ``cfg.seed .. cfg.seed + seeds - 1``) on the same split.

    Returns (and writes to ``out/summary.json``) best val L1 per seed, mean, std (ddof 1, 0 for
    one seed), best seed, split sizes and throughput."""
    if seeds <= 0:
        raise BadInput(f"seeds must be > 0, got {seeds}")
    out = None if out is None else Path(out)
    results: list[FitResult] = []
    for i in range(seeds):
        c = dataclasses.replace(cfg, seed=cfg.seed + i)
        sub = out if (out is None or seeds == 1) else out / f"seed_{c.seed}"
        results.append(fit(c, data, sub, progress=progress))
    vals = [r.best_val_l1 for r in results]
    mean, std = _mean_std(vals)
    best = int(np.argmin(vals))
    m0 = results[0].metrics
    summary = {
        "variant": cfg.variant,
        "units": "m",
        "seeds": [cfg.seed + i for i in range(seeds)],
        "best_val_l1": vals,
        "best_epoch": [r.best_epoch for r in results],
        "mean": mean,
        "std": std,
        "best_seed": cfg.seed + best,
        "paper_val_l1": PAPER_VAL_L1[cfg.variant],
        "num_targets": cfg.num_targets,
        **{k: m0[k] for k in ("train_samples", "val_samples", "train_segments", "val_segments")},
        "samples_per_s": float(np.mean([r.metrics["samples_per_s"] for r in results])),
        "best_val_l1_by_part": results[best].metrics["val_l1_by_part"],
        "kernel": "kernel.pt",
    }
    if out is not None:
        if seeds > 1:
            save_config(cfg, out / "fit_config.json")
            tmp = out / ".kernel.pt.tmp"
            shutil.copyfile(out / f"seed_{cfg.seed + best}" / "kernel.pt", tmp)
            os.replace(tmp, out / "kernel.pt")
        _write_json(out / "summary.json", summary)
    summary["model"] = results[best].model
    return summary


def require_optuna():
    """Import optuna or raise :class:`BadInput` saying how to install it."""
    try:
        import optuna
    except ImportError:
        raise BadInput("--tune needs optuna, which is not installed: pip install optuna") from None
    return optuna


def tune(
    cfg: FitConfig,
    data: KernelDataset,
    out: str | os.PathLike | None,
    trials: int,
    *,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
) -> tuple[FitConfig, dict[str, Any]]:
    """Optuna (TPE, median pruning) over LR, LR decay, width, depth and dropout, each trial a
    ``cfg.epochs`` fit scored by its best validation L1. Returns the best config and a report
    (written to ``out/tune.json``)."""
    optuna = require_optuna()
    if trials <= 0:
        raise BadInput(f"trials must be > 0, got {trials}")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        direction="minimize",
        sampler=optuna.samplers.TPESampler(seed=cfg.seed),
        pruner=optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=max(1, cfg.epochs // 5)),
    )

    def trial_config(trial) -> FitConfig:
        return dataclasses.replace(
            cfg,
            lr=trial.suggest_float("lr", 1e-4, 1e-2, log=True),
            lr_final_ratio=trial.suggest_float("lr_final_ratio", 0.1, 1.0),
            hidden=trial.suggest_categorical("hidden", [64, 128, 256, 512]),
            depth=trial.suggest_int("depth", 2, 6),
            dropout=trial.suggest_float("dropout", 1e-7, 1e-1, log=True),
        )

    def objective(trial) -> float:
        try:
            return fit(trial_config(trial), data, None, trial=trial).best_val_l1
        except Diverged:
            raise optuna.TrialPruned() from None

    def callback(study_, frozen) -> None:
        if log is not None:
            value = "pruned" if frozen.value is None else f"{frozen.value:.3e} m"
            log(f"trial {frozen.number + 1}/{trials}: {value} {frozen.params}")

    study.optimize(objective, n_trials=trials, callbacks=[callback])
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not done:
        raise BadInput("no Optuna trial completed")
    best_cfg = dataclasses.replace(cfg, **study.best_params)
    report = {
        "units": "m",
        "best_value": study.best_value,
        "best_params": study.best_params,
        "best_config": to_dict(best_cfg),
        "trials": [
            {"number": t.number, "state": t.state.name, "value": t.value, "params": t.params} for t in study.trials
        ],
    }
    if out is not None:
        _write_json(Path(out) / "tune.json", report)
    return best_cfg, report


def targets_study_sizes(data: KernelDataset, cfg: FitConfig, sizes=TARGET_STUDY_SIZES) -> list[int]:
    """The study sizes that fit in the training split; :class:`BadInput` if none does."""
    train_idx, _ = split_by_segments(data["segment"], cfg.val_fraction, cfg.split_seed)
    available = int(np.unique(data["segment"][train_idx]).shape[0])
    use = [n for n in sizes if n <= available]
    if not use:
        raise BadInput(f"--study targets needs >= {min(sizes)} training targets; the training split has {available}")
    return use


def run_targets_study(
    cfg: FitConfig,
    data: KernelDataset,
    out: str | os.PathLike,
    seeds: int = 1,
    *,
    sizes=TARGET_STUDY_SIZES,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """Validation L1 against the number of training targets (segments), the same validation
    split for every size. Writes ``out/targets_<n>/`` and ``out/study_targets.{json,md}``."""
    out = Path(out)
    use = targets_study_sizes(data, cfg, sizes)
    table = []
    for n in use:
        s = fit_seeds(dataclasses.replace(cfg, num_targets=n), data, out / f"targets_{n}", seeds, progress=progress)
        table.append(
            {
                "targets": n,
                "train_samples": s["train_samples"],
                "val_samples": s["val_samples"],
                "mean_val_l1": s["mean"],
                "std_val_l1": s["std"],
                "seeds": len(s["seeds"]),
                "paper_val_l1": PAPER_TARGET_STUDY.get(n),
            }
        )
    save_config(cfg, out / "fit_config.json")
    _write_json(out / "study_targets.json", {"variant": cfg.variant, "units": "m", "rows": table})
    lines = [f"# Kernel-{cfg.variant}: validation L1 [m] against the number of training targets", ""]
    if cfg.variant != "base":
        lines += ["The paper's column is for kernel-base.", ""]
    lines += [
        "| targets | train samples | val L1 mean | val L1 std | seeds | paper |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for r in table:
        paper = "-" if r["paper_val_l1"] is None else f"{r['paper_val_l1']:.2e}"
        lines.append(
            f"| {r['targets']} | {r['train_samples']} | {r['mean_val_l1']:.3e} | {r['std_val_l1']:.1e} "
            f"| {r['seeds']} | {paper} |"
        )
    atomic_write_text(out / "study_targets.md", "\n".join(lines) + "\n")
    return table
