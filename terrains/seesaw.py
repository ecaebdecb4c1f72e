"""Seesaw: a plank on a hinge fixed to the world, tilting at most +-6 deg (the hinge's joint limit).

The hinge runs along y through the plank's centre; positive joint angles lower the +x end. The
plank starts at its limit with the -x end down, where the robots start: they walk up the 6 deg
incline, past the hinge the plank tips, and they walk down the other side. The hinge height puts
the low end ``clearance`` above the ground at the limit, so the limit (not the ground) stops it;
the fulcrum under the hinge is for looks only (no collision).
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
    BadInput,
    Terrain,
    box_mesh,
    box_top_height,
    limit_gains,
    concatenate,
    ground_plate,
    prism_mesh,
    require_positive,
    require_range,
    rot_y,
    static_cfg,
)

if TYPE_CHECKING:
    import newton


@dataclass
class SeesawParams:
    """Seesaw course (evaluation terrain B)."""

    max_tilt_deg: float = 6.0
    """Hinge limit: the plank tilts within +-max_tilt_deg [deg] (paper: 6)."""
    rest_tilt_deg: float = 6.0
    """Initial tilt [deg], the -x end down (0 = level); at most max_tilt_deg."""
    length: float = 3.0
    """Plank length along x [m]."""
    width: float = 1.0
    """Plank width along y [m]."""
    thickness: float = 0.04
    """Plank thickness [m]."""
    mass: float = 20.0
    """Plank mass [kg]."""
    damping: float = 5.0
    """Hinge damping [N m s / rad]."""
    limit_timeconst: float = 0.02
    """Time constant of the joint-limit stop in MuJoCo [s], critically damped (MuJoCo's default
    stop; see :func:`base.limit_gains`)."""
    clearance: float = 0.005
    """Gap between the low end and the ground at the limit [m]."""
    approach: float = 2.0
    """Flat ground around the seesaw in plots and exports [m]."""


class Seesaw(Terrain):
    name = "seesaw"
    summary = "plank on a hinge fixed to the world, tilting +-6 deg (joint limit)"
    Params = SeesawParams

    def validate(self) -> None:
        p = self.params
        require_range(p, "max_tilt_deg", 0.1, 45.0)
        require_positive(p, "length", "width", "thickness", "mass", "limit_timeconst")
        require_range(p, "damping", 0.0, 1e6)
        require_range(p, "clearance", 0.0, 1.0)
        require_range(p, "approach", 0.0, 1e3)
        if abs(p.rest_tilt_deg) > p.max_tilt_deg:
            raise BadInput(f"|rest_tilt_deg| ({p.rest_tilt_deg}) must be <= max_tilt_deg ({p.max_tilt_deg})")

    # -- geometry -------------------------------------------------------------------------
    @property
    def pivot(self) -> np.ndarray:
        """Hinge position = plank centre [m]. Shape: (3,)."""
        p = self.params
        t = math.radians(p.max_tilt_deg)
        h = 0.5 * p.length * math.sin(t) + 0.5 * p.thickness * math.cos(t) + p.clearance
        return np.array([0.0, 0.0, h])

    @property
    def half_extents(self) -> np.ndarray:
        p = self.params
        return 0.5 * np.array([p.length, p.width, p.thickness])

    @property
    def rest_angle(self) -> float:
        """Initial hinge angle [rad] (negative: the -x end is down)."""
        return -math.radians(self.params.rest_tilt_deg)

    @property
    def limit(self) -> float:
        """Hinge limit [rad]; the joint range is [-limit, limit]."""
        return math.radians(self.params.max_tilt_deg)

    def bounds(self) -> tuple[float, float, float, float]:
        p = self.params
        hx = 0.5 * p.length + p.approach
        hy = 0.5 * p.width + p.approach
        return -hx, hx, -hy, hy

    def mesh(self) -> trimesh.Trimesh:
        p = self.params
        c = self.pivot
        plank = box_mesh(c, self.half_extents, rot_y(self.rest_angle), rgba=PART_COLOR)
        fulcrum = prism_mesh(0.15, 0.5 * p.width, c[2] - 0.5 * p.thickness, rgba=SUPPORT_COLOR)
        return concatenate([ground_plate(self.bounds()), fulcrum, plank])

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        top = box_top_height(xy, self.pivot, self.half_extents, rot_y(self.rest_angle))
        return np.maximum(top, 0.0)

    # -- Newton ---------------------------------------------------------------------------
    def add_features(self, builder: newton.ModelBuilder) -> None:
        import warp as wp

        h = 0.5 * (self.pivot[2] - 0.5 * self.params.thickness) - 0.005
        builder.add_shape_box(
            body=-1,
            xform=wp.transform(wp.vec3(0.0, 0.0, h), wp.quat_identity()),
            hx=0.05,
            hy=0.5 * self.params.width,
            hz=h,
            cfg=static_cfg(builder, collide=False),
            color=tuple(c / 255.0 for c in SUPPORT_COLOR[:3]),
            label="seesaw_fulcrum",
        )

    def add_bodies(self, builder: newton.ModelBuilder) -> None:
        import warp as wp

        p = self.params
        c = wp.vec3(*self.pivot)
        q0 = self.rest_angle
        hx, hy, hz = (float(v) for v in self.half_extents)
        body = builder.add_link(
            xform=wp.transform(c, wp.quat_from_axis_angle(wp.vec3(0.0, 1.0, 0.0), q0)), label="seesaw_plank"
        )
        builder.add_shape_box(
            body,
            hx=hx,
            hy=hy,
            hz=hz,
            cfg=static_cfg(builder, density=p.mass / (8.0 * hx * hy * hz)),
            color=tuple(v / 255.0 for v in PART_COLOR[:3]),
            label="seesaw_plank_box",
        )
        ke, kd = limit_gains(p.mass * (p.length**2 + p.thickness**2) / 12.0, p.limit_timeconst)
        j = builder.add_joint_revolute(
            parent=-1,
            child=body,
            parent_xform=wp.transform(c, wp.quat_identity()),
            child_xform=wp.transform_identity(),
            axis=(0.0, 1.0, 0.0),
            limit_lower=-self.limit,
            limit_upper=self.limit,
            limit_ke=ke,
            limit_kd=kd,
            damping=p.damping,
            label="seesaw_hinge",
        )
        builder.add_articulation([j], label="seesaw")
        builder.joint_q[builder.joint_q_start[j]] = q0

    def spawn_points(self) -> np.ndarray:
        p = self.params
        x_end = -0.5 * p.length * math.cos(self.limit)
        y = 0.25 * p.width
        xy = np.array([[x_end - 0.6, -y], [x_end - 0.6, y], [x_end - 1.2, -y], [x_end - 1.2, y]])
        return self._with_ground_z(xy)
