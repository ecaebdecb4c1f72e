"""``kresl eval``: the paper's evaluation (terrain courses x controllers, push sweep), one command.

Runs on the shipped weights by default (``kresl_warp/pretrained/kernel_base.pt`` and
``agent.pt``); prints a rich table and writes ``eval.json``, ``eval.md`` and PNGs (trajectories
over each terrain's height map, the push sweep) into ``--out``.
"""

from __future__ import annotations

import functools
import json
import os
import shlex
import sys
import time
from pathlib import Path

import typer

from kresl_warp import checks
from kresl_warp import overrides as ov
from kresl_warp.cli.common import (ENGINE_HELP, apply_engine, check_buffers, check_device, check_engine, fail,
                                   interrupted, size_buffers)
from kresl_warp.config import atomic_write_text, save_config, to_dict
from kresl_warp.errors import BadInput
from kresl_warp.evaluation.config import WORLD_DERIVED, WORLD_OWNED, EvalConfig, eval_world
from kresl_warp.evaluation.jobs import (
    default_jobs,
    eval_units,
    mpc_workers,
    progress_bars,
    run_parallel,
    shard_units,
)
from kresl_warp.evaluation.plan import PLAN_EPISODES, TIME_PER_TARGET


EVAL_JSON_KEYS = ("meta", "terrains", "push_sweep")
"""The top-level keys of an ``eval.json`` beside its ``config`` (results, not read back by ``--config``)."""


def _config(ctx, config, sets, **flags):
    """The run's EvalConfig: defaults, --config (a ``config.json``, or the ``eval.json`` of an
    earlier run), the flags given, then --set (a key without a dot is a terrain parameter,
    ``eval.field=value`` a field, ``eval.env.section.field=value`` the evaluation world's). The
    world's :data:`WORLD_OWNED` fields are refused: their flags set them."""
    given = {k: str(v) if isinstance(v, Path) else v for k, v in ov.explicit(ctx, **flags).items()}
    wrap = None
    if config is not None and isinstance(ov.peek(config, "meta"), dict):  # an eval.json
        if not isinstance(ov.peek(config, "config"), dict):
            raise BadInput(f"--config {config}: this eval.json records no config (an older kresl eval wrote it); "
                           "give the config.json beside it")
        wrap = "config"
    cfg = ov.resolve(EvalConfig(), root="eval", config=config, flags=given, sets=[s.strip() for s in sets or []],
                     terrain_field="terrain_overrides", wrap=wrap, ignore=EVAL_JSON_KEYS if wrap else (),
                     derived=WORLD_DERIVED)
    default = eval_world()
    for names, owner, _, _ in ov.walk(default):  # only a file can get here: --set refuses these
        source = ov.owned_by(WORLD_OWNED, names)
        if source is not None and getattr(functools.reduce(getattr, names[:-1], cfg.env), names[-1]) != \
                getattr(owner, names[-1]):
            raise BadInput(f"--config {config}: env.{'.'.join(names)} follows {source} (leave it at its default "
                           f"in the file); set {source} instead")
    return cfg


def _parse_list(text: str, allowed, what: str) -> list[str]:
    """``all`` or comma-separated names of ``allowed`` -> the names, in the order given."""
    if text.strip() == "all":
        return list(allowed)
    names = [t.strip() for t in text.split(",") if t.strip()]
    for n in names:
        if n not in allowed:
            raise BadInput(f"unknown {what} {n!r}; choose from: {', '.join(allowed)}, all")
    if not names:
        raise BadInput(f"--{what} names nothing")
    return list(dict.fromkeys(names))


def _default_workers() -> int:
    return max(1, min((os.cpu_count() or 1) - 1, 15))


