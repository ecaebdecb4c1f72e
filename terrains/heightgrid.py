"""A regular grid of ground heights: the one representation behind every heightfield terrain.

Convention (checked against Newton 1.8's ``Heightfield`` / ``add_shape_heightfield`` and the
MuJoCo it exports to, by dropping spheres on an asymmetric field in ``tests/test_terrains.py``):

- ``z[r, c]`` is the height at ``x = x0 + c * dx``, ``y = y0 + r * dx``: **rows run along y,
  columns along x**, row 0 at the lowest y.
- A Newton ``Heightfield(data=z, nrow, ncol, hx, hy, min_z, max_z)`` spans ``[-hx, hx] x [-hy, hy]``
  around its shape origin, so ``hx = (ncol - 1) dx / 2`` and the shape sits at the grid centre.
  With ``min_z = z.min()`` and ``max_z = z.max()`` the world height is exactly ``z`` (Newton stores
  ``(z - min_z) / (max_z - min_z)`` and MuJoCo rebuilds it; the geom is shifted by ``min_z``).
- Each cell is split into two triangles along the diagonal from ``(r, c)`` to ``(r + 1, c + 1)``,
  as MuJoCo's heightfield collision (``mjc_ConvexHField``, and MuJoCo Warp's port of it) builds its
  prisms: it walks each row as a triangle strip ``(c, r+1), (c, r), (c+1, r+1), (c+1, r), ...``.
  :meth:`sample` and :meth:`surface_mesh` use the same split, so what we plot and export is what the
  robot touches (checked by probing MuJoCo's contact distance over a twisted cell in
  ``tests/test_terrain_sim.py``).
- The solid reaches ``HFIELD_BASE`` (0.1 m) below ``min_z`` in MuJoCo (Newton's default base is
  0.1 mm, through which MuJoCo pushed feet down: see ``HFIELD_BASE``); every heightfield course
  also gets a ground plane at z = 0, the ground beyond the grid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from .base import GROUND_COLOR, Terrain, colored, concatenate, ground_plate

if TYPE_CHECKING:
    import newton


@dataclass
class HeightGrid:
    """Heights on a square-celled grid.

    Attributes:
        z: heights [m]; rows along y, columns along x. Shape: (nrow, ncol).
        x0: x of column 0 [m].
        y0: y of row 0 [m].
        dx: grid spacing in x and y [m].
    """

    z: np.ndarray
    x0: float
    y0: float
    dx: float

    @classmethod
    def from_function(cls, fn, xmin: float, xmax: float, ymin: float, ymax: float, dx: float) -> HeightGrid:
        """Sample ``fn(X, Y) -> Z`` (arrays of shape (nrow, ncol)) on a grid covering the rectangle."""
        ncol = max(2, int(round((xmax - xmin) / dx)) + 1)
        nrow = max(2, int(round((ymax - ymin) / dx)) + 1)
        xs = xmin + dx * np.arange(ncol)
        ys = ymin + dx * np.arange(nrow)
        gx, gy = np.meshgrid(xs, ys)  # (nrow, ncol)
        return cls(np.asarray(fn(gx, gy), dtype=np.float64), float(xmin), float(ymin), float(dx))

    @property
    def nrow(self) -> int:
        return int(self.z.shape[0])

    @property
    def ncol(self) -> int:
        return int(self.z.shape[1])

    @property
    def x1(self) -> float:
        """x of the last column [m]."""
        return self.x0 + (self.ncol - 1) * self.dx

    @property
    def y1(self) -> float:
        """y of the last row [m]."""
        return self.y0 + (self.nrow - 1) * self.dx

    @property
    def center(self) -> tuple[float, float]:
        return 0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1)

    def bounds(self) -> tuple[float, float, float, float]:
        return self.x0, self.x1, self.y0, self.y1

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Whether each point lies over the grid. Shape: (M, 2) -> (M,) bool."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        eps = 1e-9
        return (
            (xy[:, 0] >= self.x0 - eps)
            & (xy[:, 0] <= self.x1 + eps)
            & (xy[:, 1] >= self.y0 - eps)
            & (xy[:, 1] <= self.y1 + eps)
        )

    def sample(self, xy: np.ndarray) -> np.ndarray:
        """Height of the triangulated surface (MuJoCo's split) at each point; clamped to the grid.

        Args:
            xy: planar points [m]. Shape: (M, 2).
        Returns:
            heights [m]. Shape: (M,).
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        u = np.clip((xy[:, 0] - self.x0) / self.dx, 0.0, self.ncol - 1)
        v = np.clip((xy[:, 1] - self.y0) / self.dx, 0.0, self.nrow - 1)
        c = np.minimum(np.floor(u).astype(np.int64), self.ncol - 2)
        r = np.minimum(np.floor(v).astype(np.int64), self.nrow - 2)
        fu, fv = u - c, v - r
        z00 = self.z[r, c]
        z10 = self.z[r, c + 1]  # +x
        z01 = self.z[r + 1, c]  # +y
        z11 = self.z[r + 1, c + 1]
        # diagonal (r, c)-(r + 1, c + 1): triangle (v00, v10, v11) below it, (v00, v11, v01) above
        below = fu >= fv
        z_below = z00 + fu * (z10 - z00) + fv * (z11 - z10)
        z_above = z00 + fu * (z11 - z01) + fv * (z01 - z00)
        return np.where(below, z_below, z_above)

    # -- meshes ---------------------------------------------------------------------------
    def _vertices(self, z: np.ndarray) -> np.ndarray:
        xs = self.x0 + self.dx * np.arange(self.ncol)
        ys = self.y0 + self.dx * np.arange(self.nrow)
        gx, gy = np.meshgrid(xs, ys)
        return np.column_stack([gx.ravel(), gy.ravel(), z.ravel()])

    def _surface_faces(self) -> np.ndarray:
        idx = np.arange(self.nrow * self.ncol).reshape(self.nrow, self.ncol)
        v00 = idx[:-1, :-1].ravel()
        v10 = idx[:-1, 1:].ravel()  # +x
        v01 = idx[1:, :-1].ravel()  # +y
        v11 = idx[1:, 1:].ravel()
        # MuJoCo's split along (r, c)-(r + 1, c + 1), counter-clockwise seen from above
        below = np.column_stack([v00, v10, v11])
        above = np.column_stack([v00, v11, v01])
        return np.vstack([below, above])

    def surface_mesh(self, rgba=GROUND_COLOR) -> trimesh.Trimesh:
        """The top surface only, triangulated as MuJoCo collides with it (normals up)."""
        m = trimesh.Trimesh(self._vertices(self.z), self._surface_faces(), process=False)
        return colored(m, rgba)

    def solid_mesh(self, base_z: float, rgba=GROUND_COLOR) -> trimesh.Trimesh:
        """A closed (watertight) solid: the surface, vertical skirts down to ``base_z`` and a bottom."""
        if base_z >= float(self.z.min()):
            base_z = float(self.z.min()) - 1e-3
        nrow, ncol = self.nrow, self.ncol
        top = self._vertices(self.z)
        idx = np.arange(nrow * ncol).reshape(nrow, ncol)
        # boundary ring, counter-clockwise seen from above
        ring = np.concatenate([idx[0, :], idx[1:, -1], idx[-1, -2::-1], idx[-2:0:-1, 0]])
        n_top, n_ring = len(top), len(ring)
        bottom = top[ring].copy()
        bottom[:, 2] = base_z
        centre = np.array([[0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1), base_z]])
        verts = np.vstack([top, bottom, centre])
        a = ring
        b = np.roll(ring, -1)
        a_ = n_top + np.arange(n_ring)
        b_ = np.roll(a_, -1)
        skirt = np.vstack([np.column_stack([a, a_, b_]), np.column_stack([a, b_, b])])
        c_id = n_top + n_ring
        fan = np.column_stack([np.full(n_ring, c_id), b_, a_])
        faces = np.vstack([self._surface_faces(), skirt, fan])
        return colored(trimesh.Trimesh(verts, faces, process=False), rgba)

    # -- Newton ---------------------------------------------------------------------------
    def to_newton(self) -> tuple[newton.Heightfield, tuple[float, float, float]]:
        """The Newton heightfield and the world position of its shape origin (grid centre, z = 0)."""
        import newton

        z = self.z.astype(np.float32)
        hf = newton.Heightfield(
            data=z,
            nrow=self.nrow,
            ncol=self.ncol,
            hx=0.5 * (self.ncol - 1) * self.dx,
            hy=0.5 * (self.nrow - 1) * self.dx,
            min_z=float(z.min()),
            max_z=float(z.max()),
        )
        cx, cy = self.center
        return hf, (cx, cy, 0.0)

    def add_to(self, builder: newton.ModelBuilder, label: str, cfg=None) -> int:
        """Add this grid as a static heightfield shape (``body=-1``); returns the shape index.

        The shape's contact ``gap`` is 0 unless ``cfg`` says otherwise. MuJoCo tests a geom against
        every heightfield prism under its box grown by the pair's summed gaps, and keeps at most 50
        (``mjMAXCONPAIR``), in row order: with Newton's default gap (0.1 m on both shapes) a 2 cm
        foot on a 5 cm grid meets ~160 prisms, the ones under it are dropped and it falls through.
        """
        import warp as wp

        if cfg is None:
            cfg = builder.default_shape_cfg.copy()
            cfg.gap = 0.0
        hf, pos = self.to_newton()
        extra = {"mujoco:hfield_base": HFIELD_BASE} if "mujoco:hfield_base" in builder.custom_attributes else None
        return builder.add_shape_heightfield(
            xform=wp.transform(wp.vec3(*pos), wp.quat_identity()), heightfield=hf, cfg=cfg, label=label,
            custom_attributes=extra,
        )


