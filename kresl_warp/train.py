"""``kresl train``: PPO (rsl-rl-lib) learns the foot-position residual on top of the frozen kernel.

The rollout/update loop is ours, built from rsl-rl-lib's pieces (``OnPolicyRunner`` builds the
``PPO`` algorithm, its actor/critic ``MLPModel`` and rollout storage; ``PPO.act``,
``process_env_step``, ``compute_returns`` and ``update`` do the learning), so that statistics are
summed on the device and read once per iteration, checkpoints are atomic, Ctrl-C stops cleanly
and a run can be resumed.

Presets (``--preset``):

* ``paper`` — the SPEC's PPO hyper-parameters mapped onto rsl-rl-lib: rollout 20000 steps
  (``num_steps_per_env = 20000 / num_envs``, 16 envs by default -> 1250), minibatch 4000
  (``num_mini_batches = rollout / 4000``), 10 epochs, LR 1e-3 with exponential decay
  ``lr = 1e-3 exp(-1e-7 * env_steps)`` (our reading of "LR exp decay 1e-7": 1e-3 -> 1.35e-4 over
  20M steps), entropy 5e-6. Where rsl-rl-lib cannot follow: its actor and critic are separate
  ``MLPModel`` networks, so the paper's shared 128x2 feature extractor becomes two unshared
  copies (actor 54-128-128-128-12, critic 54-128-128-64-1): sharing a module between them would
  put its parameters in the one optimizer twice. The paper leaves activation, discount, GAE,
  clip range, value-loss weight, gradient clip and initial action noise unstated; we take the
  common PPO defaults (tanh, lambda 0.95, clip 0.2, value weight 0.5, grad norm 0.5, std 1 in
  action units) and, as the SPEC asks for 200 Hz, gamma 0.998 (a 2.5 s horizon; 0.99 is 0.5 s).
  No observation normalisation (none is mentioned).
* ``fast`` — our GPU default: 4096 envs x 24 steps per rollout (98k), 4 minibatches, 5 epochs,
  adaptive LR (KL target 0.01) from 1e-3, the paper's entropy weight and layer sizes, ELU,
  empirical observation normalisation, initial std 0.2 and the actor's last layer scaled by 0.01
  (the first policy is the kernel itself plus 1 cm of exploration noise), random initial episode
  lengths; and, for what the courses test, a discount for 200 Hz (gamma 0.998, a 2.5 s horizon),
  an action-std floor of 0.05 and half the targets drawn as U-turns behind the robot; the
  SPEC's pushes and training mix (``FAST_PUSH_FORCE``, ``FAST_UTURN_PROB``, ``FAST_RAMPS_FRACTION``;
  docs/deviations.md).

A run directory holds ``train.json`` (the whole resolved configuration, readable with
:func:`load_train_config`; ``kresl train --config train.json`` repeats the run, and ``--set
section.field=value`` changes any field, see ``docs/configuration.md``), ``command.txt`` (every command line that ran it), ``checkpoint.pt``
(latest, written atomically; snapshots under ``checkpoints/``), ``metrics.csv`` (one row per
iteration), ``tb/`` (TensorBoard), ``best_policy.pt`` (the actor at the best 50-iteration
training-success window so far: the fast preset's success can fall again as its action noise
shrinks), and at the end ``policy.onnx``, ``policy.pt`` (TorchScript) and ``learning_curve.png``.
The exported policies map the 54-float observation to the 12 raw actions; the residual is
``clip(0.05 a, +-0.05 m)`` before the low-pass filter.

Success criteria (tests/test_train.py): a few PPO iterations with 8 envs on the CPU run end to
end with finite losses; Ctrl-C saves a checkpoint; ``--resume`` continues from the saved
iteration; the ONNX export gives the torch policy's actions.

Runs: ``kresl train --kernel kernel.pt --device cuda:0 --out runs/agent``
"""

from __future__ import annotations

