"""``kresl train`` configuration: the presets, :class:`TrainConfig` (written as ``train.json``
beside every run and read back by ``--resume``) and the rsl-rl-lib dict built from it.

The presets are documented in :mod:`kresl_warp.train`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

from kresl_warp.config import SEED, SimConfig, from_dict
from kresl_warp.envs.config import ResidualEnvConfig
from kresl_warp.errors import BadInput

PRESETS = ("paper", "fast")
"""Names accepted by ``--preset``."""
FAST_PUSH_FORCE = (100.0, 350.0)
"""The fast preset's training pushes [N]: the SPEC's 100..350 N (the sweep tests 250..900 N). The
shipped agent trained on them from scratch recovers from more of the sweep than agents fine-tuned on
up to 900 N, which lost the seesaw (docs/results.md, "Residual agent"); ``--set env.push.force=100,900``
(with ``train.push_curriculum.enabled=true``) trains on the sweep's range."""
FAST_PUSH_STRIDE = 5
"""The fast preset's pushes act once per control step (``--push-stride 5``, as the sweep is run):
a 900 N push then carries the impulse of 180 N acting throughout, not 900 N x 0.3 s = 270 N s."""
FAST_UTURN_PROB = 0.5
"""The fast preset's share of U-turn targets (every course target after the first is one)."""
FAST_RAMPS_FRACTION = 0.0
"""The fast preset's share of ramps tiles in the training mix (planks with a lip at the foot of an
incline, as on the seesaw): none, the paper's mix. Every run with ramps tiles (0.25) lost the seesaw
against the same recipe without them (docs/results.md, "Residual agent"); ``--set
ramps_fraction=0.25`` puts them back."""

TRAIN_C_COLLISION = "native"
"""Convex collision of the ``mujoco-c`` engine (``--engine mujoco-c``) when training on the training
mix: C's native GJK/EPA, 1.4x libccd's speed there (5.1x the old CPU rate with ``--procs 2``, against
3.7x). On the training mix's bumps and Perlin tiles it stands, walks and learns as MuJoCo-Warp does
(tests/test_mujoco_c.py, both collisions; the learning curve per env step in docs/cpu_training.md);
it is wrong on the sinusoid course's waves under the MPC's stance forces, which training does not
see, so evaluation and every other terrain keep :class:`~kresl_warp.config.SimConfig`'s ``libccd``.
``--set env.sim.c_collision=libccd`` trains with it."""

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

SYMMETRY_MODES = ("off", "augment", "loss", "both")
"""``PPOConfig.symmetry`` values."""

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
    symmetry: str = field(default="off", metadata={"choices": SYMMETRY_MODES})
    """Left-right symmetry in the PPO update (rsl-rl-lib's ``Symmetry`` extension with the A1's
    mirror, :mod:`kresl_warp.training.symmetry`; not in the paper): ``"augment"`` adds every
    minibatch's mirror image to it, ``"loss"`` adds ``mirror_loss_coeff`` times the squared
    difference between the action on a mirrored observation and the mirrored action, ``"both"``
    does both; ``"off"`` (the paper) neither."""
    mirror_loss_coeff: float = field(default=1.0, metadata={"ge": 0})
    """Weight of the mirror loss (``symmetry`` ``"loss"`` or ``"both"``)."""


@dataclass
class PushCurriculumConfig:
    """A curriculum on the training pushes' largest magnitude (not in the paper, which trains on a
    fixed U[100, 350] N; ``enabled=False`` keeps the fixed ``env.push.force``). The pushes are drawn
    from U[``env.push.force[0]``, level] N; the level starts at ``start`` and moves by ``step``
    towards ``env.push.force[1]`` whenever ``min_pushes`` pushes have come since the last move: up
    while the falls per push are below ``raise_below``, down (not below ``start``) above
    ``lower_above``. Over several ranks the counts are summed, so every rank holds the same level."""

    enabled: bool = False
    start: float = field(default=350.0, metadata={"gt": 0})
    """First top magnitude [N] (the SPEC's training maximum)."""
    step: float = field(default=50.0, metadata={"gt": 0})
    """Change of the top magnitude per move [N] (the sweep's spacing)."""
    min_pushes: int = field(default=200, metadata={"gt": 0})
    """Pushes a decision needs (over all envs and ranks)."""
    raise_below: float = field(default=0.15, metadata={"ge": 0, "le": 1})
    """Falls per push under which the top magnitude rises."""
    lower_above: float = field(default=0.3, metadata={"ge": 0, "le": 1})
    """Falls per push over which it drops."""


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
    """Start the first episodes of each session (the run's start and every ``--resume``, which
    resets all envs) at random lengths, so time-outs do not come all at once."""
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
    critic_warmup: int = field(default=0, metadata={"ge": 0})
    """With ``init_policy``: the first this many iterations update the fresh critic only (the actor,
    its action std and observation normaliser are put back after each update), so that the
    trained actor is not moved by the advantages of an untrained value function. 0: none."""
    push_curriculum: PushCurriculumConfig = field(default_factory=PushCurriculumConfig)
    """Raise the pushes' top magnitude as the agent stands them (off: the fixed ``env.push.force``)."""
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
    if terrain == "training_mix":
        env.sim.c_collision = TRAIN_C_COLLISION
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
    if terrain == "training_mix" and FAST_RAMPS_FRACTION:
        env.terrain_overrides = {"ramps_fraction": str(FAST_RAMPS_FRACTION)}
    return TrainConfig(preset=preset, total_steps=total_steps, seed=seed, ppo=PPOConfig(), env=env)


def _distribution_cfg(p: PPOConfig) -> dict:
    cfg = {"class_name": "GaussianDistribution", "init_std": float(p.init_std)}
    if p.min_std > 0.0:
        cfg["std_range"] = [float(p.min_std), 1.0e6]
    return cfg


def _symmetry_cfg(p: PPOConfig) -> dict | None:
    """rsl-rl-lib's ``symmetry_cfg`` of ``p.symmetry`` (None when off)."""
    if p.symmetry == "off":
        return None
    return {
        "use_data_augmentation": p.symmetry in ("augment", "both"),
        "use_mirror_loss": p.symmetry in ("loss", "both"),
        "mirror_loss_coeff": float(p.mirror_loss_coeff),
        "data_augmentation_func": "kresl_warp.training.symmetry:augment",
    }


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
            "symmetry_cfg": _symmetry_cfg(p),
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


def config_summary(cfg: TrainConfig) -> str:
    """One line: preset, envs, rollout, minibatches, epochs, iterations."""
    p = cfg.ppo
    return (f"preset {cfg.preset}: {cfg.num_envs} envs x {p.num_steps_per_env} steps = {cfg.rollout_steps} per "
            f"rollout, {p.num_mini_batches} minibatches x {p.num_learning_epochs} epochs, "
            f"{cfg.num_iterations} iterations for {cfg.total_steps:,} steps on {cfg.env.sim.device}"
            + (f", each of {cfg.ranks} ranks" if cfg.ranks > 1 else ""))
