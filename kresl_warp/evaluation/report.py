"""Reporting of evaluation results: the paper's metrics per controller (:func:`summarize`), the
tables (terminal and ``eval.md``), ``eval.json`` and the PNGs (trunk paths, push sweep)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kresl_warp.evaluation.plan import PUSH_FORCES, TRAJ_EVERY
from kresl_warp.evaluation.tracker import END_NAMES

PAPER_SUCCESS = {
    "mpc": {"tabletop": 0.5, "seesaw": 0.0, "stairs": 0.0, "sinusoidal": 0.25},
    "kernel": {"tabletop": 0.0, "seesaw": 0.0, "stairs": 0.0, "sinusoidal": 0.0},
    "kernel+agent": {"tabletop": 1.0, "seesaw": 1.0, "stairs": 0.9375, "sinusoidal": 0.9375},
}
"""The paper's success rates (SPEC "Evaluation protocol")."""

PAPER_PUSH = {
    "mpc": (1.0, .8, .9, .7, .5, .3, .4, 1.0, .4, .1, .2, 0, 0, 0),
    "kernel+agent": (1, 1, 1, 1, .9, .8, .9, .8, .7, .4, .8, .6, .3, .2),
}
"""The paper's push-sweep success per force of :data:`PUSH_FORCES`."""


def _mean_std(x: np.ndarray) -> tuple[float, float]:
    x = np.asarray(x, dtype=np.float64)
    return float(x.mean()), float(x.std())


def summarize(res: dict[str, np.ndarray]) -> dict:
    """Per-episode results -> the paper's metrics, each ``[mean, std]`` over episodes."""
    return {
        "episodes": int(len(res["end"])),
        "reward_per_step": _mean_std(res["reward_per_step"]),
        "targets": _mean_std(res["targets"]),
        "success": _mean_std(res["success"]),
        "fall": _mean_std(res["fell"]),
        "ends": {name: int(np.sum(res["end"] == code)) for code, name in END_NAMES.items()},
        **({"buffers": buffer_use(res)} if "rows_peak" in res else {}),
    }


def buffer_use(res: dict[str, np.ndarray]) -> dict:
    """MuJoCo-Warp's buffers while the episodes ran: the peak constraint rows of one env and the
    peak contacts of one world, each beside the smallest capacity of the episodes' worlds (``[peak,
    capacity]``; an episode whose env overflows one ends as a blow-up)."""
    return {"rows": [int(np.max(res["rows_peak"])), int(np.min(res["rows_capacity"]))],
            "contacts": [int(np.max(res["contacts_peak"])), int(np.min(res["contacts_capacity"]))]}


def _fmt(ms) -> str:
    return f"{ms[0]:.3f} ± {ms[1]:.3f}"


def terrain_rows(results: list[dict]) -> list[list[str]]:
    """Table rows: terrain, controller, reward/step, targets, success, fall rate, paper success."""
    rows = []
    for r in results:
        for name, c in r["controllers"].items():
            s = c["summary"]
            paper = PAPER_SUCCESS.get(name, {}).get(r["terrain"])
            rows.append([r["terrain"], name, _fmt(s["reward_per_step"]), _fmt(s["targets"]), _fmt(s["success"]),
                         _fmt(s["fall"]), "-" if paper is None else f"{paper:g}"])
    return rows


TERRAIN_HEADER = ["terrain", "controller", "reward/step", "targets (of 5)", "success", "fall rate", "paper success"]


def push_rows(sweep: dict) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the push table (success per force), with the paper's rows."""
    header = ["controller"] + [str(f) for f in sweep["forces"]]
    rows = [[name] + [f"{v:.1f}" for v in c["success"]] for name, c in sweep["controllers"].items()]
    if list(sweep["forces"]) == list(PUSH_FORCES):
        rows += [[f"paper {name}"] + [f"{v:g}" for v in vals] for name, vals in PAPER_PUSH.items()]
    return header, rows


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def json_ready(results: list[dict], sweep: dict | None, meta: dict, config: dict | None = None) -> dict:
    """``eval.json``: the results without trajectories and video recorders (results read back from
    another ``eval.json`` pass through unchanged); ``config`` (optional): the run's resolved
    :class:`~kresl_warp.evaluation.config.EvalConfig` as a plain dict, the evaluation world
    (``config.env``) included, which ``kresl eval --config eval.json`` reads back."""
    terr = [{**{k: v for k, v in r.items() if k != "controllers"},
             "controllers": {n: {"summary": c["summary"], "episodes": c["episodes"]}
                             for n, c in r["controllers"].items()}} for r in results]
    return {"meta": meta, **({"config": config} if config is not None else {}), "terrains": terr,
            "push_sweep": sweep}


