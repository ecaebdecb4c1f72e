"""Data collection (paper Sec. "Training the framework"): the MPC expert walks to consecutive
random targets on flat ground and logs kernel inputs and labels at 200 Hz.

Inputs (before the action): v_cmd (2), yaw-rate command, q (12), raw and normalised phases (4 + 4),
step- and ride-height commands. Labels (after the step): swing legs — the Raibert swing reference;
stance legs — the foot position after the MPC torques were applied (trunk frame, 12). Bookkeeping:
env, segment (one walk toward one target), time within the segment, swing mask.

A fall or a timeout ends that env's segment; its samples are dropped (and counted); the env is
reset and walks to a new target. ``variations="ext"`` draws, before each new target, either a step
height in [0.05, 0.18] m or a ride height in [0.18, 0.28] m (the other at its default).

Runs: ``kresl collect --targets 500 --envs 16 --out data/trot``
"""

from __future__ import annotations

import json
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kresl_warp.config import GAITS, RIDE_HEIGHT, SEED, STEP_HEIGHT, T_STANCE, TARGET_DISTANCE
from kresl_warp.config import SimConfig, atomic_write_text, atomic_write_via, to_dict
from kresl_warp.mpc import swing as sw
from kresl_warp.mpc.expert import MPCExpert

STEP_HEIGHT_RANGE = (0.05, 0.18)
RIDE_HEIGHT_RANGE = (0.18, 0.28)
FALL_HEIGHT = 0.12
"""Trunk height [m] below which the robot counts as fallen."""
FALL_TILT = 0.8
"""|roll| or |pitch| [rad] above which the robot counts as fallen."""

COLUMNS = ("v_cmd", "yaw_cmd", "q", "phase", "phase_norm", "step_height", "ride_height", "feet", "env",
           "segment", "time", "swing")
"""Arrays of a dataset file (see kresl_warp.kernel.dataset)."""


@dataclass
class CollectConfig:
    """``kresl collect`` settings (SPEC defaults)."""

    targets: int = field(default=500, metadata={"gt": 0})
    """Targets reached (kept segments) in total, over all envs."""
    envs: int = field(default=16, metadata={"gt": 0})
    """Parallel envs (``sim.num_envs`` follows it)."""
    workers: int = field(default=0, metadata={"ge": 0})
    """QP worker processes (0: solve in the main process)."""
    gait: str = field(default="trot", metadata={"choices": tuple(GAITS)})
    t_stance: float = field(default=T_STANCE, metadata={"ge": 0.05, "le": 1.0})
    """Stance duration of the collection gait [s] (paper: trot with 0.2 s)."""
    variations: str = field(default="none", metadata={"choices": ("none", "ext")})
    """"none" or "ext" (random step or ride height per target)."""
    seed: int = field(default=0, metadata=SEED)
    """Seed of the targets, the expert and the world (``sim.seed`` follows it)."""
    device: str = "cpu"
    """Warp device (``sim.device`` follows it)."""
    target_range: tuple[float, float] = field(default=TARGET_DISTANCE, metadata={"gt": 0, "ordered": True})
    """Distance of each new target [m] (SPEC: >= 2.5 m)."""
    max_target_time: float = field(default=60.0, metadata={"gt": 0})
    """Seconds allowed per target before the segment is abandoned."""
    sim: SimConfig = field(default_factory=lambda: SimConfig(init_height=0.28))


@dataclass
class CollectStats:
    kept_segments: int = 0
    falls: int = 0
    timeouts: int = 0
    samples: int = 0
    dropped_samples: int = 0
    control_steps: int = 0
    wall_s: float = 0.0
    blowups: int = 0
    complete: bool = True
    """False when Ctrl-C stopped the collection: the dataset holds the targets reached until then."""


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, timeout=5).stdout.strip() or "unknown"
    except Exception:
        return "unknown"


