"""The terrain interface the simulator uses, plus the geometry helpers every builder shares.

A terrain is a course in the world frame (z up, metres). It gives the simulator two things:

- ``add_static(builder)``: ground shapes shared by all worlds (``body=-1``, world ``-1``), added once
  to the top-level builder outside any world: the ground plane at z = 0, then the course's own
  features (``add_features``: Newton heightfields or boxes). MuJoCo's contact path convex-hulls
  non-convex triangle meshes, so static ground is never a mesh.
- ``add_bodies(builder)``: the moving parts of one world (seesaw plank, tabletop plate) with their
  joints, added to the per-env template builder (the one holding the robot) before ``replicate``.
  Positions are world coordinates, so the simulator must replicate with zero spacing (Newton's
  recommendation anyway; worlds never collide with each other).

and, for viewing and for placing robots, ``mesh()``, ``height_at(xy)`` and ``spawn_points()``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import trimesh

from kresl_warp.errors import BadInput

if TYPE_CHECKING:
    import newton

GROUND_COLOR = (150, 150, 150, 255)
"""Face colour (RGBA, 0-255) of static ground in exported meshes."""
PART_COLOR = (196, 140, 80, 255)
"""Face colour of moving parts (plank, plate) in exported meshes."""
SUPPORT_COLOR = (90, 90, 110, 255)
"""Face colour of visual-only supports (fulcrum, pivot post)."""


class Terrain:
    """Base class: one subclass per terrain, its parameters a dataclass with the paper's defaults.

    Subclasses set ``name``, ``Params`` (the dataclass type) and ``summary`` (one line for
    ``kresl terrain list``), and implement :meth:`mesh`, :meth:`height_at`,
    :meth:`spawn_points` and :meth:`bounds`; :meth:`add_bodies` defaults to nothing.
    """

    name: ClassVar[str] = ""
    """Registry name, e.g. ``"stairs"``."""
    summary: ClassVar[str] = ""
    """One line shown by ``kresl terrain list``."""
    Params: ClassVar[type] = object
    """The parameter dataclass of this terrain."""

    def __init__(self, params=None):
        self.params = self.Params() if params is None else params
        """Typed parameters (a ``Params`` instance); validated on construction."""
        self.validate()
        self.check_size()

    # -- interface -------------------------------------------------------------------------
    def validate(self) -> None:
        """Raise :class:`BadInput` (one line) if a parameter is out of range. Default: no checks."""

    def check_size(self) -> None:
        """Raise :class:`BadInput` if building the course would not fit in memory. Default: fits."""

    def mesh(self) -> trimesh.Trimesh:
        """The whole course in the world frame (z up, metres), moving parts in their rest pose."""
        raise NotImplementedError

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """Ground height under each point, moving parts in their rest pose.

        Args:
            xy: planar points [m]. Shape: (M, 2).
        Returns:
            heights [m]. Shape: (M,).
        """
        raise NotImplementedError

    def add_static(self, builder: newton.ModelBuilder) -> None:
        """Add the static ground (shared by all worlds) to ``builder``, outside any world: the
        ground plane, then :meth:`add_features`."""
        builder.add_ground_plane(label=f"{self.name}_ground")
        self.add_features(builder)

    def add_features(self, builder: newton.ModelBuilder) -> None:
        """Add the course's static shapes other than the ground plane (steps, heightfield,
        supports) to ``builder``. Default: none."""

    def add_bodies(self, builder: newton.ModelBuilder) -> None:
        """Add one world's moving parts and their joints to the template ``builder``. Default: none."""

    def spawn_points(self) -> np.ndarray:
        """Robot start positions (x, y, ground z) for evaluation. Shape: (K, 3)."""
        raise NotImplementedError

    def bounds(self) -> tuple[float, float, float, float]:
        """The course's planar extent ``(xmin, xmax, ymin, ymax)`` [m], for plots."""
        raise NotImplementedError

    # -- helpers ---------------------------------------------------------------------------
    def _with_ground_z(self, xy: np.ndarray) -> np.ndarray:
        """Stack planar points with the ground height under them. Shape: (K, 2) -> (K, 3)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.column_stack([xy, self.height_at(xy)])


# -- parameter checks ---------------------------------------------------------------------------
def require_positive(params, *names: str) -> None:
    """Raise :class:`BadInput` unless every named parameter is > 0."""
    for n in names:
        v = getattr(params, n)
        if not v > 0:
            raise BadInput(f"{n} must be > 0, got {v}")


def require_range(params, name: str, lo: float, hi: float) -> None:
    """Raise :class:`BadInput` unless ``lo <= params.name <= hi``."""
    v = getattr(params, name)
    if not lo <= v <= hi:
        raise BadInput(f"{name} must be in [{lo}, {hi}], got {v}")


# -- mesh helpers -------------------------------------------------------------------------------
def colored(mesh: trimesh.Trimesh, rgba) -> trimesh.Trimesh:
    """Give every face of ``mesh`` one colour (kept by GLB/PLY/OBJ export); returns ``mesh``."""
    mesh.visual.face_colors = np.tile(np.asarray(rgba, dtype=np.uint8), (len(mesh.faces), 1))
    return mesh


def box_mesh(center, half_extents, rotation: np.ndarray | None = None, rgba=GROUND_COLOR) -> trimesh.Trimesh:
    """A box in the world frame.

    Args:
        center: box centre [m]. Shape: (3,).
        half_extents: half sizes along the box axes [m]. Shape: (3,).
        rotation: box-to-world rotation matrix (identity if None). Shape: (3, 3).
    """
    tf = np.eye(4)
    if rotation is not None:
        tf[:3, :3] = rotation
    tf[:3, 3] = center
    return colored(trimesh.creation.box(extents=2.0 * np.asarray(half_extents, float), transform=tf), rgba)


def ground_plate(bounds: tuple[float, float, float, float], thickness: float = 0.02) -> trimesh.Trimesh:
    """A thin slab whose top face is the plane z = 0 over ``bounds`` (what a ground plane looks like)."""
    x0, x1, y0, y1 = bounds
    c = (0.5 * (x0 + x1), 0.5 * (y0 + y1), -0.5 * thickness)
    return box_mesh(c, (0.5 * (x1 - x0), 0.5 * (y1 - y0), 0.5 * thickness))


def rot_x(angle: float) -> np.ndarray:
    """Rotation matrix about x by ``angle`` [rad]. Shape: (3, 3)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    """Rotation matrix about y by ``angle`` [rad]; positive angles lower the +x side. Shape: (3, 3)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def box_top_height(xy: np.ndarray, center, half_extents, rotation: np.ndarray) -> np.ndarray:
    """Height of a (possibly tilted) box's top face above each planar point; ``-inf`` off the box.

    Args:
        xy: planar points [m]. Shape: (M, 2).
        center: box centre [m]. Shape: (3,).
        half_extents: half sizes along the box axes [m]. Shape: (3,).
        rotation: box-to-world rotation (top face normal is its third column). Shape: (3, 3).
    Returns:
        heights [m]. Shape: (M,).
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(rotation, dtype=np.float64)
    hx, hy, hz = (float(h) for h in half_extents)
    n = r[:, 2]
    p0 = np.asarray(center, dtype=np.float64) + hz * n
    # z on the top plane through p0 with normal n, then the hit's box-frame coordinates
    z = p0[2] - (n[0] * (xy[:, 0] - p0[0]) + n[1] * (xy[:, 1] - p0[1])) / n[2]
    hits = np.column_stack([xy, z]) - p0
    local = hits @ r  # rows are r^T (hit - p0)
    inside = (np.abs(local[:, 0]) <= hx + 1e-12) & (np.abs(local[:, 1]) <= hy + 1e-12)
    return np.where(inside, z, -np.inf)


