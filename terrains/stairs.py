"""Stairs on flat ground: a flight up, a landing, and a flight down, 4 cm steps (paper).

Built from Newton boxes (exact contact, vertical risers), stacked one per level: level i
(i = 1..steps) is a slab from z = (i-1) rise to i rise, spanning the landing plus (steps - i) runs
on each side, so each visible tread is one ``run`` deep. Walking along +x climbs, then descends.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from .base import Terrain, box_mesh, concatenate, ground_plate, require_positive, require_range

if TYPE_CHECKING:
    import newton


@dataclass
class StairsParams:
    """Stairs course (evaluation terrain D)."""

    rise: float = 0.04
    """Step height [m] (paper: 4 cm)."""
    run: float = 0.3
    """Tread depth [m]."""
    steps: int = 5
    """Steps up (the same number lead down)."""
    landing: float = 1.0
    """Depth of the top landing [m]."""
    width: float = 3.0
    """Stair width in y [m]."""
    approach: float = 2.0
    """Flat ground before and after the flight, in plots and exports [m]."""


class Stairs(Terrain):
    name = "stairs"
    summary = "a flight of stairs up and down, 4 cm steps (rise and run configurable)"
    Params = StairsParams

    def validate(self) -> None:
        p = self.params
        require_positive(p, "rise", "run", "steps", "landing", "width")
        require_range(p, "approach", 0.0, 1e3)

    def boxes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """One ``(centre, half_extents)`` per level, lowest first [m]. Shapes: (3,), (3,)."""
        p = self.params
        out = []
        for i in range(1, p.steps + 1):
            half_x = 0.5 * p.landing + (p.steps - i) * p.run
            out.append(
                (np.array([0.0, 0.0, (i - 0.5) * p.rise]), np.array([half_x, 0.5 * p.width, 0.5 * p.rise]))
            )
        return out

    @property
    def half_length(self) -> float:
        """Half the flight's footprint along x [m]."""
        p = self.params
        return 0.5 * p.landing + (p.steps - 1) * p.run

    def bounds(self) -> tuple[float, float, float, float]:
        p = self.params
        hx = self.half_length + p.approach
        hy = 0.5 * p.width + p.approach
        return -hx, hx, -hy, hy

    def mesh(self) -> trimesh.Trimesh:
        return concatenate([ground_plate(self.bounds())] + [box_mesh(c, h) for c, h in self.boxes()])

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        z = np.zeros(len(xy))
        for c, h in self.boxes():
            inside = (np.abs(xy[:, 0] - c[0]) <= h[0]) & (np.abs(xy[:, 1] - c[1]) <= h[1])
            z = np.where(inside, np.maximum(z, c[2] + h[2]), z)
        return z

    def add_features(self, builder: newton.ModelBuilder) -> None:
        import warp as wp

        for i, (c, h) in enumerate(self.boxes()):
            builder.add_shape_box(
                body=-1,
                xform=wp.transform(wp.vec3(*c), wp.quat_identity()),
                hx=float(h[0]),
                hy=float(h[1]),
                hz=float(h[2]),
                label=f"stairs_step_{i + 1}",
            )

    def spawn_points(self) -> np.ndarray:
        p = self.params
        x = -self.half_length - 0.5 * max(p.approach, 0.6)
        ys = np.array([-0.375, -0.125, 0.125, 0.375]) * p.width
        return self._with_ground_z(np.column_stack([np.full(4, x), ys]))
