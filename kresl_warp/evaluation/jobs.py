"""``kresl eval --jobs``: the evaluation split into units (worlds, MPC episode shards), each run as
its own ``kresl eval`` process, ``jobs`` at a time, and the parts merged back into one result.

A unit is a (terrains or ``"pushes"``, controllers) pair of :func:`eval_units`, or an episode
shard ``(terrains, "mpc", "first:stop")`` of one (:func:`shard_units`); :func:`run_parallel`
runs them into :func:`part_dir` folders and merges what they wrote
(:func:`kresl_warp.evaluation.merge.merge_parts`).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from kresl_warp.children import PARENT_ENV
from kresl_warp.errors import BadInput

# protocol and runners (torch, Warp) are imported where used: the CLI imports this module at start


def eval_units(names: list[str], ctrls: list[str], pushes: bool, together: bool) -> list[tuple[str, str]]:
    """The worlds of a run as (scope, controllers) pairs: scope a comma-separated list of terrains
    or ``"pushes"``; controllers comma-separated (:func:`~kresl_warp.evaluation.runners.world_groups`).
    Without ``together`` every terrain is its own world. With it the kernel controllers' courses
    share one world (launch-bound on a GPU), while the MPC keeps one world per course: its control
    step is serial in one process (the condensing of every env's MPC, the QPs sent out and
    gathered), so the courses together in one process ran at 32 control steps/s on an H200 with 2
    of 16 cores busy (docs/gpu.md), and one process per course runs those serial parts side by side.
    The results are the same either way (a robot walks its course alike in both worlds)."""
    from kresl_warp.evaluation.runners import world_groups

    units = []
    for g in world_groups(ctrls, together):
        scopes = ([",".join(names)] if together and g != ["mpc"] else list(names)) if names else []
        units += [(sc, ",".join(g)) for sc in scopes]
    if pushes:
        units += [("pushes", ",".join(g)) for g in world_groups(ctrls, together)]
    return units


QPS_PER_TASK = 4
"""Fewest QPs of an MPC unit per worker task (fewer would spend more on dispatch than on solving)."""


def progress_bars(console):
    """The rich progress display of ``kresl eval``: one bar per world, with its elapsed time."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                    TimeElapsedColumn(), console=console, transient=False)


MAX_AUTO_JOBS = 8
"""Most processes the default ``--jobs`` starts (each holds about 1 GB: torch, Warp, a world)."""


def default_jobs(device: str, video: bool) -> int:
    """``--jobs`` when not given: on the CPU one process per core (at most :data:`MAX_AUTO_JOBS`),
    so that the MPC runs (one core each for a course's 16 QPs, split in episode shards by
    :func:`shard_units`) and the kernel runs go side by side; 1 on CUDA, where the four
    ``--together`` worlds are launch-bound, and with ``--video``, which records in this process."""
    if video or device.startswith("cuda"):
        return 1
    return max(1, min(os.cpu_count() or 1, MAX_AUTO_JOBS))


def part_dir(out: Path, unit: tuple[str, str]) -> Path:
    """Where ``--jobs`` runs ``unit``, a (terrains or "pushes", controllers) pair of :func:`eval_units`."""
    shard = f"__{unit[2].replace(':', '-')}" if len(unit) > 2 else ""
    return out / ".parts" / f"{unit[0].replace(',', '-')}__{unit[1].replace('+', '_').replace(',', '-')}{shard}"


def unit_command(unit: tuple[str, str], args: dict, d: Path) -> list[str]:
    """The ``kresl eval`` arguments (without ``--workers``) that run ``unit`` into ``d``."""
    name, ctrl = unit[:2]
    cmd = ["eval", "--controller", ctrl, "--episodes", str(args["episodes"]), "--attempts", str(args["attempts"]),
           "--time-per-target", str(args["time_per_target"]), "--kernel", str(args["kernel"]),
           "--device", args["device"], "--seed", str(args["seed"]), "--out", str(d),
           "--together" if args.get("together") else "--separate"]
    cmd += ["--pushes", "--push-stride", str(args["push_stride"])] if name == "pushes" else ["--terrain", name]
    if args["agent"] is not None and "kernel+agent" in ctrl.split(","):
        cmd += ["--agent", str(args["agent"])]
    for item in (args["sets"] or []) if name != "pushes" else []:
        cmd += ["--set", item]
    for item in args.get("world") or []:  # the evaluation world's changes (eval.env...), every unit
        cmd += ["--set", item]
    if len(unit) > 2:
        cmd += ["--episode-range", unit[2]]
    return cmd


