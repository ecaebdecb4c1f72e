"""The kernel alone (a zero residual) in the training environment: the baseline the agent starts from.

    python benchmarks/kernel_on_mix.py --envs 16 --seconds 30 [--device cpu] [--set key=value ...]

Same terrain, targets and pushes as ``kresl train``; prints episodes, successes (> 2 targets and
no fall), falls and the mean episode length of the episodes that ended.
"""

from __future__ import annotations

import argparse
import json

import torch
import warp as wp

from kresl_warp.envs.config import ResidualEnvConfig
from kresl_warp.envs.prior import load_prior
from kresl_warp.envs.residual import ResidualEnv
from kresl_warp.pretrained import kernel_path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--kernel", default=str(kernel_path("base")))
    ap.add_argument("--set", dest="sets", action="append", default=[], help="terrain override key=value")
    a = ap.parse_args()
    cfg = ResidualEnvConfig()
    cfg.sim.num_envs, cfg.sim.device, cfg.seed = a.envs, a.device, a.seed
    cfg.terrain_overrides = dict(s.split("=", 1) for s in a.sets)
    env = ResidualEnv(cfg, load_prior(a.kernel, str(wp.device_to_torch(a.device))))
    zero = torch.zeros(a.envs, env.num_actions, device=env.device)
    for _ in range(int(round(a.seconds / cfg.sim.control_dt))):
        env.step(zero)
    s = env.pop_stats()
    n = s["episodes"]
    out = {"envs": a.envs, "seconds": a.seconds, "episodes": int(n), "successes": int(s["successes"]),
           "falls": int(s["falls"]), "timeouts": int(s["timeouts"]),
           "mean_episode_s": s["episode_steps"] * cfg.sim.control_dt / n if n else None,
           "targets_per_episode": s["episode_targets"] / n if n else None}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
