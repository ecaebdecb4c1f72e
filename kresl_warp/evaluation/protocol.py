"""The evaluation protocol of the paper, batched: terrain courses and the push-recovery sweep.

:func:`evaluate_courses` runs every episode of the terrains and controllers side by side (one env
per episode; on a GPU every course in one world) until each has ended (see
:mod:`~kresl_warp.evaluation.tracker`), then reduces them to the paper's metrics: reward per
step, targets reached, success (all targets) and fall rate, each mean ± std over episodes. :func:`push_sweep` walks the robot on flat ground to one target
3 m ahead and pushes it 2 s after the start, once per episode, with each force of 250..900 N
(step 50) in a random horizontal direction at a random point of the trunk's surface, 10 attempts
per force and controller; success = target reached. Results are plain dicts (JSON-ready).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np
import warp as wp

from kresl_warp.config import atomic_write_via, save_png  # noqa: F401  (save_png re-exported for the CLI)
from kresl_warp.evaluation.plan import TIME_PER_TARGET, EvalPlan, protocol_plan
from kresl_warp.evaluation.runners import make_runner
from kresl_warp.evaluation.tracker import END_NAMES, RUNNING, EpisodeTracker
from kresl_warp.kernels.push import random_point_on_box

EVAL_TERRAINS = ("tabletop", "seesaw", "sinusoidal", "stairs", "flat")
"""Terrains of ``kresl eval --terrain all`` (the paper's four courses, then flat ground)."""

PUSH_FORCES = tuple(range(250, 901, 50))
"""Push magnitudes of the sweep [N]."""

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

TRAJ_EVERY = 20
"""Control steps between recorded trajectory points (0.1 s)."""

Progress = Callable[[str, int, int], None]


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
    }


def run_episodes(runner, plan: EvalPlan, time_per_target: float, *, label: str = "", progress: Progress | None = None,
                 pushes: dict | None = None, recorder=None) -> tuple[dict, np.ndarray]:
    """Step ``runner`` until every episode of ``plan`` has ended (or ``time_per_target`` x targets
    elapsed). ``pushes``: ``{"step": k, "force": (E, 3), "point": (E, 3), "duration": s}``, one
    push at control step k. Returns (per-episode results, trunk xy every :data:`TRAJ_EVERY`
    steps (T, E, 2))."""
    w = runner.world
    dt = w.cfg.control_dt
    limit = max(int(round(time_per_target / dt)), 1)
    tracker = EpisodeTracker(w.num_envs, w.device, plan.num_targets, limit)
    if hasattr(runner, "watch"):
        runner.watch(tracker.end)
    max_steps = limit * plan.num_targets + 1
    video_until = max_steps
    traj = []
    for k in range(max_steps):
        if pushes is not None and k == pushes["step"]:
            w.push(pushes["force"], pushes["point"], pushes["duration"])
        runner.step()
        tracker.update(runner.fall, runner.reached, runner.blown_up, runner.reward)
        if recorder is not None and k % recorder.stride == 0 and k <= video_until:
            e = recorder.env
            if tracker.end.numpy()[e] != RUNNING and video_until == max_steps:
                video_until = k + int(round(1.0 / dt))  # one more second after the episode ends
            active = min(int(tracker.targets.numpy()[e]), plan.num_targets - 1)
            recorder.capture(k, plan.targets[e], label, active=active)
        if k % TRAJ_EVERY == 0:
            traj.append(w.numpy_state()["root_pos"][:, :2].copy())
            if progress:
                progress(label, k + 1, max_steps)
            if k % (5 * TRAJ_EVERY) == 0 and tracker.all_done():
                break
    if progress:
        progress(label, max_steps, max_steps)
    return tracker.results(), np.asarray(traj)


