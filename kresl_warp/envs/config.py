"""Configuration of the residual environment, with the SPEC defaults (one dataclass per concern).

Written next to every training run by ``kresl train`` (inside ``train.json``) and read back with
:func:`kresl_warp.config.from_dict`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from kresl_warp.config import GAITS, RIDE_HEIGHT, SEED, STEP_HEIGHT, T_STANCE, TARGET_DISTANCE
from kresl_warp.config import CommandConfig, FootholdConfig, LPFConfig, PDConfig, PushConfig, SimConfig


@dataclass
class RewardConfig:
    """Reward table of the SPEC: ``(weight, q)`` per RBF term, plus the two nominal terms."""

    lin_vel: tuple[float, float] = (0.0076, 18.42)
    """Planar base velocity vs v_cmd."""
    ang_vel: tuple[float, float] = (0.0264, 7.47)
    """Base yaw rate vs the yaw-rate command."""
    upright: tuple[float, float] = (0.0298, 2.35)
    """Gravity direction in the base frame vs (0, 0, -1) (the SPEC's "CoM" row)."""
    distance: tuple[float, float] = (0.0169, 0.74)
    """Planar distance to the target vs 0."""
    roll_pitch: tuple[float, float] = (0.0298, 7.47)
    """(pitch, roll) vs (0, 0)."""
    fall_penalty: float = -19.8
    """Added on the step the robot falls."""
    target_bonus: float = 8.75
    """Added on the step a target is reached (a new target is then drawn)."""


@dataclass
class FallConfig:
    """When an episode ends in a fall (our choice; the paper gives no thresholds).

    A fall is any of: the trunk origin less than ``min_height`` above its lowest foot centre (so a
    tilting plate or a step down is not a fall, a robot on its belly is); the trunk tilted more than ``max_tilt_deg`` from upright; the trunk or
    a thigh touching anything for ``contact_steps`` consecutive control steps (the world's
    ``body_contact`` flag; a brief graze of a thigh on a bump edge is not a fall).
    """

    min_height: float = field(default=0.12, metadata={"ge": 0})
    """Trunk height [m] above the lowest foot centre below which the robot has fallen (stand: ~0.25)."""
    max_tilt_deg: float = field(default=50.0, metadata={"gt": 0, "le": 180})
    """Angle between the trunk z axis and world z above which the robot has fallen [deg]."""
    contact_steps: int = field(default=10, metadata={"gt": 0})
    """Consecutive control steps of body contact that count as a fall (10 = 50 ms)."""


@dataclass
class ResidualEnvConfig:
    """The residual-learning environment (SPEC "Residual agent")."""

    sim: SimConfig = field(default_factory=SimConfig)
    """World size, device, physics; ``sim.num_envs`` and ``sim.device`` set the batch."""
    pd: PDConfig = field(default_factory=PDConfig)
    push: PushConfig = field(default_factory=lambda: PushConfig(enabled=True))
    """Random horizontal pushes U[100, 350] N for 0.3 s every U[5, 8] s (on in training)."""
    command: CommandConfig = field(default_factory=CommandConfig)
    lpf: LPFConfig = field(default_factory=LPFConfig)
    foothold: FootholdConfig = field(default_factory=FootholdConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    fall: FallConfig = field(default_factory=FallConfig)
    gait: str = field(default="trot", metadata={"choices": tuple(GAITS)})
    """Gait the kernel is driven with."""
    t_stance: float = field(default=T_STANCE, metadata={"gt": 0})
    """Stance duration [s]; 0.2 s is the trot the kernel's training data was collected with."""
    episode_s: float = field(default=60.0, metadata={"gt": 0})
    """Episode length [s] (the paper's 60 s target-count window)."""
    action_scale: float = field(default=0.05, metadata={"ge": 0})
    """Residual [m] per unit of policy action: an action of +-1 is a +-5 cm residual."""
    action_clip: float = field(default=0.05, metadata={"ge": 0})
    """Each residual component is clipped to +-action_clip [m] before the low-pass filter."""
    step_height: float = field(default=STEP_HEIGHT, metadata={"gt": 0})
    """Step-height command fed to the kernel [m] (used by kernel-ext only; SPEC default)."""
    ride_height: float = field(default=RIDE_HEIGHT, metadata={"gt": 0})
    """Ride-height command fed to the kernel [m] (used by kernel-ext only; SPEC default)."""
    target_distance: tuple[float, float] = field(default=TARGET_DISTANCE, metadata={"gt": 0, "ordered": True})
    """Distance of a new target from the base [m], uniform."""
    target_uturn_prob: float = field(default=0.0, metadata={"ge": 0, "le": 1})
    """Probability that a new target lies behind the trunk (a U-turn, as every course target after
    the first is) instead of in a uniform direction; 0: uniform, as the SPEC's "random targets"."""
    target_uturn_spread: float = field(default=0.5, metadata={"ge": 0})
    """Half width of the U-turn targets' direction window about straight back [rad]."""
    target_margin: float = field(default=0.5, metadata={"ge": 0})
    """On a tiled terrain, targets stay this far inside the episode's tile [m]."""
    terrain: str = "training_mix"
    """Terrain name (``kresl terrain list``): ``training_mix`` (75% bumps / 25% Perlin tiles,
    a random tile per episode) or any other registered terrain (a random spawn point per episode)."""
    terrain_overrides: dict[str, str] = field(default_factory=dict)
    """``--set``-style parameter overrides of the terrain."""
    seed: int = field(default=0, metadata=SEED)
    """Seed of the spawn, heading and target draws (the world's pushes use ``sim.seed``)."""

    @property
    def max_episode_steps(self) -> int:
        """Control steps per episode."""
        return int(round(self.episode_s / self.sim.control_dt))
