"""``metrics.csv`` of a training run and its learning curve."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from kresl_warp.config import atomic_write_via


def plot_learning_curve(metrics_csv: Path, png: Path) -> None:
    """Draw success rate, targets per episode, fall rate and reward per step against env steps.

    Episode metrics are averaged over the episodes that finished in a window of iterations (1/50
    of the run), weighted by their count; iterations without a finished episode add nothing.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = _read_metrics(metrics_csv)
    x = np.array([float(r["env_steps"]) for r in rows]) / 1e6

    def col(name):
        return np.array([float(r[name]) if r.get(name, "") not in ("", "nan") else np.nan for r in rows])

    count = np.nan_to_num(col("episodes"))
    win = max(1, len(rows) // 50)

    def windowed(y):
        ok = np.isfinite(y) & (count > 0)
        num = np.convolve(np.where(ok, y * count, 0.0), np.ones(win), "full")[: len(y)]
        den = np.convolve(np.where(ok, count, 0.0), np.ones(win), "full")[: len(y)]
        return np.where(den > 0, num / np.maximum(den, 1e-12), np.nan)

    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    panels = [("success_rate", "success rate (>2 targets, no fall)", True),
              ("targets_per_episode", "targets per episode", True),
              ("fall_rate", "fall rate", True), ("reward_per_step", "reward per step", False)]
    for ax, (name, title, per_episode) in zip(axes.ravel(), panels):
        y = windowed(col(name)) if per_episode else col(name)
        ok = np.isfinite(y)
        if ok.any():
            ax.plot(x[ok], y[ok], marker="." if ok.sum() < 30 else None)
        else:
            ax.text(0.5, 0.5, "no finished episodes yet", ha="center", va="center", transform=ax.transAxes)
        ax.set_title(title)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("environment steps [M]")
    fig.suptitle(f"kresl train: {png.parent.name}")
    fig.tight_layout()
    atomic_write_via(png, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


METRIC_FIELDS = (
    "iteration", "env_steps", "wall_s", "learning_rate", "action_std",
    "loss_value", "loss_surrogate", "loss_entropy", "loss_symmetry",
    "episodes", "success_rate", "targets_per_episode", "fall_rate", "episode_length_s", "blowups",
    "reward_per_step", "lin_vel", "ang_vel", "upright", "distance", "roll_pitch", "fall", "target",
    "env_steps_per_s", "total_steps_per_s", "push_force_max",
)
"""Columns of ``metrics.csv``."""


def _read_metrics(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))
