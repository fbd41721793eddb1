"""Local obstacle avoidance on the vehicle's own occupancy map: choose among constant-bank arcs.

Each decision predicts a fan of candidate paths from the current state with the point-mass kinematics
of eqs. 2-5 (level flight): bank ``phi`` held for ``arc_s`` seconds, then wings level for
``straight_s`` seconds. A constant-bank arc has turn radius v^2 / (g tan phi), so no candidate asks
for a tighter turn than the bank limit allows. A candidate is *free* when every sample stays farther
than the inflated radius (collision radius = half the span, plus ``margin_m``, plus half a cell
diagonal) from every occupied cell of the map:

- if the guidance's own bank command gives a free path, it is kept (the look-ahead stops where the
  path would reach the target's acceptance radius: there the guidance turns for the next one);
- otherwise the free candidate whose final heading is closest to the bearing from its end point to
  the target is flown (ties: the smaller bank);
- if no candidate is free, the vehicle banks as hard as allowed toward the side whose tightest arc
  stays clear longer.

Only the map is consulted, never the true scene: a sparser scan (a coarser LIDAR) leaves obstacles
out of the map, and the vehicle then finds them late (more, harder manoeuvres) or not at all. An
*avoidance manoeuvre* is counted each time avoidance starts overriding the guidance.
World frame ENU, heading counter-clockwise from east, positive bank turns left (``uasim.frames``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from uasim.flightsim.atmosphere import G0_MPS2
from uasim.flightsim.mapping import OccupancyGrid
from uasim._numba import NUMBA_CACHE, numba
from uasim.config import check_choice, check_positive, check_range
from uasim.errors import InputError

__all__ = ["AVOIDANCE_METHODS", "ArcAvoidance", "AvoidanceConfig", "predict_arcs"]

AVOIDANCE_METHODS = ("receding-horizon", "arc-fan")


@dataclass(frozen=True)
class AvoidanceConfig:
    """Settings of the avoidance (SI units).

    ``method``: ``"receding-horizon"`` (:mod:`uasim.flightsim.planner`, settings in ``SimConfig.planner``)
    or ``"arc-fan"`` (this module's one-step arc choice, the simple option kept for comparison).
    ``margin_m``, ``hysteresis_m`` and ``rate_hz`` apply to both; the rest to the arc fan:

    ``n_arcs`` bank values evenly spaced over [-max_bank, +max_bank] (odd, so wings level is one),
    each held ``arc_s`` (s) then straight for ``straight_s`` (s), sampled every ``sample_spacing_m``
    (m) of path; ``margin_m`` (m) is added to the collision radius; once overriding, the guidance's
    path must clear the obstacles by ``hysteresis_m`` (m) more before control returns to it;
    decisions are made at ``rate_hz`` (Hz) and held in between.
    """

    enabled: bool = True
    method: str = "receding-horizon"
    n_arcs: int = 13
    arc_s: float = 2.5
    straight_s: float = 1.5
    sample_spacing_m: float = 1.0
    margin_m: float = 1.0
    hysteresis_m: float = 0.5
    rate_hz: float = 5.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise InputError(f"enabled must be true or false, got {self.enabled!r}")
        check_choice("method", self.method, AVOIDANCE_METHODS)
        if isinstance(self.n_arcs, bool) or not isinstance(self.n_arcs, int) or self.n_arcs < 3 or self.n_arcs % 2 == 0:
            raise InputError(f"n_arcs must be an odd integer >= 3, got {self.n_arcs!r}")
        object.__setattr__(self, "arc_s", check_positive("arc_s", self.arc_s))
        object.__setattr__(self, "straight_s", check_positive("straight_s", self.straight_s, allow_zero=True))
        spacing = check_range("sample_spacing_m", self.sample_spacing_m, 0.0, 10.0, lo_open=True)
        object.__setattr__(self, "sample_spacing_m", spacing)
        object.__setattr__(self, "margin_m", check_positive("margin_m", self.margin_m, allow_zero=True))
        object.__setattr__(self, "hysteresis_m", check_positive("hysteresis_m", self.hysteresis_m, allow_zero=True))
        object.__setattr__(self, "rate_hz", check_positive("rate_hz", self.rate_hz))

    @property
    def horizon_s(self) -> float:
        """Look-ahead time of every candidate, s."""
        return self.arc_s + self.straight_s


def predict_arcs(
    x_m: float, y_m: float, psi_rad: float, v_mps: float, bank_rad, times_s, arc_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Level-flight paths holding each bank (A,) for ``arc_s`` s, then straight, at times (K,) s.

    Closed form of eqs. 2-5 with gamma = 0: psi(t) = psi0 + w min(t, arc_s), w = g tan(phi) / v, and
    on the arc x(t) = x0 + v t cos(psi0 + w t / 2) sinc(w t / 2) (likewise y with sin), exact for
    w = 0 too. Returns ``(x (A, K), y (A, K), psi (A, K))`` in metres and radians.
    """
    bank = np.asarray(bank_rad, dtype=float).reshape(-1)
    t = np.asarray(times_s, dtype=float).reshape(-1)
    w = (G0_MPS2 * np.tan(bank) / v_mps)[:, None]  # (A, 1)
    t_arc = np.minimum(t, arc_s)[None, :]
    t_str = np.maximum(t - arc_s, 0.0)[None, :]
    half = 0.5 * w * t_arc
    chord = v_mps * t_arc * np.sinc(half / np.pi)  # np.sinc(x) = sin(pi x) / (pi x)
    mid = psi_rad + half
    psi = psi_rad + w * t_arc
    x = x_m + chord * np.cos(mid) + v_mps * t_str * np.cos(psi)
    y = y_m + chord * np.sin(mid) + v_mps * t_str * np.sin(psi)
    return x, y, psi


class ArcAvoidance:
    """Arc-selection avoidance on an :class:`~uasim.flightsim.mapping.OccupancyGrid` (see the module doc).

    ``decide(...)`` returns the bank command to fly and whether it overrides the guidance;
    ``maneuvers`` counts the overrides that began after a stretch without one.
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        config: AvoidanceConfig = AvoidanceConfig(),
        *,
        max_bank_rad: float,
        collision_radius_m: float,
    ) -> None:
        if not isinstance(grid, OccupancyGrid):
            raise InputError(f"grid must be an OccupancyGrid, got {type(grid).__name__}")
        if not isinstance(config, AvoidanceConfig):
            raise InputError(f"config must be an AvoidanceConfig, got {type(config).__name__}")
        self.grid = grid
        self.config = config
        self.max_bank_rad = check_range("max_bank_rad", max_bank_rad, 0.0, math.pi / 2, lo_open=True, hi_open=True)
        self.collision_radius_m = check_positive("collision_radius_m", collision_radius_m)
        # An occupied cell centre can lie half a cell diagonal from the surface that made it occupied.
        self.inflated_radius_m = collision_radius_m + config.margin_m + grid.resolution_m * math.sqrt(0.5)
        self.banks_rad = np.linspace(-self.max_bank_rad, self.max_bank_rad, config.n_arcs)
        self.overriding = False
        self.maneuvers = 0
        self.decisions = 0
        self.last_clearance_m = math.inf
        self._fan_key: tuple | None = None
        self._fan_body: tuple | None = None
        self._times_key: float | None = None
        self._times: tuple | None = None

    def _samples(self, v_mps: float) -> np.ndarray:
        return self._time_terms(v_mps)[0]

    def predicted_path_m(self, x_m: float, y_m: float, psi_rad: float, v_mps: float, bank_rad: float,
                         target_xy_m=None, *, spacing_m: float = 2.0) -> np.ndarray:
        """(K, 2) the path (m, world) the arc fan predicts for ``bank_rad`` from (x, y, psi): the arc held
        for ``arc_s``, then straight for ``straight_s``; samples every ``spacing_m`` of path, the start first."""
        from uasim.flightsim.planner import primitive_path

        cfg = self.config
        n = max(2, int(math.ceil(v_mps * cfg.horizon_s / spacing_m)))
        t = np.linspace(0.0, cfg.horizon_s, n + 1)
        xa, ya, pa = primitive_path(x_m, y_m, psi_rad, v_mps, bank_rad, np.minimum(t, cfg.arc_s))
        straight = v_mps * np.maximum(t - cfg.arc_s, 0.0)
        return np.column_stack([xa + straight * np.cos(pa), ya + straight * np.sin(pa)])

    def _time_terms(self, v_mps: float) -> tuple[np.ndarray, ...]:
        """Sample times (K,) s and the bank-independent terms of :func:`predict_arcs` for them, per speed:
        ``(times, t_arc, v t_arc, v t_straight)`` (s, s, m, m)."""
        if self._times_key != v_mps:
            cfg = self.config
            n = max(2, int(math.ceil(v_mps * cfg.horizon_s / cfg.sample_spacing_m)))
            times = np.arange(1, n + 1) * (cfg.horizon_s / n)
            t_arc = np.minimum(times, cfg.arc_s)
            t_str = np.maximum(times - cfg.arc_s, 0.0)
            self._times = (times, t_arc, v_mps * t_arc, v_mps * t_str)
            self._times_key = v_mps
        return self._times

    def _path(self, x_m: float, y_m: float, psi_rad: float, v_mps: float, bank_rad: float, n_use: int):
        """``(x, y)`` (n_use,) m of :func:`predict_arcs` for one bank and the first ``n_use`` sample
        times: the same operations in the same order on 1-D arrays, with the speed's terms cached, so
        the same numbers for fewer numpy calls (it runs at every decision near obstacles)."""
        _, t_arc, vt_arc, vt_str = (a[:n_use] for a in self._time_terms(v_mps))
        w = G0_MPS2 * np.tan(np.array((bank_rad,))) / v_mps  # (1,): numpy's tan, as in predict_arcs
        half = 0.5 * w * t_arc
        chord = vt_arc * np.sinc(half / np.pi)
        mid = psi_rad + half
        psi = psi_rad + w * t_arc
        x = x_m + chord * np.cos(mid) + vt_str * np.cos(psi)
        y = y_m + chord * np.sin(mid) + vt_str * np.sin(psi)
        return x, y

    def _path_clearance(self, x_m: float, y_m: float, psi_rad: float, v_mps: float, bank_rad: float, n_use: int,
                        occ: np.ndarray) -> float:
        """Smallest distance (m) from the :meth:`_path` samples to the points ``occ`` (K, 2): the compiled
        :func:`_path_clearance_kernel`, the same numbers as ``_min_distance(*self._path(...), occ).min()``."""
        _, t_arc, vt_arc, vt_str = self._time_terms(v_mps)
        w = float((G0_MPS2 * np.tan(np.array((bank_rad,))) / v_mps)[0])  # numpy's tan, as in predict_arcs
        return _path_clearance_kernel(occ, float(x_m), float(y_m), float(psi_rad), w, t_arc, vt_arc, vt_str, n_use)

    def _fan(self, x_m: float, y_m: float, psi_rad: float, v_mps: float, n_use: int):
        """The candidate paths (A, n_use) and headings from the pose; the body-frame fan is cached per speed."""
        if self._fan_key != v_mps:
            self._fan_body = predict_arcs(0.0, 0.0, 0.0, v_mps, self.banks_rad, self._samples(v_mps), self.config.arc_s)
            self._fan_key = v_mps
        xb, yb, psi_b = (a[:, :n_use] for a in self._fan_body)
        c, s = math.cos(psi_rad), math.sin(psi_rad)
        return x_m + c * xb - s * yb, y_m + s * xb + c * yb, psi_rad + psi_b

    def decide(
        self,
        x_m: float,
        y_m: float,
        psi_rad: float,
        v_mps: float,
        guidance_bank_rad: float,
        target_xy_m,
        acceptance_radius_m: float = 0.0,
        *,
        next_target_xy_m=None,
    ) -> tuple[float, bool]:
        """Bank (rad) to fly now and whether it overrides ``guidance_bank_rad``.

        The look-ahead ends where a straight run would enter the target's ``acceptance_radius_m``
        (plus the inflated radius): beyond it the vehicle turns for the next target anyway, so
        ``next_target_xy_m`` (taken for the planners' common signature) is not used.
        """
        self.decisions += 1
        cfg = self.config
        r_inf = self.inflated_radius_m
        times = self._time_terms(v_mps)[0]
        tx, ty = float(target_xy_m[0]), float(target_xy_m[1])
        reach_m = max(math.hypot(tx - x_m, ty - y_m) - acceptance_radius_m, 0.0) + r_inf
        n_use = max(1, min(times.shape[0], int(reach_m / (v_mps * times[0]))))
        horizon_m = v_mps * float(times[n_use - 1])
        occ = self.grid.occupied_centers_near(x_m, y_m, horizon_m + r_inf)
        if occ.shape[0] == 0:
            self.overriding = False
            self.last_clearance_m = math.inf
            return guidance_bank_rad, False
        g_bank = min(max(guidance_bank_rad, -self.max_bank_rad), self.max_bank_rad)
        # The guidance's own path first: most decisions end here.
        g_clear = self._path_clearance(x_m, y_m, psi_rad, v_mps, g_bank, n_use, occ)
        needed = r_inf + (cfg.hysteresis_m if self.overriding else 0.0)
        self.last_clearance_m = g_clear
        if g_clear >= needed:
            self.overriding = False
            return guidance_bank_rad, False
        xs, ys, psi = self._fan(x_m, y_m, psi_rad, v_mps, n_use)
        # Candidates in order of preference: the final heading closest to the bearing from the arc's
        # end to the target, then the gentler bank (lexsort sorts by the last key first; it is stable).
        # The first free one in that order is the best free one, so the arcs are checked one by one
        # and the search stops there; most decisions check one or two.
        bearing = np.arctan2(ty - ys[:, -1], tx - xs[:, -1])
        err = np.abs((bearing - psi[:, -1] + np.pi) % (2.0 * np.pi) - np.pi)
        order = np.lexsort((np.abs(self.banks_rad), np.round(err, 9)))
        arc_dist = {}
        for a in order.tolist():
            dist = _min_distance_kernel(xs[a], ys[a], occ)  # (n_use,)
            if float(dist.min()) >= r_inf:
                bank = float(self.banks_rad[a])
                break
            arc_dist[a] = dist
        else:
            # No candidate is free: hardest bank toward the side whose tightest arc stays clear longer
            # (then: passes wider).
            dist = np.stack([arc_dist[0], arc_dist[len(self.banks_rad) - 1]])
            blocked = dist < r_inf
            run = np.where(blocked.any(axis=1), blocked.argmax(axis=1), n_use)
            right, left = (int(run[0]), float(dist[0].min())), (int(run[1]), float(dist[-1].min()))
            bank = self.max_bank_rad if left >= right else -self.max_bank_rad
        if not self.overriding:
            self.maneuvers += 1
        self.overriding = True
        return bank, True


# Above this many point pairs a k-d tree beats the dense distance matrix.
_DENSE_PAIRS = 40_000


def _min_distance(xs: np.ndarray, ys: np.ndarray, occ: np.ndarray) -> np.ndarray:
    """Distance (m) from each path sample (xs, ys of one shape) to the nearest of the points occ (K, 2)."""
    shape = xs.shape
    px, py = xs.reshape(-1), ys.reshape(-1)
    if px.size * occ.shape[0] <= _DENSE_PAIRS:
        # (K, samples) with the samples along the contiguous axis; the square root of the minimum of
        # the squares (sqrt is monotonic, so this is the minimum distance).
        d2 = np.subtract.outer(occ[:, 0], px)
        d2 *= d2
        dy = np.subtract.outer(occ[:, 1], py)
        dy *= dy
        d2 += dy
        return np.sqrt(d2.min(axis=0)).reshape(shape)
    dist, _ = cKDTree(occ).query(np.column_stack([px, py]))
    return dist.reshape(shape)


# ---- compiled paths (numba) -----------------------------------------------------------------------
# The same float64 operations in the same order as the numpy functions above (no fastmath). Sine and
# cosine are the C library's (math.sin / math.cos), which numpy's float64 sin and cos agree with on the
# x86-64 builds we run (the tests compare the two bit for bit); the tangent stays numpy's, computed by the
# caller, because numpy's SIMD float64 tan differs from the C library's in the last bit.
_SINC_EPS = float(np.finfo(float).eps)  # np.sinc's stand-in for a zero argument


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _min_distance_kernel(px, py, occ):  # pragma: no cover - compiled
    """:func:`_min_distance` for 1-D ``px``, ``py`` (n,) by the dense formula: sqrt of the smallest
    squared distance, (n,) metres."""
    n = px.shape[0]
    out = np.empty(n)
    for k in range(n):
        out[k] = math.sqrt(_nearest_d2(occ, px[k], py[k], np.inf))
    return out


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _nearest_d2(occ, x, y, best):  # pragma: no cover - compiled
    """The smaller of ``best`` and the squared distance (m^2) from (x, y) to the nearest row of ``occ``."""
    for j in range(occ.shape[0]):
        dx = occ[j, 0] - x
        dy = occ[j, 1] - y
        d2 = dx * dx + dy * dy
        if d2 < best:
            best = d2
    return best


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _path_clearance_kernel(occ, x_m, y_m, psi_rad, w, t_arc, vt_arc, vt_str, n_use):  # pragma: no cover - compiled
    """``_min_distance(*ArcAvoidance._path(...), occ).min()`` in one pass: the path of turn rate ``w``
    (rad/s) at the first ``n_use`` sample times (the cached terms of ArcAvoidance._time_terms), metres."""
    best = np.inf
    for k in range(n_use):
        half = 0.5 * w * t_arc[k]
        arg = np.pi * (half / np.pi)  # np.sinc(half / pi) = sin(pi x) / (pi x)
        if arg == 0.0:
            arg = _SINC_EPS
        chord = vt_arc[k] * (math.sin(arg) / arg)
        mid = psi_rad + half
        psi = psi_rad + w * t_arc[k]
        x = x_m + chord * math.cos(mid) + vt_str[k] * math.cos(psi)
        y = y_m + chord * math.sin(mid) + vt_str[k] * math.sin(psi)
        best = _nearest_d2(occ, x, y, best)
    return math.sqrt(best)