HFIELD_BASE = 0.1
"""Depth of every heightfield's solid below its lowest point in MuJoCo [m] (``mujoco:hfield_base``;
Newton's default is 0.1 mm). MuJoCo C collides a foot with the prisms' bottom faces too: on a
0.1 mm base a foot pressed into the soft contact near a heightfield's lowest point was pushed down
through the bottom face while the ground plane pushed it up, and the A1 was thrown into the air
where the sinusoid's waves begin (tests/test_mujoco_c.py)."""


class HeightfieldTerrain(Terrain):
    """A course whose ground is one heightfield over a ground plane at z = 0.

    Subclasses implement :meth:`build_grid`; the grid is built once and cached. Outside the grid the
    ground is the plane (height 0). ``add_static`` adds the plane (the backstop under the
    heightfield, and the ground beyond it) and the heightfield.
    """

    course_margin: float = 0.0
    """Flat ground shown around the grid in :meth:`mesh` and plots [m]; 0 = the grid is the course."""
    base_z: float = -0.02
    """Bottom of the exported solid [m]."""

    def build_grid(self) -> HeightGrid:
        raise NotImplementedError

    def grid_extent(self) -> tuple[float, float, float]:
        """(length in x, width in y, spacing) of the grid [m], known before it is built. Default:
        the ``size_x``, ``size_y`` and ``resolution`` parameters."""
        p = self.params
        return p.size_x, p.size_y, p.resolution

    def check_size(self) -> None:
        """Refuse, before sampling it, a grid that would not fit in memory (a fine ``resolution``)."""
        from kresl_warp import checks

        lx, ly, dx = self.grid_extent()
        points = (lx / dx + 1.0) * (ly / dx + 1.0)
        checks.memory(f"the {self.name} heightfield ({points:.3g} grid points at resolution {dx:g} m)",
                      points * checks.GRID_BYTES_PER_POINT)

    @property
    def grid(self) -> HeightGrid:
        """The cached :class:`HeightGrid` of this course."""
        g = getattr(self, "_grid", None)
        if g is None:
            g = self._grid = self.build_grid()
        return g

    def bounds(self) -> tuple[float, float, float, float]:
        x0, x1, y0, y1 = self.grid.bounds()
        m = self.course_margin
        return x0 - m, x1 + m, y0 - m, y1 + m

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.where(self.grid.contains(xy), self.grid.sample(xy), 0.0)

    def mesh(self) -> trimesh.Trimesh:
        solid = self.grid.solid_mesh(self.base_z)
        if self.course_margin <= 0.0:
            return solid
        return concatenate([ground_plate(self.bounds(), thickness=-self.base_z), solid])

    def add_features(self, builder: newton.ModelBuilder) -> None:
        self.grid.add_to(builder, label=f"{self.name}_heightfield")
