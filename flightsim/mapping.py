"""An online 2-D log-odds occupancy grid built from range scans (the vehicle's own map of obstacles).

Inverse sensor model (Thrun, Burgard and Fox, *Probabilistic Robotics*, 2005, ch. 9): each scan adds
``l_occ`` to the cell of every hit and ``l_free`` to every cell a beam crossed before its hit (or
before ``range_max_m`` on a miss); log odds are clamped to [``l_min``, ``l_max``] so the map stays
able to change. Defaults are OctoMap's (Hornung et al., "OctoMap", Autonomous Robots 34, 2013, Sec.
V.A): hit probability 0.7 (l = 0.847), miss 0.4 (l = -0.405), clamping 0.12 and 0.97 (l = -1.99 and
3.48). A cell is occupied when its log odds exceed ``l_occupied`` (0 = probability 0.5).

The map is a plan view at the flight level: a hit counts as an obstacle only within
``obstacle_band_m`` (m) above or below the sensor, and a tilted beam clears cells only while it is
inside that band, so the ground seen by a banked 2-D LIDAR or the lower rings of a 3-D LIDAR does not
fill the map with phantom obstacles. Scans of more than 1024 beams (3-D LIDARs) clear free space
once per azimuth (to 0.05 deg), along the longest in-band beam: in plan view the other rings clear
nested parts of the same ray. World frame ENU, metres; the grid array is indexed [iy, ix].

Speed: :meth:`OccupancyGrid.update` and :meth:`OccupancyGrid.occupied_centers_near` run as compiled
kernels (numba, cached on disk) that give the same float32 map and the same cells, bit for bit, as the
vectorised numpy references kept beside them (``_update_reference``, ``_occupied_centers_near_reference``);
the tests compare the two.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from uasim.flightsim.protocols import RangeScan
from uasim._numba import NUMBA_CACHE, numba
from uasim.config import check_finite, check_positive
from uasim.errors import InputError

__all__ = ["OccupancyGrid", "tree_detection_stats"]

# Scans with more beams than this merge the beams that share an azimuth (to within 0.05 deg, 2.6 cm at
# 30 m) before clearing free space.
_MERGE_BEAMS_ABOVE = 1024
_MERGE_AZIMUTH_RAD = math.radians(0.05)
# Above this many beams (after merging) the beams are traced in _GROUPS groups of similar length.
_GROUP_BEAMS_ABOVE = 1024
_GROUPS = 8
# Side of the blocks (cells) that index where hits have fallen.
_BLOCK = 16
# 25 million cells (100 MB of float32): a 2.5 km square at 0.5 m.
_MAX_CELLS = 25_000_000
# log(0.7/0.3), log(0.4/0.6), log(0.12/0.88), log(0.97/0.03): OctoMap's defaults (Hornung et al. 2013).
_L_OCC = math.log(0.7 / 0.3)
_L_FREE = math.log(0.4 / 0.6)
_L_MIN = math.log(0.12 / 0.88)
_L_MAX = math.log(0.97 / 0.03)
_EMPTY = np.zeros(0)


class OccupancyGrid:
    """A 2-D log-odds occupancy grid over ``bounds_m`` = (xmin, ymin, xmax, ymax) metres.

    ``resolution_m`` is the cell size (m). Free space is sampled along each beam so that its major
    axis (x or y, whichever it runs closer to) advances ``free_step_fraction`` cells per sample: 1 gives
    one cell per column (or row), the 8-connected line of Bresenham's algorithm that ROS costmap_2d
    ray-traces; 0.5 samples every half cell. The float32 array is allocated on the first update.
    """

    def __init__(
        self,
        bounds_m,
        resolution_m: float = 0.5,
        *,
        l_occ: float = _L_OCC,
        l_free: float = _L_FREE,
        l_min: float = _L_MIN,
        l_max: float = _L_MAX,
        l_occupied: float = 0.0,
        obstacle_band_m: float = 5.0,
        free_step_fraction: float = 1.0,
    ) -> None:
        b = np.asarray(bounds_m, dtype=float).reshape(-1)
        if b.size == 6:
            b = b[[0, 1, 3, 4]]
        if b.size != 4 or not np.all(np.isfinite(b)) or not (b[0] < b[2] and b[1] < b[3]):
            raise InputError(f"bounds_m must be (xmin, ymin, xmax, ymax) with min < max, in metres, got {bounds_m!r}")
        self.resolution_m = check_positive("resolution_m", resolution_m)
        self.l_occ = check_positive("l_occ", l_occ)
        self.l_free = check_finite("l_free", l_free)
        if self.l_free >= 0:
            raise InputError(f"l_free must be < 0, got {l_free!r}")
        self.l_min = check_finite("l_min", l_min)
        self.l_max = check_finite("l_max", l_max)
        if not self.l_min < 0.0 < self.l_max:
            raise InputError(f"need l_min < 0 < l_max, got l_min {l_min!r} and l_max {l_max!r}")
        self.l_occupied = check_finite("l_occupied", l_occupied)
        if not self.l_min <= self.l_occupied < self.l_max:
            raise InputError(f"l_occupied must satisfy l_min <= l_occupied < l_max, got {l_occupied!r}")
        self.obstacle_band_m = check_positive("obstacle_band_m", obstacle_band_m)
        frac = check_positive("free_step_fraction", free_step_fraction)
        if frac > 1.0:
            raise InputError(f"free_step_fraction must satisfy 0 < free_step_fraction <= 1, got {free_step_fraction!r}")
        self.free_step_fraction = frac
        self.xmin_m, self.ymin_m = float(b[0]), float(b[1])
        self.nx = int(math.ceil((b[2] - b[0]) / self.resolution_m - 1e-9))
        self.ny = int(math.ceil((b[3] - b[1]) / self.resolution_m - 1e-9))
        if self.nx * self.ny > _MAX_CELLS:
            raise InputError(
                f"an occupancy grid over bounds_m {tuple(b.tolist())} at resolution_m {resolution_m!r} has "
                f"{self.nx * self.ny} cells; at most {_MAX_CELLS} are allowed (use a coarser resolution_m)"
            )
        self.bounds_m = (self.xmin_m, self.ymin_m, self.xmin_m + self.nx * self.resolution_m,
                         self.ymin_m + self.ny * self.resolution_m)
        self._origin_xy = np.array([self.xmin_m, self.ymin_m])
        self._shape_xy = np.array([self.nx, self.ny])
        self._log: np.ndarray | None = None  # flat float32, length ny * nx
        self.scans = 0
        self.beams = 0
        self.obstacle_hits = 0
        self._k_steps = np.zeros((0, 0), dtype=np.float32)
        # Storage is padded to whole blocks of _BLOCK x _BLOCK cells; a block is flagged once any of its
        # cells has been hit, so occupied cells near the vehicle are found without scanning free space.
        self._stride = -(-self.nx // _BLOCK) * _BLOCK
        self._rows = -(-self.ny // _BLOCK) * _BLOCK
        self._blocks: np.ndarray | None = None  # (rows / _BLOCK, stride / _BLOCK) bool
        oy, ox = np.mgrid[0:_BLOCK, 0:_BLOCK]
        self._block_offsets = (oy * self._stride + ox).reshape(-1)
        # Per cell, the mark of the last scan that cleared it (see _next_stamp); allocated with the grid.
        self._stamps: np.ndarray | None = None
        self._stamp = 0
        # The kernel's settings, in the order _update_kernel reads them.
        self._params = np.array([
            self.xmin_m, self.ymin_m, self.resolution_m, self.nx, self.ny, self._stride, self.obstacle_band_m,
            *self.bounds_m, self.free_step_fraction, self.l_occ, self.l_free, self.l_min, self.l_max,
        ], dtype=float)

    # -- state ----------------------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) of the grid arrays."""
        return (self.ny, self.nx)

    @property
    def log_odds(self) -> np.ndarray:
        """(ny, nx) float32 log odds (a view; zeros before the first update)."""
        if self._log is None:
            return np.zeros(self.shape, dtype=np.float32)
        return self._log.reshape(self._rows, self._stride)[: self.ny, : self.nx]

    def _grid(self) -> np.ndarray:
        if self._log is None:
            self._log = np.zeros(self._rows * self._stride, dtype=np.float32)
            self._blocks = np.zeros((self._rows // _BLOCK, self._stride // _BLOCK), dtype=bool)
            self._stamps = np.zeros(self._rows * self._stride, dtype=np.uint8)
        return self._log

    def probability(self) -> np.ndarray:
        """(ny, nx) occupancy probability 1 / (1 + exp(-l)); 0.5 where never observed."""
        return (1.0 / (1.0 + np.exp(-self.log_odds.astype(np.float64)))).astype(np.float32)

    def cell_index(self, points_xy_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(ix, iy, inside)`` integer cell indices of points (N, 2) and whether they lie on the grid."""
        p = np.asarray(points_xy_m, dtype=float).reshape(-1, 2)
        ix = np.floor((p[:, 0] - self.xmin_m) / self.resolution_m).astype(np.int64)
        iy = np.floor((p[:, 1] - self.ymin_m) / self.resolution_m).astype(np.int64)
        inside = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
        return ix, iy, inside

    def cell_centers_m(self, ix, iy) -> np.ndarray:
        """(N, 2) world centres (m) of cells ``ix``, ``iy``."""
        ix = np.asarray(ix, dtype=float)
        iy = np.asarray(iy, dtype=float)
        return np.column_stack([self.xmin_m + (ix + 0.5) * self.resolution_m,
                                self.ymin_m + (iy + 0.5) * self.resolution_m])

    def occupied(self, points_xy_m) -> np.ndarray:
        """(N,) bool: the cell under each point (N, 2) is occupied; False off the grid or unobserved."""
        ix, iy, inside = self.cell_index(points_xy_m)
        out = np.zeros(ix.shape[0], dtype=bool)
        if self._log is not None and np.any(inside):
            out[inside] = self._log[iy[inside] * self._stride + ix[inside]] > self.l_occupied
        return out

    def occupied_centers_near(self, x_m: float, y_m: float, radius_m: float) -> np.ndarray:
        """(K, 2) centres (m) of the occupied cells in the square of half side ``radius_m`` around (x, y).

        Only the blocks holding hits are read (a compiled pass, :func:`_occupied_near_kernel`); rows in
        the order of :meth:`_occupied_centers_near_reference`, the same numbers bit for bit.
        """
        if self._log is None:
            return np.zeros((0, 2))
        return _occupied_near_kernel(self._log, self._blocks, self._params, float(x_m), float(y_m), float(radius_m),
                                     np.float32(self.l_occupied))

    def _occupied_centers_near_reference(self, x_m: float, y_m: float, radius_m: float) -> np.ndarray:
        """:meth:`occupied_centers_near` in numpy over the flagged blocks: the kernel's reference."""
        if self._log is None:
            return np.zeros((0, 2))
        res = self.resolution_m
        ix0 = max(math.floor((x_m - radius_m - self.xmin_m) / res), 0)
        ix1 = min(math.floor((x_m + radius_m - self.xmin_m) / res), self.nx - 1)
        iy0 = max(math.floor((y_m - radius_m - self.ymin_m) / res), 0)
        iy1 = min(math.floor((y_m + radius_m - self.ymin_m) / res), self.ny - 1)
        if ix0 > ix1 or iy0 > iy1:
            return np.zeros((0, 2))
        bx0, by0 = ix0 // _BLOCK, iy0 // _BLOCK
        by, bx = np.nonzero(self._blocks[by0: iy1 // _BLOCK + 1, bx0: ix1 // _BLOCK + 1])
        if by.size == 0:
            return np.zeros((0, 2))
        base = (by + by0) * (_BLOCK * self._stride) + (bx + bx0) * _BLOCK
        idx = (base[:, None] + self._block_offsets).reshape(-1)
        idx = idx[self._log[idx] > self.l_occupied]
        iy, ix = np.divmod(idx, self._stride)
        keep = (ix >= ix0) & (ix <= ix1) & (iy >= iy0) & (iy <= iy1)
        if not keep.all():
            ix, iy = ix[keep], iy[keep]
        out = np.empty((ix.shape[0], 2))
        # The arithmetic of cell_centers_m: centre = min + (index + 0.5) * resolution.
        np.multiply(ix + 0.5, res, out=out[:, 0])
        np.multiply(iy + 0.5, res, out=out[:, 1])
        out[:, 0] += self.xmin_m
        out[:, 1] += self.ymin_m
        return out

    def occupied_centers(self) -> np.ndarray:
        """(K, 2) centres (m) of every occupied cell."""
        if self._log is None:
            return np.zeros((0, 2))
        iy, ix = np.nonzero(self.log_odds > self.l_occupied)
        return self.cell_centers_m(ix, iy)

    def write_cells(self, ix, iy, *, occupied: bool) -> None:
        """Set cells ``ix``, ``iy`` (integer arrays, on the grid) to certainty: log odds ``l_max`` when
        ``occupied``, else ``l_min``. For sensors that know the geometry (the oracle), not for scans."""
        ix = np.asarray(ix, dtype=np.int64).reshape(-1)
        iy = np.asarray(iy, dtype=np.int64).reshape(-1)
        if ix.shape != iy.shape:
            raise InputError(f"ix and iy must have the same length, got {ix.shape[0]} and {iy.shape[0]}")
        if ix.size == 0:
            return
        if ix.min() < 0 or iy.min() < 0 or ix.max() >= self.nx or iy.max() >= self.ny:
            raise InputError(f"cells must lie on the {self.nx} x {self.ny} grid")
        grid = self._grid()
        grid[iy * self._stride + ix] = np.float32(self.l_max if occupied else self.l_min)
        if occupied:
            self._blocks[iy // _BLOCK, ix // _BLOCK] = True
            self.obstacle_hits += int(ix.size)

    # -- update ---------------------------------------------------------------------------------------
    def update(self, scan: RangeScan) -> None:
        """Fold one scan into the map: hits near the flight level occupied, the cells before them free.

        One compiled pass (:func:`_update_kernel`) over the beams: hit cells read, each beam's free
        stretch sampled (see ``free_step_fraction``), each cell crossed by several samples or beams of
        the scan updated once, clamped, hits written. It gives the same float32 map, bit for bit, as the
        vectorised numpy reference :meth:`_update_reference` (the tests compare the two).
        """
        o = np.ascontiguousarray(scan.origin_w, dtype=float).reshape(3)
        ends = np.ascontiguousarray(scan.endpoints_w, dtype=float).reshape(-1, 3)
        n_beams = ends.shape[0]
        self.scans += 1
        self.beams += n_beams
        if n_beams == 0:
            return
        grid = self._grid()
        hit = np.ascontiguousarray(scan.hit, dtype=np.bool_).reshape(-1)
        if n_beams > _MERGE_BEAMS_ABOVE:
            d = ends - o
            horiz = np.hypot(d[:, 0], d[:, 1])
            adz = np.abs(d[:, 2])
            band = self.obstacle_band_m
            free_len = np.where(adz <= band, horiz, horiz * (band / np.maximum(adz, 1e-12)))
            d_bins, length = _merge_azimuths(d, free_len)
            free_dx, free_dy = np.ascontiguousarray(d_bins[:, 0]), np.ascontiguousarray(d_bins[:, 1])
            free_h = free_l = length
            own = False
        else:
            free_dx = free_dy = free_h = free_l = _EMPTY
            own = True
        stamp = self._next_stamp()
        self.obstacle_hits += int(_update_kernel(
            grid, self._blocks, self._stamps, stamp, o, ends, hit, own, free_dx, free_dy, free_h, free_l,
            self._params,
        ))

    def _next_stamp(self) -> np.uint8:
        """The mark (1..255) of this scan's free cells in ``_stamps``; the marks restart at 1 (and the
        array is cleared) every 255 scans."""
        self._stamp = self._stamp % 255 + 1
        if self._stamp == 1:
            self._stamps.fill(0)
        return np.uint8(self._stamp)

    def _update_reference(self, scan: RangeScan) -> None:
        """:meth:`update` in vectorised numpy, kept as the reference the compiled kernel is checked against.

        Each beam's free stretch is sampled in one (steps, beams) array (see ``free_step_fraction``); a
        cell crossed by several samples or beams of one scan is updated once (fancy-index assignment).
        """
        o = scan.origin_w
        ends = scan.endpoints_w
        d = ends - o
        n_beams = d.shape[0]
        self.scans += 1
        self.beams += n_beams
        if n_beams == 0:
            return
        grid = self._grid()
        res = self.resolution_m
        band = self.obstacle_band_m
        horiz = np.hypot(d[:, 0], d[:, 1])
        adz = np.abs(d[:, 2])
        if float(adz.max()) <= band:  # every beam stays in the band (level flight, 2-D scanner)
            free_len = horiz
            obstacle = scan.hit
        else:
            in_band = adz <= band
            # Horizontal length of the part of each beam inside the band.
            free_len = np.where(in_band, horiz, horiz * (band / np.maximum(adz, 1e-12)))
            obstacle = scan.hit & in_band

        # Hit cells: read before the free update so this scan's own free marks do not erase them.
        # (The arithmetic of cell_index, on both columns at once.)
        hit_cells = np.floor((ends[obstacle, :2] - self._origin_xy) / res).astype(np.int64)
        if not ((hit_cells >= 0).all() and (hit_cells < self._shape_xy).all()):
            hit_cells = hit_cells[((hit_cells >= 0) & (hit_cells < self._shape_xy)).all(axis=1)]
        hix, hiy = hit_cells[:, 0], hit_cells[:, 1]
        hit_lin = hiy * self._stride + hix
        hit_before = grid[hit_lin]

        if n_beams > _MERGE_BEAMS_ABOVE:
            # Beams sharing an azimuth (the rings of a 3-D LIDAR) clear nested stretches of one ray in
            # plan view: the longest one alone clears the same cells. Azimuths are binned to
            # _MERGE_AZIMUTH_RAD and each bin clears along its centre direction.
            d_bins, length = _merge_azimuths(d, free_len)
            free_lin = self._free_cells(o, d_bins, length, length)
        else:
            free_lin = self._free_cells(o, d, horiz, free_len)
        if free_lin.size:
            # Fancy-index assignment writes each distinct cell once, however often it repeats. The
            # indices lie on the grid by construction (beams are clipped to it), so take needs no check.
            g = np.take(grid, free_lin, mode="clip")
            g += np.float32(self.l_free)
            np.maximum(g, np.float32(self.l_min), out=g)
            grid[free_lin] = g
        if hit_lin.size:
            grid[hit_lin] = np.minimum(hit_before + np.float32(self.l_occ), np.float32(self.l_max))
            self._blocks[hiy // _BLOCK, hix // _BLOCK] = True
            self.obstacle_hits += int(hit_lin.size)

    def _free_cells(self, o: np.ndarray, d: np.ndarray, horiz: np.ndarray, free_len: np.ndarray) -> np.ndarray:
        """Flat indices (with repeats) of the cells sampled along each beam's free stretch.

        Beam i is sampled at s = k * step_i along its horizontal direction, step_i = free_step_fraction
        cells of its major axis, for s in [0, free_len_i), clipped to the grid; samples past a beam's end
        are clamped onto its last one (a repeat, written once) so every beam fills one column of a
        (steps, beams) array without a mask (beams along the contiguous axis: numpy's inner loops then
        run over all beams at once). The arithmetic is float32 in cell units relative to the origin
        cell, so its precision does not depend on the grid's size.
        """
        res = self.resolution_m
        safe = np.maximum(horiz, 1e-12)
        du = d[:, 0] / safe
        dv = d[:, 1] / safe
        eps = 1e-3 * res
        s_hi = free_len - eps
        reach = float(free_len.max()) + res
        bx0, by0, bx1, by1 = self.bounds_m
        if not (o[0] - reach >= bx0 and o[1] - reach >= by0 and o[0] + reach < bx1 and o[1] + reach < by1):
            s_lo = np.zeros(d.shape[0])
            keep = np.ones(d.shape[0], dtype=bool)
            for p0, dirn, lo, hi in ((o[0], du, bx0, bx1), (o[1], dv, by0, by1)):
                moving = np.abs(dirn) > 1e-12
                inv = 1.0 / np.where(moving, dirn, 1.0)
                t1 = (lo + eps - p0) * inv
                t2 = (hi - eps - p0) * inv
                s_lo = np.where(moving, np.maximum(s_lo, np.minimum(t1, t2)), s_lo)
                s_hi = np.where(moving, np.minimum(s_hi, np.maximum(t1, t2)), s_hi)
                if not lo + eps <= p0 <= hi - eps:
                    keep &= moving
            keep &= s_lo <= s_hi
            if not np.all(keep):
                du, dv, s_lo, s_hi = du[keep], dv[keep], s_lo[keep], s_hi[keep]
            clipped = True
        else:
            clipped = False
        if du.size == 0:
            return np.zeros(0, dtype=np.intp)
        # Step along each beam so that its major axis advances ``frac`` cells per sample.
        frac = self.free_step_fraction
        major = np.maximum(np.abs(du), np.abs(dv))
        hi_cells = np.maximum(s_hi, 0.0) / res
        n_max = int(math.ceil(float(np.max(hi_cells * major)) / frac)) + 1
        step_cells = (frac / np.maximum(major, 1e-12)).astype(np.float32)
        hi32 = hi_cells.astype(np.float32)
        lo32 = (s_lo / res).astype(np.float32) if clipped else None
        u0 = (o[0] - self.xmin_m) / res
        v0 = (o[1] - self.ymin_m) / res
        iu0, iv0 = math.floor(u0), math.floor(v0)
        bias = int(math.ceil(float(hi_cells.max()))) + 2  # keeps relative coordinates positive (truncation = floor)
        offsets = (np.float32(u0 - iu0 + bias), np.float32(v0 - iv0 + bias),
                   np.int32((iv0 - bias) * self._stride + (iu0 - bias)))
        du32, dv32 = du.astype(np.float32), dv.astype(np.float32)
        n_b = du32.shape[0]
        if n_b <= _GROUP_BEAMS_ABOVE or clipped:
            k_steps = self._k_steps
            if k_steps.shape[0] < n_max or k_steps.shape[1] != n_b:
                # Step numbers k (steps, beams), kept while the beam count stays (a fixed scan pattern).
                rows = max(n_max, 2 * k_steps.shape[0] if k_steps.shape[1] == n_b else n_max)
                k_steps = self._k_steps = np.repeat(np.arange(rows, dtype=np.float32)[:, None], n_b, axis=1)
            return self._trace(k_steps[:n_max], step_cells, hi32, lo32, du32, dv32, offsets)
        # Many beams of unequal length (the merged azimuths of a 3-D LIDAR): trace them in groups of
        # similar length, each only as many steps as its longest needs, instead of padding every beam
        # to the longest of all. Each beam gets exactly the samples it gets in one padded array.
        need = _steps_needed(step_cells, hi32, n_max)
        order = np.argsort(need, kind="stable")
        k_col = np.arange(n_max, dtype=np.float32)[:, None]
        parts = []
        for chunk in np.array_split(order, _GROUPS):
            n_g = int(need[chunk[-1]])
            parts.append(self._trace(k_col[:n_g], step_cells[chunk], hi32[chunk], None, du32[chunk], dv32[chunk],
                                     offsets))
        return np.concatenate(parts)

    def _trace(self, k_steps, step_cells, hi32, lo32, du32, dv32, offsets) -> np.ndarray:
        """Flat cell indices of the samples s = clip(k * step, lo, hi) (float32 cells) of each beam, with
        ``k_steps`` (steps, beams) or (steps, 1) and per-beam float32 arrays; ``offsets`` = (u, v, flat)."""
        cu, cv, c_lin = offsets
        s = np.multiply(k_steps, step_cells)  # (steps, beams)
        np.minimum(s, hi32, out=s)
        if lo32 is not None:
            np.maximum(s, lo32, out=s)
        u = np.multiply(s, du32)
        u += cu
        v = np.multiply(s, dv32, out=s)
        v += cv
        # int32 arithmetic (the grid has under 2**31 cells), one conversion to the index type at the end.
        lin = v.astype(np.int32)
        lin *= np.int32(self._stride)
        lin += u.astype(np.int32)
        lin += c_lin
        return lin.reshape(-1).astype(np.intp)

    # -- statistics ----------------------------------------------------------------------------------
    def statistics(self) -> dict:
        """Plain-number map statistics: cells observed / occupied / free, their areas (m^2), scan counts."""
        cell_area = self.resolution_m**2
        if self._log is None:
            observed = occupied = free = 0
        else:
            grid = self.log_odds
            observed = int(np.count_nonzero(grid))
            occupied = int(np.count_nonzero(grid > self.l_occupied))
            free = int(np.count_nonzero(grid < 0.0))
        return {
            "resolution_m": self.resolution_m,
            "cells_total": int(self.nx * self.ny),
            "cells_observed": observed,
            "cells_occupied": occupied,
            "cells_free": free,
            "observed_area_m2": observed * cell_area,
            "occupied_area_m2": occupied * cell_area,
            "scans": int(self.scans),
            "beams": int(self.beams),
            "obstacle_hits": int(self.obstacle_hits),
        }


def _merge_azimuths(d: np.ndarray, free_len: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Beams (N, 3) binned by azimuth to _MERGE_AZIMUTH_RAD: ``(d_bins (B, 3), length (B,))``, the
    centre direction of each occupied bin scaled to (and the value of) its longest ``free_len`` (m)."""
    n_bins = int(round(2.0 * math.pi / _MERGE_AZIMUTH_RAD))
    key = np.round(np.arctan2(d[:, 1], d[:, 0]) / _MERGE_AZIMUTH_RAD).astype(np.int64) % n_bins
    longest = np.full(n_bins, -1.0)
    np.maximum.at(longest, key, free_len)
    bins = np.nonzero(longest >= 0.0)[0]
    az = bins * _MERGE_AZIMUTH_RAD
    length = longest[bins]
    return np.column_stack([np.cos(az) * length, np.sin(az) * length, np.zeros(bins.size)]), length


# ---- the compiled update (numba) ------------------------------------------------------------------
# The kernels repeat the reference's arithmetic operation for operation, in the same precision (float64
# geometry, float32 cell coordinates and log odds, int32 cell indices), without fastmath, so no
# operation is reordered or fused and the map comes out bit for bit the same.


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _free_pass(grid, stamps, stamp, o, dx, dy, horiz, free_len, p):  # pragma: no cover - compiled
    """:meth:`OccupancyGrid._free_cells` and the free update of the reference: every cell sampled along
    each beam (direction dx, dy m; horizontal length ``horiz`` m; free stretch ``free_len`` m) gets
    ``max(l + l_free, l_min)`` once per scan (cells already marked ``stamp`` are skipped)."""
    n = dx.shape[0]
    if n == 0:
        return
    xmin, ymin, res = p[0], p[1], p[2]
    stride = np.int64(p[5])
    bx0, by0, bx1, by1 = p[7], p[8], p[9], p[10]
    frac = p[11]
    l_free = np.float32(p[13])
    l_min = np.float32(p[14])
    eps = 1e-3 * res
    reach = free_len[0]
    for i in range(1, n):
        if free_len[i] > reach:
            reach = free_len[i]
    reach = reach + res
    o0, o1 = o[0], o[1]
    clipped = not (o0 - reach >= bx0 and o1 - reach >= by0 and o0 + reach < bx1 and o1 + reach < by1)
    du = np.empty(n)
    dv = np.empty(n)
    s_lo = np.zeros(n)
    s_hi = np.empty(n)
    keep = np.ones(n, dtype=np.bool_)
    inside_x = bx0 + eps <= o0 <= bx1 - eps
    inside_y = by0 + eps <= o1 <= by1 - eps
    hi_max = -np.inf
    major_hi_max = -np.inf
    any_kept = False
    for i in range(n):
        safe = horiz[i] if horiz[i] > 1e-12 else 1e-12
        u = dx[i] / safe
        v = dy[i] / safe
        du[i] = u
        dv[i] = v
        hi = free_len[i] - eps
        lo = 0.0
        if clipped:
            ok = True
            for axis in range(2):
                if axis == 0:
                    p0, dirn, b_lo, b_hi, inside = o0, u, bx0, bx1, inside_x
                else:
                    p0, dirn, b_lo, b_hi, inside = o1, v, by0, by1, inside_y
                moving = abs(dirn) > 1e-12
                inv = 1.0 / (dirn if moving else 1.0)
                t1 = (b_lo + eps - p0) * inv
                t2 = (b_hi - eps - p0) * inv
                if moving:
                    lo = max(lo, min(t1, t2))
                    hi = min(hi, max(t1, t2))
                elif not inside:
                    ok = False
            ok = ok and lo <= hi
            keep[i] = ok
        s_lo[i] = lo
        s_hi[i] = hi
        if keep[i]:
            any_kept = True
            hc = max(hi, 0.0) / res
            major = max(abs(u), abs(v))
            if hc > hi_max:
                hi_max = hc
            if hc * major > major_hi_max:
                major_hi_max = hc * major
    if not any_kept:
        return
    n_max = np.int64(math.ceil(major_hi_max / frac)) + 1
    u0 = (o0 - xmin) / res
    v0 = (o1 - ymin) / res
    iu0 = math.floor(u0)
    iv0 = math.floor(v0)
    bias = np.int64(math.ceil(hi_max)) + 2
    cu = np.float32(u0 - iu0 + bias)
    cv = np.float32(v0 - iv0 + bias)
    c_lin = np.int64(np.int32((iv0 - bias) * stride + (iu0 - bias)))
    size = grid.shape[0]
    cells = np.empty(n_max, dtype=np.int64)
    for i in range(n):
        if not keep[i]:
            continue
        u, v = du[i], dv[i]
        step = np.float32(frac / max(max(abs(u), abs(v)), 1e-12))
        hi32 = np.float32(max(s_hi[i], 0.0) / res)
        # Without clipping the reference takes no maximum with lo; -inf makes the maximum a no-op.
        lo32 = np.float32(s_lo[i] / res) if clipped else np.float32(-np.inf)
        du32 = np.float32(u)
        dv32 = np.float32(v)
        # Samples s_k = min(k step, hi) rise with k: the first k whose product reaches hi32 gives the end
        # sample and every later k repeats it. That k lies within two of hi / step (_steps_needed).
        k_end = max(np.int64(math.floor(np.float64(hi32) / np.float64(step))) - 2, 0)
        while k_end < n_max and np.float32(k_end) * step < hi32:
            k_end += 1
        n_k = min(k_end + 1, n_max)
        # Cell indices first (a loop without branches), then the updates.
        for k in range(n_k):
            cells[k] = _sample_cell(np.float32(k) * step, hi32, lo32, du32, dv32, cu, cv, c_lin, stride, size)
        for k in range(n_k):
            # Without a branch (whether a neighbouring beam already cleared the cell is a coin toss
            # for the branch predictor): a cell already marked in this scan gets its own value back.
            lin = cells[k]
            old = grid[lin]
            g = old + l_free
            g = g if g > l_min else l_min
            grid[lin] = g if stamps[lin] != stamp else old
            stamps[lin] = stamp


@numba.njit(cache=NUMBA_CACHE, nogil=True, inline="always")
def _sample_cell(s, hi32, lo32, du32, dv32, cu, cv, c_lin, stride, size):  # pragma: no cover - compiled
    """:meth:`OccupancyGrid._trace` for one sample at ``s`` = k step (float32 cells): clamped to
    [lo, hi], offset, truncated, flattened; held on the grid (as ``np.take(mode="clip")``)."""
    s = min(s, hi32)
    s = max(s, lo32)
    lin = np.int64(np.int32(s * dv32 + cv)) * stride + np.int64(np.int32(s * du32 + cu)) + c_lin
    return min(max(lin, 0), size - 1)


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _update_kernel(grid, blocks, stamps, stamp, o, ends, hit, own, free_dx, free_dy, free_h, free_l,
                   p):  # pragma: no cover - compiled
    """One scan into the map (:meth:`OccupancyGrid.update`); returns the number of obstacle hits on the
    grid. With ``own`` the free stretches are the beams' own; otherwise the given (merged) ones."""
    n = ends.shape[0]
    xmin, ymin, res = p[0], p[1], p[2]
    nx, ny, stride = np.int64(p[3]), np.int64(p[4]), np.int64(p[5])
    band = p[6]
    l_occ = np.float32(p[12])
    l_max = np.float32(p[15])
    ox, oy, oz = o[0], o[1], o[2]
    # Hit cells, read before the free update so this scan's own free marks do not erase them.
    hit_lin = np.empty(n, dtype=np.int64)
    hit_before = np.empty(n, dtype=np.float32)
    n_hit = 0
    if own:
        free_dx = np.empty(n)
        free_dy = np.empty(n)
        free_h = np.empty(n)
        free_l = np.empty(n)
    for i in range(n):
        dx = ends[i, 0] - ox
        dy = ends[i, 1] - oy
        adz = abs(ends[i, 2] - oz)
        in_band = adz <= band
        if own:
            horiz = np.hypot(dx, dy)
            free_dx[i] = dx
            free_dy[i] = dy
            free_h[i] = horiz
            free_l[i] = horiz if in_band else horiz * (band / max(adz, 1e-12))
        if hit[i] and in_band:
            ix = np.int64(math.floor((ends[i, 0] - xmin) / res))
            iy = np.int64(math.floor((ends[i, 1] - ymin) / res))
            if 0 <= ix < nx and 0 <= iy < ny:
                lin = iy * stride + ix
                hit_lin[n_hit] = lin
                hit_before[n_hit] = grid[lin]
                n_hit += 1
    _free_pass(grid, stamps, stamp, o, free_dx, free_dy, free_h, free_l, p)
    for j in range(n_hit):
        lin = hit_lin[j]
        g = hit_before[j] + l_occ
        grid[lin] = g if g < l_max else l_max
        blocks[lin // stride // _BLOCK, (lin % stride) // _BLOCK] = True
    return n_hit


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _occupied_near_kernel(grid, blocks, p, x_m, y_m, radius_m, l_occupied):  # pragma: no cover - compiled
    """:meth:`OccupancyGrid._occupied_centers_near_reference` in one pass: (K, 2) centres (m), block by
    block (row-major), and row-major within a block."""
    xmin, ymin, res = p[0], p[1], p[2]
    nx, ny, stride = np.int64(p[3]), np.int64(p[4]), np.int64(p[5])
    ix0 = max(np.int64(math.floor((x_m - radius_m - xmin) / res)), 0)
    ix1 = min(np.int64(math.floor((x_m + radius_m - xmin) / res)), nx - 1)
    iy0 = max(np.int64(math.floor((y_m - radius_m - ymin) / res)), 0)
    iy1 = min(np.int64(math.floor((y_m + radius_m - ymin) / res)), ny - 1)
    if ix0 > ix1 or iy0 > iy1:
        return np.zeros((0, 2))
    n = 0
    cap = 64
    out = np.empty((cap, 2))
    for by in range(iy0 // _BLOCK, iy1 // _BLOCK + 1):
        for bx in range(ix0 // _BLOCK, ix1 // _BLOCK + 1):
            if not blocks[by, bx]:
                continue
            jx0, jx1 = max(bx * _BLOCK, ix0), min((bx + 1) * _BLOCK, ix1 + 1)
            for iy in range(max(by * _BLOCK, iy0), min((by + 1) * _BLOCK, iy1 + 1)):
                row = iy * stride
                # Most rows of a block that holds a hit hold no occupied cell: a branch-free count first.
                count = 0
                for ix in range(jx0, jx1):
                    count += grid[row + ix] > l_occupied
                if count == 0:
                    continue
                for ix in range(jx0, jx1):
                    if grid[row + ix] > l_occupied:
                        if n == cap:
                            cap *= 2
                            grown = np.empty((cap, 2))
                            grown[:n] = out[:n]
                            out = grown
                        # The arithmetic of cell_centers_m: centre = min + (index + 0.5) * resolution.
                        out[n, 0] = (ix + 0.5) * res + xmin
                        out[n, 1] = (iy + 0.5) * res + ymin
                        n += 1
    return out[:n].copy()


def _steps_needed(step_cells: np.ndarray, hi32: np.ndarray, n_max: int) -> np.ndarray:
    """Per beam, how many of the steps k = 0 .. n_max - 1 a padded trace needs to give all its samples.

    With float32 samples s_k = min(k * step, hi) (monotonic in k), the first k whose product reaches
    ``hi`` gives the clamped end sample and every later k repeats it: a beam needs that k plus one steps,
    or all ``n_max`` when no k < n_max reaches ``hi``. The first such k lies within two of hi / step;
    the products are checked in float32, as the trace computes them.
    """
    q = hi32.astype(np.float64) / step_cells.astype(np.float64)
    k0 = np.maximum(np.floor(q) - 2.0, 0.0)
    ks = (k0[:, None] + np.arange(5.0)).astype(np.float32)
    reached = ks * step_cells[:, None] >= hi32[:, None]
    first = k0 + np.argmax(reached, axis=1)
    return np.where(first < n_max, first + 1, n_max).astype(np.int64)


def tree_detection_stats(
    grid: OccupancyGrid,
    centers_xy_m,
    radii_m,
    path_xy_m,
    range_m: float,
    *,
    tolerance_m: float | None = None,
) -> dict:
    """How much of the true forest the map found: an evaluation statistic, never used in flight.

    A tree (centre (N, 2) m, radius (N,) m) is *in range* when its trunk wall came within ``range_m``
    (m) of some point of the flown path (M, 2); it is *detected* when an occupied cell centre lies within
    its radius plus ``tolerance_m`` (default: one cell diagonal) of its centre. Returns
    ``trees_in_range``, ``trees_detected`` (of those in range) and ``detected_fraction`` (nan if none).
    """
    centers = np.asarray(centers_xy_m, dtype=float).reshape(-1, 2)
    radii = np.broadcast_to(np.asarray(radii_m, dtype=float), (centers.shape[0],))
    path = np.asarray(path_xy_m, dtype=float).reshape(-1, 2)
    range_m = check_positive("range_m", range_m)
    if tolerance_m is None:
        tol = math.sqrt(2.0) * grid.resolution_m
    else:
        tol = check_positive("tolerance_m", tolerance_m, allow_zero=True)
    if centers.shape[0] == 0 or path.shape[0] == 0:
        return {"trees_in_range": 0, "trees_detected": 0, "detected_fraction": float("nan")}
    d_path, _ = cKDTree(path).query(centers)
    in_range = d_path - radii <= range_m
    occ = grid.occupied_centers()
    if occ.shape[0]:
        d_occ, _ = cKDTree(occ).query(centers)
        detected = in_range & (d_occ <= radii + tol)
    else:
        detected = np.zeros(centers.shape[0], dtype=bool)
    n_in = int(in_range.sum())
    n_det = int(detected.sum())
    return {
        "trees_in_range": n_in,
        "trees_detected": n_det,
        "detected_fraction": (n_det / n_in) if n_in else float("nan"),
    }
