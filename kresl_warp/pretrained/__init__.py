"""Shipped weights that make the CLI work out of the box, each with a JSON beside it saying the
command that made it, the commit, the data and the metrics. Made by our own pipeline
(``kresl collect`` -> ``kresl fit-kernel``) and copied here with :func:`ship_kernel`."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

from kresl_warp.config import atomic_write_text, atomic_write_via

HERE = Path(__file__).parent


def kernel_path(variant: str = "base") -> Path:
    """The shipped kernel-``variant`` checkpoint."""
    return HERE / f"kernel_{variant}.pt"


def agent_path() -> Path:
    """The shipped residual policy (a slim ``kresl train`` actor file, see ``train.save_policy``)."""
    return HERE / "agent.pt"


def ship_kernel(fit_dir: str | Path, variant: str, command: str, init: dict | None = None) -> Path:
    """Copy ``fit_dir/kernel.pt`` here as kernel_<variant>.pt with a JSON of provenance and metrics.
    ``init``: for a fit started from another kernel (``--init``), that kernel's provenance JSON."""
    fit_dir = Path(fit_dir)
    metrics = json.loads((fit_dir / "metrics.json").read_text())
    data_meta = {}
    data_dir = Path(json.loads((fit_dir / "fit_config.json").read_text()).get("data", ""))
    if (data_dir / "dataset.json").exists():
        dm = json.loads((data_dir / "dataset.json").read_text())
        c = dm.get("config", {})
        data_meta = {"counts": dm.get("counts"), "hours": dm.get("hours"), "commit": dm.get("commit"),
                     "command": (f"kresl collect --targets {c.get('targets')} --envs {c.get('envs')} --workers "
                                 f"{c.get('workers')} --gait {c.get('gait')} --stance {c.get('t_stance')} "
                                 f"--variations {c.get('variations')} --seed {c.get('seed')} --out {data_dir}"),
                     "collect": c}
    commit = _commit()
    dst = kernel_path(variant)
    atomic_write_via(dst, lambda tmp: shutil.copyfile(fit_dir / "kernel.pt", tmp))
    keep = {k: metrics[k] for k in ("best_val_l1", "best_epoch", "epochs", "val_l1_initial", "paper_val_l1",
                                    "val_l1_by_part", "train_samples", "val_samples", "train_segments",
                                    "val_segments", "wall_s", "device") if k in metrics}
    info = {"variant": variant, "command": command, "commit": commit, "data": data_meta, "metrics": keep}
    if init is not None:
        info["init"] = init
    atomic_write_text(dst.with_suffix(".json"), json.dumps(info, indent=2) + "\n")
    return dst


def _training_summary(metrics_csv: Path, upto_iteration: int | None) -> dict:
    """Env steps, wall time, throughput and training success of a ``kresl train`` run's
    ``metrics.csv``, up to the iteration the shipped policy was taken at."""
    import math

    from kresl_warp.training.plots import _read_metrics

    rows = [r for r in _read_metrics(metrics_csv) if upto_iteration is None or int(r["iteration"]) <= upto_iteration]
    if not rows:
        raise ValueError(f"{metrics_csv} has no iterations up to {upto_iteration}")

    def num(r, k):
        v = float(r.get(k) or "nan")
        return v if math.isfinite(v) else 0.0

    def window(rs):
        eps = sum(num(r, "episodes") for r in rs)
        if eps == 0:
            return {"episodes": 0}
        return {"episodes": int(eps), **{k: round(sum(num(r, k) * num(r, "episodes") for r in rs) / eps, 3)
                                        for k in ("success_rate", "fall_rate", "targets_per_episode")}}

    last = rows[-100:]
    return {"env_steps": int(float(rows[-1]["env_steps"])), "iterations": int(rows[-1]["iteration"]),
            "train_wall_s": round(float(rows[-1]["wall_s"]), 1),
            "throughput": {"sim_and_ppo_env_steps_per_s": round(sum(num(r, "total_steps_per_s") for r in last) / len(last)),
                           "env_steps_per_s": round(sum(num(r, "env_steps_per_s") for r in last) / len(last)),
                           "over": f"last {len(last)} iterations"},
            "training_success_last_100_iterations": window(last)}


