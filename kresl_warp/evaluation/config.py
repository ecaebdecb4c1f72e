"""What one ``kresl eval`` run depends on: written as ``config.json`` beside its results, and read
back by ``kresl eval --config`` (see :mod:`kresl_warp.overrides`).

The fields are the command's flags; ``kresl eval`` writes them resolved (the terrain and
controller lists, the weights files, workers, jobs and ``together`` as they ran). ``env`` is the
evaluation world itself (physics, command generator and its chase-law gains, fall test, reward,
kernel gait), one :class:`~kresl_warp.envs.config.ResidualEnvConfig` for every controller
(:func:`eval_world`, settable as ``--set eval.env.command.k_cross=2``); the fields of it that
each world's run sets (:data:`WORLD_OWNED`) stay at their defaults here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from kresl_warp.config import SEED, PushConfig
from kresl_warp.envs.config import ResidualEnvConfig
from kresl_warp.evaluation.plan import PLAN_EPISODES, TIME_PER_TARGET

EVAL_KIND = "kresl-eval"
"""``kind`` of an eval ``config.json``."""


def eval_world() -> ResidualEnvConfig:
    """The evaluation world's configuration with the paper's defaults: the residual env's SPEC
    defaults (physics, command generator, fall test, reward, trot), random pushes off (the push
    sweep starts its own), flat ground; the :data:`WORLD_OWNED` fields are set per world by
    :func:`kresl_warp.evaluation.runners.eval_config`."""
    return ResidualEnvConfig(push=PushConfig(enabled=False), terrain="flat", episode_s=120.0)


WORLD_OWNED = {
    "sim.num_envs": "--episodes",
    "sim.device": "--device",
    "sim.seed": "--seed",
    "seed": "--seed",
    "terrain": "--terrain",
    "terrain_overrides": "the terrain parameters (--set KEY=VALUE, a key without a dot)",
    "episode_s": "--time-per-target",
    "push": "--pushes and --push-stride",
    "push.substep_stride": "--push-stride",
}
"""Fields of :attr:`EvalConfig.env` (paths inside it) that every world's run sets itself (batch,
device, seed, terrain, episode length; random pushes stay off, the sweep pushes with
``--push-stride``) -> the flags that set them; ``--set`` refuses them (see
:func:`kresl_warp.overrides.resolve`'s ``derived``)."""

WORLD_DERIVED = {f"env.{k}": v for k, v in WORLD_OWNED.items()}
""":data:`WORLD_OWNED` as paths of :class:`EvalConfig`, the ``derived`` of its
:func:`~kresl_warp.overrides.resolve`."""


@dataclass
class EvalConfig:
    """One ``kresl eval`` run."""

    kind: str = field(default=EVAL_KIND, metadata={"choices": (EVAL_KIND,)})
    terrain: str | None = None
    """Comma-separated terrains, or ``all``; None: all, or none with ``pushes``."""
    controller: str = "all"
    """Comma-separated controllers (mpc, kernel, kernel+agent), or ``all``."""
    episodes: int = field(default=PLAN_EPISODES, metadata={"gt": 0})
    """Episodes per terrain and controller (fewer are the protocol's first ones)."""
    pushes: bool = False
    """Run the push-recovery sweep."""
    attempts: int = field(default=10, metadata={"gt": 0})
    """Push-sweep attempts per force and controller."""
    time_per_target: float = field(default=TIME_PER_TARGET, metadata={"gt": 0, "le": 600})
    """Seconds allowed per target."""
    kernel: str = ""
    """Kernel checkpoint; empty: the shipped kernel-base."""
    agent: str = ""
    """Residual policy (run dir, checkpoint or policy file); empty: the shipped agent."""
    device: str = "cpu"
    seed: int = field(default=0, metadata=SEED)
    """Seed of start perturbations and pushes."""
    workers: int | None = field(default=None, metadata={"ge": 0})
    """MPC QP worker processes; None: cores - 1, at most 15."""
    push_stride: int = field(default=1, metadata={"ge": 1})
    """Sweep pushes act in every Nth physics substep."""
    jobs: int | None = field(default=None, metadata={"gt": 0})
    """Worlds run as their own processes, this many at a time; None: one per core (at most 8) on
    CPU, 1 on CUDA or with a video."""
    together: bool | None = None
    """One world for all terrains (and one for kernel and kernel+agent); None: on CUDA only."""
    terrain_overrides: dict[str, str] = field(default_factory=dict)
    """Terrain parameters (``--set key=value``), applied to every terrain of the run."""
    env: ResidualEnvConfig = field(default_factory=eval_world)
    """The evaluation world, for every controller (:func:`eval_world`; the MPC scores with its
    command generator, fall test and reward too). ``--set eval.env.command.k_cross=2``,
    ``eval.env.fall.min_height=0.1``, ``eval.env.sim.foot_friction=0.6``, ...; the
    :data:`WORLD_OWNED` fields come from the flags."""


def world_from_sets(items: list[str] | None) -> ResidualEnvConfig:
    """The evaluation world (:func:`eval_world`) with ``section.field=value`` changes, checked as
    ``kresl eval --set eval.env.section.field=value`` checks them (for the scripts under
    ``benchmarks/`` that build runners themselves)."""
    from kresl_warp import overrides as ov

    cfg = ov.resolve(EvalConfig(), root="eval", sets=[f"eval.env.{s.strip()}" for s in items or []],
                     derived=WORLD_DERIVED)
    return cfg.env