def eval_cmd(
    terrain: str = typer.Option(None, "--terrain", help="tabletop|seesaw|sinusoidal|stairs|flat|all, or a "
                                "comma-separated list (default all, or none with --pushes)"),
    controller: str = typer.Option("all", "--controller", help="mpc|kernel|kernel+agent|all, or a "
                                   "comma-separated list"),
    episodes: int = typer.Option(PLAN_EPISODES, "--episodes", help="Episodes per terrain and controller (4 start "
                                 "locations, repeated with small perturbations; fewer than 16 are the first "
                                 "episodes of the 16)"),
    pushes: bool = typer.Option(False, "--pushes", help="Run the push-recovery sweep (flat ground, 250..900 N)"),
    attempts: int = typer.Option(10, "--attempts", help="Push-sweep attempts per force and controller"),
    time_per_target: float = typer.Option(TIME_PER_TARGET, "--time-per-target", help="Seconds allowed per target"),
    kernel: Path = typer.Option(None, "--kernel", help="Kernel checkpoint (default: the shipped kernel-base)"),
    agent: Path = typer.Option(None, "--agent", help="Residual policy: a kresl train run dir, checkpoint or "
                               "policy file (default: the shipped agent)"),
    device: str = typer.Option("cpu", "--device", help="Warp device: cpu or cuda:N"),
    seed: int = typer.Option(0, "--seed", help="Seed of start perturbations and pushes"),
    workers: int = typer.Option(None, "--workers", help="MPC QP worker processes (default: cores - 1, max 15)"),
    out: Path = typer.Option(Path("runs/eval"), "--out", help="Output folder"),
    sets: list[str] = ov.set_option(terrain=True),
    video: Path = typer.Option(None, "--video", help="Render one episode per controller to this .mp4"),
    video_episode: int = typer.Option(0, "--video-episode", help="The episode --video renders (0-based, below "
                                      "--episodes; the same episode of every controller)"),
    push_stride: int = typer.Option(1, "--push-stride", help="Sweep pushes act in every Nth physics substep: "
                                    "1 = continuously for 0.3 s (SPEC), 5 = once per control step (PyBullet)"),
    jobs: int = typer.Option(None, "--jobs", help="Run every world (see --together) as its own process, this "
                             "many at a time (the MPC ones share --workers); 1: all in this process. Default: "
                             "one per core (at most 8) on CPU, 1 on CUDA or with --video"),
    episode_range: str = typer.Option(None, "--episode-range", hidden=True,
                                      help="FIRST:STOP: run only these episodes of every course (a --jobs shard)"),
    progress_file: Path = typer.Option(None, "--progress-file", hidden=True,
                                       help="Also write the progress bars' state here (JSON; --jobs reads it)"),
    together: bool = typer.Option(None, "--together/--separate", help="One world for all terrains (and one "
                                  "for kernel and kernel+agent together), or one per terrain and controller. "
                                  "Default: together on CUDA (launch-bound), separate on CPU or with --video"),
    buffers: str = typer.Option(None, "--buffers", help="MuJoCo-Warp contact/constraint buffers: cpu (32 contacts "
                                "and 64 constraint rows per env, at most Newton's estimate on every course; "
                                "default on the CPU, where every slot costs time) or newton (Newton's estimate; "
                                "default on GPUs); eval.json reports what the episodes used"),
    engine: str = typer.Option(None, "--engine", help=ENGINE_HELP),
    force: bool = typer.Option(False, "--force", help="Replace an earlier evaluation in --out and an existing "
                               "--video file"),
    config: Path = ov.config_option(),
    show_config: bool = ov.show_option(),
    ctx: typer.Context = None,
) -> None:
    """Evaluate MPC, kernel and kernel + residual agent on the paper's terrains and under pushes."""
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    if progress_file is not None:  # a part of a --jobs run: it ends with the run that started it
        from kresl_warp.children import exit_with_parent

        exit_with_parent()
    from kresl_warp.evaluation import protocol as pr
    from kresl_warp.evaluation.runners import CONTROLLERS

    try:
        if episodes < 1:
            raise BadInput(f"--episodes must be >= 1, got {episodes}")
        if attempts < 1:
            raise BadInput(f"--attempts must be >= 1, got {attempts}")
        checks.number("--time-per-target", time_per_target, **ov.bounds(EvalConfig, "time_per_target"))
        checks.seed(seed)
        if push_stride < 1:
            raise BadInput(f"--push-stride must be >= 1, got {push_stride}")
        if jobs is not None and jobs < 1:
            raise BadInput(f"--jobs must be >= 1, got {jobs}")
        if workers is not None and workers < 0:
            raise BadInput(f"--workers must be >= 0, got {workers}")
        check_buffers(buffers)
        check_engine(engine)
        # the flags above checked as given; then defaults < --config < flags < --set
        cfg = _config(ctx, config, sets, terrain=terrain, controller=controller, episodes=episodes, pushes=pushes,
                      attempts=attempts, time_per_target=time_per_target, kernel=kernel, agent=agent,
                      device=device, seed=seed, workers=workers, push_stride=push_stride, jobs=jobs,
                      together=together)
        (terrain, controller, episodes, pushes, attempts, time_per_target, device, seed, workers, push_stride, jobs,
         together) = (cfg.terrain, cfg.controller, cfg.episodes, cfg.pushes, cfg.attempts, cfg.time_per_target,
                      cfg.device, cfg.seed, cfg.workers, cfg.push_stride, cfg.jobs, cfg.together)
        kernel, agent = (Path(cfg.kernel) if cfg.kernel else None), (Path(cfg.agent) if cfg.agent else None)
        shard = None if episode_range is None else parse_episode_range(episode_range, episodes)
        ctrls = _parse_list(controller, CONTROLLERS, "controller")
        if terrain is None:
            terrain = None if pushes else "all"
        names = [] if terrain is None else _parse_list(terrain, pr.EVAL_TERRAINS, "terrain")
        overrides = dict(cfg.terrain_overrides)
        from kresl_warp.terrains.registry import make_terrain

        terrains = {}
        for name in names:
            t = make_terrain(name, overrides)
            terrains[name] = None if name == "flat" and not overrides else t
        if overrides and not names:
            raise BadInput("--set changes a terrain; give --terrain too")
        if video is not None and video.suffix.lower() != ".mp4":
            raise BadInput(f"--video must name an .mp4 file, got {video}")
        if video is not None and not names:
            raise BadInput("--video renders a terrain episode; give --terrain too")
        if video is None and video_episode != 0:
            raise BadInput("--video-episode picks the episode --video renders; give --video too")
        if video is not None and not 0 <= video_episode < episodes:
            raise BadInput(f"--video-episode must be in [0, {episodes}) (--episodes {episodes}), got {video_episode}")
        if video is not None and episode_range is not None:
            raise BadInput("--video renders from the whole plan; drop --episode-range")
        if not show_config:  # --show-config writes nothing
            check_eval_out(out, force)
            if video is not None:
                checks.out_file(video, force, "--video")
        dev = check_device(device)
        size_buffers(cfg.env.sim, buffers, dev, evaluation=True)  # fills only what --set/--config leave to Newton
        apply_engine(cfg.env.sim, engine, dev)
        if together is None:
            together = dev.startswith("cuda") and video is None
        if together and video is not None:
            raise BadInput("--video records one world per controller; drop --together")
        if video is not None and jobs is not None and jobs > 1:
            raise BadInput("--video records in this process; drop --jobs")
        import warp as wp

        tdev = str(wp.device_to_torch(dev))
        if tdev.startswith("cuda"):
            import torch

            if not torch.cuda.is_available():
                raise BadInput(f"torch on this machine has no CUDA, so --device {dev} cannot run the kernel")
        from kresl_warp import pretrained
        from kresl_warp.envs.prior import load_prior
        from kresl_warp.train import load_policy

        kernel = kernel or pretrained.kernel_path("base")
        needs_kernel = any(c != "mpc" for c in ctrls)
        prior = load_prior(kernel, tdev) if needs_kernel else None
        policy = None
        if "kernel+agent" in ctrls:
            agent = agent or pretrained.agent_path()
            if not Path(agent).exists():
                raise BadInput(f"residual policy {agent} not found (train one with `kresl train`, or pass --agent)")
            policy = load_policy(agent, tdev)
        nworkers = _default_workers() if workers is None else workers
        if jobs is None:
            jobs = default_jobs(dev, video is not None)
        if cfg.env.sim.engine == "mujoco-c" and cfg.env.sim.threads == 0:  # the cores shared by the --jobs
            from kresl_warp.mujoco_c import default_threads

            cfg.env.sim.threads = default_threads(jobs)
        # the config as it runs: lists, weights, workers, jobs and together resolved
        cfg.terrain, cfg.controller, cfg.device = ",".join(names) or None, ",".join(ctrls), dev
        cfg.kernel, cfg.agent = str(kernel), str(agent) if policy is not None else ""
        cfg.workers, cfg.jobs, cfg.together = nworkers, jobs, together
        if show_config:
            ov.show(cfg)
        per_world = max(episodes * (len(names) if together else 1) if names else 0,
                        attempts * len(pr.PUSH_FORCES) if pushes else 0) * (len(ctrls) if together else 1)
        checks.memory(f"eval --episodes {episodes}", checks.world_bytes(per_world) * jobs, dev)
    except BadInput as exc:
        fail(str(exc))
    checks.remove_stale_temps(out)
    try:
        _run_eval(cfg, out, terrains, ctrls, pushes, together, jobs, dev, video, push_stride, episodes, attempts,
                  time_per_target, kernel, agent, policy, prior, seed, nworkers, episode_range, shard, progress_file,
                  overrides, video_episode=video_episode)
    except KeyboardInterrupt:
        parts = [d for d in (out / ".parts").glob("*") if (d / "eval.json").is_file()] if (out / ".parts").is_dir() else []
        interrupted(f"{len(parts)} finished world(s) kept in {out / '.parts'}; the same command run again keeps "
                    "them and runs the rest" if parts else f"nothing saved in {out} (eval.json is written at the end)")


