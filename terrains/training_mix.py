"""The training ground: square tiles of bumps (75%) and Perlin (25%) in one global heightfield,
optionally with a share of *ramps* tiles (planks with a lip and an incline, like the seesaw's).

All worlds share one static heightfield (world -1), so giving an env a new terrain is only a
matter of where its robot is reset: :meth:`TrainingMix.tile_origins` draws a tile per env (bumps
with probability ``bumps_fraction``, else Perlin) and returns its centre, with no rebuild and no
Python loop over envs. Bump cells and the Perlin lattice are laid out over the whole ground and
each tile shows the kind it was dealt. Each bumps tile draws its own perturbation range
r ~ U[3, 4.5] cm (cells U[0, r]), as the paper draws one per episode. Perlin tiles fade to the
ground level (0) over ``edge_blend`` metres inside their border, so where tiles meet there is a
step of at most one bump (<= 4.5 cm), never a Perlin hill's flank. Keep targets inside the tile
(``tile_size / 2`` from the centre) to stay on one kind of terrain.

Ramps tiles (``ramps_fraction`` of all tiles, 0 in the paper's mix) hold ``ramps_per_tile``
planks laid out radially around the tile centre, so a robot walking out from its spawn point
meets a plank end on: each plank rises from a lip of U[ramp_lip_min, ramp_lip_max] at both ends
at a slope of U[0, ramp_slope_max_deg] to its middle (a tent, the seesaw's profile before and
after it tips), with drop-offs along its sides. The evaluation seesaw (a 4.5 cm lip at the foot of
a 6 deg incline, 1 m wide) is the case it teaches: neither a lip nor an incline alone trips the
shipped agent, the two together do (docs/deviations.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import BadInput, require_positive, require_range
from .bumps import BumpsParams, bump_heights, validate_bumps
from .heightgrid import HeightfieldTerrain, HeightGrid
from .perlin import PerlinParams, perlin_heights, validate_perlin

BUMPS, PERLIN, RAMPS = 0, 1, 2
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
    """Share of bumps among the tiles that are not ramps (with ``ramps_fraction`` 0: the
    probability that an episode gets a bumps tile)."""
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
    ramps_fraction: float = 0.0
    """Share of all tiles (and probability per episode) that are ramps tiles; the rest split
    ``bumps_fraction`` : ``1 - bumps_fraction`` between bumps and Perlin (paper: 0)."""
    ramps_per_tile: int = 4
    """Planks on a ramps tile, one per sector around the centre."""
    ramp_length_min: float = 2.0
    """Shortest plank [m]."""
    ramp_length_max: float = 3.0
    """Longest plank [m] (the seesaw's is 3)."""
    ramp_width_min: float = 0.8
    """Narrowest plank [m]."""
    ramp_width_max: float = 1.4
    """Widest plank [m] (the seesaw's is 1)."""
    ramp_lip_min: float = 0.02
    """Lowest lip at a plank end [m]."""
    ramp_lip_max: float = 0.05
    """Highest lip at a plank end [m] (the seesaw's is 4.5 cm)."""
    ramp_slope_max_deg: float = 8.0
    """Steepest incline from an end to the middle [deg] (the seesaw's is 6)."""
    ramp_clear_radius: float = 0.5
    """Planks stay this far from the tile centre (the spawn point) [m]."""


class TrainingMix(HeightfieldTerrain):
    name = "training_mix"
    summary = "training ground: tiles of bumps (75%) and Perlin (25%) in one heightfield (+ ramps tiles)"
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
        require_range(p, "ramps_fraction", 0.0, 1.0)
        require_range(p, "ramps_per_tile", 1, 16)
        require_range(p, "ramp_length_min", 0.1, p.ramp_length_max)
        require_range(p, "ramp_width_min", 0.1, p.ramp_width_max)
        require_range(p, "ramp_lip_min", 0.0, p.ramp_lip_max)
        require_range(p, "ramp_lip_max", 0.0, 0.5)
        require_range(p, "ramp_slope_max_deg", 0.0, 30.0)
        require_range(p, "ramp_clear_radius", 0.0, 0.5 * p.tile_size)
        if p.ramps_fraction > 0.0 and p.ramp_clear_radius + p.ramp_length_max > 0.5 * p.tile_size - p.resolution:
            raise BadInput(f"a {p.ramp_length_max} m plank {p.ramp_clear_radius} m from the centre does not fit a "
                           f"{p.tile_size} m tile: shorter planks (ramp_length_max) or bigger tiles")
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
        """Kind of each tile, BUMPS, PERLIN or RAMPS; tile t is at column t % tiles_x, row
        t // tiles_x. Shape: (tiles_y * tiles_x,)."""
        k = getattr(self, "_kinds", None)
        if k is None:
            p = self.params
            n = p.tiles_x * p.tiles_y
            n_ramps = int(round(p.ramps_fraction * n))
            n_bumps = int(round(p.bumps_fraction * (n - n_ramps)))
            k = np.full(n, PERLIN, dtype=np.int32)
            k[:n_bumps] = BUMPS
            k[n_bumps:n_bumps + n_ramps] = RAMPS
            self._kinds = k = np.random.default_rng([p.seed, 1]).permutation(k)
        return k

    @property
    def tile_centres(self) -> np.ndarray:
        """Centre of each tile (x, y, ground z there) [m]. Shape: (tiles_y * tiles_x, 3)."""
        c = getattr(self, "_centres", None)
        if c is None:
            self._centres = c = self._with_ground_z(self._tile_xy())
        return c

    def _tile_xy(self) -> np.ndarray:
        """Planar centre of each tile [m]. Shape: (tiles_y * tiles_x, 2)."""
        p = self.params
        ix, iy = np.meshgrid(np.arange(p.tiles_x), np.arange(p.tiles_y))
        return np.column_stack([(ix.ravel() + 0.5 - 0.5 * p.tiles_x) * p.tile_size,
                                (iy.ravel() + 0.5 - 0.5 * p.tiles_y) * p.tile_size])

    @property
    def bumps_share(self) -> float:
        """Probability that an episode gets a bumps tile: ``bumps_fraction (1 - ramps_fraction)``."""
        return self.params.bumps_fraction * (1.0 - self.params.ramps_fraction)

    def sample_tiles(self, num_envs: int, rng: np.random.Generator) -> np.ndarray:
        """Draw a tile per env: bumps with probability :attr:`bumps_share`, else one of the other
        tiles (Perlin and ramps) uniformly. Shape: (num_envs,) int tile indices."""
        kinds = self.tile_kinds
        want_bumps = rng.random(num_envs) < self.bumps_share
        out = np.empty(num_envs, dtype=np.int64)
        pools = ((want_bumps, np.flatnonzero(kinds == BUMPS)), (~want_bumps, np.flatnonzero(kinds != BUMPS)))
        for mask, pool in pools:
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
            kind = self.tile_kinds[tile]
            z = np.where(kind == BUMPS, zb, zp)
            if np.any(kind == RAMPS):
                z = np.where(kind == RAMPS, self._ramp_heights(gx, gy), z)
            return z

        return HeightGrid.from_function(fn, -hx, hx, -hy, hy, p.resolution)

    @property
    def ramps(self) -> np.ndarray:
        """The planks of every ramps tile, one row each: tile, centre x, y [m], heading [rad],
        length, width, lip [m], slope [rad]. Shape: (num planks, 8)."""
        r = getattr(self, "_ramps", None)
        if r is None:
            p = self.params
            tiles = np.flatnonzero(self.tile_kinds == RAMPS)
            k = p.ramps_per_tile
            rng = np.random.default_rng([p.seed, 5])
            m = len(tiles) * k
            length = rng.uniform(p.ramp_length_min, p.ramp_length_max, m)
            width = rng.uniform(p.ramp_width_min, p.ramp_width_max, m)
            lip = rng.uniform(p.ramp_lip_min, p.ramp_lip_max, m)
            slope = np.radians(rng.uniform(0.0, p.ramp_slope_max_deg, m))
            sector = 2.0 * np.pi / k
            bearing = (np.tile(np.arange(k), len(tiles)) + rng.uniform(-0.25, 0.25, m)) * sector
            heading = bearing + rng.uniform(-0.2, 0.2, m)
            # the plank's near end at least ramp_clear_radius from the centre, its far end inside the tile
            lo = p.ramp_clear_radius + 0.5 * length
            hi = np.maximum(lo, 0.5 * p.tile_size - p.resolution - 0.5 * length - 0.5 * width)
            dist = rng.uniform(lo, hi)
            c = self._tile_xy()[np.repeat(tiles, k)]
            cx = c[:, 0] + dist * np.cos(bearing)
            cy = c[:, 1] + dist * np.sin(bearing)
            self._ramps = r = np.column_stack([np.repeat(tiles, k), cx, cy, heading, length, width, lip, slope])
        return r

    def _ramp_heights(self, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
        """Height of the ramps tiles' planks at grid points (0 off every plank). Shape: gx's."""
        z = np.zeros_like(gx)
        p = self.params
        x0, y0 = gx[0, 0], gy[0, 0]
        for _, cx, cy, heading, length, width, lip, slope in self.ramps:
            reach = 0.5 * np.hypot(length, width) + p.resolution
            cols = slice(max(int(np.floor((cx - reach - x0) / p.resolution)), 0),
                         max(int(np.ceil((cx + reach - x0) / p.resolution)) + 1, 0))
            rows = slice(max(int(np.floor((cy - reach - y0) / p.resolution)), 0),
                         max(int(np.ceil((cy + reach - y0) / p.resolution)) + 1, 0))
            dx, dy = gx[rows, cols] - cx, gy[rows, cols] - cy
            u = np.cos(heading) * dx + np.sin(heading) * dy  # along the plank
            v = -np.sin(heading) * dx + np.cos(heading) * dy  # across it
            on = (np.abs(u) <= 0.5 * length) & (np.abs(v) <= 0.5 * width)
            h = np.where(on, lip + np.tan(slope) * (0.5 * length - np.abs(u)), 0.0)
            z[rows, cols] = np.maximum(z[rows, cols], h)
        return z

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
