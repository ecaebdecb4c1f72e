"""Evaluation plans: per episode a start pose and an ordered list of targets (SPEC "Evaluation").

The paper evaluates each terrain from 4 start locations with 5 targets "placed to make the robot
cross the obstacle". A terrain's :meth:`spawn_points` gives the 4 starts (before the stairs,
before the seesaw's low end, before the sinusoid, on the tabletop's plate, around the flat
ground's centre); :func:`crossing_targets` sends the robot back and forth across the course:
targets alternate between the start's mirror image through the course centre and the start
itself, so every target is one crossing. Episodes beyond the 4 starts repeat them with a small
seeded perturbation of position (±5 cm) and heading (±10°), so repeats are not identical runs.
The perturbations are drawn for at least :data:`PLAN_EPISODES` episodes, so a plan of fewer
episodes is the first episodes of the protocol's 16 (``--episodes 8`` runs episodes 0-7 of it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NUM_STARTS = 4
NUM_TARGETS = 5
PLAN_EPISODES = 16
"""The protocol's episodes per terrain (``kresl eval --episodes``' default); the start perturbations
are drawn for at least this many."""
TIME_PER_TARGET = 40.0
"""Seconds allowed per target (the paper names a limit but not its value). The SPEC's command
generator ramps every component by at most 0.1 per second, so an ideal base that follows its
commands exactly needs 12-13 s for a tabletop crossing, 17-20 s for the seesaw and stairs (each
return leg is a U-turn plus the crossing) and 25 s for the 8 m sinusoid; 40 s is 1.6x the slowest
of those (tests/test_eval.py checks every plan target against it)."""


EVAL_TERRAINS = ("tabletop", "seesaw", "sinusoidal", "stairs", "flat")
"""Terrains of ``kresl eval --terrain all`` (the paper's four courses, then flat ground)."""

PUSH_FORCES = tuple(range(250, 901, 50))
"""Push magnitudes of the sweep [N]."""

TRAJ_EVERY = 20
"""Control steps between recorded trajectory points (0.1 s)."""


@dataclass
class EvalPlan:
    """Starts and targets of ``E`` episodes (one env each)."""

    starts: np.ndarray
    """(x, y, ground z, yaw) of each episode's start [m, rad]. Shape: (E, 4)."""
    targets: np.ndarray
    """Planar targets (world) in the order they must be reached [m]. Shape: (E, K, 2)."""
    start_index: np.ndarray
    """Which of the terrain's start locations each episode uses. Shape: (E,), int."""

    @property
    def num_episodes(self) -> int:
        return int(self.starts.shape[0])

    @property
    def num_targets(self) -> int:
        return int(self.targets.shape[1])

    def subset(self, first: int, stop: int) -> "EvalPlan":
        """Episodes ``first .. stop - 1`` of this plan (what one ``kresl eval --jobs`` shard runs)."""
        return EvalPlan(self.starts[first:stop], self.targets[first:stop], self.start_index[first:stop])

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(starts, targets)`` as float32, the form :class:`~kresl_warp.envs.ResidualEnv` takes."""
        return self.starts.astype(np.float32), self.targets.astype(np.float32)


def crossing_targets(start_xy: np.ndarray, centre_xy: np.ndarray, count: int = NUM_TARGETS) -> np.ndarray:
    """Targets alternating between the start's mirror image across the course and the start.

    The mirror flips the coordinate along which the start lies farther from ``centre_xy`` (x for
    the stairs, seesaw and sinusoid, whose starts line up before the obstacle; x or y on the
    tabletop), so the robot walks straight across and back. Shapes: (E, 2), (2,) -> (E, count, 2).
    """
    start_xy = np.asarray(start_xy, dtype=np.float64).reshape(-1, 2)
    c = np.asarray(centre_xy, dtype=np.float64).reshape(1, 2)
    d = start_xy - c
    axis = (np.abs(d[:, 1]) > np.abs(d[:, 0])).astype(int)
    far = start_xy.copy()
    rows = np.arange(len(far))
    far[rows, axis] = c[0, axis] - d[rows, axis]
    return np.stack([far if k % 2 == 0 else start_xy for k in range(count)], axis=1)


def _heading(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    d = dst - src
    return np.arctan2(d[:, 1], d[:, 0])


def protocol_plan(terrain, episodes: int, seed: int = 0, num_targets: int = NUM_TARGETS) -> EvalPlan:
    """The evaluation plan of ``terrain`` (a terrain object; ``None`` is the flat plane) for
    ``episodes`` episodes: episode ``e`` starts at spawn point ``e % 4`` (perturbed for repeats),
    facing its first target."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if terrain is None:
        from kresl_warp.terrains.flat import Flat

        terrain = Flat()
    pts = np.asarray(terrain.spawn_points(), dtype=np.float64).reshape(-1, 3)[:NUM_STARTS]
    xmin, xmax, ymin, ymax = terrain.bounds()
    centre = np.array([0.5 * (xmin + xmax), 0.5 * (ymin + ymax)])
    n = max(episodes, PLAN_EPISODES)  # drawn for n, kept for the first ``episodes``: plans are prefixes
    idx = np.arange(n) % len(pts)
    xy = pts[idx, :2].copy()
    rng = np.random.default_rng(seed)
    repeat = np.arange(n) >= len(pts)
    xy[repeat] += rng.uniform(-0.05, 0.05, size=(int(repeat.sum()), 2))
    turn = np.zeros(n)
    turn[repeat] = np.radians(rng.uniform(-10.0, 10.0, size=int(repeat.sum())))
    xy, idx, turn = xy[:episodes], idx[:episodes], turn[:episodes]
    ground = np.asarray(terrain.height_at(xy), dtype=np.float64).reshape(-1)
    targets = crossing_targets(xy, centre, num_targets)
    if _is_flat_centred(pts, centre):
        targets = _flat_targets(xy, num_targets)
    yaw = _heading(xy, targets[:, 0]) + turn
    starts = np.column_stack([xy, ground, yaw])
    return EvalPlan(starts=starts, targets=targets, start_index=idx)


def _is_flat_centred(pts: np.ndarray, centre: np.ndarray) -> bool:
    """Starts spread around the centre on all sides (flat ground, bumps, Perlin): crossing through
    the centre would make every robot meet the others; such terrains get their own targets."""
    d = pts[:, :2] - centre
    return bool(np.all(np.abs(d[:, 0]) > 1e-6) and len(np.unique(np.sign(d[:, 1]))) > 1
                and len(np.unique(np.sign(d[:, 0]))) > 1)


def _flat_targets(xy: np.ndarray, count: int, distance: float = 3.0) -> np.ndarray:
    """A zig-zag of ``count`` targets ``distance`` m apart heading away from the centre."""
    out = np.empty((len(xy), count, 2))
    for k in range(count):
        prev = xy if k == 0 else out[:, k - 1]
        ang = np.arctan2(xy[:, 1], xy[:, 0]) + (0.6 if k % 2 else -0.6)
        out[:, k, 0] = prev[:, 0] + distance * np.cos(ang)
        out[:, k, 1] = prev[:, 1] + distance * np.sin(ang)
    return out
