"""Terrain: a regular triangulated height field, flat by default, with optional gentle relief.

Relief comes from seeded value noise (three octaves of smoothly interpolated random lattice values). The
mesh is the ground truth: :meth:`Terrain.height_at` interpolates on the mesh's own triangles, so a
tree's base sits exactly on the surface a ray would hit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uasim.forestgen.textures import GROUND_TILE_M

__all__ = ["Terrain", "make_terrain"]

_MAX_CELLS_PER_SIDE = 512  # bounds the mesh at ~0.5 M triangles whatever the region size
_FLAT_CELLS_PER_SIDE = 8


@dataclass(frozen=True)
class Terrain:
    """A height field over ``bounds_m`` on an (nx+1) x (ny+1) vertex grid.

    ``vertices`` (V, 3) metres in the world frame, ``faces`` (F, 3) counter-clockwise seen from above
    (normals up), ``uv`` (V, 2) texture coordinates ``(x, y) / GROUND_TILE_M`` (one repeat of the ground
    maps, 85.3 m), ``normals`` (V, 3) unit.
    """

    bounds_m: tuple[float, float, float, float]
    nx: int
    ny: int
    heights_m: np.ndarray  # (ny + 1, nx + 1)
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    normals: np.ndarray

    @property
    def is_flat(self) -> bool:
        return bool(np.all(self.heights_m == 0.0))

    def height_at(self, xy_m: np.ndarray) -> np.ndarray:
        """Height (m) of the mesh surface at points (N, 2), by barycentric interpolation on its triangles."""
        xy = np.asarray(xy_m, float).reshape(-1, 2)
        if self.is_flat:
            return np.zeros(len(xy))
        xmin, ymin, xmax, ymax = self.bounds_m
        fx = np.clip((xy[:, 0] - xmin) / (xmax - xmin) * self.nx, 0.0, self.nx)
        fy = np.clip((xy[:, 1] - ymin) / (ymax - ymin) * self.ny, 0.0, self.ny)
        i = np.minimum(fx.astype(np.int64), self.nx - 1)
        j = np.minimum(fy.astype(np.int64), self.ny - 1)
        u, v = fx - i, fy - j
        h = self.heights_m
        h00, h10, h01, h11 = h[j, i], h[j, i + 1], h[j + 1, i], h[j + 1, i + 1]
        # Each cell is split along the (0,0)-(1,1) diagonal: lower-right triangle where u >= v.
        lower = u >= v
        return np.where(lower, h00 + u * (h10 - h00) + v * (h11 - h10), h00 + v * (h01 - h00) + u * (h11 - h01))


def _value_noise(rng: np.random.Generator, x: np.ndarray, y: np.ndarray, feature_m: float) -> np.ndarray:
    """Three octaves of smoothstep-interpolated lattice noise at (x, y); roughly in [-1, 1]."""
    total = np.zeros_like(x)
    norm = 0.0
    for octave in range(3):
        scale = feature_m / 2**octave
        gx, gy = x / scale, y / scale
        x0, y0 = np.floor(gx.min()), np.floor(gy.min())
        nx = int(np.floor(gx.max()) - x0) + 2
        ny = int(np.floor(gy.max()) - y0) + 2
        lattice = rng.uniform(-1.0, 1.0, size=(ny, nx))
        lx, ly = gx - x0, gy - y0
        i, j = lx.astype(np.int64), ly.astype(np.int64)
        i, j = np.minimum(i, nx - 2), np.minimum(j, ny - 2)
        tx, ty = lx - i, ly - j
        sx, sy = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty)
        top = lattice[j, i] * (1 - sx) + lattice[j, i + 1] * sx
        bottom = lattice[j + 1, i] * (1 - sx) + lattice[j + 1, i + 1] * sx
        amp = 0.5**octave
        total += amp * (top * (1 - sy) + bottom * sy)
        norm += amp
    return total / norm


def make_terrain(
    rng: np.random.Generator,
    bounds_m: tuple[float, float, float, float],
    *,
    relief_m: float = 0.0,
    feature_m: float = 200.0,
    resolution_m: float = 10.0,
) -> Terrain:
    """Build the ground mesh over ``bounds_m``.

    ``relief_m`` is the peak-to-peak height range (0 gives a flat plane at z = 0), ``feature_m`` the size
    of the largest hills, ``resolution_m`` the wanted vertex spacing (coarsened so that no side has more
    than 512 cells). ``rng`` drives the noise; a flat terrain draws nothing from it.
    """
    xmin, ymin, xmax, ymax = bounds_m
    width, height = xmax - xmin, ymax - ymin
    if relief_m == 0.0:
        nx = ny = _FLAT_CELLS_PER_SIDE
    else:
        nx = min(_MAX_CELLS_PER_SIDE, max(1, math.ceil(width / resolution_m)))
        ny = min(_MAX_CELLS_PER_SIDE, max(1, math.ceil(height / resolution_m)))
    xs = np.linspace(xmin, xmax, nx + 1)
    ys = np.linspace(ymin, ymax, ny + 1)
    gx, gy = np.meshgrid(xs, ys)
    if relief_m == 0.0:
        heights = np.zeros_like(gx)
    else:
        noise = _value_noise(rng, gx, gy, feature_m)
        span = float(noise.max() - noise.min()) or 1.0
        heights = (noise - noise.mean()) * (relief_m / span)
    vertices = np.column_stack([gx.ravel(), gy.ravel(), heights.ravel()])
    idx = np.arange((ny + 1) * (nx + 1)).reshape(ny + 1, nx + 1)
    v00, v10 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    v01, v11 = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.column_stack([v00, v10, v11]), np.column_stack([v00, v11, v01])]).astype(np.int32)
    uv = vertices[:, :2] / GROUND_TILE_M  # world (x, y): the ground pattern is a function of position
    # Vertex normals from the height-field gradient (central differences).
    dzdx = np.gradient(heights, xs, axis=1) if nx > 1 else np.zeros_like(heights)
    dzdy = np.gradient(heights, ys, axis=0) if ny > 1 else np.zeros_like(heights)
    normals = np.column_stack([-dzdx.ravel(), -dzdy.ravel(), np.ones(vertices.shape[0])])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return Terrain(tuple(map(float, bounds_m)), nx, ny, heights, vertices, faces, uv, normals)
