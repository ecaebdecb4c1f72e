"""What one ``kresl eval`` run depends on: written as ``config.json`` beside its results, and read
back by ``kresl eval --config`` (see :mod:`kresl_warp.overrides`).

The fields are the command's flags; ``kresl eval`` writes them resolved (the terrain and
controller lists, the weights files, workers, jobs and ``together`` as they ran). The worlds
inside (physics, command generator, fall test, reward) are the SPEC defaults of
:class:`~kresl_warp.envs.config.ResidualEnvConfig`, not settable here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from kresl_warp.config import SEED
from kresl_warp.evaluation.plan import TIME_PER_TARGET

EVAL_KIND = "kresl-eval"
"""``kind`` of an eval ``config.json``."""


@dataclass
class EvalConfig:
    """One ``kresl eval`` run."""

    kind: str = field(default=EVAL_KIND, metadata={"choices": (EVAL_KIND,)})
    terrain: str | None = None
    """Comma-separated terrains, or ``all``; None: all, or none with ``pushes``."""
    controller: str = "all"
    """Comma-separated controllers (mpc, kernel, kernel+agent), or ``all``."""
    episodes: int = field(default=16, metadata={"gt": 0})
    """Episodes per terrain and controller."""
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
