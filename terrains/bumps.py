"""Height-field bumps: square cells, each of one uniform random height in [3, 4.5] cm (SPEC).

Each cell is a flat top; neighbouring cells meet in a ramp one grid spacing wide (a heightfield
cannot hold vertical walls). With the defaults (10 cm cells, 5 cm grid) a cell is 2x2 grid points,
as in PyBullet's random heightfield terrain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import BadInput, require_positive
from .heightgrid import HeightfieldTerrain, HeightGrid


@dataclass
class BumpsParams:
    """Bumps course (training terrain, 75% of episodes)."""

    height_min: float = 0.03
    """Lowest cell height [m] (SPEC: 3 cm)."""
    height_max: float = 0.045
    """Highest cell height [m] (SPEC: 4.5 cm)."""
    cell_size: float = 0.1
    """Side of one cell of uniform height [m]."""
    resolution: float = 0.05
    """Heightfield grid spacing [m]; at most ``cell_size``."""
    size_x: float = 8.0
    """Course length in x [m]."""
    size_y: float = 8.0
    """Course width in y [m]."""
    seed: int = 0
    """Random seed of the cell heights."""


def bump_heights(
    gx: np.ndarray, gy: np.ndarray, *, cell_size: float, lo: float, hi: float, rng: np.random.Generator
) -> np.ndarray:
    """Cell heights at grid points: cell ``(floor((y-y0)/cell), floor((x-x0)/cell))`` ~ U[lo, hi].

    Args:
        gx, gy: grid point coordinates [m]. Shape: (nrow, ncol).
    Returns:
        heights [m]. Shape: (nrow, ncol).
    """
    ci = np.floor((gx - gx.min()) / cell_size + 1e-9).astype(np.int64)
    ri = np.floor((gy - gy.min()) / cell_size + 1e-9).astype(np.int64)
    cells = rng.uniform(lo, hi, size=(int(ri.max()) + 1, int(ci.max()) + 1))
    return cells[ri, ci]


def validate_bumps(p) -> None:
    require_positive(p, "height_min", "cell_size", "resolution", "size_x", "size_y")
    if p.height_max < p.height_min:
        raise BadInput(f"height_max ({p.height_max}) must be >= height_min ({p.height_min})")
    if p.resolution > p.cell_size:
        raise BadInput(f"resolution ({p.resolution}) must be <= cell_size ({p.cell_size})")


class Bumps(HeightfieldTerrain):
    name = "bumps"
    summary = "height-field bumps: cells of uniform random height in [3, 4.5] cm"
    Params = BumpsParams

    def validate(self) -> None:
        validate_bumps(self.params)

    def build_grid(self) -> HeightGrid:
        p = self.params
        rng = np.random.default_rng(p.seed)

        def fn(gx, gy):
            return bump_heights(gx, gy, cell_size=p.cell_size, lo=p.height_min, hi=p.height_max, rng=rng)

        return HeightGrid.from_function(
            fn, -0.5 * p.size_x, 0.5 * p.size_x, -0.5 * p.size_y, 0.5 * p.size_y, p.resolution
        )

    def spawn_points(self) -> np.ndarray:
        q = 0.25 * min(self.params.size_x, self.params.size_y)
        return self._with_ground_z(np.array([[-q, -q], [-q, q], [q, -q], [q, q]]))