EVAL_OUTPUTS = ("eval.json", "eval.md", "trajectories_*.npz", "trajectories_*.png", "push_sweep.png")
"""What ``kresl eval`` writes into ``--out``; an earlier run's are replaced only with ``--force``."""


def check_eval_out(out: Path, force: bool) -> None:
    """``--out`` must be a writable folder without an earlier evaluation in it (unless ``force``)."""
    checks.out_dir(out)
    earlier = [p.name for pat in EVAL_OUTPUTS for p in sorted(out.glob(pat))] if out.is_dir() else []
    if earlier and not force:
        raise BadInput(f"{out} holds an earlier evaluation ({', '.join(earlier[:3])}{', ...' if len(earlier) > 3 else ''}); "
                       "pass --force to replace it, or choose another --out")


def _run_eval(cfg, out, terrains, ctrls, pushes, together, jobs, dev, video, push_stride, episodes, attempts,
              time_per_target, kernel, agent, policy, prior, seed, nworkers, episode_range, shard, progress_file,
              overrides, video_episode: int = 0) -> None:
    from kresl_warp.evaluation import protocol as pr

    from rich.console import Console
    console = Console(stderr=True)
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg, out / "config.json")
    t0 = time.time()
    results, sweep = [], None
    units = eval_units(list(terrains), ctrls, pushes, together)
    args = dict(push_stride=push_stride, episodes=episodes, attempts=attempts, time_per_target=time_per_target,
                kernel=kernel, agent=agent if policy is not None else None, device=dev, seed=seed,
                sets=[f"{k}={v}" for k, v in overrides.items()], together=together,
                world=ov.diff_sets(cfg.env, eval_world(), "eval.env."))
    share = mpc_workers(units, nworkers, args)
    parts = shard_units(units, share, jobs, episodes) if episode_range is None else units
    if jobs > 1 and len(parts) > 1:
        results, sweep = run_parallel(parts, {p: share[p[:2]] for p in parts}, out, min(jobs, len(parts)), args,
                                       console)
        for r in results:
            pr.save_png(pr.plot_trajectories, out / f"trajectories_{r['terrain']}.png", r, terrains[r["terrain"]])
        if sweep is not None:
            pr.save_png(pr.plot_push_sweep, out / "push_sweep.png", sweep)
    else:
        recorders = None
        if video is not None:
            try:
                from kresl_warp.evaluation.video import VideoRecorder, check_video_support

                check_video_support()
            except Exception as exc:  # no mp4 writer or no offscreen GL
                fail(f"--video cannot render here: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
            recorders = {c: (lambda world: VideoRecorder(world, env=video_episode)) for c in ctrls}
        with progress_bars(console) as bar:
            tasks: dict[str, int] = {}
            state: dict[str, list[int]] = {}
            written = [0.0]

            def progress(label: str, k: int, total: int) -> None:
                if label not in tasks:
                    tasks[label] = bar.add_task(label, total=total)
                bar.update(tasks[label], completed=k)
                if progress_file is not None:
                    state[label] = [k, total]
                    if k >= total or time.time() - written[0] > 1.0:
                        atomic_write_text(progress_file, json.dumps(state))
                        written[0] = time.time()

            if terrains:
                results = pr.evaluate_courses(terrains, ctrls, episodes=episodes, device=dev, seed=seed,
                                              time_per_target=time_per_target, kernel=prior, policy=policy,
                                              workers=nworkers, progress=progress, video_recorders=recorders,
                                              together=together, episode_range=shard, env_cfg=cfg.env)
            for r in results:
                name = r["terrain"]
                pr.save_png(pr.plot_trajectories, out / f"trajectories_{name}.png", r, terrains[name])
                pr.save_trajectories(r, out / f"trajectories_{name}.npz")
            if pushes:
                sweep = pr.push_sweep(ctrls, attempts=attempts, device=dev, seed=seed, kernel=prior, policy=policy,
                                      time_per_target=time_per_target, workers=nworkers, progress=progress,
                                      substep_stride=push_stride, together=together, env_cfg=cfg.env)
                pr.save_png(pr.plot_push_sweep, out / "push_sweep.png", sweep)
    wall = time.time() - t0

    meta = {"command": shlex.join(["kresl", *sys.argv[1:]]) if len(sys.argv) > 1 else "kresl eval",
            "device": dev, "seed": seed, "episodes": episodes, "time_per_target": time_per_target,
            "kernel": str(kernel), "agent": str(agent) if policy is not None else None, "wall_s": wall,
            "overrides": overrides, "jobs": jobs, "together": together}
    md = [f"# kresl eval\n\n`{meta['command']}` — {dev}, {wall:.0f} s\n"]
    if results:
        rows = pr.terrain_rows(results)
        _print_table("terrain courses (mean ± std over episodes)", pr.TERRAIN_HEADER, rows, left=2)
        md.append(pr.markdown_table(pr.TERRAIN_HEADER, rows))
    if sweep is not None:
        header, rows = pr.push_rows(sweep)
        _print_table(f"push sweep: success per force [N] ({attempts} attempts)", header, rows, left=1)
        md.append("\n## Push sweep (success = target reached)\n\n" + pr.markdown_table(header, rows))
    pr.write_json(out / "eval.json", pr.json_ready(results, sweep, meta, config=to_dict(cfg)))

    atomic_write_text(out / "eval.md", "\n".join(md))
    if video is not None and results and results[0]["controllers"] and "recorder" in next(
            iter(results[0]["controllers"].values())):
        from kresl_warp.evaluation.video import write_video

        segs = [(f"{n}, episode {video_episode}", c["recorder"]) for n, c in results[0]["controllers"].items()
                if c.get("recorder") is not None]
        write_video(video, segs)
        console.print(f"video: {video}")
    console.print(f"wrote {out}/eval.json, eval.md and PNGs ({wall:.0f} s)")


def _print_table(title: str, header: list[str], rows: list[list[str]], left: int) -> None:
    """A rich table on stdout; the first ``left`` columns (names) left-aligned, numbers right."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for i, h in enumerate(header):
        table.add_column(h, justify="left" if i < left else "right")
    for row in rows:
        table.add_row(*row)
    Console(width=max(Console().width, 130)).print(table)


def parse_episode_range(text: str, episodes: int) -> tuple[int, int]:
    """``"first:stop"`` -> (first, stop), with 0 <= first < stop <= episodes."""
    try:
        first, stop = (int(x) for x in text.split(":"))
    except ValueError:
        raise BadInput(f"--episode-range must be FIRST:STOP, got {text!r}") from None
    if not 0 <= first < stop <= episodes:
        raise BadInput(f"--episode-range {text} is not within the {episodes} episodes")
    return first, stop