def _evaluation_summary(eval_json: Path) -> dict:
    """Success per course and the push row of a ``kresl eval`` run's ``eval.json``."""
    ev = json.loads(eval_json.read_text())
    out = {"command": ev["meta"]["command"], "device": ev["meta"]["device"], "courses": {}}
    for t in ev.get("terrains", []):
        for ctrl, res in t.get("controllers", {}).items():
            s = res["summary"]  # each metric as [mean, std] over the episodes
            out["courses"].setdefault(t["terrain"], {})[ctrl] = {
                "episodes": s["episodes"], **{k: round(s[k][0], 4) for k in ("success", "targets", "fall")}}
    if ev.get("push_sweep"):
        sw = ev["push_sweep"]
        out["push_sweep"] = {"forces": sw["forces"],
                             **{c: v["success"] for c, v in sw["controllers"].items()}}
    return out


def _in_repo(path: str) -> str:
    """A shipped file's path as the repository names it (runs record the absolute path of the
    checkout they ran in)."""
    mark = "kresl_warp/pretrained/"
    return mark + path.split(mark, 1)[1] if mark in path else path


def _commit() -> str:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout.strip()


AGENT_WHAT = "residual PPO policy (actor only, kresl-policy format; load with kresl_warp.train.load_policy)"


def _run_summary(run_dir: Path, iteration: int | None) -> dict:
    """The training command's config of ``run_dir`` (its ``train.json``) and its env steps,
    throughput and training success from ``metrics.csv`` up to ``iteration``."""
    cfg = json.loads((run_dir / "train.json").read_text())["train"]
    env = cfg["env"]
    return {"kernel": _in_repo(cfg["kernel"]), "preset": cfg["preset"], "seed": cfg["seed"],
            "terrain": env["terrain"], "terrain_overrides": env.get("terrain_overrides", {}),
            "pushes": env["push"], "gamma": cfg["ppo"].get("gamma"),
            **_training_summary(run_dir / "metrics.csv", iteration)}


def _ship(policy: Path, info: dict, dst: str | Path | None) -> Path:
    dst = Path(dst) if dst is not None else agent_path()
    atomic_write_via(dst, lambda tmp: shutil.copyfile(policy, tmp))
    atomic_write_text(dst.with_suffix(".json"), json.dumps(info, indent=2) + "\n")
    return dst


def _policy_meta(policy: Path) -> dict:
    import torch

    return torch.load(policy, map_location="cpu", weights_only=True).get("meta") or {}


def ship_agent(policy: str | Path, run_dir: str | Path, command: str, device: str,
               evaluations: list[str | Path] = (), dst: str | Path | None = None, **notes) -> Path:
    """Copy a slim policy file (``train.save_policy``, or a run's ``best_policy.pt``) here as
    agent.pt, with agent.json beside it: the training command and config of ``run_dir``, the commit,
    env steps, throughput and training success from its ``metrics.csv`` up to the policy's iteration,
    and the success per course and push row of each ``kresl eval`` ``eval.json`` in ``evaluations``.
    ``dst``: where to write instead of the shipped agent.pt; ``notes``: further fields (e.g.
    ``stopped_by``) written as given. Returns the policy's path."""
    policy, run_dir = Path(policy), Path(run_dir)
    meta = _policy_meta(policy)
    info = {"what": AGENT_WHAT, "command": command, "commit": _commit(), "device": device,
            "policy": {"file": policy.name, **meta}, **_run_summary(run_dir, meta.get("iteration")),
            "evaluations": [_evaluation_summary(Path(e)) for e in evaluations], **notes}
    return _ship(policy, info, dst)


def ship_average(policy: str | Path, run_dirs: list[str | Path], command: str, evaluations: list[str | Path] = (),
                 dst: str | Path | None = None, **notes) -> Path:
    """Ship an averaged policy (``kresl average``) as :func:`ship_agent` ships a trained one: agent.json
    holds the averaging command, the commit, and per source (in the order of the policy's ``meta``)
    its weight, its training run's config and numbers up to the source's iteration (``run_dirs``,
    one per source), and the evaluations. Returns the policy's path."""
    policy = Path(policy)
    meta = _policy_meta(policy)
    sources = meta.get("averaged") or []
    if len(sources) != len(run_dirs):
        raise ValueError(f"{policy} averages {len(sources)} policies; {len(run_dirs)} run folders given")
    info = {"what": AGENT_WHAT + ", the weighted average of the sources' actors (kresl average)",
            "command": command, "commit": _commit(), "policy": {"file": policy.name},
            "sources": [{**src, **_run_summary(Path(run), src.get("iteration"))} for src, run in zip(sources, run_dirs)],
            "evaluations": [_evaluation_summary(Path(e)) for e in evaluations], **notes}
    return _ship(policy, info, dst)
