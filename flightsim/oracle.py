"""The oracle sensor: the true obstacle geometry around the vehicle, written straight into its map.

A baseline, not a real sensor (zero size, weight and power). Every ``1 / rate_hz`` seconds it resolves
each map cell within ``range_max_m`` of the vehicle (in squares of 16 x 16 cells, so some cells up to
a square's diagonal beyond) that it has not resolved before: the cell is
*occupied* when a surface comes inside the cell's column from ``band_m`` below to ``band_m`` above
the vehicle, *free* otherwise, whatever lies between it and the vehicle (no occlusion, every
direction, every height in the band). Flying the planner with it separates the planner's failures
from the sensor's: what still fails with the oracle is the planner's (or the forest's) doing.

The geometry comes only from the world's clearance query (``ClearanceQuery.clearance_m``: distance to
the nearest surface, which ``uasim.scenes.Scene`` answers for any loaded USD scene, Blender-authored ones
included), never from a tree table. The search is an octree descent: a box whose centre is farther
from every surface than the box's half diagonal holds no surface and is free; other boxes are split
in two along each side longer than the target size (a map cell across, ``vertical_step_m`` high)
until they reach it, and a smallest box with a surface within its half diagonal marks its cell
occupied. A cell is thus marked when a surface lies within that half diagonal (0.43 m for 0.5 m cells
and 0.5 m steps) of its column: never missed, at most that much too large. Most of a sparse forest is
resolved by the first, coarse boxes, so each scan costs a few hundred clearance queries.

The default ``band_m`` (2 m) is the default aircraft's collision radius (1.05 m, half its span) plus
the avoidance margin (1 m): the part of a column that the vehicle, flying level, can touch.
World frame ENU, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from uasim.flightsim.mapping import OccupancyGrid
from uasim.flightsim.protocols import ClearanceQuery, clearance_within
from uasim.config import check_positive, check_range
from uasim.errors import InputError

__all__ = ["OracleConfig", "OracleSensor"]

# Side (cells) of the coarse square boxes the descent starts from.
_START_CELLS = 16


@dataclass(frozen=True, kw_only=True)
class OracleConfig:
    """Settings of the oracle sensor (SI units): ``range_max_m`` (m) around the vehicle, resolved at
    ``rate_hz`` (Hz); ``band_m`` (m) below and above the vehicle; ``vertical_step_m`` (m) the height of
    the smallest boxes. Size, weight and power are zero by definition."""

    type: Literal["oracle"] = "oracle"
    name: str = "oracle"
    range_max_m: float = 60.0
    rate_hz: float = 5.0
    band_m: float = 2.0
    vertical_step_m: float = 0.5
    mass_kg: float = 0.0
    power_w: float = 0.0

    def __post_init__(self) -> None:
        if self.type != "oracle":
            raise InputError(f"type must be 'oracle' for an OracleConfig, got {self.type!r}")
        if not isinstance(self.name, str) or not self.name.strip():
            raise InputError(f"name must be a non-empty string, got {self.name!r}")
        object.__setattr__(self, "range_max_m", check_range("range_max_m", self.range_max_m, 0.0, 1000.0, lo_open=True))
        object.__setattr__(self, "rate_hz", check_range("rate_hz", self.rate_hz, 0.0, 100.0, lo_open=True))
        object.__setattr__(self, "band_m", check_range("band_m", self.band_m, 0.0, 100.0, lo_open=True))
        object.__setattr__(self, "vertical_step_m",
                           check_range("vertical_step_m", self.vertical_step_m, 0.0, 10.0, lo_open=True))
        for key in ("mass_kg", "power_w"):
            value = check_positive(key, getattr(self, key), allow_zero=True)
            if value != 0.0:
                raise InputError(f"{key} of the oracle sensor is zero by definition, got {value!r}")
            object.__setattr__(self, key, value)

    def summary(self) -> dict:
        """Key parameters for ``uasim sensors``."""
        return {"range_max_m": self.range_max_m, "band_m": self.band_m, "vertical_step_m": self.vertical_step_m}


class OracleSensor:
    """The oracle of :class:`OracleConfig` over a world's ``clearance`` (a
    :class:`~uasim.flightsim.protocols.ClearanceQuery`); see the module doc.

    ``observe(grid, world_from_body, t_s, rng)`` resolves the cells of ``grid`` newly within range
    (``rng`` is unused: the oracle is exact) and returns how many it marked occupied. Counters:
    ``queries`` (points asked of the clearance query), ``cells_resolved``.
    """

    type = "oracle"

    def __init__(self, clearance: ClearanceQuery, config: OracleConfig = OracleConfig()) -> None:
        if not isinstance(clearance, ClearanceQuery):
            raise InputError(f"clearance must implement ClearanceQuery (clearance_m), got {type(clearance).__name__}")
        if not isinstance(config, OracleConfig):
            raise InputError(f"config must be an OracleConfig, got {type(config).__name__}")
        self.clearance = clearance
        self.config = config
        self.name = config.name
        self.mass_kg = config.mass_kg
        self.power_w = config.power_w
        self.range_max_m = config.range_max_m
        self.queries = 0
        self.rate_hz = config.rate_hz
        self.cells_resolved = 0
        self._grid_id: int | None = None
        self._done: np.ndarray | None = None  # per coarse box: resolved

    def map_reach_m(self, resolution_m: float) -> float:
        """How far from the vehicle (m) a scan can write cells on a grid of ``resolution_m`` cells: the
        range plus the diagonal of the squares it resolves."""
        return self.range_max_m + _START_CELLS * resolution_m * math.sqrt(2.0)

    def sense(self, world_from_body, t_s, rng):  # pragma: no cover - the protocol's scan form is not used
        raise InputError("the oracle sensor writes the map directly (observe); it has no scan to return")

    def observe(self, grid: OccupancyGrid, world_from_body: np.ndarray, t_s: float, rng=None) -> int:
        """Resolve the cells of ``grid`` within range of the pose (4, 4) not resolved before; the number
        of cells marked occupied."""
        if not isinstance(grid, OccupancyGrid):
            raise InputError(f"grid must be an OccupancyGrid, got {type(grid).__name__}")
        res = grid.resolution_m
        nbx = -(-grid.nx // _START_CELLS)
        nby = -(-grid.ny // _START_CELLS)
        if self._grid_id != id(grid) or self._done is None:
            self._grid_id = id(grid)
            self._done = np.zeros((nby, nbx), dtype=bool)
        pose = np.asarray(world_from_body, dtype=float)
        x, y, z = float(pose[0, 3]), float(pose[1, 3]), float(pose[2, 3])
        side = _START_CELLS * res
        r = self.range_max_m
        bx0 = max(int(math.floor((x - r - grid.xmin_m) / side)), 0)
        bx1 = min(int(math.floor((x + r - grid.xmin_m) / side)), nbx - 1)
        by0 = max(int(math.floor((y - r - grid.ymin_m) / side)), 0)
        by1 = min(int(math.floor((y + r - grid.ymin_m) / side)), nby - 1)
        if bx0 > bx1 or by0 > by1:
            return 0
        byy, bxx = np.mgrid[by0: by1 + 1, bx0: bx1 + 1]
        cx = grid.xmin_m + (bxx + 0.5) * side
        cy = grid.ymin_m + (byy + 0.5) * side
        # A box is taken once any part of it is within range (so every cell within range is resolved,
        # and some up to a box diagonal, 11 m at 0.5 m cells, beyond).
        near_x = np.clip(x, cx - 0.5 * side, cx + 0.5 * side)
        near_y = np.clip(y, cy - 0.5 * side, cy + 0.5 * side)
        new = (~self._done[by0: by1 + 1, bx0: bx1 + 1]) & (np.hypot(near_x - x, near_y - y) <= r)
        if not new.any():
            return 0
        self._done[byy[new], bxx[new]] = True
        cfg = self.config
        # Boxes: centre (x, y, z) and half sizes (hx, hy, hz), all (B,). Target half sizes:
        # half a cell across, half a vertical step high.
        n = int(new.sum())
        centre = np.column_stack([cx[new], cy[new], np.full(n, z)])
        half = np.column_stack([np.full(n, 0.5 * side), np.full(n, 0.5 * side), np.full(n, cfg.band_m)])
        target = np.array([0.5 * res, 0.5 * res, 0.5 * cfg.vertical_step_m])
        occupied_xy = []
        while centre.shape[0]:
            radius = np.sqrt((half**2).sum(axis=1))
            clear = self._clearance(centre, float(radius.max()))
            hit = clear <= radius
            centre, half = centre[hit], half[hit]
            if centre.shape[0] == 0:
                break
            final = np.all(half <= target * (1.0 + 1e-9), axis=1)
            if final.any():
                occupied_xy.append(centre[final, :2])
                centre, half = centre[~final], half[~final]
            centre, half = _split(centre, half, target)
        # Every cell of the new boxes is known: free, except the cells of the occupied smallest boxes.
        cells_ix, cells_iy = _box_cells(bxx[new], byy[new], grid)
        grid.write_cells(cells_ix, cells_iy, occupied=False)
        marked = 0
        if occupied_xy:
            ix, iy, inside = grid.cell_index(np.vstack(occupied_xy))
            lin = np.unique(iy[inside] * grid.nx + ix[inside])
            grid.write_cells(lin % grid.nx, lin // grid.nx, occupied=True)
            marked = int(lin.size)
        self.cells_resolved += int(cells_ix.size)
        return marked

    def _clearance(self, points: np.ndarray, upto_m: float) -> np.ndarray:
        self.queries += int(points.shape[0])
        return clearance_within(self.clearance, points, upto_m)


def _split(centre: np.ndarray, half: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each box split in two along every axis where its half size exceeds the target's."""
    for axis in range(3):
        big = half[:, axis] > target[axis] * (1.0 + 1e-9)
        if not big.any():
            continue
        keep_c, keep_h = centre[~big], half[~big]
        c, h = centre[big], half[big].copy()
        h[:, axis] *= 0.5
        lo, hi = c.copy(), c.copy()
        lo[:, axis] -= h[:, axis]
        hi[:, axis] += h[:, axis]
        centre = np.vstack([keep_c, lo, hi])
        half = np.vstack([keep_h, h, h])
    return centre, half


def _box_cells(bx: np.ndarray, by: np.ndarray, grid: OccupancyGrid) -> tuple[np.ndarray, np.ndarray]:
    """The (ix, iy) of every grid cell in the coarse boxes (bx, by)."""
    oy, ox = np.mgrid[0:_START_CELLS, 0:_START_CELLS]
    ix = (bx[:, None] * _START_CELLS + ox.reshape(1, -1)).reshape(-1)
    iy = (by[:, None] * _START_CELLS + oy.reshape(1, -1)).reshape(-1)
    keep = (ix < grid.nx) & (iy < grid.ny)
    return ix[keep], iy[keep]
