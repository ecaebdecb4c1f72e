"""CPU evaluation with MuJoCo-Warp's buffers sized for the CPU against Newton's estimate, side by
side in one process (``kresl eval --buffers cpu|newton``).

For each course it builds the protocol's 16-episode world of one controller twice, once per buffer
size, walks both for ``--warmup`` control steps (the robots on the course, in contact), then times
``--steps`` control steps of each in turn, ``--rounds`` times (A B A B ...), and prints control
steps per second, their ratio and the buffers' capacities. The trunk positions of the two worlds
are compared at the end: they must agree (the buffers change the cost, not the physics).

Runs: ``python benchmarks/eval_buffers.py --terrains sinusoidal,stairs,seesaw --controller kernel+agent``
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--terrains", default="sinusoidal,stairs,seesaw")
    ap.add_argument("--controller", default="kernel+agent", choices=["kernel", "kernel+agent", "mpc"])
    ap.add_argument("--warmup", type=int, default=400)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()

    import torch
    import warp as wp

    wp.config.quiet = True
    torch.set_num_threads(1)
    from kresl_warp import pretrained
    from kresl_warp.envs.prior import load_prior
    from kresl_warp.evaluation.config import eval_world
    from kresl_warp.evaluation.plan import protocol_plan
    from kresl_warp.evaluation.runners import make_runner
    from kresl_warp.sim import CPU_EVAL_NJMAX, size_for_cpu
    from kresl_warp.terrains.registry import make_terrain
    from kresl_warp.train import load_policy

    prior = load_prior(pretrained.kernel_path("base"), "cpu")
    policy = load_policy(pretrained.agent_path(), "cpu") if a.controller == "kernel+agent" else None
    print(f"{a.controller}, 16 episodes per world, {a.warmup} warm-up steps, {a.rounds} x {a.steps} timed steps")
    for name in a.terrains.split(","):
        terrain = make_terrain(name)
        plan = protocol_plan(terrain, 16, 0)
        runners = {}
        for label in ("newton", "cpu"):
            cfg = copy.deepcopy(eval_world())
            if label == "cpu":
                size_for_cpu(cfg.sim, njmax=CPU_EVAL_NJMAX)
            r = make_runner(a.controller, plan, name, terrain, kernel=prior, policy=policy, device="cpu", seed=0,
                            workers=0, episode_s=210.0, env_cfg=cfg)
            for _ in range(a.warmup):
                r.step()
            runners[label] = r
        rate = {k: [] for k in runners}
        for _ in range(a.rounds):
            for k, r in runners.items():
                t0 = time.perf_counter()
                for _ in range(a.steps):
                    r.step()
                rate[k].append(a.steps / (time.perf_counter() - t0))
        pos = {k: r.world.numpy_state()["root_pos"] for k, r in runners.items()}
        caps = {k: r.world.buffers[2:] for k, r in runners.items()}
        med = {k: statistics.median(v) for k, v in rate.items()}
        print(f"{name:10s} newton {med['newton']:6.1f} steps/s (rows {caps['newton'][0]}, contacts {caps['newton'][1]})"
              f"  cpu {med['cpu']:6.1f} steps/s (rows {caps['cpu'][0]}, contacts {caps['cpu'][1]})"
              f"  ratio {med['cpu'] / med['newton']:.2f}  max |trunk difference| "
              f"{np.abs(pos['cpu'] - pos['newton']).max():.1e} m", flush=True)
        for r in runners.values():
            r.close()


if __name__ == "__main__":
    main()
