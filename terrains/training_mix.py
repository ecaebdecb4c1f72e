"""The training ground: square tiles of bumps (75%) and Perlin (25%) in one global heightfield.

All worlds share one static heightfield (world -1), so giving an env a new terrain is only a
matter of where its robot is reset: :meth:`TrainingMix.tile_origins` draws a tile per env (bumps
with probability ``bumps_fraction``, else Perlin) and returns its centre, with no rebuild and no
Python loop over envs. Bump cells and the Perlin lattice are laid out over the whole ground and
each tile shows the kind it was dealt. Each bumps tile draws its own perturbation range
r ~ U[3, 4.5] cm (cells U[0, r]), as the paper draws one per episode. Perlin tiles fade to the
ground level (0) over ``edge_blend`` metres inside their border, so where tiles meet there is a
step of at most one bump (<= 4.5 cm), never a Perlin hill's flank. Keep targets inside the tile
(``tile_size / 2`` from the centre) to stay on one kind of terrain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import BadInput, require_positive, require_range
from .bumps import BumpsParams, bump_heights, validate_bumps
from .heightgrid import HeightfieldTerrain, HeightGrid
from .perlin import PerlinParams, perlin_heights, validate_perlin

BUMPS, PERLIN = 0, 1
"""Tile kinds in :attr:`TrainingMix.tile_kinds`."""


@dataclass
class TrainingMixParams:
    """Training ground (SPEC: 75% height-field bumps, perturbation range in [3, 4.5] cm, 25% Perlin)."""

    tiles_x: int = 8
    """Tiles along x."""
    tiles_y: int = 8
    """Tiles along y."""
    tile_size: float = 8.0
    """Side of one square tile [m]."""
    bumps_fraction: float = 0.75
    """Probability that an episode gets a bumps tile (and the share of bumps tiles)."""
    resolution: float = 0.05
    """Heightfield grid spacing [m]."""
    seed: int = 0
    """Random seed of the tile layout, bump cells and Perlin lattice."""
    bump_perturbation_min: float = BumpsParams.perturbation_min
    """Lower bound of a bumps tile's perturbation range [m]."""
    bump_perturbation_max: float = BumpsParams.perturbation_max
    """Upper bound of a bumps tile's perturbation range [m]."""
    bump_cell_size: float = BumpsParams.cell_size
    """Side of a bump cell [m]."""
    perlin_amplitude: float = PerlinParams.amplitude
    """Perlin height range [0, amplitude] [m]."""
    perlin_scale: float = PerlinParams.scale
    """Perlin coarsest feature size [m]."""
    perlin_octaves: int = PerlinParams.octaves
    """Perlin octaves."""
    perlin_persistence: float = PerlinParams.persistence
    """Perlin weight ratio of successive octaves."""
    edge_blend: float = 1.5
    """Width of the band inside a Perlin tile's border over which it fades to 0 [m]."""