import copy
import csv
import io
import json
import math
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from contextlib import contextmanager, redirect_stdout
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from kresl_warp.errors import BadInput
from kresl_warp.config import atomic_write_text, to_dict
from kresl_warp.training.config import (  # noqa: F401 (re-exported: kresl_warp.train is the public face)
    ACTIVATIONS,
    BEST_POLICY,
    CHECKPOINT,
    COMMAND,
    CONFIG,
    FAST_PUSH_FORCE,
    FAST_PUSH_STRIDE,
    FAST_RAMPS_FRACTION,
    FAST_UTURN_PROB,
    METRICS,
    PAPER_MINIBATCH,
    PAPER_ROLLOUT,
    PRESETS,
    RUN_KIND,
    PPOConfig,
    TrainConfig,
    config_summary,
    load_train_config,
    parse_steps,
    preset_config,
    rsl_rl_config,
)
from kresl_warp.training.curriculum import PushCurriculum
from kresl_warp.training.plots import METRIC_FIELDS, _read_metrics, plot_learning_curve  # noqa: F401
from kresl_warp.training.policy import (  # noqa: F401
    ACTOR_SHAPE_KEYS,
    POLICY_EXPECTED,
    POLICY_KIND,
    _atomic_torch_save,
    _load_actor_state,
    _load_weights,
    _write_policy,
    build_actor,
    check_init_policy,
    export_policy,
    load_policy,
    policy_state,
    save_policy,
)

# ----------------------------------------------------------------------------------------------
# Run directory
# ----------------------------------------------------------------------------------------------


def check_run_dir(out: Path, resume: bool) -> None:
    """Refuse a fresh run into a non-empty directory, and a resume of anything but a run.

    Raises:
        BadInput: one line saying why.
    """
    if resume:
        if not out.is_dir():
            raise BadInput(f"--resume: {out} does not exist")
        if not (out / CONFIG).is_file() or not (out / CHECKPOINT).is_file():
            raise BadInput(f"--resume: {out} is not a kresl train run (no {CONFIG} and {CHECKPOINT})")
        try:
            load_train_config(out / CONFIG)
        except (BadInput, ValueError, OSError, TypeError) as exc:
            raise BadInput(f"--resume: {out / CONFIG} is not a kresl train configuration ({exc})") from None
        from kresl_warp.checks import remove_stale_temps

        for d in (out, out / "checkpoints"):  # what a save killed midway left
            remove_stale_temps(d)
        ckpt = _load_weights(out / CHECKPOINT, "cpu")  # before the world is built, not after
        if ckpt.get("format") != RUN_KIND or not isinstance(ckpt.get("alg"), dict):
            raise BadInput(f"--resume: {out / CHECKPOINT} is not a kresl train checkpoint (it is a policy file)")
        return
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise BadInput(f"{out} exists and is not empty; pass --resume to continue a run there, or choose another --out")


# ----------------------------------------------------------------------------------------------
# Training loop
# ----------------------------------------------------------------------------------------------


@dataclass
class TrainResult:
    out: Path
    iteration: int
    """Completed PPO iterations."""
    env_steps: int
    interrupted: bool
    last: dict
    """The last metrics row."""