def concat_plans(plans: list[EvalPlan], origins: list[np.ndarray] | None = None) -> EvalPlan:
    """One plan of the episodes of ``plans`` in order, each plan's starts and targets shifted by
    its planar ``origin`` (default: none)."""
    origins = origins or [np.zeros(2)] * len(plans)
    starts, targets = [], []
    for p, o in zip(plans, origins):
        o = np.asarray(o, dtype=np.float64).reshape(2)
        starts.append(p.starts + np.array([o[0], o[1], 0.0, 0.0]))
        targets.append(p.targets + o)
    return EvalPlan(starts=np.concatenate(starts), targets=np.concatenate(targets),
                    start_index=np.concatenate([p.start_index for p in plans]))


def plan_reach(plan: EvalPlan, margin: float = 1.0) -> tuple[float, float, float, float]:
    """The planar box around a plan's starts and targets, grown by ``margin`` [m]."""
    xy = np.concatenate([plan.starts[:, :2], plan.targets.reshape(-1, 2)])
    lo, hi = xy.min(axis=0) - margin, xy.max(axis=0) + margin
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def _layouts(terrains: dict, plans: dict[str, EvalPlan], together: bool) -> list[tuple[list[str], object, dict]]:
    """(course names, the world's terrain, course -> planar origin) of each world to build: all
    courses in one :class:`~kresl_warp.terrains.courses.CourseSet`, or one world per terrain."""
    if not together or len(terrains) == 1:
        return [([n], t, {n: np.zeros(2)}) for n, t in terrains.items()]
    from kresl_warp.terrains.courses import CourseSet
    from kresl_warp.terrains.flat import Flat

    cs = CourseSet({n: (Flat() if t is None else t) for n, t in terrains.items()},
                   reach={n: plan_reach(plans[n]) for n in terrains})
    return [(list(terrains), cs, {n: cs.origin(n) for n in terrains})]


def _controller_result(res: dict, traj: np.ndarray, sl: slice, origin: np.ndarray, recorder=None) -> dict:
    """One controller's share (episodes ``sl``) of a world's results, its trajectory back in the
    course's frame."""
    part = {k: np.asarray(v)[sl] for k, v in res.items()}
    t = np.asarray(traj)[:, sl] - np.asarray(origin).reshape(1, 1, 2)
    return {"summary": summarize(part), "episodes": {k: v.tolist() for k, v in part.items()}, "trajectory": t,
            "recorder": recorder}


def evaluate_courses(terrains: dict, controllers: list[str], *, episodes: int, device: str, seed: int,
                     time_per_target: float, kernel, policy, workers: int = 0, progress: Progress | None = None,
                     video_recorders: dict | None = None, together: bool = False,
                     episode_range: tuple[int, int] | None = None) -> list[dict]:
    """All ``controllers`` on every terrain of ``terrains`` (name -> terrain object, ``None`` for the
    flat plane). With ``together``, every course sits in one world (a
    :class:`~kresl_warp.terrains.courses.CourseSet`) and ``kernel`` and ``kernel+agent`` share it
    (:func:`~kresl_warp.evaluation.runners.world_groups`): two worlds in all instead of one per
    terrain and controller, which is what a launch-bound GPU wants. Returns one
    :func:`evaluate_terrain` result per terrain, in order. ``video_recorders`` (optional, used
    without ``together``): controller -> a callable that makes a recorder for a runner's world;
    the first terrain's episodes are recorded. ``episode_range`` ``(first, stop)``: run only those
    episodes of the plan (one shard of a ``--jobs`` run; the result keeps the whole plan, and
    :func:`merge_parts` appends the shards' episodes in order)."""
    from kresl_warp.evaluation.runners import world_groups

    full = {n: protocol_plan(t, episodes, seed) for n, t in terrains.items()}
    out = {n: {"terrain": n, "episodes": episodes, "time_per_target": time_per_target,
               "plan": {"starts": full[n].starts.tolist(), "targets": full[n].targets.tolist()},
               "controllers": {}} for n in terrains}
    plans = full if episode_range is None else {n: p.subset(*episode_range) for n, p in full.items()}
    episode_s = time_per_target * max(p.num_targets for p in plans.values()) + 10.0
    for names, world_terrain, origins in _layouts(terrains, plans, together):
        for group in world_groups(controllers, together):
            blocks = [(c, n) for c in group for n in names]
            plan = concat_plans([plans[n] for _, n in blocks], [origins[n] for _, n in blocks])
            wname = names[0] if len(names) == 1 else "courses"
            runner = make_runner(group, plan, wname, world_terrain, kernel=kernel, policy=policy, device=device,
                                 seed=seed, workers=workers, episode_s=episode_s)
            rec = None
            if video_recorders and len(group) == 1 and group[0] in video_recorders and names[0] == next(iter(terrains)):
                rec = video_recorders[group[0]](runner.world)
            try:
                res, traj = run_episodes(runner, plan, time_per_target, label=f"{wname} {'/'.join(group)}",
                                         progress=progress, recorder=rec)
            finally:
                runner.close()
            k = 0
            for c, n in blocks:
                e = plans[n].num_episodes
                out[n]["controllers"][c] = _controller_result(res, traj, slice(k, k + e), origins[n], rec)
                k += e
    # controllers in the order asked for
    for r in out.values():
        r["controllers"] = {c: r["controllers"][c] for c in controllers}
    return list(out.values())