def prism_mesh(x_half: float, y_half: float, height: float, rgba=SUPPORT_COLOR) -> trimesh.Trimesh:
    """A triangular prism standing on z = 0: apex ridge along y at ``height``, base 2*x_half wide."""
    v = np.array(
        [
            [-x_half, -y_half, 0.0],
            [x_half, -y_half, 0.0],
            [0.0, -y_half, height],
            [-x_half, y_half, 0.0],
            [x_half, y_half, 0.0],
            [0.0, y_half, height],
        ]
    )
    f = np.array([[0, 2, 1], [3, 4, 5], [0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [0, 3, 5], [0, 5, 2]])
    m = trimesh.Trimesh(v, f, process=False)
    m.fix_normals()
    return colored(m, rgba)


def concatenate(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Join meshes into one (keeping per-face colours)."""
    return trimesh.util.concatenate(parts)


def static_cfg(builder: newton.ModelBuilder, *, collide: bool = True, density: float | None = None):
    """A copy of the builder's default shape config, optionally visual-only or with a density."""
    cfg = builder.default_shape_cfg.copy()
    if density is not None:
        cfg.density = density
    if not collide:
        cfg.has_shape_collision = False
        cfg.has_particle_collision = False
    return cfg


def limit_gains(inertia: float, timeconst: float, dampratio: float = 1.0, dmax: float = 0.95) -> tuple[float, float]:
    """Joint-limit stiffness and damping (Newton's force-space ``limit_ke``, ``limit_kd``) that give
    MuJoCo the limit ``solref = (timeconst, dampratio)`` on a part of moment of inertia ``inertia``.

    Newton 1.8 turns ``limit_ke``/``limit_kd`` into MuJoCo's ``solref`` scaled by the DOF's inverse
    inertia and ``1 - dmax`` (``update_jnt_solref_from_invweight0_kernel``; ``dmax`` is the second
    entry of the limit ``solimp``, 0.95 by default). This inverts that mapping. Newton's default
    (1e4 N m/rad, 10 N m s/rad) comes out at ``solref`` ~ (0.2, 0.2) for a 40 kg plate: a soft,
    ringing stop that a loaded part overshoots by a degree.

    Args:
        inertia: moment of inertia about the joint axis [kg m^2].
        timeconst: MuJoCo limit time constant [s] (MuJoCo's default 0.02).
        dampratio: MuJoCo limit damping ratio (1 = critical).
        dmax: the limit's ``solimp[1]``.
    Returns:
        ``(limit_ke [N m/rad], limit_kd [N m s/rad])``.
    """
    scale = inertia / (1.0 - dmax)
    ke = scale / (dmax * timeconst * dampratio) ** 2
    kd = scale * 2.0 / (dmax * timeconst)
    return ke, kd
