"""2-D Perlin (gradient) noise and its fractal sum over octaves, vectorised in NumPy.

Classic Perlin noise: random unit gradients on an integer lattice, the dot product of each corner's
gradient with the offset to the point, blended with the quintic fade ``6t^5 - 15t^4 + 10t^3``.
The value is 0 on every lattice point and within about [-0.71, 0.71] elsewhere.
"""

from __future__ import annotations

import numpy as np


def _fade(t: np.ndarray) -> np.ndarray:
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def perlin2d(x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Perlin noise at points given in lattice units (one lattice cell = one unit).

    Args:
        x, y: coordinates in lattice units, any equal shapes (e.g. (nrow, ncol)); must be >= 0.
        rng: draws the lattice gradients.
    Returns:
        noise values, same shape as ``x``.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    xi = np.floor(x).astype(np.int64)
    yi = np.floor(y).astype(np.int64)
    nx, ny = int(xi.max()) + 2, int(yi.max()) + 2
    angle = rng.uniform(0.0, 2.0 * np.pi, size=(ny, nx))
    gx, gy = np.cos(angle), np.sin(angle)
    fx, fy = x - xi, y - yi

    def corner(dx: int, dy: int) -> np.ndarray:
        return gx[yi + dy, xi + dx] * (fx - dx) + gy[yi + dy, xi + dx] * (fy - dy)

    u, v = _fade(fx), _fade(fy)
    bottom = corner(0, 0) + u * (corner(1, 0) - corner(0, 0))
    top = corner(0, 1) + u * (corner(1, 1) - corner(0, 1))
    return bottom + v * (top - bottom)


def fractal_noise(
    x: np.ndarray,
    y: np.ndarray,
    *,
    scale: float,
    octaves: int,
    persistence: float,
    lacunarity: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Sum of Perlin octaves, normalised to [0, 1] over the given points.

    Args:
        x, y: world coordinates [m], equal shapes; shifted internally so they start at 0.
        scale: lattice spacing of the first (coarsest) octave [m].
        octaves: number of octaves; octave k has spacing ``scale / lacunarity**k`` and weight
            ``persistence**k``.
        rng: draws each octave's gradients.
    Returns:
        values in [0, 1] (constant 0 if the sum is flat), same shape as ``x``.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    x = x - x.min()
    y = y - y.min()
    total = np.zeros_like(x)
    freq, weight = 1.0 / scale, 1.0
    for _ in range(octaves):
        # a random sub-cell shift per octave keeps the lattice points (where every octave is 0)
        # of different octaves apart
        ox, oy = rng.uniform(0.0, 1.0, size=2)
        total += weight * perlin2d(x * freq + ox, y * freq + oy, rng)
        freq *= lacunarity
        weight *= persistence
    lo, hi = float(total.min()), float(total.max())
    if hi - lo < 1e-12:
        return np.zeros_like(total)
    return (total - lo) / (hi - lo)
