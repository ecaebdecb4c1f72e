"""Where a ``kresl train`` iteration spends its time (issue #22, item 2): the rollout's three parts
(policy ``act``, ``env.step``, rsl-rl's ``process_env_step``), the returns, and the PPO update, on
the fast preset's training ground, with a profile of the update's operators.

Three passes over the same trainer, after ``--warmup`` iterations:

* ``pipelined``: iterations exactly as ``kresl train`` runs them (one sync at the end of the rollout
  and after the update): the rollout's and the update's wall time, and env-steps/s both ways;
* ``phases``: the same with a device sync after every part, so each part's time is its own (the
  sum is a little above ``pipelined``: the syncs stop the host running ahead of the GPU);
* ``env only``: ``env.step`` with zero residual actions for the rollout's step count, no policy and
  no storage: the residual env's own rate (the ceiling of the rollout), to set beside ``kresl bench``;
* ``update variants``: the PPO update as rsl-rl-lib runs it, then with ``torch.optim.Adam(...,
  fused=True)`` (one kernel for the whole step), timed on the same rollout.

``torch.profiler`` over one update writes the operators by self time (CPU and CUDA) and the count
of kernel launches to ``--out``'s ``.txt``.

Runs: ``python benchmarks/profile_train.py --device cuda:0 --envs 4096 --out profile_train.json``
(CPU: ``--device cpu --envs 64``, for the script's own check).
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
KERNEL = ROOT / "kresl_warp" / "pretrained" / "kernel_base.pt"


def sync(dev: str) -> None:
    if dev.startswith("cuda"):
        torch.cuda.synchronize(torch.device(dev))


def build(args):
    import warp as wp

    from kresl_warp import train as tr
    from kresl_warp.cli.common import apply_engine
    from kresl_warp.envs.prior import load_prior
    from kresl_warp.training.config import preset_config

    cfg = preset_config("fast", args.envs, args.device, seed=0)
    cfg.env.push.substep_stride = args.push_stride
    apply_engine(cfg.env.sim, None, args.device)
    cfg.kernel = str(KERNEL)
    prior = load_prior(KERNEL, str(wp.device_to_torch(args.device)))
    trainer = tr.Trainer(cfg, Path(tempfile.mkdtemp(prefix="kresl_profile_")), prior, log=lambda _: None)
    trainer._build()
    trainer.alg.train_mode()
    return trainer


def rollout(trainer, obs, dev: str, phases: dict | None):
    """One rollout as ``Trainer._iteration`` runs it; with ``phases`` a sync after every part and its
    time added to ``phases[part]``."""
    alg, env = trainer.alg, trainer.env

    def timed(part, fn, *a):
        if phases is None:
            return fn(*a)
        t = time.perf_counter()
        out = fn(*a)
        sync(dev)
        phases[part] = phases.get(part, 0.0) + time.perf_counter() - t
        return out

    with torch.inference_mode():
        for _ in range(trainer.cfg.ppo.num_steps_per_env):
            actions = timed("act", alg.act, obs)
            obs, rewards, dones, extras = timed("env_step", env.step, actions)
            timed("process_env_step", alg.process_env_step, obs, rewards, dones, extras)
        timed("compute_returns", alg.compute_returns, obs)
    env.pop_stats()
    return obs


def update(trainer, dev: str) -> float:
    t = time.perf_counter()
    trainer.alg.update()
    sync(dev)
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--envs", type=int, default=4096)
    ap.add_argument("--iterations", type=int, default=6, help="timed iterations per pass")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--push-stride", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("profile_train.json"))
    args = ap.parse_args()
    dev = args.device
    stream = torch.cuda.Stream(torch.device(dev)) if dev.startswith("cuda") else None
    ctx = torch.cuda.stream(stream) if stream is not None else torch.inference_mode(False)
    with ctx:
        trainer = build(args)
        steps = trainer.cfg.rollout_steps
        obs = trainer.env.get_observations()
        for _ in range(args.warmup):
            obs = rollout(trainer, obs, dev, None)
            update(trainer, dev)

        pipe_roll, pipe_upd = [], []
        for _ in range(args.iterations):
            t = time.perf_counter()
            obs = rollout(trainer, obs, dev, None)
            sync(dev)
            pipe_roll.append(time.perf_counter() - t)
            pipe_upd.append(update(trainer, dev))

        phases: dict = {}
        for _ in range(args.iterations):
            obs = rollout(trainer, obs, dev, phases)
            phases["update"] = phases.get("update", 0.0) + update(trainer, dev)
        phases = {k: v / args.iterations for k, v in phases.items()}

        zero = torch.zeros(trainer.env.num_envs, trainer.env.num_actions, device=trainer.env.device)
        with torch.inference_mode():
            sync(dev)
            t = time.perf_counter()
            for _ in range(args.iterations * trainer.cfg.ppo.num_steps_per_env):
                trainer.env.step(zero)
            sync(dev)
            env_only = (time.perf_counter() - t) / args.iterations
        trainer.env.pop_stats()
        obs = trainer.env.get_observations()

        alg = trainer.alg
        saved = (copy.deepcopy(alg.actor.state_dict()), copy.deepcopy(alg.critic.state_dict()),
                 copy.deepcopy(alg.optimizer.state_dict()), alg.learning_rate)
        variants = {}
        params = [p for g in alg.optimizer.param_groups for p in g["params"]]
        for name in ("rsl-rl", "adam-fused"):
            alg.actor.load_state_dict(saved[0])
            alg.critic.load_state_dict(saved[1])
            alg.learning_rate = saved[3]
            if name == "adam-fused":
                alg.optimizer = torch.optim.Adam(params, lr=alg.learning_rate, fused=True)
            else:
                alg.optimizer.load_state_dict(saved[2])
            times = []
            for _ in range(args.iterations):
                # the update clears the storage, so every timed update runs on a new rollout
                obs = rollout(trainer, obs, dev, None)
                sync(dev)
                times.append(update(trainer, dev))
            variants[name] = statistics.median(times)

        obs = rollout(trainer, obs, dev, None)
        sync(dev)
        acts = [torch.profiler.ProfilerActivity.CPU] + (
            [torch.profiler.ProfilerActivity.CUDA] if dev.startswith("cuda") else [])
        with torch.profiler.profile(activities=acts) as prof:
            alg.update()
            sync(dev)
        events = prof.key_averages()
        launches = sum(e.count for e in events if e.key in ("cudaLaunchKernel", "cuLaunchKernel", "cudaLaunchKernelExC"))
        sort = "self_cuda_time_total" if dev.startswith("cuda") else "self_cpu_time_total"
        table = events.table(sort_by=sort, row_limit=30)
        table_cpu = events.table(sort_by="self_cpu_time_total", row_limit=20)

    roll, upd = statistics.median(pipe_roll), statistics.median(pipe_upd)
    res = {
        "device": torch.cuda.get_device_name(torch.device(dev)) if dev.startswith("cuda") else "cpu",
        "envs": args.envs, "rollout_steps": steps, "iterations": args.iterations,
        "minibatches": trainer.cfg.ppo.num_mini_batches, "epochs": trainer.cfg.ppo.num_learning_epochs,
        "pipelined_s": {"rollout": roll, "update": upd},
        "env_steps_per_s": {"sim_and_ppo": steps / (roll + upd), "rollout": steps / roll,
                            "env_only": steps / env_only},
        "update_share": upd / (roll + upd),
        "phases_s": phases,
        "env_only_s": env_only,
        "update_variants_s": variants,
        "update_kernel_launches": launches,
    }
    args.out.write_text(json.dumps(res, indent=1) + "\n")
    args.out.with_suffix(".txt").write_text(table + "\n\n" + table_cpu + "\n")
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
