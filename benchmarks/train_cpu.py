"""CPU training throughput: the old path against the new ones, interleaved in one run (issue #26).

Each configuration is a real ``kresl train --device cpu`` run (fine-tuning the shipped agent on
the shipped kernel, fast preset, training mix) of ``--iterations`` PPO iterations; the rounds
alternate the configurations (A B C A B C ...) so that a busy machine slows all of them alike.
Per run it reads rank 0's ``metrics.csv`` and drops the first iteration (warm-up):

* ``rollout``: env steps per second of the rollouts (the ``env-steps/s`` that ``kresl train``
  prints), over all ranks;
* ``train``: env steps per second of whole iterations, rollout + PPO update (what a fine-tune's
  wall clock follows).

Configurations (``--configs``, comma separated):

* ``old``: Newton's MuJoCo-Warp buffers, one process (``--buffers newton``): the path before #26;
* ``main``: plain ``kresl train`` of another checkout (``--old-root DIR``, e.g. the main branch),
  to check that ``old`` is the code before #26;
* ``buffers``: buffers sized for the CPU (``--buffers cpu``, the new CPU default), one process;
* ``procs2``: sized buffers and two gloo ranks (``--procs 2``, ``--envs`` split between them);
* ``c``: the MuJoCo C engine (``--engine mujoco-c``), one process, its rollout on every core;
* ``c-procs2``: the MuJoCo C engine in two ranks, one thread each;
* ``c-libccd``, ``c-procs2-libccd``, ``c-native``, ``c-procs2-native``: the same with C's convex
  collision set (``env.sim.c_collision``); ``c`` and ``c-procs2`` use training's default, native
  on the training mix since 2026-12-24 (libccd before: ``kresl_warp.training.config.TRAIN_C_COLLISION``).

It prints one line per run, then the medians and each one's ratio to ``old``, plus the load
average before and after; with ``--curves`` also the per-iteration learning numbers of the
last round of every configuration (reward per step, success, falls) to compare learning per env
step.

Runs: ``python benchmarks/train_cpu.py --envs 256 --iterations 4 --rounds 2``
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
KERNEL = ROOT / "kresl_warp" / "pretrained" / "kernel_base.pt"
AGENT = ROOT / "kresl_warp" / "pretrained" / "agent.pt"
ROLLOUT = 24
"""The fast preset's steps per env per rollout."""

CONFIGS = {
    "old": ["--buffers", "newton"],
    "buffers": ["--buffers", "cpu"],
    "procs2": ["--buffers", "cpu", "--procs", "2"],
    "c": ["--buffers", "cpu", "--engine", "mujoco-c"],
    "c-procs2": ["--buffers", "cpu", "--engine", "mujoco-c", "--procs", "2"],
    # C's convex collision set: native GJK/EPA (training's default on the mix) or libccd's MPR (slower,
    # right on the sinusoid's waves, the evaluation default: docs/cpu_training.md)
    **{f"{name}-{coll}": flags + ["--set", f"env.sim.c_collision={coll}"]
       for name, flags in (("c", ["--buffers", "cpu", "--engine", "mujoco-c"]),
                           ("c-procs2", ["--buffers", "cpu", "--engine", "mujoco-c", "--procs", "2"]))
       for coll in ("libccd", "native")},
    "main": [],
}


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def run_one(name: str, args, out: Path) -> dict:
    root = ROOT
    flags = list(CONFIGS[name])
    if name == "main":
        if not args.old_root:
            raise SystemExit("the 'main' configuration needs --old-root (a checkout of the code before #26)")
        root, flags = Path(args.old_root).resolve(), []
    steps = args.envs * ROLLOUT * args.iterations
    cmd = [sys.executable, "-m", "kresl_warp.cli.app", "train", "--device", "cpu", "--envs", str(args.envs),
           "--steps", str(steps), "--kernel", str(KERNEL), "--init", str(AGENT), "--seed", str(args.seed),
           "--out", str(out), *flags]
    env = dict(os.environ, PYTHONPATH=str(root))
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{name} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    with open(out / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    timed = rows[1:] if len(rows) > 1 else rows
    return {
        "name": name, "wall_s": wall, "rows": rows,
        "rollout": statistics.median(float(x["env_steps_per_s"]) for x in timed),
        "train": statistics.median(float(x["total_steps_per_s"]) for x in timed),
        "blowups": sum(int(x["blowups"]) for x in rows),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", type=int, default=256, help="envs in all (split over the ranks of procs2)")
    ap.add_argument("--iterations", type=int, default=4, help="PPO iterations per run (the first is dropped)")
    ap.add_argument("--rounds", type=int, default=2, help="times every configuration runs, interleaved")
    ap.add_argument("--configs", default="old,buffers,procs2")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--old-root", default=None, help="the checkout that configuration 'main' runs")
    ap.add_argument("--curves", action="store_true", help="print the last round's per-iteration learning numbers")
    ap.add_argument("--keep", default=None, help="keep the run folders under this directory")
    args = ap.parse_args()
    names = [c.strip() for c in args.configs.split(",") if c.strip()]
    for c in names:
        if c not in CONFIGS:
            raise SystemExit(f"unknown configuration {c!r}; choose from {', '.join(CONFIGS)}")

    tmp = Path(args.keep or tempfile.mkdtemp(prefix="kresl_train_cpu_"))
    print(f"kresl train --device cpu --envs {args.envs}: {args.iterations} iterations x "
          f"{args.envs * ROLLOUT} env steps, {args.rounds} rounds of {', '.join(names)}; "
          f"{os.cpu_count()} CPUs, load average {_load()}", flush=True)
    results: dict[str, list[dict]] = {c: [] for c in names}
    for rnd in range(args.rounds):
        for c in names:
            out = tmp / f"{c}_r{rnd}"
            shutil.rmtree(out, ignore_errors=True)
            res = run_one(c, args, out)
            results[c].append(res)
            print(f"  round {rnd} {c:8s} rollout {res['rollout']:7.0f}  train {res['train']:7.0f} env-steps/s  "
                  f"(wall {res['wall_s']:.0f} s, blow-ups {res['blowups']}, load {_load()})", flush=True)
    base = {k: statistics.median(r[k] for r in results[names[0]]) for k in ("rollout", "train")}
    print(f"\nmedians over {args.rounds} rounds (ratio to {names[0]}); load average now {_load()}")
    print(f"  {'config':8s} {'rollout env-steps/s':>20s} {'ratio':>6s} {'train env-steps/s':>18s} {'ratio':>6s}")
    for c in names:
        m = {k: statistics.median(r[k] for r in results[c]) for k in ("rollout", "train")}
        print(f"  {c:8s} {m['rollout']:20.0f} {m['rollout'] / base['rollout']:6.2f} {m['train']:18.0f} "
              f"{m['train'] / base['train']:6.2f}")
    if args.curves:
        print("\nlearning, last round (iteration: env steps, reward/step, episodes, success, falls)")
        for c in names:
            print(f"  {c}")
            for r in results[c][-1]["rows"]:
                print(f"    {int(r['iteration']):3d} {int(r['env_steps']):8d}  {float(r['reward_per_step']):.4f}  "
                      f"{int(r['episodes']):4d}  {r['success_rate'][:6]:>6s}  {r['fall_rate'][:6]:>6s}")
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
