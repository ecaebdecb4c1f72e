"""Typed configuration with the paper's defaults (docs/spec.md).

One dataclass per concern. Every run writes its configuration next to its outputs with
:func:`save_config` and any result can be reproduced by reading it back with :func:`load_config`.
Files are JSON; unknown keys are refused so a typo never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from kresl_warp.checks import SEED_MAX

LEG_NAMES = ("FR", "FL", "RR", "RL")
"""Leg order used everywhere (joints, feet, gait phases)."""

JOINT_NAMES = tuple(f"{leg}_{part}_joint" for leg in LEG_NAMES for part in ("hip", "thigh", "calf"))
"""The 12 actuated joints in model order."""

CONTACT_GEOMS = tuple(f"{leg}_foot_geom" for leg in LEG_NAMES) + (
    "trunk_box", *(f"{leg}_thigh_geom" for leg in LEG_NAMES))
"""The A1's geoms (a1.xml) whose contacts the World reports: the four feet in leg order (foot
contacts), then the trunk and thighs (body contacts, the fall test)."""

SEED = {"ge": 0, "le": SEED_MAX}
"""Field metadata of a seed (:mod:`kresl_warp.overrides` checks it): the one seed rule of
:func:`kresl_warp.checks.seed`, [0, 2**32 - 1]."""

NUM_LEGS = 4
NUM_JOINTS = 12

STAND_Q = (0.0, 0.9, -1.8)
"""Nominal standing joint angles of one leg (abduction, hip, knee) [rad]."""

# Locomotion defaults shared by every controller (the fields of ResidualEnvConfig, the kernel
# controller, the MPC expert and the data collection default to these; no copies elsewhere).
T_STANCE = 0.2
"""Stance duration [s] of the trot the kernels' training data was collected with."""
STEP_HEIGHT = 0.10
"""Step-height command [m] (SPEC default; an input of kernel-ext and the MPC's swing)."""
RIDE_HEIGHT = 0.24
"""Ride-height command [m] (SPEC default; an input of kernel-ext and the MPC's stance)."""
TARGET_DISTANCE = (2.5, 4.0)
"""Distance of a newly drawn target from the base [m], uniform (SPEC: >= 2.5 m)."""


@dataclass
class PDConfig:
    """Joint PD at 1 kHz: ``tau = Kp (q* - q) - Kd qd`` clamped to the motor limit (SPEC)."""

    kp: tuple[float, float, float] = field(default=(100.0, 100.0, 100.0), metadata={"ge": 0})
    """Proportional gains for (abductor, hip, knee) [N m / rad]."""
    kd: tuple[float, float, float] = field(default=(1.0, 2.0, 2.0), metadata={"ge": 0})
    """Derivative gains for (abductor, hip, knee) [N m s / rad]."""
    torque_limit: float = field(default=33.5, metadata={"gt": 0})
    """Motor torque limit [N m]."""


@dataclass
class GaitParams:
    """One row of the paper's gait table."""

    theta: tuple[float, float, float, float]
    """Initial phases of FR, FL, RR, RL."""
    t_stance: float
    """Stance duration [s]."""
    r_swing: float
    """Swing ratio of the step cycle."""

    @property
    def t_swing(self) -> float:
        return self.t_stance / (1.0 - self.r_swing) * self.r_swing

    @property
    def t_step(self) -> float:
        return self.t_stance + self.t_swing


GAITS: dict[str, GaitParams] = {
    "walk": GaitParams(theta=(0.0, 0.5, 0.75, 0.25), t_stance=0.3, r_swing=0.25),
    "trot": GaitParams(theta=(0.9, 0.4, 0.4, 0.9), t_stance=0.3, r_swing=0.4),
    "bound": GaitParams(theta=(0.4, 0.4, 0.9, 0.9), t_stance=0.1, r_swing=0.3),
}
"""The paper's gait table (walk, trot, bound)."""


def gait(name: str, t_stance: float | None = None, r_swing: float | None = None) -> GaitParams:
    """Look up a gait by name, optionally overriding its stance duration or swing ratio."""
    if name not in GAITS:
        raise ValueError(f"unknown gait {name!r}; choose one of {', '.join(GAITS)}")
    g = GAITS[name]
    return GaitParams(
        theta=g.theta,
        t_stance=g.t_stance if t_stance is None else float(t_stance),
        r_swing=g.r_swing if r_swing is None else float(r_swing),
    )


