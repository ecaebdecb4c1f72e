"""Choose a kernel-ext among the epochs a fit kept (``kresl fit-kernel --keep-every K``) by a
closed-loop check: the lowest validation L1 among the epochs whose kernel follows the height
commands (``kresl_warp.analysis.ext_following``: no fall, trunk height increasing with the
ride-height command, foot apex increasing with the step-height command).

    python benchmarks/select_ext.py runs/kernel_ext150 --seconds 20 --out runs/kernel_ext150/select.json

Validation L1 alone can pick weights that walk worse: a 150-epoch fit reached a lower L1 than the
100-epoch one but fell at the 0.20 m ride-height command.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from kresl_warp.analysis import ext_following
from kresl_warp.config import atomic_write_text
from kresl_warp.kernel.model import load_kernel


def check(path: Path, seconds: float) -> dict:
    res = ext_following(str(path), seconds=seconds)
    h = np.asarray(res["ride_height"]["realised_trunk_height"])
    apex = np.asarray(res["step_height"]["realised_foot_apex"])
    fell = bool(any(res["ride_height"]["fell"]) or any(res["step_height"]["fell"]))
    meta = load_kernel(path).meta
    return {
        "path": str(path),
        "epoch": meta.get("epoch", meta.get("best_epoch")),
        "val_l1": meta.get("val_l1", meta.get("best_val_l1")),
        "ride": h.round(4).tolist(),
        "apex": apex.round(4).tolist(),
        "fell": fell,
        "passes": (not fell) and bool(np.all(np.diff(h) > 0)) and bool(np.all(np.diff(apex) > 0)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a fit-kernel --out folder (kernel.pt and epochs/)")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--min-epoch", type=int, default=0, help="skip kept epochs before this one")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    paths = [a.run / "kernel.pt"] + sorted((a.run / "epochs").glob("epoch_*.pt"))
    rows = []
    for p in paths:
        if p.parent.name == "epochs" and int(p.stem.split("_")[1]) < a.min_epoch:
            continue
        r = check(p, a.seconds)
        rows.append(r)
        print(f"{p.name:>14} epoch {r['epoch']:>3} val L1 {r['val_l1']:.4e} ride {r['ride']} apex {r['apex']} "
              f"fell {r['fell']} passes {r['passes']}", flush=True)
    ok = [r for r in rows if r["passes"]]
    best = min(ok, key=lambda r: r["val_l1"]) if ok else None
    print("chosen:", best["path"] if best else "none passes")
    if a.out is not None:
        atomic_write_text(a.out, json.dumps({"seconds": a.seconds, "rows": rows, "chosen": best}, indent=1))


if __name__ == "__main__":
    main()
