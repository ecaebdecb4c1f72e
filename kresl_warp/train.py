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
  an action-std floor of 0.05, half the targets drawn as U-turns behind the robot, pushes up
  to the sweep's 900 N, and a quarter of the training tiles holding seesaw-like ramps
  (``FAST_PUSH_FORCE``, ``FAST_UTURN_PROB``, ``FAST_RAMPS_FRACTION``; docs/deviations.md).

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
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from contextlib import contextmanager, redirect_stdout
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from kresl_warp.errors import BadInput
from kresl_warp.config import SEED, SimConfig, atomic_write_text, atomic_write_via, from_dict, to_dict
from kresl_warp.envs.config import ResidualEnvConfig

PRESETS = ("paper", "fast")
"""Names accepted by ``--preset``."""
FAST_PUSH_FORCE = (100.0, 900.0)
"""The fast preset's training pushes [N]: up to the push sweep's largest force (the SPEC trains at
100..350 N and the sweep tests 250..900 N)."""
FAST_PUSH_STRIDE = 5
"""The fast preset's pushes act once per control step (``--push-stride 5``, as the sweep is run):
a 900 N push then carries the impulse of 180 N acting throughout, not 900 N x 0.3 s = 270 N s."""
FAST_UTURN_PROB = 0.5
"""The fast preset's share of U-turn targets (every course target after the first is one)."""
FAST_RAMPS_FRACTION = 0.25
"""The fast preset's share of ramps tiles in the training mix (planks with a lip at the foot of an
incline, as on the seesaw; the paper's mix has none)."""

RUN_KIND = "kresl-train"
"""Marker in ``train.json`` that identifies a training run directory."""

CHECKPOINT = "checkpoint.pt"
CONFIG = "train.json"
BEST_POLICY = "best_policy.pt"
"""The actor at the best training-success window of a run (a slim policy file, see :func:`save_policy`)."""
COMMAND = "command.txt"
METRICS = "metrics.csv"

ACTIVATIONS = ("elu", "selu", "relu", "crelu", "lrelu", "tanh", "sigmoid", "softplus", "gelu", "swish", "mish",
               "identity")
"""Activation names rsl-rl-lib's ``resolve_nn_activation`` knows."""

PAPER_ROLLOUT = 20000
"""Paper: environment steps per PPO rollout."""
PAPER_MINIBATCH = 4000
"""Paper: samples per minibatch."""


@dataclass
class PPOConfig:
    """PPO as rsl-rl-lib runs it (see the module docstring for how each preset fills it)."""

    num_steps_per_env: int = field(default=24, metadata={"gt": 0})
    """Steps each env contributes to one rollout; rollout = num_envs x this."""
    num_learning_epochs: int = field(default=5, metadata={"gt": 0})
    num_mini_batches: int = field(default=4, metadata={"gt": 0})
    learning_rate: float = field(default=1.0e-3, metadata={"gt": 0})
    lr_decay: float = field(default=0.0, metadata={"ge": 0})
    """Exponential LR decay per environment step: ``lr = learning_rate exp(-lr_decay steps)``
    (only with ``schedule = "fixed"``)."""
    schedule: str = field(default="adaptive", metadata={"choices": ("fixed", "adaptive")})
    """``"fixed"`` (our decay only) or ``"adaptive"`` (rsl-rl's KL-driven LR)."""
    desired_kl: float = field(default=0.01, metadata={"gt": 0})
    entropy_coef: float = field(default=5.0e-6, metadata={"ge": 0})
    gamma: float = field(default=0.998, metadata={"gt": 0, "le": 1})
    """Discount per 200 Hz control step: 0.998 is a 2.5 s horizon (1 / (1 - gamma) steps), in which
    a target bonus 5 s away still weighs 0.14; gamma 0.99 (0.5 s) weighs it 4e-5."""
    lam: float = field(default=0.95, metadata={"ge": 0, "le": 1})
    """GAE lambda."""
    clip_param: float = field(default=0.2, metadata={"gt": 0})
    value_loss_coef: float = field(default=1.0, metadata={"ge": 0})
    max_grad_norm: float = field(default=1.0, metadata={"gt": 0})
    actor_hidden: tuple[int, ...] = field(default=(128, 128, 128), metadata={"gt": 0})
    """Actor MLP hidden layers (paper: shared 128x2 + actor head 128)."""
    critic_hidden: tuple[int, ...] = field(default=(128, 128, 64), metadata={"gt": 0})
    """Critic MLP hidden layers (paper: shared 128x2 + critic head 64)."""
    activation: str = field(default="elu", metadata={"choices": ACTIVATIONS})
    init_std: float = field(default=0.2, metadata={"gt": 0})
    """Initial action standard deviation, in action units (1 = 5 cm of residual)."""
    min_std: float = field(default=0.05, metadata={"ge": 0})
    """Floor of the action standard deviation (rsl-rl's ``std_range``), in action units: with the
    SPEC's entropy weight alone the std fell 0.05 -> 0.026 and training success then decayed;
    0 leaves it unbounded."""
    output_gain: float = field(default=0.01, metadata={"ge": 0})
    """Scale of the actor's last layer at initialisation (bias zeroed): 0.01 starts the residual
    near zero, so the first rollouts are the kernel's own walk (which reaches its targets on the
    training terrains) rather than a random ±2.5 cm perturbation of it; 1 keeps rsl-rl's init."""
    obs_normalization: bool = True


