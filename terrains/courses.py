"""Several courses side by side in one world: how ``kresl eval`` runs every terrain at once.

On a GPU an evaluation world of a few dozen robots is bound by kernel-launch latency, not by the
number of robots: one world holding every course costs about as much per control step as one
holding a single course. :class:`CourseSet` lays the courses out in a row along x, each shifted by
its own ``origin`` so that the planar region a course's robots can reach (``reach``: its bounds, or
the extent of its evaluation plan) keeps ``gap`` metres from the next one's. One ground plane
serves them all; each course adds its static features (:meth:`Terrain.add_features`) and moving
parts (:meth:`Terrain.add_bodies`) through a sub-builder merged in at its origin, so every world
holds the seesaw plank and the tabletop plate, and each robot only ever meets the course it walks
on. Coordinates in and out of a course convert with :meth:`CourseSet.origin`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from .base import Terrain, concatenate, require_positive

if TYPE_CHECKING:
    import newton


@dataclass
class CourseSetParams:
    """Layout of a :class:`CourseSet`."""

    gap: float = 6.0
    """Clear distance between the reach of neighbouring courses [m]."""


Bounds = tuple[float, float, float, float]


class CourseSet(Terrain):
    name = "courses"
    summary = "several courses side by side along x in one world (kresl eval on a GPU)"
    Params = CourseSetParams

    def __init__(self, courses: dict[str, Terrain], reach: dict[str, Bounds] | None = None, params=None):
        """``courses``: name -> terrain object (in its own frame); ``reach``: name -> the planar
        region ``(xmin, xmax, ymin, ymax)`` its robots may cover, in the course's frame (default:
        its bounds)."""
        super().__init__(params)
        if not courses:
            raise ValueError("a CourseSet needs at least one course")
        self.courses = dict(courses)
        reach = dict(reach or {})
        self._origins: dict[str, np.ndarray] = {}
        self._slots: list[tuple[float, float, str]] = []  # (x from, x to, name) in the world frame
        x = 0.0
        for i, (name, t) in enumerate(self.courses.items()):
            own = t.bounds()
            r = reach.get(name, own)
            b = (min(r[0], own[0]), max(r[1], own[1]), min(r[2], own[2]), max(r[3], own[3]))
            ox = x - b[0] if i else 0.0
            self._origins[name] = np.array([ox, 0.0])
            self._slots.append((ox + b[0], ox + b[1], name))
            x = ox + b[1] + self.params.gap

    def validate(self) -> None:
        require_positive(self.params, "gap")

    def origin(self, name: str) -> np.ndarray:
        """Where course ``name``'s frame origin lies in the world [m]. Shape: (2,)."""
        return self._origins[name].copy()

    def course_of(self, xy: np.ndarray) -> np.ndarray:
        """Index (in ``courses`` order) of the course whose slot along x holds each point; the
        border between two slots is the middle of their gap. Shape: (M, 2) -> (M,), int."""
        x = np.asarray(xy, dtype=np.float64).reshape(-1, 2)[:, 0]
        borders = [0.5 * (self._slots[k][1] + self._slots[k + 1][0]) for k in range(len(self._slots) - 1)]
        return np.searchsorted(np.asarray(borders), x, side="right")

    # -- terrain interface ---------------------------------------------------------------------
    def bounds(self) -> Bounds:
        bs = [self._shift(t.bounds(), self._origins[n]) for n, t in self.courses.items()]
        return min(b[0] for b in bs), max(b[1] for b in bs), min(b[2] for b in bs), max(b[3] for b in bs)

    def mesh(self) -> trimesh.Trimesh:
        parts = []
        for name, t in self.courses.items():
            m = t.mesh().copy()
            m.apply_translation([*self._origins[name], 0.0])
            parts.append(m)
        return concatenate(parts)

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        which = self.course_of(xy)
        h = np.zeros(len(xy))
        for k, (name, t) in enumerate(self.courses.items()):
            sel = which == k
            if sel.any():
                h[sel] = t.height_at(xy[sel] - self._origins[name])
        return h

    def spawn_points(self) -> np.ndarray:
        pts = [np.asarray(t.spawn_points(), dtype=np.float64).reshape(-1, 3) + [*self._origins[n], 0.0]
               for n, t in self.courses.items()]
        return np.concatenate(pts)

    def add_features(self, builder: newton.ModelBuilder) -> None:
        for name, t in self.courses.items():
            self._merge(builder, name, t.add_features)

    def add_bodies(self, builder: newton.ModelBuilder) -> None:
        for name, t in self.courses.items():
            self._merge(builder, name, t.add_bodies)

    # -- helpers -------------------------------------------------------------------------------
    @staticmethod
    def _shift(b: Bounds, o: np.ndarray) -> Bounds:
        return b[0] + o[0], b[1] + o[0], b[2] + o[1], b[3] + o[1]

    def _merge(self, builder: newton.ModelBuilder, name: str, add) -> None:
        """Let ``add`` (a course's ``add_features`` or ``add_bodies``) build into a fresh builder
        with ``builder``'s defaults, and merge that in at the course's origin."""
        import newton
        import warp as wp

        sub = newton.ModelBuilder(up_axis=builder.up_axis, gravity=builder.gravity)
        newton.solvers.SolverMuJoCo.register_custom_attributes(sub)
        sub.default_shape_cfg = builder.default_shape_cfg.copy()
        sub.rigid_gap = builder.rigid_gap
        add(sub)
        if sub.shape_count == 0 and sub.body_count == 0:
            return
        o = self._origins[name]
        builder.add_builder(sub, xform=wp.transform(wp.vec3(float(o[0]), float(o[1]), 0.0), wp.quat_identity()),
                            label_prefix=name)