@dataclass
class CommandConfig:
    """Command generator chasing a target (SPEC)."""

    rate_hz: float = 20.0
    """Command update frequency [Hz]."""
    max_delta: float = 0.005
    """Largest change of each command component per update."""
    vx_max: float = 0.5
    """|vx| clamp [m/s]."""
    vy_max: float = 0.2
    """|vy| clamp [m/s]."""
    yaw_rate_max: float = math.pi / 4.0
    """|yaw rate| clamp [rad/s]."""
    d_min: float = 0.5
    """Planar distance at which a target counts as reached [m]."""
    # Chase law (kernels/command.py). The paper gives only the rate and the clamps above; these
    # gains make every controller walk the line to its target and turn tightly at it.
    k_yaw: float = 1.0
    """Yaw-rate gain on the heading error [1/s]."""
    yaw_brake: float = 1.0
    """Yaw deceleration the braking cap ``sqrt(2 a |e|)`` assumes, as a fraction of the command's
    ramp rate ``max_delta * rate_hz`` (0.1 rad/s^2): 1 uses all of it."""
    k_vx: float = 1.0
    """Planar speed per metre of distance to the target [1/s]."""
    k_vy: float = 1.0
    """Scale of the lateral velocity component (1: the velocity points where the robot aims)."""
    arrive_speed: float = 0.1
    """Arrival braking: the planar speed is at most ``sqrt(arrive_speed^2 + 2 a (d - d_min))``,
    so the robot reaches a target at this speed [m/s] (and can turn at it)."""
    arrive_decel: float = 0.5
    """Deceleration ``a`` of the arrival braking, as a fraction of the command's ramp rate."""
    turn_angle: float = math.pi / 4.0
    """Turning in place: the planar speed fades linearly to 0 as the heading error grows to this
    angle [rad], and the robot turns on the spot beyond it."""
    k_cross: float = 1.0
    """Cross-track feedback: the aim tilts back toward the line from the previous target (the
    episode's start for the first) by ``k_cross`` x the cross-track error [1/m] (0.5 /s at
    full speed)."""
    cross_max: float = 0.5
    """Largest cross-track tilt of the aim (tangent of its angle, 0.5 ~ 27 deg)."""
    k_side: float = field(default=3.0, metadata={"ge": 0})
    """Side-step onto the line: a planar velocity ``clamp(-k_side x, +-side_max)`` along the line's
    normal is added to the command [1/s], so a robot turning on the spot (where the aim tilt has no
    speed to act on) also holds the line. 0: off (the aim tilt alone)."""
    side_max: float = field(default=0.2, metadata={"ge": 0})
    """Largest side-step speed [m/s]."""
    side_fade: float = field(default=0.75, metadata={"ge": 0})
    """The side-step fades linearly to zero as the chase speed ``u`` grows to this speed [m/s], so
    at speed the aim tilt alone steers back (the two together overshoot through the command's rate
    limit); 0: no fading."""


@dataclass
class FootholdConfig:
    """Velocity feedback on the kernel's swing footholds (``kernels/foothold.py``; a deviation,
    off by default as in the paper): a swing foot lands ``gain * (|e| - deadband)`` further along
    the hip-velocity error ``e`` (measured minus commanded), at most ``limit`` m, as the MPC
    expert's Raibert rule does and the kernel, which sees only the command, cannot."""

    gain: float = field(default=0.0, metadata={"ge": 0})
    """Shift per unit velocity error [s]; the expert's rule is T_st / 2 + k = 0.13. 0: off."""
    deadband: float = field(default=0.3, metadata={"ge": 0})
    """Velocity error [m/s] left to the kernel (ordinary walking stays as trained)."""
    limit: float = field(default=0.15, metadata={"gt": 0})
    """Largest shift [m]."""


@dataclass
class LPFConfig:
    """Low-pass filter on the residual only: ``r_lpf = alpha r + (1 - alpha) r_lpf_prev``."""

    alpha: float = field(default=0.1, metadata={"gt": 0, "le": 1})


@dataclass
class PushConfig:
    """Horizontal pushes at a random trunk point (SPEC training distribution)."""

    interval: tuple[float, float] = field(default=(5.0, 8.0), metadata={"gt": 0, "ordered": True})
    """Time between pushes, uniform [s]."""
    force: tuple[float, float] = field(default=(100.0, 350.0), metadata={"ge": 0, "ordered": True})
    """Force magnitude, uniform [N]."""
    duration: float = field(default=0.3, metadata={"gt": 0})
    """Push duration [s]."""
    enabled: bool = False
    substep_stride: int = field(default=1, metadata={"ge": 1})
    """The force acts in every ``substep_stride``-th physics substep of its duration: 1 (the
    SPEC as written) pushes continuously, an impulse of force x duration (350 N for 0.3 s moves a
    12.5 kg A1 by 8.4 m/s); 5 acts once per 200 Hz control step, as PyBullet's
    ``applyExternalForce`` (cleared after every simulation step) does when a controller calls it
    each control step — one fifth of that impulse."""


ENGINES = ("mujoco-warp", "mujoco-c")
"""Physics engines of a World: MuJoCo-Warp (any device) and MuJoCo's C library (CPU only)."""