MIN_SHARD_EPISODES = 4
"""Fewest episodes :func:`shard_units` puts in one shard of an MPC course run."""


def shard_units(units: list[tuple], share: dict, jobs: int, episodes: int) -> list[tuple]:
    """Split every MPC course run whose QPs stay in its own process (``share`` at most 1 worker, so
    one core does all of its QPs) into up to ``jobs`` shards of consecutive episodes, each a unit
    ``(terrains, "mpc", "first:stop")`` of at least :data:`MIN_SHARD_EPISODES` episodes. On a
    2-core machine the stairs MPC (16 QPs of ~1.35 ms per 5 ms control step) is the longest run
    by far: 658 s beside the kernel runs, against 293 s for each of two 8-episode halves on the
    two cores (the whole stairs evaluation 667 -> 533 s). Other units pass."""
    import numpy as np

    k = min(jobs, episodes // MIN_SHARD_EPISODES)
    if k < 2:
        return list(units)
    edges = np.linspace(0, episodes, k + 1).round().astype(int)
    out = []
    for u in units:
        if u[0] == "pushes" or u[1] != "mpc" or share.get(u, 0) > 1:
            out.append(u)
            continue
        out += [(u[0], u[1], f"{a}:{b}") for a, b in zip(edges[:-1], edges[1:])]
    return out


def _fingerprint(path) -> str:
    """sha256 of a weights file, or of a run folder's files (names and bytes)."""
    import hashlib

    h = hashlib.sha256()
    p = Path(path)
    for f in sorted(p.rglob("*")) if p.is_dir() else [p]:
        if f.is_file():
            h.update(str(f.relative_to(p) if p.is_dir() else f.name).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def unit_stamp(cmd: list[str], args: dict, ctrl: str) -> str:
    """What a finished part must match to be kept: its command and the weights it used."""
    weights = {}
    ctrls = ctrl.split(",")
    if ctrls != ["mpc"]:
        weights["kernel"] = _fingerprint(args["kernel"])
    if "kernel+agent" in ctrls and args["agent"] is not None:
        weights["agent"] = _fingerprint(args["agent"])
    return json.dumps({"command": cmd, "weights": weights})


def mpc_workers(units: list[tuple[str, str]], workers: int, args: dict) -> dict[tuple[str, str], int]:
    """QP worker processes of each unit: ``workers`` (0: none, in-process QPs) split so that every
    task holds at least :data:`QPS_PER_TASK` of an MPC unit's QPs, at most ``workers`` per unit; the
    non-MPC units get none. Together the MPC units may ask for more workers than ``workers``: the OS
    shares the cores, and the cores of a unit that finished go to those still running."""
    from kresl_warp.evaluation.plan import PUSH_FORCES

    envs = {u: (0 if "mpc" not in u[1].split(",") else args["attempts"] * len(PUSH_FORCES) if u[0] == "pushes"
                else args["episodes"] * len(u[0].split(","))) for u in units}
    return {u: (min(workers, max(1, -(-envs[u] // QPS_PER_TASK))) if workers > 0 and envs[u] else 0)
            for u in units}


@contextlib.contextmanager
def _terminate_as_exit():
    """While the parts run, SIGTERM (``kill``, a batch system's time limit) exits through Python as
    ``SystemExit(143)``, so that :func:`run_parallel` stops its parts instead of leaving them running
    as orphans. Outside the main thread (where Python cannot take signals) nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_parallel(units: list[tuple], share: dict, out: Path, jobs: int, args: dict, console) -> tuple[list, dict]:
    """Run each unit, a (terrains or "pushes", controllers) pair or an episode shard of one
    (:func:`shard_units`), as its own ``kresl eval`` process with ``share[unit]`` QP workers,
    ``jobs`` at a time (the push sweep, the MPC units and the agent's, the longest, first), into
    :func:`part_dir`. Returns (terrain results with the controllers merged in
    ``units`` order, trajectories included, and the merged push sweep), read back from the parts'
    ``eval.json`` and ``trajectories_*.npz``; writes the merged ``trajectories_*.npz`` into ``out``
    and removes the parts. A run cut short (a time limit) leaves its finished parts behind: the same
    command run again keeps them and runs only the rest."""
    import shutil
    import subprocess

    from kresl_warp.evaluation import merge

    parts = out / ".parts"
    # one torch thread per part: the parts already fill the cores, and torch's default of one thread
    # per core in each of them oversubscribes (kernel and kernel+agent on the stairs side by side on
    # 2 cores, 6 s per target: 71 s with the default, 47 s with one thread each)
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"),
           PARENT_ENV: str(os.getpid())}  # each part ends with this process (kresl_warp.children)
    procs: list[tuple[tuple, subprocess.Popen, Path, float]] = []
    # longest first: the push sweep, the MPC, then the agent's runs (the policy on top of the kernel,
    # and fewer early falls: 191 s against the kernel's 78 s on the stairs)
    pending = sorted(units, key=lambda u: (u[0] != "pushes", u[1] != "mpc", "kernel+agent" not in u[1].split(",")))
    done: dict[tuple, dict] = {}

    def read_part(unit: tuple, d: Path) -> None:
        done[unit] = json.loads((d / "eval.json").read_text())
        for npz in d.glob("trajectories_*.npz"):
            done[unit].setdefault("trajectories", {})[npz.stem[len("trajectories_"):]] = merge.load_trajectories(npz)

    def fraction(d: Path) -> float:
        """How far a running part is: its progress bars (``--progress-file``) summed."""
        try:
            bars = json.loads((d / "progress.json").read_text()).values()
            return sum(k for k, _ in bars) / max(sum(t for _, t in bars), 1)
        except (OSError, ValueError, TypeError):
            return 0.0

    with progress_bars(console) as bar, _terminate_as_exit():
        tasks = {u: bar.add_task(" ".join(u), total=1.0, start=False) for u in pending}
        try:
            while pending or procs:
                while pending and len(procs) < jobs:
                    unit = pending.pop(0)
                    name, ctrl = unit[:2]
                    d = part_dir(out, unit)
                    cmd = unit_command(unit, args, d)
                    # a part that an earlier, interrupted run finished with the same command and weights is kept
                    stamp = unit_stamp(cmd, args, ctrl)
                    if (d / "eval.json").exists() and (d / "unit.json").exists() \
                            and (d / "unit.json").read_text() == stamp:
                        read_part(unit, d)
                        bar.update(tasks[unit], completed=1.0)
                        bar.console.print(f"kept {' '.join(unit)} (finished by an earlier run)")
                        continue
                    if d.exists():
                        shutil.rmtree(d)
                    d.mkdir(parents=True, exist_ok=True)
                    (d / "unit.json").write_text(stamp)
                    full = [sys.executable, "-m", "kresl_warp.cli.app", *cmd, "--workers", str(share[unit]),
                            "--jobs", "1", "--progress-file", str(d / "progress.json")]
                    with open(d / "log.txt", "w") as log:
                        procs.append((unit, subprocess.Popen(full, stdout=log, stderr=subprocess.STDOUT, env=env), d,
                                      time.time()))
                    bar.start_task(tasks[unit])
                    bar.console.print(f"started {' '.join(unit)}")
                time.sleep(1.0 if procs else 0.0)
                for item in list(procs):
                    unit, p, d, t_start = item
                    if p.poll() is None:
                        bar.update(tasks[unit], completed=fraction(d))
                        continue
                    procs.remove(item)
                    if p.returncode != 0:
                        tail = (d / "log.txt").read_text().strip().splitlines()[-1:] or ["(no output)"]
                        raise BadInput(f"eval of {' '.join(unit)} failed (exit {p.returncode}): {tail[0]}")
                    read_part(unit, d)
                    bar.update(tasks[unit], completed=1.0)
                    bar.stop_task(tasks[unit])
                    bar.console.print(f"finished {' '.join(unit)} ({time.time() - t_start:.0f} s)")
        except (BadInput, KeyboardInterrupt, SystemExit):
            for _, p, _, _ in procs:  # no part outlives the run (a failed part, Ctrl-C or SIGTERM)
                p.terminate()
            for _, p, _, _ in procs:
                p.wait()
            bar.stop()
            raise
    results, sweep = merge.merge_parts([done[u] for u in units])
    for r in results:
        merge.save_trajectories(r, out / f"trajectories_{r['terrain']}.npz")
    shutil.rmtree(parts, ignore_errors=True)
    return results, sweep
