"""How many LIDAR returns landed on each tree of a tree table (the map statistics of a flight).

A flight of a 3-D scanner has millions of returns; asking a k-d tree for the trees near each return
cost seconds per flight. The trees are bucketed on a plan-view grid instead and every return is
tested, in one compiled pass, against the trees of the cells around it. World frame ENU, metres.
"""

from __future__ import annotations

import math

import numpy as np

from uasim._numba import NUMBA_CACHE, numba

__all__ = ["hits_on_trees"]


def hits_on_trees(hits_w: np.ndarray, xy: np.ndarray, reach_m: np.ndarray, z_lo_m: np.ndarray,
                  z_hi_m: np.ndarray) -> np.ndarray:
    """(T,) how many of the points ``hits_w`` (N, 3) lie on each tree: within ``reach_m`` of its axis
    at ``xy`` (T, 2) in plan view and between ``z_lo_m`` and ``z_hi_m`` (each (T,), metres). Every
    (hit, tree) pair that could qualify is tested: the grid's cells are as wide as the largest reach,
    and a hit is tested against the trees of the 3 x 3 cells around it."""
    xy = np.ascontiguousarray(xy, np.float64).reshape(-1, 2)
    n_trees = len(xy)
    hits = np.ascontiguousarray(hits_w, np.float64).reshape(-1, 3)
    if n_trees == 0 or len(hits) == 0:
        return np.zeros(n_trees, np.int64)
    reach = np.broadcast_to(np.asarray(reach_m, np.float64), (n_trees,))
    cell = max(float(reach.max()), 1e-3)
    lo = xy.min(axis=0)
    ij = np.floor((xy - lo) / cell).astype(np.int64)
    nx, ny = int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1
    key = ij[:, 1] * nx + ij[:, 0]
    order = np.argsort(key, kind="stable")
    starts = np.searchsorted(key[order], np.arange(nx * ny + 1))
    z_lo = np.broadcast_to(np.asarray(z_lo_m, np.float64), (n_trees,))
    z_hi = np.broadcast_to(np.asarray(z_hi_m, np.float64), (n_trees,))
    return _kernel(hits, xy, np.ascontiguousarray(reach), np.ascontiguousarray(z_lo), np.ascontiguousarray(z_hi),
                   order, starts, float(lo[0]), float(lo[1]), cell, nx, ny)


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _kernel(hits, xy, reach, z_lo, z_hi, order, starts, x0, y0, cell, nx, ny):  # pragma: no cover - compiled
    counts = np.zeros(xy.shape[0], np.int64)
    for h in range(hits.shape[0]):
        hx, hy, hz = hits[h, 0], hits[h, 1], hits[h, 2]
        ci = int(math.floor((hx - x0) / cell))
        cj = int(math.floor((hy - y0) / cell))
        for j in range(max(cj - 1, 0), min(cj + 1, ny - 1) + 1):
            for i in range(max(ci - 1, 0), min(ci + 1, nx - 1) + 1):
                c = j * nx + i
                for k in range(starts[c], starts[c + 1]):
                    t = order[k]
                    dx, dy = hx - xy[t, 0], hy - xy[t, 1]
                    if dx * dx + dy * dy <= reach[t] * reach[t] and z_lo[t] <= hz <= z_hi[t]:
                        counts[t] += 1
    return counts
