"""Flat ground: Newton's ground plane (data collection, push sweep)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from .base import Terrain, ground_plate, require_positive

if TYPE_CHECKING:
    import newton


@dataclass
class FlatParams:
    """Flat ground; only the shown/exported patch has a size (the plane is infinite)."""

    size: float = 20.0
    """Side of the square patch in :meth:`Flat.mesh` and plots [m]."""
    spawn_radius: float = 1.0
    """Distance of the four spawn points from the origin [m]."""


class Flat(Terrain):
    name = "flat"
    summary = "flat ground plane"
    Params = FlatParams

    def validate(self) -> None:
        require_positive(self.params, "size", "spawn_radius")

    def bounds(self) -> tuple[float, float, float, float]:
        h = 0.5 * self.params.size
        return -h, h, -h, h

    def mesh(self) -> trimesh.Trimesh:
        return ground_plate(self.bounds())

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        return np.zeros(np.asarray(xy).reshape(-1, 2).shape[0])

    def spawn_points(self) -> np.ndarray:
        r = self.params.spawn_radius
        xy = np.array([[-r, -r], [-r, r], [r, -r], [r, r]]) / np.sqrt(2.0)
        return self._with_ground_z(xy)