@contextmanager
def _single_threaded():
    """Torch on one thread while training on the CPU: the networks are small, and intra-op
    threads only spin against Warp's kernels (on a busy 2-core machine a 128-wide backward pass
    took 47 ms on two threads against 0.7 ms on one)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


class _StopOnSigint:
    """First Ctrl-C asks the loop to stop at the next step (checkpoint, exports); a second one
    raises ``KeyboardInterrupt`` at once."""

    def __init__(self):
        self.requested = False
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


class Trainer:
    """Runs PPO on a :class:`~kresl_warp.envs.residual.ResidualEnv` and owns the run directory.

    Args:
        cfg: the run's configuration.
        out: run directory (checked by :func:`check_run_dir` beforehand).
        prior: the frozen kernel: a fit-kernel ``KernelMLP`` or ``NominalPrior``, evaluated by the env in Warp.
        resume: continue from ``out/checkpoint.pt``.
        command: the command line to record in ``command.txt``.
        log: called with one line of progress per iteration (default: print).
        on_iteration: called with ``(trainer, metrics_row)`` after every iteration (tests, tools).
    """

    def __init__(self, cfg: TrainConfig, out: Path, prior: torch.nn.Module, resume: bool = False,
                 command: str | None = None, log: Callable[[str], None] | None = None,
                 on_iteration: Callable[[Trainer, dict], None] | None = None):
        self.cfg = cfg
        self.out = Path(out)
        self.prior = prior
        self.resume = resume
        self.command = command
        self.log = log or print
        self.on_iteration = on_iteration
        self.iteration = 0
        self.env_steps = 0
        self.wall_s = 0.0
        self.best_success = -1.0
        self.best_meta: dict = {}
        self._window: deque = deque(maxlen=max(cfg.best_window, 1))
        """(episodes, successes) of the last ``best_window`` iterations."""
        self.curriculum: PushCurriculum | None = None
        """The push curriculum (``cfg.push_curriculum.enabled``), built with the env."""
        self._pushes_seen = 0.0
        """Pushes the env's world had drawn at the last curriculum step."""

    # -------------------------------------------------------------- run directory
    def _write_config(self) -> None:
        doc = {"train": to_dict(self.cfg), "rsl_rl": rsl_rl_config(self.cfg)}
        atomic_write_text(self.out / CONFIG, json.dumps(doc, indent=2) + "\n")
        if self.command:
            with open(self.out / COMMAND, "a") as f:
                f.write(("# resumed\n" if self.resume else "") + self.command + "\n")

    def save_checkpoint(self) -> Path:
        """Write ``checkpoint.pt`` atomically (and a snapshot every ``save_interval`` iterations)."""
        state = {
            "format": RUN_KIND,
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "wall_s": self.wall_s,
            "alg": self.alg.save(),
            "learning_rate": self.alg.learning_rate,
            "train_cfg": to_dict(self.cfg),
            "rsl_rl_cfg": rsl_rl_config(self.cfg),
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state_all() if self.env.device.startswith("cuda") else None,
            "best": {"success": self.best_success, "meta": self.best_meta, "window": list(self._window)},
            "push_curriculum": self.curriculum.state_dict() if self.curriculum is not None else None,
        }
        path = self.out / CHECKPOINT
        _atomic_torch_save(state, path)
        if self.iteration > 0 and self.iteration % self.cfg.save_interval == 0:
            _atomic_torch_save(state, self.out / "checkpoints" / f"iter_{self.iteration:06d}.pt")
        return path

    def _load_checkpoint(self) -> None:
        ckpt = _load_weights(self.out / CHECKPOINT, self.env.device)
        if ckpt.get("format") != RUN_KIND:
            raise BadInput(f"{self.out / CHECKPOINT} is not a kresl train checkpoint")
        self.alg.load(ckpt["alg"], None, strict=True)
        self.alg.learning_rate = float(ckpt.get("learning_rate", self.alg.learning_rate))
        self.iteration = int(ckpt["iteration"])
        self.env_steps = int(ckpt["env_steps"])
        self.wall_s = float(ckpt.get("wall_s", 0.0))
        best = ckpt.get("best") or {}
        self.best_success = float(best.get("success", -1.0))
        self.best_meta = dict(best.get("meta") or {})
        self._window.extend(tuple(map(float, w)) for w in best.get("window", []))
        if self.curriculum is not None and ckpt.get("push_curriculum"):
            self.curriculum.load_state_dict(ckpt["push_curriculum"])
            self._apply_push_level()
        torch.set_rng_state(ckpt["torch_rng"].cpu())
        if ckpt.get("cuda_rng") is not None and self.env.device.startswith("cuda"):
            torch.cuda.set_rng_state_all([s.cpu() for s in ckpt["cuda_rng"]])
        # keep only the metrics of iterations the checkpoint has seen
        rows = [r for r in _read_metrics(self.out / METRICS) if int(r["iteration"]) <= self.iteration]
        self._write_metrics(rows)

    def _write_metrics(self, rows: list[dict]) -> None:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=METRIC_FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
        atomic_write_text(self.out / METRICS, buf.getvalue())

    def _append_metrics(self, row: dict) -> None:
        path = self.out / METRICS
        if not path.is_file():
            self._write_metrics([])
        with open(path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=METRIC_FIELDS, extrasaction="ignore").writerow(row)

    # -------------------------------------------------------------- setup
    def _build(self) -> None:
        from kresl_warp.distributed import make_runner
        from kresl_warp.envs.residual import ResidualEnv

        torch.manual_seed(self.cfg.seed)
        np.random.seed(self.cfg.seed)
        self.env = ResidualEnv(self.cfg.env, self.prior)
        push = self.cfg.env.push
        if self.cfg.push_curriculum.enabled and push.enabled:
            self.curriculum = PushCurriculum(self.cfg.push_curriculum, final=push.force[1], floor=push.force[0])
            self._apply_push_level()
        with redirect_stdout(io.StringIO()):  # rsl-rl prints the models
            self.runner = make_runner(self.env, copy.deepcopy(rsl_rl_config(self.cfg)), self.env.device)
        self.alg = self.runner.alg
        self.distributed = bool(getattr(self.runner, "is_distributed", False))
        """Several torchrun processes: rsl-rl-lib averages the gradients over them (NCCL; gloo on the CPU)."""
        if self.resume:  # the checkpoint's weights come next
            return
        if self.cfg.init_policy:
            _, state, path = policy_state(self.cfg.init_policy, self.env.device)
            _load_actor_state(self.alg.actor, state, path)
            return
        gain = float(self.cfg.ppo.output_gain)
        if gain != 1.0:
            last = [m for m in self.alg.actor.modules() if isinstance(m, torch.nn.Linear)][-1]
            with torch.no_grad():
                last.weight.mul_(gain)
                last.bias.zero_()

    def _set_learning_rate(self) -> None:
        p = self.cfg.ppo
        if p.schedule == "adaptive" or p.lr_decay <= 0.0:
            return
        lr = p.learning_rate * math.exp(-p.lr_decay * self.env_steps)
        self.alg.learning_rate = lr
        for group in self.alg.optimizer.param_groups:
            group["lr"] = lr

    # -------------------------------------------------------------- loop
    def run(self) -> TrainResult:
        """Train until ``cfg.total_steps`` (or Ctrl-C); checkpoint, export, plot.

        On CUDA everything (env, policy, PPO update) runs on one new torch stream, which the env
        also gives to Warp: torch and Warp work is ordered without host syncs."""
        from torch.utils.tensorboard import SummaryWriter

        self.out.mkdir(parents=True, exist_ok=True)
        dev = self.cfg.env.sim.device
        stream = torch.cuda.Stream(torch.device(dev)) if dev.startswith("cuda") else None
        if stream is not None:
            stream.wait_stream(torch.cuda.current_stream(torch.device(dev)))
        ctx = torch.cuda.stream(stream) if stream is not None else _single_threaded()
        interrupted = False
        last: dict = {}
        writer = None
        try:
            with ctx, _StopOnSigint() as stop:
                self._build()
                if self.resume:
                    self._load_checkpoint()
                self._write_config()
                writer = SummaryWriter(log_dir=str(self.out / "tb"),
                                       purge_step=self.iteration if self.resume else None)
                # every session starts all envs afresh (env state is not checkpointed): spread
                # their episodes on a resume too, or they all time out together
                if self.cfg.random_episode_start:
                    self.env.episode_length_buf = torch.randint_like(
                        self.env.episode_length_buf, high=int(self.env.max_episode_length))
                obs = self.env.get_observations()
                self.env.pop_stats()
                self.alg.train_mode()
                if self.distributed:  # every process starts from rank 0's weights
                    self.alg.broadcast_parameters()
                while self._keep_going(stop):
                    obs, row = self._iteration(obs, stop)
                    if row is None:  # stopped mid-rollout: that rollout is dropped
                        break
                    last = row
                    self._log(writer, row)
                    self._track_best(row)
                    self._step_curriculum(row)
                    if self.iteration % self.cfg.save_interval == 0:
                        self.save_checkpoint()
                    if self.on_iteration is not None:
                        self.on_iteration(self, row)
                interrupted = stop.requested
                self.save_checkpoint()
                self._finish()
                if stream is not None:
                    stream.synchronize()
        finally:
            if writer is not None:
                writer.close()
        return TrainResult(self.out, self.iteration, self.env_steps, interrupted, last)

    def _track_best(self, row: dict) -> None:
        """Add this iteration's episodes to the success window; when the window (at least
        ``best_min_episodes`` episodes) beats the best so far, write the actor to ``best_policy.pt``."""
        if self.cfg.best_window <= 0:
            return
        eps = float(row["episodes"])
        self._window.append((eps, eps * row["success_rate"] if eps > 0 else 0.0))
        count = sum(e for e, _ in self._window)
        if count < self.cfg.best_min_episodes:
            return
        rate = sum(k for _, k in self._window) / count
        if rate <= self.best_success:
            return
        self.best_success = rate
        self.best_meta = {"iteration": self.iteration, "env_steps": self.env_steps, "wall_s": round(self.wall_s, 1),
                          "success_window": rate, "window_episodes": int(count),
                          "window_iterations": len(self._window)}
        actor = {k: v.detach().cpu().clone() for k, v in self.alg.get_policy().state_dict().items()}
        _write_policy(self.out / BEST_POLICY, rsl_rl_config(self.cfg), actor, self.best_meta)

    def _apply_push_level(self) -> None:
        """Give the env's world the curriculum's push range (its control step is captured again
        for the new range on the next step; the run's config keeps the configured one)."""
        w = self.env.world
        w.push_cfg = replace(w.push_cfg, force=(float(w.push_cfg.force[0]), float(self.curriculum.level)))

    def _step_curriculum(self, row: dict) -> None:
        """Feed the iteration's pushes and falls (summed over the ranks) to the curriculum."""
        if self.curriculum is None:
            return
        count = float(self.env.world.push_counter.numpy().sum(dtype=np.int64))  # pushes drawn so far
        pushes, self._pushes_seen = count - self._pushes_seen, count
        eps = float(row["episodes"])
        falls = eps * float(row["fall_rate"]) if eps > 0 else 0.0
        if self.distributed:
            from kresl_warp.distributed import all_sum

            pushes, falls = all_sum(pushes, falls)
        if self.curriculum.update(pushes, falls):
            self._apply_push_level()
            lo, hi = self.env.world.push_cfg.force
            self.log(f"push curriculum: pushes now U[{lo:.0f}, {hi:.0f}] N from iteration {self.iteration + 1}")

    def _keep_going(self, stop) -> bool:
        """Another iteration? Over several ranks all must agree (one all-reduce), or the one still
        training would wait for the others' collectives forever."""
        go = self.iteration < self.cfg.num_iterations and not stop.requested and not self._out_of_time()
        if self.distributed:
            from kresl_warp.distributed import all_agree

            go = all_agree(go)
        return go

    def _out_of_time(self) -> bool:
        m = self.cfg.max_minutes
        return m is not None and self.wall_s >= 60.0 * m

    def _iteration(self, obs, stop) -> tuple:
        alg, env = self.alg, self.env
        self._set_learning_rate()
        t0 = time.perf_counter()
        with torch.inference_mode():
            for _ in range(self.cfg.ppo.num_steps_per_env):
                actions = alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                alg.process_env_step(obs, rewards, dones, extras)
                if stop.requested and not self.distributed:  # ranks stop together, between iterations
                    alg.storage.clear()
                    alg.transition.clear()
                    return obs, None
            alg.compute_returns(obs)
        stats = env.pop_stats()  # syncs: the rollout is done
        t1 = time.perf_counter()
        if not bool(torch.isfinite(alg.storage.observations["policy"]).all()):
            raise RuntimeError("non-finite observations in the rollout")
        warmup = bool(self.cfg.init_policy) and self.iteration < self.cfg.critic_warmup
        if warmup:  # critic only: the trained actor is put back after the update
            keep = copy.deepcopy(alg.get_policy().state_dict())
        losses = alg.update()
        if warmup:
            alg.get_policy().load_state_dict(keep)
        t2 = time.perf_counter()
        if not all(math.isfinite(v) for v in losses.values()):
            raise RuntimeError(f"PPO losses are not finite: {losses}")
        n = self.cfg.rollout_steps * max(self.cfg.ranks, 1)  # all ranks' steps
        self.iteration += 1
        self.env_steps += n
        self.wall_s += t2 - t0
        row = self._row(stats, losses, n / (t1 - t0), n / (t2 - t0))
        self._append_metrics(row)
        return obs, row

    def _row(self, s: dict, losses: dict, env_fps: float, total_fps: float) -> dict:
        from kresl_warp.kernels.reward import TERM_NAMES

        steps = max(s["steps"], 1.0)
        eps = s["episodes"]

        def per_episode(key):
            return s[key] / eps if eps > 0 else float("nan")

        row = {
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "wall_s": round(self.wall_s, 3),
            "learning_rate": self.alg.learning_rate,
            "action_std": float(self.alg.get_policy().output_std.detach().mean()),
            "loss_value": losses.get("value", float("nan")),
            "loss_surrogate": losses.get("surrogate", float("nan")),
            "loss_entropy": losses.get("entropy", float("nan")),
            "loss_symmetry": losses.get("symmetry", float("nan")),
            "episodes": int(eps),
            "success_rate": per_episode("successes"),
            "targets_per_episode": per_episode("episode_targets"),
            "fall_rate": per_episode("falls"),
            "episode_length_s": per_episode("episode_steps") * self.cfg.env.sim.control_dt,
            "blowups": int(s["blowups"]),
            "reward_per_step": s["reward"] / steps,
            "env_steps_per_s": env_fps,
            "total_steps_per_s": total_fps,
            "push_force_max": float(self.env.world.push_cfg.force[1]) if self.cfg.env.push.enabled else 0.0,
        }
        for name in TERM_NAMES:
            row[name] = s[name] / steps
        return row

    def _log(self, writer, row: dict) -> None:
        it = row["iteration"]
        scalars = {
            "Loss/value": row["loss_value"], "Loss/surrogate": row["loss_surrogate"],
            "Loss/entropy": row["loss_entropy"], "Loss/learning_rate": row["learning_rate"],
            "Policy/action_std": row["action_std"], "Reward/per_step": row["reward_per_step"],
            "Perf/env_steps_per_s": row["env_steps_per_s"], "Perf/total_steps_per_s": row["total_steps_per_s"],
            "Perf/env_steps": row["env_steps"], "Episode/count": row["episodes"], "Episode/blowups": row["blowups"],
            "Curriculum/push_force_max": row["push_force_max"],
        }
        from kresl_warp.kernels.reward import TERM_NAMES

        for name in TERM_NAMES:
            scalars[f"Reward/{name}"] = row[name]
        if math.isfinite(row["loss_symmetry"]):  # PPOConfig.symmetry on
            scalars["Loss/symmetry"] = row["loss_symmetry"]
        if row["episodes"] > 0:
            scalars.update({
                "Episode/success_rate": row["success_rate"], "Episode/targets_per_episode": row["targets_per_episode"],
                "Episode/fall_rate": row["fall_rate"], "Episode/length_s": row["episode_length_s"],
            })
        for key, value in scalars.items():
            writer.add_scalar(key, value, it)
        ep = (f"success {row['success_rate']:.2f}  targets {row['targets_per_episode']:.2f}  "
              f"falls {row['fall_rate']:.2f}") if row["episodes"] > 0 else "no finished episodes"
        self.log(f"it {it}/{self.cfg.num_iterations}  steps {row['env_steps']:,}  "
                 f"{row['env_steps_per_s']:,.0f} env-steps/s  reward/step {row['reward_per_step']:.4f}  {ep}")

    def _finish(self) -> None:
        if self.distributed and getattr(self.runner, "gpu_global_rank", 0) > 0:
            return  # the same weights as rank 0's, which exports them
        export_policy(self.alg.get_policy(), self.out)
        if (self.out / METRICS).is_file() and _read_metrics(self.out / METRICS):
            plot_learning_curve(self.out / METRICS, self.out / "learning_curve.png")