def evaluate_terrain(terrain_name: str, terrain, controllers: list[str], *, episodes: int, device: str, seed: int,
                     time_per_target: float, kernel, policy, workers: int = 0, progress: Progress | None = None,
                     video_recorders: dict | None = None) -> dict:
    """All ``controllers`` on one terrain, one world each. Returns ``{"terrain", "episodes",
    "time_per_target", "plan": {"starts", "targets"}, "controllers": {name: {"summary",
    "episodes", "trajectory", "recorder"}}}``; see :func:`evaluate_courses`."""
    return evaluate_courses({terrain_name: terrain}, controllers, episodes=episodes, device=device, seed=seed,
                            time_per_target=time_per_target, kernel=kernel, policy=policy, workers=workers,
                            progress=progress, video_recorders=video_recorders)[0]


@wp.kernel
def _trunk_points_kernel(seed: int, half: wp.vec3, points: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    points[i] = random_point_on_box(wp.rand_init(seed, i), half)


def random_trunk_points(seed: int, n: int) -> np.ndarray:
    """Uniform random points on the trunk box's surface, trunk frame [m], drawn by the training
    pushes' own :func:`~kresl_warp.kernels.push.random_point_on_box`. Shape: (n, 3)."""
    from kresl_warp.sim import TRUNK_HALF

    pts = wp.zeros(n, dtype=wp.vec3, device="cpu")
    wp.launch(_trunk_points_kernel, dim=n, inputs=[int(seed), wp.vec3(*TRUNK_HALF)], outputs=[pts], device="cpu")
    return pts.numpy().astype(np.float64)


def push_plan(forces, attempts: int, seed: int, distance: float = 3.0) -> tuple[EvalPlan, np.ndarray, np.ndarray]:
    """The sweep's episodes: for each force ``attempts`` episodes on flat ground, facing one target
    ``distance`` m ahead. Returns (plan, world-frame push forces (E, 3), trunk points (E, 3))."""
    forces = np.repeat(np.asarray(forces, dtype=np.float64), attempts)
    n = len(forces)
    rng = np.random.default_rng(seed)
    starts = np.zeros((n, 4))
    targets = np.zeros((n, 1, 2))
    targets[:, 0, 0] = distance
    ang = rng.uniform(-np.pi, np.pi, n)
    f = np.column_stack([forces * np.cos(ang), forces * np.sin(ang), np.zeros(n)])
    plan = EvalPlan(starts=starts, targets=targets, start_index=np.zeros(n, dtype=int))
    return plan, f, random_trunk_points(seed, n)


def push_sweep(controllers: list[str], *, attempts: int, device: str, seed: int, kernel, policy,
               forces=PUSH_FORCES, push_time: float = 2.0, duration: float = 0.3,
               time_per_target: float = TIME_PER_TARGET, workers: int = 0, progress: Progress | None = None,
               substep_stride: int = 1, together: bool = False) -> dict:
    """Push-recovery success per force and controller (see the module docstring). With
    ``together``, ``kernel`` and ``kernel+agent`` share one world (see :func:`evaluate_courses`)."""
    from kresl_warp.evaluation.runners import world_groups

    one, force, point = push_plan(forces, attempts, seed)
    out: dict = {"forces": list(map(int, forces)), "attempts": attempts, "push_time": push_time,
                 "duration": duration, "substep_stride": substep_stride, "controllers": {}}
    e = one.num_episodes
    for group in world_groups(controllers, together):
        g = len(group)
        plan = concat_plans([one] * g)
        runner = make_runner(group, plan, "flat", None, kernel=kernel, policy=policy,
                             device=device, seed=seed, workers=workers, episode_s=time_per_target + 10.0,
                             substep_stride=substep_stride)
        step = int(round(push_time / runner.world.cfg.control_dt))
        pushes = {"step": step, "force": np.tile(force, (g, 1)), "point": np.tile(point, (g, 1)), "duration": duration}
        try:
            res, _ = run_episodes(runner, plan, time_per_target, label=f"push {'/'.join(group)}", progress=progress,
                                  pushes=pushes)
        finally:
            runner.close()
        for k, name in enumerate(group):
            sl = slice(k * e, (k + 1) * e)
            ok = np.asarray(res["success"], dtype=np.float64)[sl].reshape(len(forces), attempts)
            fell = np.asarray(res["fell"], dtype=np.float64)[sl].reshape(len(forces), attempts)
            out["controllers"][name] = {"success": ok.mean(axis=1).tolist(), "fall": fell.mean(axis=1).tolist()}
    out["controllers"] = {c: out["controllers"][c] for c in controllers}
    return out


# ---------------------------------------------------------------------------------------------- reports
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


def json_ready(results: list[dict], sweep: dict | None, meta: dict) -> dict:
    """``eval.json``: the results without trajectories and video recorders (results read back from
    another ``eval.json`` pass through unchanged)."""
    terr = [{**{k: v for k, v in r.items() if k != "controllers"},
             "controllers": {n: {"summary": c["summary"], "episodes": c["episodes"]}
                             for n, c in r["controllers"].items()}} for r in results]
    return {"meta": meta, "terrains": terr, "push_sweep": sweep}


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


def save_trajectories(result: dict, path: Path) -> None:
    """``trajectories_TERRAIN.npz``: the plan (``starts`` (E, 4), ``targets`` (E, K, 2)) and, per
    controller, the trunk xy every :data:`TRAJ_EVERY` control steps (``traj_NAME`` (T, E, 2)), for
    re-plotting and for merging the per-controller runs of ``kresl eval --jobs``."""
    arrays = {"starts": np.asarray(result["plan"]["starts"]), "targets": np.asarray(result["plan"]["targets"])}
    for n, c in result["controllers"].items():
        arrays[f"traj_{n}"] = np.asarray(c["trajectory"], dtype=np.float32)
    atomic_write_via(path, lambda tmp: np.savez_compressed(tmp, **arrays))


def load_trajectories(path: Path) -> dict[str, np.ndarray]:
    """Controller -> trunk xy (T, E, 2) from a :func:`save_trajectories` file."""
    with np.load(path, allow_pickle=False) as z:
        return {k[len("traj_"):]: z[k] for k in z.files if k.startswith("traj_")}


def write_json(path: Path, obj) -> None:
    from kresl_warp.config import atomic_write_text

    atomic_write_text(path, json.dumps(obj, indent=2) + "\n")