@dataclass
class TrainConfig:
    """One training run."""

    kind: str = field(default=RUN_KIND, metadata={"choices": (RUN_KIND,)})
    preset: str = field(default="fast", metadata={"choices": PRESETS})
    total_steps: int = field(default=20_000_000, metadata={"gt": 0})
    """Environment steps to train for (all envs together)."""
    seed: int = field(default=0, metadata=SEED)
    """Seed of torch and numpy (``--seed`` also sets ``env.seed`` and ``env.sim.seed``)."""
    save_interval: int = field(default=50, metadata={"gt": 0})
    """Iterations between checkpoints (``checkpoint.pt`` plus a snapshot under ``checkpoints/``);
    one is always written at the end and on Ctrl-C."""
    max_minutes: float | None = field(default=None, metadata={"gt": 0, "le": 1e6})
    """Stop (checkpoint, export, curve as at the end) once training has run this long, wall
    clock over all sessions of the run; ``None``: only ``total_steps`` ends it."""
    random_episode_start: bool = True
    """Start the first episodes at random lengths so time-outs do not come all at once."""
    best_window: int = field(default=50, metadata={"ge": 0})
    """Iterations whose finished episodes make the success window that picks ``best_policy.pt``
    (the actor at the best window so far); 0: no best policy."""
    best_min_episodes: int = field(default=100, metadata={"ge": 0})
    """Fewest finished episodes in a window for it to count toward ``best_policy.pt``."""
    kernel: str = ""
    """The frozen kernel's file."""
    init_policy: str = ""
    """Actor weights the run starts from (``--init``: a policy file or a training checkpoint whose
    actor has this run's architecture), e.g. to train a shipped agent on under a changed command
    generator or terrain; the critic and the optimizer start fresh. Empty: a new actor (rsl-rl's
    init, last layer scaled by ``ppo.output_gain``)."""
    ranks: int = 1
    """Processes training together (``--gpus N`` or ``--procs N``, see :mod:`kresl_warp.distributed`),
    each with ``env.sim.num_envs`` envs; ``total_steps`` counts the env steps of all of them."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    env: ResidualEnvConfig = field(default_factory=ResidualEnvConfig)

    @property
    def num_envs(self) -> int:
        return self.env.sim.num_envs

    @property
    def rollout_steps(self) -> int:
        return self.num_envs * self.ppo.num_steps_per_env

    @property
    def num_iterations(self) -> int:
        """PPO iterations needed to reach ``total_steps`` (all ranks' rollouts together)."""
        return max(1, math.ceil(self.total_steps / (self.rollout_steps * max(self.ranks, 1))))


def preset_config(
    preset: str,
    num_envs: int | None = None,
    device: str = "cpu",
    seed: int = 0,
    total_steps: int = 20_000_000,
    terrain: str = "training_mix",
) -> TrainConfig:
    """The configuration of ``preset`` (``paper`` | ``fast``) for ``num_envs`` envs (preset default
    if None: 16 | 4096)."""
    if preset not in PRESETS:
        raise BadInput(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    if num_envs is None:
        num_envs = 16 if preset == "paper" else 4096
    if num_envs <= 0:
        raise BadInput(f"--envs must be > 0, got {num_envs}")
    if total_steps <= 0:
        raise BadInput(f"--steps must be > 0, got {total_steps}")
    env = ResidualEnvConfig(sim=SimConfig(num_envs=num_envs, device=device, seed=seed), terrain=terrain, seed=seed)
    if preset == "paper":
        steps = max(1, round(PAPER_ROLLOUT / num_envs))
        ppo = PPOConfig(
            num_steps_per_env=steps,
            num_learning_epochs=10,
            num_mini_batches=max(1, round(steps * num_envs / PAPER_MINIBATCH)),
            learning_rate=1.0e-3,
            lr_decay=1.0e-7,
            schedule="fixed",
            entropy_coef=5.0e-6,
            gamma=0.998,
            lam=0.95,
            clip_param=0.2,
            value_loss_coef=0.5,
            max_grad_norm=0.5,
            activation="tanh",
            init_std=1.0,
            min_std=0.0,
            output_gain=1.0,
            obs_normalization=False,
        )
        return TrainConfig(preset=preset, total_steps=total_steps, seed=seed, random_episode_start=False,
                           ppo=ppo, env=env)
    env.push.force = FAST_PUSH_FORCE
    env.push.substep_stride = FAST_PUSH_STRIDE
    env.target_uturn_prob = FAST_UTURN_PROB
    if terrain == "training_mix":
        env.terrain_overrides = {"ramps_fraction": str(FAST_RAMPS_FRACTION)}
    return TrainConfig(preset=preset, total_steps=total_steps, seed=seed, ppo=PPOConfig(), env=env)


def _distribution_cfg(p: PPOConfig) -> dict:
    cfg = {"class_name": "GaussianDistribution", "init_std": float(p.init_std)}
    if p.min_std > 0.0:
        cfg["std_range"] = [float(p.min_std), 1.0e6]
    return cfg


def rsl_rl_config(cfg: TrainConfig) -> dict:
    """The rsl-rl-lib ``train_cfg`` dict of ``cfg`` (what ``OnPolicyRunner`` takes)."""
    p = cfg.ppo
    return {
        "num_steps_per_env": int(p.num_steps_per_env),
        "save_interval": int(cfg.save_interval),
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "check_for_nan": False,
        "algorithm": {
            "class_name": "PPO",
            "num_learning_epochs": int(p.num_learning_epochs),
            "num_mini_batches": int(p.num_mini_batches),
            "clip_param": float(p.clip_param),
            "gamma": float(p.gamma),
            "lam": float(p.lam),
            "value_loss_coef": float(p.value_loss_coef),
            "entropy_coef": float(p.entropy_coef),
            "learning_rate": float(p.learning_rate),
            "max_grad_norm": float(p.max_grad_norm),
            "use_clipped_value_loss": True,
            "schedule": p.schedule,
            "desired_kl": float(p.desired_kl),
        },
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": list(p.actor_hidden),
            "activation": p.activation,
            "obs_normalization": bool(p.obs_normalization),
            "distribution_cfg": _distribution_cfg(p),
        },
        "critic": {
            "class_name": "MLPModel",
            "hidden_dims": list(p.critic_hidden),
            "activation": p.activation,
            "obs_normalization": bool(p.obs_normalization),
        },
    }


# ----------------------------------------------------------------------------------------------
# Run directory
# ----------------------------------------------------------------------------------------------


def parse_steps(text: str | int) -> int:
    """``"20M"`` -> 20000000; also ``500k``, ``7.5M``, ``1G``, ``20_000_000``, plain integers.

    Raises:
        BadInput: not a positive count.
    """
    s = str(text).strip().replace("_", "")
    mult = {"k": 10**3, "m": 10**6, "g": 10**9, "b": 10**9}.get(s[-1:].lower(), 1)
    num = s[:-1] if mult != 1 else s
    try:
        value = float(num)
    except ValueError:
        raise BadInput(f"--steps needs a count such as 20M, 500k or 100000, got {text!r}") from None
    if not math.isfinite(value) or value * mult < 1:
        raise BadInput(f"--steps must be > 0, got {text!r}")
    return int(round(value * mult))


def load_train_config(path: str | os.PathLike) -> TrainConfig:
    """Read a run's ``train.json`` (the ``train`` part)."""
    with open(path) as f:
        data = json.load(f)
    if not isinstance(data, dict) or data.get("train", {}).get("kind") != RUN_KIND:
        raise BadInput(f"{path} is not a kresl train configuration")
    return from_dict(TrainConfig, data["train"])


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


def _atomic_torch_save(obj, path: Path) -> None:
    atomic_write_via(path, lambda tmp: torch.save(obj, tmp))


# ----------------------------------------------------------------------------------------------
# Policy export and reload
# ----------------------------------------------------------------------------------------------


def build_actor(rsl_cfg: dict, obs_dim: int, num_actions: int, device: str = "cpu"):
    """An rsl-rl actor ``MLPModel`` as ``rsl_cfg`` describes it (weights untrained)."""
    from tensordict import TensorDict

    from rsl_rl.utils import resolve_callable

    actor_cfg = copy.deepcopy(rsl_cfg["actor"])
    cls = resolve_callable(actor_cfg.pop("class_name"))
    obs = TensorDict({"policy": torch.zeros(1, obs_dim)}, batch_size=[1])
    return cls(obs, {"actor": ["policy"]}, "actor", num_actions, **actor_cfg).to(device)


POLICY_KIND = "kresl-policy"
"""``format`` of a slim policy file (actor weights + its rsl-rl config), see :func:`save_policy`."""


POLICY_EXPECTED = f"a `kresl train` run folder, its {CHECKPOINT}, checkpoints/iter_*.pt or {BEST_POLICY}"
"""The policy files :func:`load_policy` reads (``policy.pt`` and ``policy.onnx`` are exports for
deployment: TorchScript would run code from the file, so kresl does not load them)."""


def _load_weights(path: Path, device: str) -> dict:
    """``torch.load(path, weights_only=True)``; a missing, corrupt or foreign file is a :class:`BadInput`
    that says what the file is and which one to pass."""
    from kresl_warp.checks import describe_file, unreadable

    if not path.exists():
        raise BadInput(f"policy checkpoint {path} does not exist")
    kind = describe_file(path)
    if kind in ("a TorchScript archive", "an ONNX model"):
        run = path.parent if (path.parent / CHECKPOINT).is_file() else None
        use = f"pass {run} (or {run / BEST_POLICY})" if run is not None else f"pass {POLICY_EXPECTED}"
        raise BadInput(f"{path} is {kind}, the deployment export of `kresl train`, which kresl does not load; {use}")
    if not path.is_file():
        raise BadInput(f"{path} is {kind}; expected {POLICY_EXPECTED}")
    try:
        obj = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # truncated zip, refused pickle, ...
        raise unreadable(path, "checkpoint", POLICY_EXPECTED, exc) from None
    if not isinstance(obj, dict) or obj.get("format") not in (RUN_KIND, POLICY_KIND):
        raise BadInput(f"{path} is not a kresl train checkpoint or policy file; expected {POLICY_EXPECTED}")
    return obj


def policy_state(path: str | os.PathLike, device: str = "cpu") -> tuple[dict, dict, Path]:
    """(rsl-rl config, actor state dict, file) of a ``kresl train`` checkpoint (``checkpoint.pt`` or
    its run directory) or of a slim policy file, loaded with ``weights_only=True``."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT
    ckpt = _load_weights(path, device)
    state = ckpt["actor_state_dict"] if ckpt["format"] == POLICY_KIND else ckpt["alg"]["actor_state_dict"]
    return ckpt["rsl_rl_cfg"], state, path


def _load_actor_state(actor, state: dict, path: Path) -> None:
    try:
        actor.load_state_dict(state)
    except RuntimeError as exc:
        raise BadInput(f"{path}: actor weights do not match its config ({str(exc).splitlines()[0]})") from None


def load_policy(path: str | os.PathLike, device: str = "cpu"):
    """The actor of a ``kresl train`` checkpoint (``checkpoint.pt`` or its run directory) or of a
    slim policy file (:func:`save_policy`), in eval mode. Loaded with ``weights_only=True``.

    Returns an rsl-rl ``MLPModel``; ``policy(TensorDict({"policy": obs}))`` gives the
    deterministic actions (num_envs, 12).
    """
    from kresl_warp.envs.observation import OBS_DIM

    rsl_cfg, state, path = policy_state(path, device)
    actor = build_actor(rsl_cfg, OBS_DIM, 12, device)
    _load_actor_state(actor, state, path)
    return actor.eval()


ACTOR_SHAPE_KEYS = ("class_name", "hidden_dims", "activation", "obs_normalization")
"""The actor settings a ``--init`` policy must share with the run (the initial std may differ)."""


def check_init_policy(path: str | os.PathLike, cfg: TrainConfig) -> Path:
    """The file of a ``--init`` policy whose actor fits ``cfg``'s; else one-line :class:`BadInput`."""
    rsl_cfg, _, path = policy_state(path)
    have, want = rsl_cfg.get("actor", {}), rsl_rl_config(cfg)["actor"]
    diff = [k for k in ACTOR_SHAPE_KEYS if have.get(k) != want[k]]
    if diff:
        shown = ", ".join(f"{k} {have.get(k)} (the run: {want[k]})" for k in diff)
        raise BadInput(f"--init: the actor in {path} differs from the {cfg.preset} preset's: {shown}")
    return path


def save_policy(checkpoint: str | os.PathLike, dst: str | os.PathLike, meta: dict | None = None) -> Path:
    """Write the actor of a training checkpoint as a slim policy file (no optimizer, no critic),
    atomically. Returns ``dst``."""
    rsl_cfg, state, _ = policy_state(checkpoint)
    return _write_policy(dst, rsl_cfg, state, meta)


def _write_policy(dst: str | os.PathLike, rsl_rl_cfg: dict, actor_state: dict, meta: dict | None) -> Path:
    """Write a slim policy file (the format :func:`load_policy` reads) atomically. Returns ``dst``."""
    dst = Path(dst)
    _atomic_torch_save({"format": POLICY_KIND, "rsl_rl_cfg": rsl_rl_cfg, "meta": meta or {},
                        "actor_state_dict": actor_state}, dst)
    return dst


def export_policy(actor, out_dir: Path) -> tuple[Path, Path]:
    """Write ``policy.onnx`` (input ``obs`` (B, 54), output ``actions`` (B, 12), dynamic batch) and
    ``policy.pt`` (TorchScript) into ``out_dir``, atomically. Returns their paths."""
    import warnings

    from kresl_warp.envs.observation import OBS_DIM

    import inspect

    # rsl-rl-lib 5.5.1 takes ``verbose``, 5.5.2 takes no argument
    kw = {"verbose": False} if "verbose" in inspect.signature(actor.as_onnx).parameters else {}
    onnx_model = actor.as_onnx(**kw).to("cpu").eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit: asked for, still works
        jit_model = torch.jit.script(actor.as_jit().to("cpu").eval())

    def write_onnx(tmp: str) -> None:
        kw = dict(input_names=["obs"], output_names=["actions"], opset_version=18,
                  dynamic_axes={"obs": {0: "batch"}, "actions": {0: "batch"}})
        with warnings.catch_warnings(), redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            try:  # the TorchScript-based exporter: fast and quiet
                torch.onnx.export(onnx_model, (torch.zeros(1, OBS_DIM),), tmp, dynamo=False, **kw)
            except Exception:  # a torch without it: the dynamo exporter
                torch.onnx.export(onnx_model, (torch.zeros(1, OBS_DIM),), tmp, dynamo=True, **kw)

    onnx_path, jit_path = out_dir / "policy.onnx", out_dir / "policy.pt"
    atomic_write_via(onnx_path, write_onnx)
    atomic_write_via(jit_path, lambda tmp: jit_model.save(tmp))
    return onnx_path, jit_path


def plot_learning_curve(metrics_csv: Path, png: Path) -> None:
    """Draw success rate, targets per episode, fall rate and reward per step against env steps.

    Episode metrics are averaged over the episodes that finished in a window of iterations (1/50
    of the run), weighted by their count; iterations without a finished episode add nothing.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = _read_metrics(metrics_csv)
    x = np.array([float(r["env_steps"]) for r in rows]) / 1e6

    def col(name):
        return np.array([float(r[name]) if r.get(name, "") not in ("", "nan") else np.nan for r in rows])

    count = np.nan_to_num(col("episodes"))
    win = max(1, len(rows) // 50)

    def windowed(y):
        ok = np.isfinite(y) & (count > 0)
        num = np.convolve(np.where(ok, y * count, 0.0), np.ones(win), "full")[: len(y)]
        den = np.convolve(np.where(ok, count, 0.0), np.ones(win), "full")[: len(y)]
        return np.where(den > 0, num / np.maximum(den, 1e-12), np.nan)

    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    panels = [("success_rate", "success rate (>2 targets, no fall)", True),
              ("targets_per_episode", "targets per episode", True),
              ("fall_rate", "fall rate", True), ("reward_per_step", "reward per step", False)]
    for ax, (name, title, per_episode) in zip(axes.ravel(), panels):
        y = windowed(col(name)) if per_episode else col(name)
        ok = np.isfinite(y)
        if ok.any():
            ax.plot(x[ok], y[ok], marker="." if ok.sum() < 30 else None)
        else:
            ax.text(0.5, 0.5, "no finished episodes yet", ha="center", va="center", transform=ax.transAxes)
        ax.set_title(title)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("environment steps [M]")
    fig.suptitle(f"kresl train: {png.parent.name}")
    fig.tight_layout()
    atomic_write_via(png, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


METRIC_FIELDS = (
    "iteration", "env_steps", "wall_s", "learning_rate", "action_std",
    "loss_value", "loss_surrogate", "loss_entropy",
    "episodes", "success_rate", "targets_per_episode", "fall_rate", "episode_length_s", "blowups",
    "reward_per_step", "lin_vel", "ang_vel", "upright", "distance", "roll_pitch", "fall", "target",
    "env_steps_per_s", "total_steps_per_s",
)
"""Columns of ``metrics.csv``."""


def _read_metrics(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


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
        prior: the frozen kernel (torch module on the env's device).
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
                if self.cfg.random_episode_start and not self.resume and self.iteration == 0:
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
        losses = alg.update()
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
            "episodes": int(eps),
            "success_rate": per_episode("successes"),
            "targets_per_episode": per_episode("episode_targets"),
            "fall_rate": per_episode("falls"),
            "episode_length_s": per_episode("episode_steps") * self.cfg.env.sim.control_dt,
            "blowups": int(s["blowups"]),
            "reward_per_step": s["reward"] / steps,
            "env_steps_per_s": env_fps,
            "total_steps_per_s": total_fps,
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
        }
        from kresl_warp.kernels.reward import TERM_NAMES

        for name in TERM_NAMES:
            scalars[f"Reward/{name}"] = row[name]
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


def config_summary(cfg: TrainConfig) -> str:
    """One line: preset, envs, rollout, minibatches, epochs, iterations."""
    p = cfg.ppo
    return (f"preset {cfg.preset}: {cfg.num_envs} envs x {p.num_steps_per_env} steps = {cfg.rollout_steps} per "
            f"rollout, {p.num_mini_batches} minibatches x {p.num_learning_epochs} epochs, "
            f"{cfg.num_iterations} iterations for {cfg.total_steps:,} steps on {cfg.env.sim.device}"
            + (f", each of {cfg.ranks} ranks" if cfg.ranks > 1 else ""))
