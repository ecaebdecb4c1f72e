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
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=HERE).stdout.strip()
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