class TrainingMix(HeightfieldTerrain):
    name = "training_mix"
    summary = "training ground: tiles of bumps (75%) and Perlin (25%) in one heightfield"
    Params = TrainingMixParams

    def _bumps(self) -> BumpsParams:
        p = self.params
        return BumpsParams(
            perturbation_min=p.bump_perturbation_min,
            perturbation_max=p.bump_perturbation_max,
            cell_size=p.bump_cell_size,
            resolution=p.resolution,
            size_x=p.tiles_x * p.tile_size,
            size_y=p.tiles_y * p.tile_size,
            seed=p.seed,
        )

    def _perlin(self) -> PerlinParams:
        p = self.params
        return PerlinParams(
            amplitude=p.perlin_amplitude,
            scale=p.perlin_scale,
            octaves=p.perlin_octaves,
            persistence=p.perlin_persistence,
            resolution=p.resolution,
            size_x=p.tiles_x * p.tile_size,
            size_y=p.tiles_y * p.tile_size,
            seed=p.seed,
        )

    def validate(self) -> None:
        p = self.params
        require_positive(p, "tiles_x", "tiles_y", "tile_size")
        require_range(p, "bumps_fraction", 0.0, 1.0)
        require_range(p, "edge_blend", 0.0, 0.5 * p.tile_size)
        if p.tiles_x * p.tiles_y > 4096:
            raise BadInput(f"tiles_x * tiles_y must be <= 4096, got {p.tiles_x * p.tiles_y}")
        validate_bumps(self._bumps())
        validate_perlin(self._perlin())
        cells = (p.tiles_x * p.tile_size / p.resolution) * (p.tiles_y * p.tile_size / p.resolution)
        if cells > 4.0e7:
            raise BadInput(f"the heightfield would have {cells:.3g} cells (max 4e7): coarser resolution or fewer tiles")

    # -- layout ---------------------------------------------------------------------------
    @property
    def tile_kinds(self) -> np.ndarray:
        """Kind of each tile, BUMPS or PERLIN; tile t is at column t % tiles_x, row t // tiles_x.
        Shape: (tiles_y * tiles_x,)."""
        k = getattr(self, "_kinds", None)
        if k is None:
            p = self.params
            n = p.tiles_x * p.tiles_y
            n_bumps = int(round(p.bumps_fraction * n))
            k = np.full(n, PERLIN, dtype=np.int32)
            k[:n_bumps] = BUMPS
            self._kinds = k = np.random.default_rng([p.seed, 1]).permutation(k)
        return k

    @property
    def tile_centres(self) -> np.ndarray:
        """Centre of each tile (x, y, ground z there) [m]. Shape: (tiles_y * tiles_x, 3)."""
        c = getattr(self, "_centres", None)
        if c is None:
            p = self.params
            ix, iy = np.meshgrid(np.arange(p.tiles_x), np.arange(p.tiles_y))
            x = (ix.ravel() + 0.5 - 0.5 * p.tiles_x) * p.tile_size
            y = (iy.ravel() + 0.5 - 0.5 * p.tiles_y) * p.tile_size
            self._centres = c = self._with_ground_z(np.column_stack([x, y]))
        return c

    def sample_tiles(self, num_envs: int, rng: np.random.Generator) -> np.ndarray:
        """Draw a tile per env: bumps with probability ``bumps_fraction``, else Perlin, then a tile
        of that kind uniformly. Shape: (num_envs,) int tile indices."""
        kinds = self.tile_kinds
        want_bumps = rng.random(num_envs) < self.params.bumps_fraction
        out = np.empty(num_envs, dtype=np.int64)
        for kind, mask in ((BUMPS, want_bumps), (PERLIN, ~want_bumps)):
            pool = np.flatnonzero(kinds == kind)
            if len(pool) == 0:  # bumps_fraction 0 or 1 on a small layout
                pool = np.arange(len(kinds))
            out[mask] = pool[rng.integers(0, len(pool), size=int(mask.sum()))]
        return out

    def tile_origins(self, num_envs: int, rng: np.random.Generator) -> np.ndarray:
        """A random tile centre (x, y, ground z) per env [m]. Shape: (num_envs, 3)."""
        return self.tile_centres[self.sample_tiles(num_envs, rng)]

    def tile_of(self, xy: np.ndarray) -> np.ndarray:
        """Index of the tile under each point (clamped to the ground). Shape: (M, 2) -> (M,)."""
        p = self.params
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        ix = np.clip(np.floor(xy[:, 0] / p.tile_size + 0.5 * p.tiles_x), 0, p.tiles_x - 1).astype(np.int64)
        iy = np.clip(np.floor(xy[:, 1] / p.tile_size + 0.5 * p.tiles_y), 0, p.tiles_y - 1).astype(np.int64)
        return iy * p.tiles_x + ix

    # -- ground ---------------------------------------------------------------------------
    def grid_extent(self) -> tuple[float, float, float]:
        p = self.params
        return p.tiles_x * p.tile_size, p.tiles_y * p.tile_size, p.resolution

    def build_grid(self) -> HeightGrid:
        p = self.params
        b, q = self._bumps(), self._perlin()
        hx, hy = 0.5 * b.size_x, 0.5 * b.size_y

        def fn(gx, gy):
            # grid points on a tile border belong to the tile on their +x / +y side
            tile = self.tile_of(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
            top = self.bump_ranges[tile]
            zb = bump_heights(gx, gy, cell_size=b.cell_size, top=top, rng=np.random.default_rng([p.seed, 2]))
            zp = perlin_heights(gx, gy, q, np.random.default_rng([p.seed, 3])) * self._edge_fade(gx, gy)
            return np.where(self.tile_kinds[tile] == BUMPS, zb, zp)

        return HeightGrid.from_function(fn, -hx, hx, -hy, hy, p.resolution)

    @property
    def bump_ranges(self) -> np.ndarray:
        """Perturbation range r [m] of each tile's bumps, U[bump_perturbation_min, _max] (drawn for
        every tile; only bumps tiles use it). Shape: (tiles_y * tiles_x,)."""
        p = self.params
        rng = np.random.default_rng([p.seed, 4])
        return rng.uniform(p.bump_perturbation_min, p.bump_perturbation_max, size=p.tiles_x * p.tiles_y)

    def _edge_fade(self, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
        """1 inside a tile, falling smoothly (smoothstep) to 0 at its border over ``edge_blend``."""
        p = self.params
        if p.edge_blend <= 0.0:
            return np.ones_like(gx)
        half = 0.5 * p.tile_size

        def border_distance(v: np.ndarray, n: int) -> np.ndarray:
            local = np.mod(v + half * n, p.tile_size)  # position inside its tile, [0, tile_size)
            return np.minimum(local, p.tile_size - local)

        d = np.minimum(border_distance(gx, p.tiles_x), border_distance(gy, p.tiles_y))
        t = np.clip(d / p.edge_blend, 0.0, 1.0)
        return t * t * (3.0 - 2.0 * t)

    def spawn_points(self) -> np.ndarray:
        kinds = self.tile_kinds
        picks = list(np.flatnonzero(kinds == BUMPS)[:2]) + list(np.flatnonzero(kinds == PERLIN)[:2])
        picks = (picks + list(range(len(kinds))))[:4]
        return self.tile_centres[np.asarray(picks)]