@dataclass
class SimConfig:
    """The batched world: N A1s, each in its own Newton world, on SolverMuJoCo (MuJoCo-Warp)."""

    num_envs: int = field(default=16, metadata={"gt": 0})
    device: str = "cpu"
    physics_dt: float = field(default=0.001, metadata={"gt": 0})
    """Physics and PD step [s] (1 kHz)."""
    substeps: int = field(default=5, metadata={"gt": 0})
    """Physics steps per control step (200 Hz control)."""
    init_height: float = field(default=0.30, metadata={"gt": 0})
    """Trunk height at reset [m]; the robot settles from there onto its feet."""
    solver_iterations: int = field(default=20, metadata={"gt": 0})
    ls_iterations: int = field(default=10, metadata={"gt": 0})
    nconmax: int | None = field(default=None, metadata={"gt": 0})
    """MuJoCo-Warp contacts per world; None lets Newton size it."""
    njmax: int | None = field(default=None, metadata={"gt": 0})
    """MuJoCo-Warp constraint rows per world; None lets Newton size it."""
    foot_friction: float = field(default=0.8, metadata={"ge": 0})
    contact_gap: float = field(default=0.01, metadata={"ge": 0})
    """Contact detection gap of the robot's shapes [m]."""
    contact_dist: float = field(default=2e-3, metadata={"ge": 0})
    """A MuJoCo-Warp contact whose signed distance is at most this [m] (negative: penetration)
    counts as a touch: a foot contact, or a body contact for the fall test."""
    gravity: float = -9.81
    """Gravity along world z [m/s^2]."""
    use_graph: bool = True
    """Capture the control step as one graph (CUDA graph on GPU, Warp's CPU capture on CPU)."""
    engine: str = field(default="mujoco-warp", metadata={"choices": ENGINES})
    """Physics library stepping Newton's MuJoCo model: ``mujoco-warp`` (any device) or ``mujoco-c``,
    MuJoCo's C library over all envs on ``threads`` threads (CPU only; :mod:`kresl_warp.mujoco_c`)."""
    threads: int = field(default=0, metadata={"ge": 0})
    """Threads of the ``mujoco-c`` engine; 0: the cores this process may use, divided by the ranks."""
    c_collision: str = field(default="libccd", metadata={"choices": ("libccd", "native")})
    """Convex collision of the ``mujoco-c`` engine: ``libccd`` (MuJoCo's legacy MPR, ``mjDSBL_NATIVECCD``;
    like MuJoCo-Warp it lifts a foot sunk into a heightfield out through the surface) or ``native``
    (MuJoCo C's default GJK/EPA, whose nearest way out of a heightfield prism can be its side wall:
    the MPC falls on the sinusoid; docs/cpu_training.md)."""
    seed: int = field(default=0, metadata=SEED)

    @property
    def control_dt(self) -> float:
        return self.physics_dt * self.substeps


T = TypeVar("T")


def to_dict(cfg: Any) -> dict:
    """Dataclass (nested) -> plain dict, tuples as lists."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def from_dict(cls: type[T], data: dict) -> T:
    """Plain dict -> dataclass ``cls`` (all fields defaulted); nested dataclasses rebuilt,
    tuples restored, unknown keys refused."""
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__}: expected a mapping, got {type(data).__name__}")
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(known)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown keys {sorted(unknown)}")
    defaults = cls()
    kwargs = {}
    for name, value in data.items():
        default = getattr(defaults, name)
        if dataclasses.is_dataclass(default):
            kwargs[name] = from_dict(type(default), value)
        elif isinstance(default, tuple) and isinstance(value, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


def atomic_write_via(path: str | os.PathLike, write) -> None:
    """Let ``write(tmp)`` produce the file through a temp path beside ``path`` (same suffix, so
    writers that go by the extension work), make it readable by all, then rename it onto
    ``path``: a crash or an error never leaves a half-written file or destroys the old one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)  # mkstemp makes it private; results are for everyone to read
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (:func:`atomic_write_via`)."""
    atomic_write_via(path, lambda tmp: Path(tmp).write_text(text))


def save_png(plot, path: str | os.PathLike, *args) -> None:
    """``plot(*args, tmp)`` into a temp file beside ``path``, then rename: no half-written PNG."""
    atomic_write_via(path, lambda tmp: plot(*args, Path(tmp)))


def save_config(cfg: Any, path: str | os.PathLike) -> None:
    """Write a config dataclass as JSON (atomically)."""
    atomic_write_text(path, json.dumps(to_dict(cfg), indent=2) + "\n")


def load_config(cls: type[T], path: str | os.PathLike) -> T:
    """Read a config dataclass written by :func:`save_config`."""
    with open(path) as f:
        return from_dict(cls, json.load(f))
