"""Throughput of the MPC expert / `kresl collect` for several QP worker counts.

For each worker count: N envs trot to random targets for a fixed number of control steps; reports
QP solves/s, control steps/s (of the whole batch), samples/s (env control steps logged per second)
and the share of wall time spent in the QPs.

Runs: ``python benchmarks/bench_collect.py --device cuda:0 --envs 128 --workers 1 2 16``
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import warp as wp


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    from kresl_warp.config import SimConfig
    from kresl_warp.mpc.expert import MPCExpert
    from kresl_warp.sim import World

    rows = []
    for workers in args.workers:
        world = World(SimConfig(num_envs=args.envs, device=args.device, init_height=0.28))
        expert = MPCExpert(world, workers=workers, seed=0)
        for _ in range(20):  # compile, capture, warm the worker pool
            expert.step()
        qp_time = 0.0
        solve = expert.qp.__call__
        def timed(pack, _solve=solve):
            nonlocal qp_time
            t = time.perf_counter()
            out = _solve(pack)
            qp_time += time.perf_counter() - t
            return out
        expert.qp = type("TimedQP", (), {"__call__": staticmethod(timed), "close": expert.qp.close})()
        wp.synchronize_device(world.device)
        t0 = time.perf_counter()
        for _ in range(args.steps):
            expert.step()
            expert.labels.numpy()  # the collector reads the labels every step
        wall = time.perf_counter() - t0
        expert.close()
        solves = args.steps * args.envs
        rows.append({
            "workers": workers, "envs": args.envs, "device": args.device,
            "qp_solves_per_s": solves / qp_time, "qp_solves_per_s_per_worker": solves / qp_time / max(1, workers),
            "control_steps_per_s": args.steps / wall, "samples_per_s": solves / wall, "qp_share": qp_time / wall,
            "falls": int(world.body_contact.numpy().sum()),
        })
        print(json.dumps(rows[-1]))
    print(f"{'workers':>8} {'envs':>6} {'QP/s':>9} {'QP/s/core':>10} {'ctrl steps/s':>13} {'samples/s':>10} {'QP share':>9}")
    for r in rows:
        print(f"{r['workers']:>8} {r['envs']:>6} {r['qp_solves_per_s']:>9.0f} {r['qp_solves_per_s_per_worker']:>10.0f} "
              f"{r['control_steps_per_s']:>13.1f} {r['samples_per_s']:>10.0f} {r['qp_share']:>9.2f}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=2)
    np.set_printoptions()


if __name__ == "__main__":
    main()
