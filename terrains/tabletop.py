"""Tabletop: a square plate on a pivot, tilting at most 5 deg in any direction.

Newton's MuJoCo export leaves ball joints unlimited (``limited=False``, Newton 1.8), so the pivot
is a two-axis joint instead (a D6 with angular axes x then y, exported as two MuJoCo hinges), each
limited to +-5 deg. Along x and y the joint limits stop the plate at 5 deg. A diagonal tilt could
reach ~7 deg on the joints, but the pivot height puts the plate's edge only ``clearance`` above the
ground at 5 deg, so a corner touches the ground first (at ~3.7 deg on the diagonal): the plate
never tilts more than 5 deg in any direction. The plate starts level; robots start on it, half way
from the centre to each edge (on a 4 m plate they walk about 20 cm above the ground).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from .base import (
    PART_COLOR,
    SUPPORT_COLOR,
    Terrain,
    box_mesh,
    box_top_height,
    limit_gains,
    concatenate,
    ground_plate,
    require_positive,
    require_range,
    static_cfg,
)

if TYPE_CHECKING:
    import newton


@dataclass
class TabletopParams:
    """Tabletop course (evaluation terrain A)."""

    max_tilt_deg: float = 5.0
    """Largest tilt of the plate [deg] (paper: 5)."""
    size: float = 4.0
    """Side of the square plate [m]."""
    thickness: float = 0.04
    """Plate thickness [m]."""
    mass: float = 40.0
    """Plate mass [kg]."""
    damping: float = 10.0
    """Pivot damping per axis [N m s / rad]."""
    limit_timeconst: float = 0.02
    """Time constant of the joint-limit stop in MuJoCo [s], critically damped (MuJoCo's default
    stop; see :func:`base.limit_gains`)."""
    clearance: float = 0.005
    """Gap between the low edge and the ground at the limit [m]."""
    approach: float = 2.0
    """Flat ground around the plate in plots and exports [m]."""


class Tabletop(Terrain):
    name = "tabletop"
    summary = "plate on a pivot, tilting at most 5 deg in any direction (joint limits)"
    Params = TabletopParams

    def validate(self) -> None:
        p = self.params
        require_range(p, "max_tilt_deg", 0.1, 45.0)
        require_positive(p, "size", "thickness", "mass", "limit_timeconst")
        require_range(p, "damping", 0.0, 1e6)
        require_range(p, "clearance", 0.0, 1.0)
        require_range(p, "approach", 0.0, 1e3)

    @property
    def pivot(self) -> np.ndarray:
        """Pivot position = plate centre [m]. Shape: (3,)."""
        p = self.params
        t = math.radians(p.max_tilt_deg)
        h = 0.5 * p.size * math.sin(t) + 0.5 * p.thickness * math.cos(t) + p.clearance
        return np.array([0.0, 0.0, h])

    @property
    def half_extents(self) -> np.ndarray:
        p = self.params
        return 0.5 * np.array([p.size, p.size, p.thickness])

    @property
    def limit(self) -> float:
        """Limit of each pivot axis [rad]; each range is [-limit, limit]."""
        return math.radians(self.params.max_tilt_deg)

    def bounds(self) -> tuple[float, float, float, float]:
        h = 0.5 * self.params.size + self.params.approach
        return -h, h, -h, h

    def mesh(self) -> trimesh.Trimesh:
        c = self.pivot
        plate = box_mesh(c, self.half_extents, rgba=PART_COLOR)
        post_h = 0.5 * (c[2] - 0.5 * self.params.thickness)
        post = box_mesh((0.0, 0.0, post_h), (0.05, 0.05, post_h), rgba=SUPPORT_COLOR)
        return concatenate([ground_plate(self.bounds()), post, plate])

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        return np.maximum(box_top_height(xy, self.pivot, self.half_extents, np.eye(3)), 0.0)

    def add_features(self, builder: newton.ModelBuilder) -> None:
        import warp as wp

        h = 0.5 * (self.pivot[2] - 0.5 * self.params.thickness) - 0.005
        builder.add_shape_box(
            body=-1,
            xform=wp.transform(wp.vec3(0.0, 0.0, h), wp.quat_identity()),
            hx=0.05,
            hy=0.05,
            hz=h,
            cfg=static_cfg(builder, collide=False),
            color=tuple(v / 255.0 for v in SUPPORT_COLOR[:3]),
            label="tabletop_post",
        )

    def add_bodies(self, builder: newton.ModelBuilder) -> None:
        import newton
        import warp as wp

        p = self.params
        c = wp.vec3(*self.pivot)
        hx, hy, hz = (float(v) for v in self.half_extents)
        body = builder.add_link(xform=wp.transform(c, wp.quat_identity()), label="tabletop_plate")
        builder.add_shape_box(
            body,
            hx=hx,
            hy=hy,
            hz=hz,
            cfg=static_cfg(builder, density=p.mass / (8.0 * hx * hy * hz)),
            color=tuple(v / 255.0 for v in PART_COLOR[:3]),
            label="tabletop_plate_box",
        )
        ke, kd = limit_gains(p.mass * (p.size**2 + p.thickness**2) / 12.0, p.limit_timeconst)
        axes = [
            newton.ModelBuilder.JointDofConfig(
                axis=axis,
                limit_lower=-self.limit,
                limit_upper=self.limit,
                limit_ke=ke,
                limit_kd=kd,
                damping=p.damping,
            )
            for axis in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
        ]
        j = builder.add_joint_d6(
            parent=-1,
            child=body,
            angular_axes=axes,
            parent_xform=wp.transform(c, wp.quat_identity()),
            child_xform=wp.transform_identity(),
            label="tabletop_pivot",
        )
        builder.add_articulation([j], label="tabletop")

    def spawn_points(self) -> np.ndarray:
        q = 0.25 * self.params.size
        return self._with_ground_z(np.array([[-q, 0.0], [q, 0.0], [0.0, -q], [0.0, q]]))
