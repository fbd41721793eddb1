"""An analytic world: vertical cylinders (trees) on a flat ground, and a 2-D LIDAR for it.

This makes flightsim usable and testable without Open3D or a USD scene. :class:`CylinderWorld`
implements :class:`~uasim.flightsim.protocols.ClearanceQuery` and :class:`AnalyticLidar2D` implements
:class:`~uasim.flightsim.protocols.RangeSensor`, both exactly (closed-form ray / cylinder intersections and
point / cylinder distances). The LIDAR casts in a compiled kernel (numba) that gives the same ranges
bit for bit as the vectorised numpy reference :meth:`AnalyticLidar2D.cast_reference`. World frame:
ENU (x east, y north, z up), metres.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from uasim.flightsim.protocols import RangeScan
from uasim._numba import NUMBA_CACHE, numba
from uasim.config import check_finite, check_positive, check_range
from uasim.errors import InputError

__all__ = ["AnalyticLidar2D", "CylinderWorld"]

# Number of nearest cylinder axes examined per query point before the exactness test below.
_K_NEAREST = 8
# Side (m) of the square buckets that index the cylinder axes for the compiled LIDAR.
_BUCKET_M = 16.0


class CylinderWorld:
    """Vertical solid cylinders standing on the ground plane ``z = ground_z_m``.

    Parameters
    ----------
    centers_xy_m : (N, 2) cylinder axes (world x, y, metres).
    radii_m : (N,) radii in metres (> 0).
    height_m : height of every cylinder above the ground, metres.
    ground_z_m : ground elevation, metres.
    """

    def __init__(self, centers_xy_m, radii_m, height_m: float = 30.0, ground_z_m: float = 0.0) -> None:
        centers = np.asarray(centers_xy_m, dtype=float)
        if centers.size == 0:
            centers = centers.reshape(0, 2)
        if centers.ndim != 2 or centers.shape[1] != 2:
            raise InputError(f"centers_xy_m must have shape (N, 2), got {centers.shape}")
        radii = np.broadcast_to(np.asarray(radii_m, dtype=float), (centers.shape[0],)).copy()
        if not np.all(np.isfinite(centers)):
            raise InputError("centers_xy_m must be finite")
        if radii.size and (not np.all(np.isfinite(radii)) or radii.min() <= 0):
            bad = radii[~(np.isfinite(radii) & (radii > 0))][0]
            raise InputError(f"radii_m must be > 0, got {float(bad)!r}")
        self.centers_xy_m = centers
        self.radii_m = radii
        self.height_m = check_positive("height_m", height_m)
        self.ground_z_m = check_finite("ground_z_m", ground_z_m)
        self.top_z_m = self.ground_z_m + self.height_m
        self.radius_max_m = float(radii.max()) if radii.size else 0.0
        self._tree = cKDTree(centers) if centers.shape[0] else None
        self._buckets: tuple | None = None

    def _bucket_index(self) -> tuple:
        """The axes binned into squares of _BUCKET_M: ``(params, starts, members, centers)`` where params
        = (x0, y0, cell, nbx, nby) as floats, cylinders ``members[starts[b]:starts[b + 1]]`` (sorted)
        lie in bucket b = by * nbx + bx, and ``centers`` is a C-contiguous copy of the axes (N, 2)."""
        if self._buckets is None:
            c = np.ascontiguousarray(self.centers_xy_m)
            if c.shape[0] == 0:
                params = np.array([0.0, 0.0, _BUCKET_M, 1.0, 1.0])
                self._buckets = (params, np.zeros(2, dtype=np.int64), np.zeros(0, dtype=np.int64), c)
                return self._buckets
            lo = c.min(axis=0)
            nb = np.floor((c.max(axis=0) - lo) / _BUCKET_M).astype(np.int64) + 1
            b = np.floor((c - lo) / _BUCKET_M).astype(np.int64)
            key = b[:, 1] * nb[0] + b[:, 0]
            members = np.argsort(key, kind="stable").astype(np.int64)
            starts = np.zeros(int(nb[0] * nb[1]) + 1, dtype=np.int64)
            np.cumsum(np.bincount(key, minlength=int(nb[0] * nb[1])), out=starts[1:])
            params = np.array([lo[0], lo[1], _BUCKET_M, float(nb[0]), float(nb[1])])
            self._buckets = (params, starts, members, c)
        return self._buckets

    def __len__(self) -> int:
        return int(self.centers_xy_m.shape[0])

    def surface_distance_xy_m(self, points_xy_m: np.ndarray) -> np.ndarray:
        """(N,) signed horizontal distance from each point (N, 2) to the nearest cylinder wall, metres.

        Negative inside a cylinder; ``inf`` when the world has no cylinders. Exact: the k nearest axes
        are checked, and the few points whose answer could come from a farther, wider cylinder are
        recomputed against all cylinders.
        """
        pts = np.asarray(points_xy_m, dtype=float).reshape(-1, 2)
        n = len(self)
        if n == 0 or pts.shape[0] == 0:
            return np.full(pts.shape[0], np.inf)
        k = min(_K_NEAREST, n)
        dist, idx = self._tree.query(pts, k=k)
        dist = dist.reshape(pts.shape[0], k)
        idx = idx.reshape(pts.shape[0], k)
        best = np.min(dist - self.radii_m[idx], axis=1)
        if k < n:
            # A cylinder beyond the k nearest axes is at least dist[:, -1] - r_max away.
            unsure = best > dist[:, -1] - self.radius_max_m
            if np.any(unsure):
                diff = pts[unsure, None, :] - self.centers_xy_m[None, :, :]
                best[unsure] = np.min(np.hypot(diff[..., 0], diff[..., 1]) - self.radii_m, axis=1)
        return best

    def clearance_m(self, points_w: np.ndarray) -> np.ndarray:
        """(N,) distance (m) from each point (N, 3) to the nearest surface (cylinder or ground).

        Zero inside a cylinder or below the ground. All cylinders share one height, so the nearest
        cylinder in 3-D is the one with the nearest wall in plan view.
        """
        pts = np.asarray(points_w, dtype=float).reshape(-1, 3)
        d_ground = np.maximum(pts[:, 2] - self.ground_z_m, 0.0)
        if len(self) == 0:
            return d_ground
        radial = np.maximum(self.surface_distance_xy_m(pts[:, :2]), 0.0)
        above = np.maximum(pts[:, 2] - self.top_z_m, 0.0)
        return np.minimum(d_ground, np.hypot(radial, above))

    def cylinders_near(self, point_xy_m, radius_m: float) -> np.ndarray:
        """Indices (int64) of the cylinders whose wall comes within ``radius_m`` (m) of a plan point."""
        if len(self) == 0:
            return np.zeros(0, dtype=np.int64)
        idx = np.asarray(
            self._tree.query_ball_point(np.asarray(point_xy_m, float), radius_m + self.radius_max_m), dtype=np.int64
        )
        return np.sort(idx)


class AnalyticLidar2D:
    """A planar scanning LIDAR ray cast exactly against a :class:`CylinderWorld` (and its ground).

    Beams lie in the body x-y plane at azimuths from ``-horizontal_fov_deg/2`` in steps of
    ``horizontal_resolution_deg`` (counter-clockwise, 0 = body +x), rotated by the full vehicle pose,
    so a banked vehicle's scan plane tilts and may hit the ground. Ranges get zero-mean Gaussian
    noise of ``noise_stddev_m`` (m) on hits.

    The default SWaP is the Hokuyo UTM-30LX (30 m range, 0.21 kg, 12 V at 0.7 A = 8.4 W), from the
    Hokuyo UTM-30LX datasheet (https://www.hokuyo-aut.jp/search/single.php?serial=169).
    """

    def __init__(
        self,
        world: CylinderWorld,
        *,
        horizontal_resolution_deg: float = 1.0,
        horizontal_fov_deg: float = 360.0,
        range_max_m: float = 30.0,
        rate_hz: float = 10.0,
        mass_kg: float = 0.21,
        power_w: float = 8.4,
        noise_stddev_m: float = 0.0,
        name: str = "analytic_lidar_2d",
    ) -> None:
        if not isinstance(world, CylinderWorld):
            raise InputError(f"world must be a CylinderWorld, got {type(world).__name__}")
        self.world = world
        self.horizontal_resolution_deg = check_range(
            "horizontal_resolution_deg", horizontal_resolution_deg, 0.0, 360.0, lo_open=True
        )
        self.horizontal_fov_deg = check_range("horizontal_fov_deg", horizontal_fov_deg, 0.0, 360.0, lo_open=True)
        self.range_max_m = check_positive("range_max_m", range_max_m)
        self.rate_hz = check_positive("rate_hz", rate_hz)
        self.mass_kg = check_positive("mass_kg", mass_kg, allow_zero=True)
        self.power_w = check_positive("power_w", power_w, allow_zero=True)
        self.noise_stddev_m = check_positive("noise_stddev_m", noise_stddev_m, allow_zero=True)
        if not isinstance(name, str) or not name:
            raise InputError(f"name must be a non-empty string, got {name!r}")
        self.name = name
        fov, res = self.horizontal_fov_deg, self.horizontal_resolution_deg
        if fov >= 360.0:
            n = max(1, int(round(360.0 / res)))
            az_deg = -180.0 + res * np.arange(n)
        else:
            n = int(math.floor(fov / res + 1e-9)) + 1
            az_deg = -fov / 2.0 + res * np.arange(n)
        self._geo: np.ndarray | None = None  # the kernel's (ground z, top z, range, largest radius), m
        self.azimuths_rad = np.deg2rad(az_deg)
        self.directions_b = np.stack(
            [np.cos(self.azimuths_rad), np.sin(self.azimuths_rad), np.zeros(n)], axis=1
        )

    @property
    def n_beams(self) -> int:
        """Number of beams per scan."""
        return int(self.directions_b.shape[0])

    def cast(self, origin_w, directions_w) -> np.ndarray:
        """(M,) distance (m) along unit ``directions_w`` (M, 3) from ``origin_w`` (3,) to the first
        surface, ``inf`` where nothing lies within ``range_max_m``. Exact for the cylinders and ground.

        One compiled pass over the beams and the cylinders within reach (:func:`_cast_kernel`); the same
        float64 operations as :meth:`cast_reference`, so the same distances bit for bit.
        """
        o = np.ascontiguousarray(origin_w, dtype=float).reshape(3)
        d = np.ascontiguousarray(directions_w, dtype=float).reshape(-1, 3)
        t, _ = self._cast(o, d)
        return t

    def _cast(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(t, endpoints)`` of the kernel for a float64 origin (3,) and directions (M, 3)."""
        world = self.world
        params, starts, members, centers = world._bucket_index()
        geo = self._geo
        if geo is None:
            geo = self._geo = np.array([world.ground_z_m, world.top_z_m, self.range_max_m, world.radius_max_m])
        return _cast_kernel(o, d, centers, world.radii_m, params, starts, members, geo)

    def cast_reference(self, origin_w, directions_w) -> np.ndarray:
        """:meth:`cast` in vectorised numpy over (beams, nearby cylinders): the reference the compiled
        kernel is checked against."""
        world = self.world
        o = np.asarray(origin_w, dtype=float).reshape(3)
        d = np.asarray(directions_w, dtype=float).reshape(-1, 3)
        t_best = np.full(d.shape[0], np.inf)
        # Ground plane z = ground_z_m, seen by downward beams.
        down = d[:, 2] < 0.0
        if o[2] >= world.ground_z_m:
            t_best[down] = (world.ground_z_m - o[2]) / d[down, 2]
        near = world.cylinders_near(o[:2], self.range_max_m)
        if near.size:
            f = o[None, :2] - world.centers_xy_m[near]  # (J, 2)
            r = world.radii_m[near]
            a = d[:, 0] ** 2 + d[:, 1] ** 2  # (M,)
            b = d[:, 0:1] * f[None, :, 0] + d[:, 1:2] * f[None, :, 1]  # (M, J)
            c = np.sum(f * f, axis=1) - r * r  # (J,)
            disc = b * b - a[:, None] * c[None, :]
            side = (a[:, None] > 1e-18) & (disc >= 0.0)
            sq = np.sqrt(np.where(side, disc, 0.0))
            a_safe = np.where(a > 1e-18, a, 1.0)[:, None]
            t_in = np.where(side, (-b - sq) / a_safe, np.inf)
            t_out = np.where(side, (-b + sq) / a_safe, -np.inf)
            # Vertical beams inside a cylinder's footprint meet its top or bottom cap.
            vertical_inside = (a[:, None] <= 1e-18) & (c[None, :] <= 0.0)
            t_in = np.where(vertical_inside, -np.inf, t_in)
            t_out = np.where(vertical_inside, np.inf, t_out)
            # Slab of heights ground_z_m..top_z_m along each beam.
            dz = d[:, 2]
            flat = np.abs(dz) < 1e-12
            dz_safe = np.where(flat, 1.0, dz)
            t1 = (world.ground_z_m - o[2]) / dz_safe
            t2 = (world.top_z_m - o[2]) / dz_safe
            inside_slab = world.ground_z_m <= o[2] <= world.top_z_m
            tz_lo = np.where(flat, -np.inf if inside_slab else np.inf, np.minimum(t1, t2))
            tz_hi = np.where(flat, np.inf if inside_slab else -np.inf, np.maximum(t1, t2))
            entry = np.maximum(np.maximum(t_in, tz_lo[:, None]), 0.0)
            exit_ = np.minimum(t_out, tz_hi[:, None])
            t_cyl = np.where(entry <= exit_, entry, np.inf)
            t_best = np.minimum(t_best, t_cyl.min(axis=1))
        t_best[t_best > self.range_max_m] = np.inf
        return t_best

    def sense(self, world_from_body: np.ndarray, t_s: float, rng: np.random.Generator) -> RangeScan:
        """Scan from the body pose ``world_from_body`` (4, 4); ``t_s`` (s) is unused (a static world)."""
        pose = np.asarray(world_from_body, dtype=float)
        if pose.shape != (4, 4):
            raise InputError(f"world_from_body must have shape (4, 4), got {pose.shape}")
        origin = pose[:3, 3].copy()
        dirs = self.directions_b @ pose[:3, :3].T
        t, ends = self._cast(origin, dirs)
        hit = np.isfinite(t)
        if self.noise_stddev_m > 0.0:
            rng_m = np.where(hit, t, self.range_max_m)
            noise = rng.normal(0.0, self.noise_stddev_m, size=t.shape[0])
            rng_m = np.where(hit, np.clip(rng_m + noise, 0.0, self.range_max_m), rng_m)
            ends = origin + dirs * rng_m[:, None]
        return RangeScan(origin_w=origin, endpoints_w=ends, hit=hit)


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _cast_kernel(o, d, centers, radii, buckets, starts, members, geo):  # pragma: no cover - compiled
    """:meth:`AnalyticLidar2D.cast_reference` beam by beam: ``(t (M,), endpoints (M, 3))`` with the
    endpoint at range t on a hit and at the range limit on a miss.

    ``buckets`` = (x0, y0, cell, nbx, nby) and ``starts`` / ``members`` index the cylinder axes
    (CylinderWorld._bucket_index); ``geo`` = (ground z, top z, range limit, largest radius), metres.
    The cylinders examined are those whose axis lies within range + largest radius of the origin (the
    reference's ball query); any farther one is beyond the range limit, so the answer is the same.
    """
    ground, top, range_max, r_max = geo[0], geo[1], geo[2], geo[3]
    ox, oy, oz = o[0], o[1], o[2]
    m = d.shape[0]
    # The cylinders within reach, in index order.
    reach = range_max + r_max
    x0, y0, cell = buckets[0], buckets[1], buckets[2]
    nbx, nby = np.int64(buckets[3]), np.int64(buckets[4])
    bx0 = max(np.int64(math.floor((ox - reach - x0) / cell)), 0)
    bx1 = min(np.int64(math.floor((ox + reach - x0) / cell)), nbx - 1)
    by0 = max(np.int64(math.floor((oy - reach - y0) / cell)), 0)
    by1 = min(np.int64(math.floor((oy + reach - y0) / cell)), nby - 1)
    near_n = 0
    for by in range(by0, by1 + 1):
        for bx in range(bx0, bx1 + 1):
            b = by * nbx + bx
            near_n += starts[b + 1] - starts[b]
    fx = np.empty(near_n)
    fy = np.empty(near_n)
    cc = np.empty(near_n)
    j = 0
    reach2 = reach * reach
    for by in range(by0, by1 + 1):
        for bx in range(bx0, bx1 + 1):
            b = by * nbx + bx
            for q in range(starts[b], starts[b + 1]):
                c = members[q]
                f0 = ox - centers[c, 0]
                f1 = oy - centers[c, 1]
                if f0 * f0 + f1 * f1 <= reach2 * (1.0 + 1e-9):
                    r = radii[c]
                    fx[j] = f0
                    fy[j] = f1
                    cc[j] = (f0 * f0 + f1 * f1) - r * r
                    j += 1
    near_n = j
    inside_slab = ground <= oz <= top
    t_out_all = np.empty(m)
    ends = np.empty((m, 3))
    for i in range(m):
        dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
        t_best = np.inf
        if oz >= ground and dz < 0.0:
            t_best = (ground - oz) / dz
        if near_n > 0:
            a = dx * dx + dy * dy
            flat = abs(dz) < 1e-12
            if flat:
                tz_lo = -np.inf if inside_slab else np.inf
                tz_hi = np.inf if inside_slab else -np.inf
            else:
                t1 = (ground - oz) / dz
                t2 = (top - oz) / dz
                tz_lo = min(t1, t2)
                tz_hi = max(t1, t2)
            a_pos = a > 1e-18
            a_safe = a if a_pos else 1.0
            t_min = np.inf
            for jj in range(near_n):
                bb = dx * fx[jj] + dy * fy[jj]
                c = cc[jj]
                disc = bb * bb - a * c
                if a_pos and disc >= 0.0:
                    sq = math.sqrt(disc)
                    t_in = (-bb - sq) / a_safe
                    t_out = (-bb + sq) / a_safe
                elif not a_pos and c <= 0.0:
                    t_in = -np.inf  # a vertical beam inside the footprint meets the top or bottom cap
                    t_out = np.inf
                else:
                    t_in = np.inf
                    t_out = -np.inf
                entry = max(max(t_in, tz_lo), 0.0)
                exit_ = min(t_out, tz_hi)
                t_cyl = entry if entry <= exit_ else np.inf
                if t_cyl < t_min:
                    t_min = t_cyl
            if t_min < t_best:
                t_best = t_min
        if t_best > range_max:
            t_best = np.inf
        t_out_all[i] = t_best
        rng_m = t_best if t_best < np.inf else range_max
        ends[i, 0] = ox + dx * rng_m
        ends[i, 1] = oy + dy * rng_m
        ends[i, 2] = oz + dz * rng_m
    return t_out_all, ends
