"""Sinusoidal surface: waves along x, ``z = A (1 - cos(2 pi x / wavelength))``, steepest 11.5 deg.

The waves start and end at z = 0 with zero slope (whole periods), so they blend into the flat
ground before and after. The amplitude is not a parameter: it is set so that the steepest facet
of the heightfield MuJoCo collides with is exactly ``max_incline_deg`` (the continuous surface's
steepest slope, ``A * 2 pi / wavelength``, differs from it by < 0.02 deg at the default grid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .base import require_positive, require_range
from .heightgrid import HeightfieldTerrain, HeightGrid


@dataclass
class SinusoidalParams:
    """Sinusoidal course (evaluation terrain C)."""

    max_incline_deg: float = 11.5
    """Steepest incline of the surface [deg] (paper: 11.5)."""
    wavelength: float = 2.0
    """Wave period along x [m]."""
    periods: int = 3
    """Number of whole waves."""
    width: float = 4.0
    """Extent of the waves in y [m]."""
    resolution: float = 0.05
    """Heightfield grid spacing [m] (as coarse as the bumps: see ``HeightGrid.add_to`` on gaps)."""
    approach: float = 2.0
    """Flat ground before and after the waves, and beside them, in plots and exports [m]."""


def max_facet_slope(grid: HeightGrid) -> float:
    """tan of the steepest triangle of the grid (both triangles of a cell share its two edge slopes)."""
    z, dx = grid.z, grid.dx
    z00, z10, z01, z11 = z[:-1, :-1], z[:-1, 1:], z[1:, :-1], z[1:, 1:]
    # MuJoCo's split (HeightGrid): triangle (v00, v10, v11), gradient (z10 - z00, z11 - z10) / dx
    below = np.hypot(z10 - z00, z11 - z10) / dx
    # triangle (v00, v11, v01): gradient (z11 - z01, z01 - z00) / dx
    above = np.hypot(z11 - z01, z01 - z00) / dx
    return float(max(below.max(), above.max()))


class Sinusoidal(HeightfieldTerrain):
    name = "sinusoidal"
    summary = "sinusoidal waves along x, steepest incline 11.5 deg"
    Params = SinusoidalParams

    def validate(self) -> None:
        p = self.params
        require_range(p, "max_incline_deg", 0.1, 60.0)
        require_positive(p, "wavelength", "periods", "width", "resolution")
        require_range(p, "approach", 0.0, 1e3)

    @property
    def course_margin(self) -> float:  # type: ignore[override]
        return self.params.approach

    @property
    def amplitude(self) -> float:
        """Half the wave height, A [m]."""
        self.grid  # noqa: B018 - builds and caches the grid and the amplitude
        return self._amplitude

    def grid_extent(self) -> tuple[float, float, float]:
        p = self.params
        return p.periods * p.wavelength, p.width, p.resolution

    def build_grid(self) -> HeightGrid:
        p = self.params
        k = 2.0 * math.pi / p.wavelength
        half = 0.5 * p.periods * p.wavelength
        unit = HeightGrid.from_function(
            lambda gx, gy: 1.0 - np.cos(k * (gx + half)), -half, half, -0.5 * p.width, 0.5 * p.width, p.resolution
        )
        self._amplitude = math.tan(math.radians(p.max_incline_deg)) / max_facet_slope(unit)
        return HeightGrid(unit.z * self._amplitude, unit.x0, unit.y0, unit.dx)

    def spawn_points(self) -> np.ndarray:
        p = self.params
        x = -0.5 * p.periods * p.wavelength - 0.5 * max(p.approach, 0.6)
        ys = np.array([-0.375, -0.125, 0.125, 0.375]) * p.width
        return self._with_ground_z(np.column_stack([np.full(4, x), ys]))
