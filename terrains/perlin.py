"""Perlin-noise terrain: fractal gradient noise scaled to [0, amplitude] (training, 25% of episodes).

The paper gives no Perlin parameters. The defaults make a rolling ground of up to 20 cm with 2 m
features whose slopes span the evaluation's: over a 40 cm baseline (the A1's length) the median
slope is ~4 deg, 5% of the ground is steeper than ~7.5 deg and the steepest reaches ~13 deg, past the
sinusoidal course's 11.5 deg. (A 6 cm range, our first choice, never tilted more than 4 deg.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import BadInput, require_positive, require_range
from .heightgrid import HeightfieldTerrain, HeightGrid
from .noise import fractal_noise


@dataclass
class PerlinParams:
    """Perlin course."""

    amplitude: float = 0.2
    """Height range: the ground spans [0, amplitude] [m]."""
    scale: float = 2.0
    """Lattice spacing (feature size) of the coarsest octave [m]."""
    octaves: int = 4
    """Number of octaves."""
    persistence: float = 0.5
    """Weight ratio of successive octaves."""
    lacunarity: float = 2.0
    """Frequency ratio of successive octaves."""
    resolution: float = 0.05
    """Heightfield grid spacing [m]."""
    size_x: float = 8.0
    """Course length in x [m]."""
    size_y: float = 8.0
    """Course width in y [m]."""
    seed: int = 0
    """Random seed of the lattice gradients."""


def validate_perlin(p) -> None:
    require_positive(p, "amplitude", "scale", "resolution", "size_x", "size_y", "lacunarity")
    require_range(p, "persistence", 0.0, 1.0)
    if not 1 <= p.octaves <= 12:
        raise BadInput(f"octaves must be in [1, 12], got {p.octaves}")


def perlin_heights(gx: np.ndarray, gy: np.ndarray, p, rng: np.random.Generator) -> np.ndarray:
    """Heights [m] in [0, p.amplitude] at grid points ``gx, gy`` (shape (nrow, ncol))."""
    unit = fractal_noise(
        gx, gy, scale=p.scale, octaves=p.octaves, persistence=p.persistence, lacunarity=p.lacunarity, rng=rng
    )
    return p.amplitude * unit


class Perlin(HeightfieldTerrain):
    name = "perlin"
    summary = "Perlin-noise ground (octaves, amplitude, scale)"
    Params = PerlinParams

    def validate(self) -> None:
        validate_perlin(self.params)

    def build_grid(self) -> HeightGrid:
        p = self.params
        rng = np.random.default_rng(p.seed)
        return HeightGrid.from_function(
            lambda gx, gy: perlin_heights(gx, gy, p, rng),
            -0.5 * p.size_x,
            0.5 * p.size_x,
            -0.5 * p.size_y,
            0.5 * p.size_y,
            p.resolution,
        )

    def spawn_points(self) -> np.ndarray:
        q = 0.25 * min(self.params.size_x, self.params.size_y)
        return self._with_ground_z(np.array([[-q, -q], [-q, q], [q, -q], [q, q]]))
