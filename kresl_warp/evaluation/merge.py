"""Merging of the parts of one evaluation (``kresl eval --jobs`` runs every world, and every
episode shard of an MPC course, as its own process): their ``eval.json`` contents and the
``trajectories_*.npz`` files that carry the trunk paths between them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kresl_warp.config import atomic_write_via
from kresl_warp.evaluation.report import summarize


def merge_parts(parts: list[dict]) -> tuple[list[dict], dict | None]:
    """Merge ``eval.json`` contents of runs of one (terrain or push sweep, controller) pair each
    into (terrain results, push sweep), in the order given. A part's ``"trajectories"`` (terrain ->
    controller -> (T, E, 2), from :func:`load_trajectories`) become the controllers' trajectories;
    terrains stay in order of first appearance."""
    results: list[dict] = []
    sweep = None
    for part in parts:
        if part.get("push_sweep"):
            if sweep is None:
                sweep = {**part["push_sweep"], "controllers": {}}
            sweep["controllers"].update(part["push_sweep"]["controllers"])
        for r in part.get("terrains", []):
            into = next((x for x in results if x["terrain"] == r["terrain"]), None)
            if into is None:
                into = {**r, "controllers": {}}
                results.append(into)
            for ctrl, c in r["controllers"].items():
                c = dict(c)
                trajs = part.get("trajectories", {}).get(r["terrain"], {})
                c["trajectory"] = np.asarray(trajs.get(ctrl, np.zeros((0, 0, 2))))
                if ctrl in into["controllers"]:  # the next shard of the same episodes: append
                    c = _append_shard(into["controllers"][ctrl], c)
                into["controllers"][ctrl] = c
    return results, sweep


def _append_shard(a: dict, b: dict) -> dict:
    """Controller results of consecutive episode shards as one: episodes appended, the summary
    recomputed, trajectories side by side (the shorter one held at its last point: a shard stops
    recording once all of its episodes have ended)."""
    episodes = {k: list(a["episodes"][k]) + list(b["episodes"][k]) for k in a["episodes"]}
    ta, tb = np.asarray(a["trajectory"]), np.asarray(b["trajectory"])
    if ta.size and tb.size:
        t = max(len(ta), len(tb))
        ta, tb = (np.concatenate([x, np.repeat(x[-1:], t - len(x), axis=0)]) for x in (ta, tb))
        traj = np.concatenate([ta, tb], axis=1)
    else:
        traj = ta if ta.size else tb
    return {"summary": summarize({k: np.asarray(v) for k, v in episodes.items()}), "episodes": episodes,
            "trajectory": traj}


def save_trajectories(result: dict, path: Path) -> None:
    """``trajectories_TERRAIN.npz``: the plan (``starts`` (E, 4), ``targets`` (E, K, 2)) and, per
    controller, the trunk xy every :data:`~kresl_warp.evaluation.plan.TRAJ_EVERY` control steps (``traj_NAME`` (T, E, 2)), for
    re-plotting and for merging the per-controller runs of ``kresl eval --jobs``."""
    arrays = {"starts": np.asarray(result["plan"]["starts"]), "targets": np.asarray(result["plan"]["targets"])}
    for n, c in result["controllers"].items():
        arrays[f"traj_{n}"] = np.asarray(c["trajectory"], dtype=np.float32)
    atomic_write_via(path, lambda tmp: np.savez_compressed(tmp, **arrays))


def load_trajectories(path: Path) -> dict[str, np.ndarray]:
    """Controller -> trunk xy (T, E, 2) from a :func:`save_trajectories` file."""
    with np.load(path, allow_pickle=False) as z:
        return {k[len("traj_"):]: z[k] for k in z.files if k.startswith("traj_")}