def collect(cfg: CollectConfig, progress=None) -> tuple[dict[str, np.ndarray], CollectStats]:
    """Run the expert until ``cfg.targets`` segments are complete; returns (arrays, stats).

    Ctrl-C (KeyboardInterrupt) stops it early: the segments completed by then are returned, with
    ``stats.complete`` False."""
    from kresl_warp.sim import World

    if cfg.variations not in ("none", "ext"):
        raise ValueError(f"variations must be 'none' or 'ext', got {cfg.variations!r}")
    sim = SimConfig(**{**to_dict(cfg.sim), "num_envs": cfg.envs, "device": cfg.device, "seed": cfg.seed})
    cfg.sim = sim  # the config written beside the data is the one that ran
    world = World(sim)
    expert = MPCExpert(world, gait=cfg.gait, t_stance=cfg.t_stance, workers=cfg.workers, seed=cfg.seed,
                       target_range=cfg.target_range)
    rng = np.random.default_rng(cfg.seed)
    n = cfg.envs
    step_h = np.full(n, STEP_HEIGHT, np.float32)
    ride_h = np.full(n, RIDE_HEIGHT, np.float32)

    def draw_variation(mask: np.ndarray) -> None:
        if cfg.variations != "ext" or not mask.any():
            return
        k = int(mask.sum())
        use_step = rng.random(k) < 0.5
        step_h[mask] = np.where(use_step, rng.uniform(*STEP_HEIGHT_RANGE, k), STEP_HEIGHT)
        ride_h[mask] = np.where(use_step, RIDE_HEIGHT, rng.uniform(*RIDE_HEIGHT_RANGE, k))
        expert.step_height.assign(step_h)
        expert.ride_height.assign(ride_h)

    draw_variation(np.ones(n, bool))
    segment = np.arange(n, dtype=np.int32)
    next_segment = n
    seg_time = np.zeros(n, np.float32)
    dt = sim.control_dt
    rows: dict[str, list[np.ndarray]] = {k: [] for k in COLUMNS}
    keep: dict[int, bool] = {}
    stats = CollectStats()
    t0 = time.perf_counter()
    try:
        while stats.kept_segments < cfg.targets:
            pack = expert.step()
            labels = expert.labels.numpy().copy()  # on cpu, .numpy() aliases the device array
            body = world.body_contact.numpy().astype(bool)
            stats.control_steps += 1
            rows["v_cmd"].append(pack[:, sw.OFF_CMD : sw.OFF_CMD + 2].copy())
            rows["yaw_cmd"].append(pack[:, sw.OFF_CMD + 2].copy())
            rows["q"].append(pack[:, sw.OFF_Q : sw.OFF_Q + 12].copy())
            rows["phase"].append(pack[:, sw.OFF_PHASE : sw.OFF_PHASE + 4].copy())
            rows["phase_norm"].append(pack[:, sw.OFF_PHASE_NORM : sw.OFF_PHASE_NORM + 4].copy())
            rows["step_height"].append(pack[:, sw.OFF_STEP].copy())
            rows["ride_height"].append(pack[:, sw.OFF_RIDE].copy())
            rows["feet"].append(labels)
            rows["env"].append(np.arange(n, dtype=np.int32))
            rows["segment"].append(segment.copy())
            rows["time"].append(seg_time.copy())
            rows["swing"].append((pack[:, sw.OFF_SWING : sw.OFF_SWING + 4] > 0.5).astype(np.int8))
            seg_time += dt

            rpy = pack[:, sw.OFF_RPY : sw.OFF_RPY + 3]
            height = pack[:, sw.OFF_POS + 2]
            fell = body | (height < FALL_HEIGHT) | (np.abs(rpy[:, :2]) > FALL_TILT).any(axis=1)
            reached = (pack[:, sw.OFF_REACHED] > 0.5) & ~fell
            timeout = (seg_time > cfg.max_target_time) & ~fell & ~reached
            ended = reached | fell | timeout
            for e in np.nonzero(ended)[0]:
                keep[int(segment[e])] = bool(reached[e])
            stats.kept_segments += int(reached.sum())
            stats.falls += int(fell.sum())
            stats.timeouts += int(timeout.sum())
            if ended.any():
                lost = fell | timeout
                if lost.any():
                    expert.reset(lost.astype(np.int32))
                expert.new_targets(ended.astype(np.int32))
                draw_variation(ended)
                k = int(ended.sum())
                segment[ended] = np.arange(next_segment, next_segment + k, dtype=np.int32)
                next_segment += k
                seg_time[ended] = 0.0
            if progress is not None:
                progress(min(stats.kept_segments, cfg.targets), cfg.targets)
            if stats.falls + stats.timeouts > 10 * cfg.targets + 10 * n:
                raise RuntimeError(
                    f"collection is not making progress: {stats.falls} falls and {stats.timeouts} timeouts "
                    f"for {stats.kept_segments} targets reached"
                )
    except KeyboardInterrupt:
        stats.complete = False
    finally:
        expert.close()
    stats.blowups = int(world.blowup_count.numpy().sum())
    stats.wall_s = time.perf_counter() - t0

    steps = min(len(v) for v in rows.values())  # a Ctrl-C may land between two appends of a step
    data = {k: np.concatenate(v[:steps]) if steps else np.zeros(0) for k, v in rows.items()}
    kept = np.array([keep.get(int(s), False) for s in np.unique(data["segment"])], dtype=bool)
    kept_ids = np.unique(data["segment"])[kept][: cfg.targets]
    mask = np.isin(data["segment"], kept_ids)
    stats.dropped_samples = int((~mask).sum())
    data = {k: v[mask] for k, v in data.items()}
    stats.samples = int(mask.sum())
    stats.kept_segments = int(len(kept_ids))
    return data, stats


def write_dataset(out: Path, data: dict[str, np.ndarray], stats: CollectStats, cfg: CollectConfig) -> None:
    """Write ``dataset.npz`` + ``dataset.json`` into ``out`` atomically (temp file, then rename)."""
    atomic_write_via(out / "dataset.npz", lambda tmp: np.savez_compressed(tmp, **data))
    meta = {
        "config": to_dict(cfg),
        "commit": _git_commit(),
        "complete": stats.complete,
        "counts": {**to_dict(stats)},
        "hours": stats.samples * cfg.sim.control_dt / 3600.0,
        "columns": {k: list(v.shape[1:]) for k, v in data.items()},
    }
    atomic_write_text(out / "dataset.json", json.dumps(meta, indent=2) + "\n")
