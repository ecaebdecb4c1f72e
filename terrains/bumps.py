"""Height-field bumps: square cells of uniform random height in [0, r], the perturbation range r
drawn uniformly in [3, 4.5] cm per course (SPEC; paper: "height-field perturbations are sampled
uniformly in [3 cm, 4.5 cm]").

The range, not each cell, is what the paper samples in [3, 4.5] cm: PyBullet's random heightfield,
the paper's simulator, draws each cell in ``[0, heightPerturbationRange]``. Cells all within
[3, 4.5] cm would be a flat floor 3 cm up with 1.5 cm of relief, far milder than the 4 cm stairs.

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

    perturbation_min: float = 0.03
    """Lower bound of the perturbation range r [m] (SPEC: 3 cm)."""
    perturbation_max: float = 0.045
    """Upper bound of the perturbation range r [m] (SPEC: 4.5 cm); cells are U[0, r]."""
    cell_size: float = 0.1
    """Side of one cell of uniform height [m]."""
    resolution: float = 0.05
    """Heightfield grid spacing [m]; at most ``cell_size``."""
    size_x: float = 8.0
    """Course length in x [m]."""
    size_y: float = 8.0
    """Course width in y [m]."""
    seed: int = 0
    """Random seed of the perturbation range and the cell heights."""


def bump_heights(
    gx: np.ndarray, gy: np.ndarray, *, cell_size: float, top: float | np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Cell heights at grid points: cell ``(floor((y-y0)/cell), floor((x-x0)/cell))`` ~ U[0, top].

    Args:
        gx, gy: grid point coordinates [m]. Shape: (nrow, ncol).
        top: perturbation range [m], a scalar or one value per grid point (shape (nrow, ncol)).
    Returns:
        heights [m]. Shape: (nrow, ncol).
    """
    ci = np.floor((gx - gx.min()) / cell_size + 1e-9).astype(np.int64)
    ri = np.floor((gy - gy.min()) / cell_size + 1e-9).astype(np.int64)
    unit = rng.uniform(0.0, 1.0, size=(int(ri.max()) + 1, int(ci.max()) + 1))
    return unit[ri, ci] * np.asarray(top, dtype=np.float64)


def validate_bumps(p) -> None:
    require_positive(p, "perturbation_min", "cell_size", "resolution", "size_x", "size_y")
    if p.perturbation_max < p.perturbation_min:
        raise BadInput(
            f"perturbation_max ({p.perturbation_max}) must be >= perturbation_min ({p.perturbation_min})"
        )
    if p.resolution > p.cell_size:
        raise BadInput(f"resolution ({p.resolution}) must be <= cell_size ({p.cell_size})")


class Bumps(HeightfieldTerrain):
    name = "bumps"
    summary = "height-field bumps: cells uniform in [0, r], r ~ U[3, 4.5] cm per course"
    Params = BumpsParams

    def validate(self) -> None:
        validate_bumps(self.params)

    @property
    def perturbation_range(self) -> float:
        """This course's range r [m], drawn from ``seed`` in [perturbation_min, perturbation_max]."""
        p = self.params
        return float(np.random.default_rng([p.seed, 1]).uniform(p.perturbation_min, p.perturbation_max))

    def build_grid(self) -> HeightGrid:
        p = self.params
        rng = np.random.default_rng(p.seed)
        top = self.perturbation_range

        def fn(gx, gy):
            return bump_heights(gx, gy, cell_size=p.cell_size, top=top, rng=rng)

        return HeightGrid.from_function(
            fn, -0.5 * p.size_x, 0.5 * p.size_x, -0.5 * p.size_y, 0.5 * p.size_y, p.resolution
        )

    def spawn_points(self) -> np.ndarray:
        q = 0.25 * min(self.params.size_x, self.params.size_y)
        return self._with_ground_z(np.array([[-q, -q], [-q, q], [q, -q], [q, q]]))
