"""The evaluation protocol of the paper, batched: terrain courses and the push-recovery sweep.

:func:`evaluate_courses` runs every episode of the terrains and controllers side by side (one env
per episode; on a GPU every course in one world) until each has ended (see
:mod:`~kresl_warp.evaluation.tracker`), then reduces them to the paper's metrics: reward per
step, targets reached, success (all targets) and fall rate, each mean ± std over episodes. :func:`push_sweep` walks the robot on flat ground to one target
3 m ahead and pushes it 2 s after the start, once per episode, with each force of 250..900 N
(step 50) in a random horizontal direction at a random point of the trunk's surface, 10 attempts
per force and controller; success = target reached. Results are plain dicts (JSON-ready); the
sweep's also hold each attempt's push heading (the direction the force points, in degrees from the
robot's starting forward axis, which faces the target: 0 pushes it forward, 90 to its left, 180
back) and outcome, to see which directions fail.

This module runs the episodes; :mod:`~kresl_warp.evaluation.report` reduces and reports them,
:mod:`~kresl_warp.evaluation.merge` merges the parts of a ``--jobs`` run (both re-exported here).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import warp as wp

from kresl_warp.config import save_png  # noqa: F401  (save_png re-exported for the CLI)
from kresl_warp.evaluation.merge import load_trajectories, merge_parts, save_trajectories  # noqa: F401 (re-exported)
from kresl_warp.evaluation.plan import (  # noqa: F401 (EVAL_TERRAINS, PUSH_FORCES re-exported)
    EVAL_TERRAINS,
    PUSH_FORCES,
    TIME_PER_TARGET,
    TRAJ_EVERY,
    EvalPlan,
    protocol_plan,
)
from kresl_warp.evaluation.report import (  # noqa: F401 (re-exported: the CLI reads one module)
    PAPER_PUSH,
    PAPER_SUCCESS,
    TERRAIN_HEADER,
    buffer_use,
    json_ready,
    markdown_table,
    plot_push_sweep,
    plot_trajectories,
    push_rows,
    summarize,
    terrain_rows,
    write_json,
)
from kresl_warp.evaluation.runners import make_runner
from kresl_warp.evaluation.tracker import RUNNING, EpisodeTracker
from kresl_warp.kernels.push import random_point_on_box

Progress = Callable[[str, int, int], None]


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
        tracker.update(runner.fall, runner.reached, runner.blown_up, runner.reward, w.buffers)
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
                     episode_range: tuple[int, int] | None = None, env_cfg=None) -> list[dict]:
    """All ``controllers`` on every terrain of ``terrains`` (name -> terrain object, ``None`` for the
    flat plane). With ``together``, every course sits in one world (a
    :class:`~kresl_warp.terrains.courses.CourseSet`) and ``kernel`` and ``kernel+agent`` share it
    (:func:`~kresl_warp.evaluation.runners.world_groups`): two worlds in all instead of one per
    terrain and controller, which is what a launch-bound GPU wants. Returns one
    :func:`evaluate_terrain` result per terrain, in order. ``video_recorders`` (optional, used
    without ``together``): controller -> a callable that makes a recorder for a runner's world;
    the first terrain's episodes are recorded. ``episode_range`` ``(first, stop)``: run only those
    episodes of the plan (one shard of a ``--jobs`` run; the result keeps the whole plan, and
    :func:`merge_parts` appends the shards' episodes in order). ``env_cfg``: the worlds'
    configuration (:func:`~kresl_warp.evaluation.runners.eval_config`; default the paper's)."""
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
                                 seed=seed, workers=workers, episode_s=episode_s, env_cfg=env_cfg)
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
                     video_recorders: dict | None = None, env_cfg=None) -> dict:
    """All ``controllers`` on one terrain, one world each. Returns ``{"terrain", "episodes",
    "time_per_target", "plan": {"starts", "targets"}, "controllers": {name: {"summary",
    "episodes", "trajectory", "recorder"}}}``; see :func:`evaluate_courses`."""
    return evaluate_courses({terrain_name: terrain}, controllers, episodes=episodes, device=device, seed=seed,
                            time_per_target=time_per_target, kernel=kernel, policy=policy, workers=workers,
                            progress=progress, video_recorders=video_recorders, env_cfg=env_cfg)[0]


@wp.kernel
def _trunk_points_kernel(seed: int, half: wp.vec3, points: wp.array[wp.vec3]):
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
               substep_stride: int = 1, together: bool = False, env_cfg=None) -> dict:
    """Push-recovery success per force and controller (see the module docstring). With
    ``together``, ``kernel`` and ``kernel+agent`` share one world (see :func:`evaluate_courses`).
    ``env_cfg``: the worlds' configuration (see :func:`evaluate_courses`)."""
    from kresl_warp.evaluation.runners import world_groups

    one, force, point = push_plan(forces, attempts, seed)
    heading = np.degrees(np.arctan2(force[:, 1], force[:, 0])).reshape(len(forces), attempts)
    out: dict = {"forces": list(map(int, forces)), "attempts": attempts, "push_time": push_time,
                 "duration": duration, "substep_stride": substep_stride,
                 "push_heading_deg": np.round(heading, 1).tolist(), "controllers": {}}
    e = one.num_episodes
    for group in world_groups(controllers, together):
        g = len(group)
        plan = concat_plans([one] * g)
        runner = make_runner(group, plan, "flat", None, kernel=kernel, policy=policy,
                             device=device, seed=seed, workers=workers, episode_s=time_per_target + 10.0,
                             substep_stride=substep_stride, env_cfg=env_cfg)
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
            out["controllers"][name] = {"success": ok.mean(axis=1).tolist(), "fall": fell.mean(axis=1).tolist(),
                                        "attempt_success": ok.astype(bool).tolist()}
            if "rows_peak" in res:
                out["controllers"][name]["buffers"] = buffer_use({k: np.asarray(v)[sl] for k, v in res.items()})
    out["controllers"] = {c: out["controllers"][c] for c in controllers}
    return out