def plot_trajectories(result: dict, terrain, path: Path) -> None:
    """Trunk paths of every episode over the terrain's height map, one panel per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if terrain is None:
        from kresl_warp.terrains.flat import Flat

        terrain = Flat()
    names = list(result["controllers"])
    targets = np.asarray(result["plan"]["targets"])
    starts = np.asarray(result["plan"]["starts"])
    allxy = [targets.reshape(-1, 2), starts[:, :2]] + [
        np.asarray(c["trajectory"]).reshape(-1, 2) for c in result["controllers"].values()]
    allxy = np.concatenate([a for a in allxy if a.size])
    lo, hi = allxy.min(axis=0) - 1.0, allxy.max(axis=0) + 1.0
    xs, ys = np.linspace(lo[0], hi[0], 200), np.linspace(lo[1], hi[1], 200)
    gx, gy = np.meshgrid(xs, ys)
    hz = np.asarray(terrain.height_at(np.column_stack([gx.ravel(), gy.ravel()]))).reshape(gx.shape)
    fig, axes = plt.subplots(1, len(names), figsize=(1.5 + 5.0 * len(names), 4.8), squeeze=False,
                             layout="constrained")
    for ax, name in zip(axes[0], names):
        c = result["controllers"][name]
        im = ax.imshow(hz, origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]), cmap="terrain", aspect="equal")
        traj = np.asarray(c["trajectory"])
        ends = np.asarray(c["episodes"]["end"])
        steps = np.asarray(c["episodes"]["steps"])
        for e in range(traj.shape[1] if traj.ndim == 3 else 0):
            t_end = max(int(steps[e]) // TRAJ_EVERY + 1, 1)
            p = traj[:t_end, e]
            ax.plot(p[:, 0], p[:, 1], lw=1.0, color={1: "tab:blue", 2: "tab:red"}.get(int(ends[e]), "tab:orange"))
            if ends[e] == 2:
                ax.plot(p[-1, 0], p[-1, 1], "x", color="red", ms=7, mew=2)
        ax.plot(targets[:, :, 0].ravel(), targets[:, :, 1].ravel(), "*", color="gold", mec="k", ms=10)
        ax.plot(starts[:, 0], starts[:, 1], "o", color="white", mec="k", ms=5)
        s = c["summary"]
        ax.set_title(f"{name}: success {s['success'][0]:.2f}, targets {s['targets'][0]:.1f}")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    fig.colorbar(im, ax=axes[0].tolist(), label="ground height [m]", shrink=0.8)
    fig.suptitle(f"{result['terrain']}: trunk paths (blue: success, red: fall, orange: time-out; * targets)")
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def plot_push_sweep(sweep: dict, path: Path) -> None:
    """Success rate vs push force per controller, with the paper's curves dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = np.asarray(sweep["forces"])
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, c in sweep["controllers"].items():
        ax.plot(f, c["success"], "o-", label=name)
    if list(f) == list(PUSH_FORCES):
        for name, vals in PAPER_PUSH.items():
            ax.plot(f, vals, "--", alpha=0.6, label=f"paper {name}")
    stride = int(sweep.get("substep_stride", 1))
    how = "continuous" if stride == 1 else f"acting in 1 of every {stride} physics substeps"
    ax.set_xlabel(f"push force [N]\n({sweep.get('duration', 0.3):g} s, {how}; random direction and trunk point)")
    ax.set_ylabel("success (target reached)")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120, format="png")
    plt.close(fig)


def write_json(path: Path, obj) -> None:
    from kresl_warp.config import atomic_write_text

    atomic_write_text(path, json.dumps(obj, indent=2) + "\n")
