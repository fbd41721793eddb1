"""Receding-horizon avoidance over motion primitives, with an escape check (no inevitable collision states).

A fixed wing cannot stop. A planner that looks a few seconds ahead and flies whatever is clear for that
long can enter a pocket it cannot turn out of: an *inevitable collision state* (Fraichard and Asama,
"Inevitable collision states: a step towards safer robots?", Advanced Robotics 18(10), 2004). This
planner searches sequences of motion primitives and accepts only plans that end where the vehicle can
still escape:

- A **primitive** holds one bank angle for ``primitive_s`` seconds in level flight (the closed form of
  eqs. 2-5 with gamma = 0, as :func:`uasim.flightsim.avoidance.predict_arcs`): ``n_banks`` banks evenly
  spaced over [-phi_max, +phi_max], so the tightest turn has radius v^2 / (g tan phi_max). A plan is
  ``depth`` primitives (7^3 = 343 sequences by default), searched breadth first with pruning: a
  primitive that is blocked blocks every plan through it.
- A plan is **clear** when every sample along it lies farther than the inflated radius (collision
  radius + margin + half a map cell's diagonal, as the arc fan) from every occupied map cell, and
  every sample within ``known_free_m`` (m of path) of the vehicle lies in space the map has observed
  (a cell, or one within ``observed_dilation_m``, updated by a scan): unknown space near the vehicle
  is not taken as free.
- Its end state must have an **escape**: two constant-bank arcs (any of the banks), together as long
  as a full-bank turn through ``escape_turn_deg`` (180 by default: 72 m at 15 m/s), clear of every
  occupied cell. A plan with an escape is a *safe* plan.
- Among safe plans the cheapest is flown; cost = progress toward the target (the change of the Dubins
  distance, turn then straight at the turn radius, into the target's acceptance disc, per metre of
  horizon: a target just beside the vehicle inside its turning circle counts as far, so the planner
  swings wide instead of circling it) + a small bank effort + a cost for reversing the side the last
  plan turned to (the planner remembers its choice, so it does not dither between two gaps) + a cost
  for passing closer than ``comfort_m`` beyond the inflated radius (+ optionally the heading error at
  the end, ``heading_cost``).
- When no plan is safe, the cheapest clear plan is flown; when none is clear, the plan that stays
  clear longest. ``statistics()`` counts how often each happened.

Only the map is consulted, never the true scene. Decisions are made at the avoidance's ``rate_hz``;
between them the first primitive's bank is held. When the guidance's own bank, held for the horizon,
gives a safe plan, the guidance flies (no override). The guidance's path is predicted as pure pursuit
of its target (bank proportional to the heading error, with the guidance's ``heading_kp``), and its
check ends where it enters the target's acceptance radius: there the guidance turns for the next one. The search runs as one compiled kernel (numba).
World frame ENU, heading counter-clockwise from east, positive bank turns left (``uasim.frames``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uasim.flightsim.atmosphere import G0_MPS2
from uasim.flightsim.mapping import _BLOCK, OccupancyGrid
from uasim._numba import NUMBA_CACHE, numba
from uasim.config import check_positive, check_range
from uasim.errors import InputError

__all__ = ["PlannerConfig", "RecedingHorizonPlanner", "primitive_path"]


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of the receding-horizon planner (SI units; see the module doc).

    ``n_banks`` (odd, >= 3) banks per primitive, ``depth`` (1-4) primitives per plan, each held
    ``primitive_s`` (s); samples every ``sample_spacing_m`` (m) of path; ``escape_turn_deg`` (deg) the
    full-bank turn a plan's end must have clear; ``known_free_m`` (m of path) within which samples must
    be in observed space, ``observed_dilation_m`` (m) how near an observed cell counts;
    ``comfort_m`` (m) the extra clearance below which a plan pays; ``switch_cost``, ``bank_cost``,
    ``heading_cost``, ``clearance_cost`` the cost weights (progress has weight 1).
    """

    n_banks: int = 7
    depth: int = 3
    primitive_s: float = 1.5
    sample_spacing_m: float = 1.0
    escape_turn_deg: float = 180.0
    known_free_m: float = 10.0
    observed_dilation_m: float = 1.0
    comfort_m: float = 2.0
    switch_cost: float = 0.3
    bank_cost: float = 0.05
    heading_cost: float = 0.0
    clearance_cost: float = 0.3

    def __post_init__(self) -> None:
        if isinstance(self.n_banks, bool) or not isinstance(self.n_banks, int) or self.n_banks < 3 or self.n_banks % 2 == 0 \
                or self.n_banks > 15:
            raise InputError(f"n_banks must be an odd integer from 3 to 15, got {self.n_banks!r}")
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or not 1 <= self.depth <= 4:
            raise InputError(f"depth must be an integer from 1 to 4, got {self.depth!r}")
        object.__setattr__(self, "primitive_s", check_range("primitive_s", self.primitive_s, 0.0, 10.0, lo_open=True))
        object.__setattr__(self, "sample_spacing_m",
                           check_range("sample_spacing_m", self.sample_spacing_m, 0.0, 10.0, lo_open=True))
        object.__setattr__(self, "escape_turn_deg",
                           check_range("escape_turn_deg", self.escape_turn_deg, 0.0, 360.0))
        for name in ("known_free_m", "observed_dilation_m", "comfort_m", "switch_cost", "bank_cost",
                     "heading_cost", "clearance_cost"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name), allow_zero=True))

    @property
    def horizon_s(self) -> float:
        """Duration of a whole plan, s."""
        return self.depth * self.primitive_s


def primitive_path(x_m: float, y_m: float, psi_rad: float, v_mps: float, bank_rad: float, times_s) -> tuple:
    """``(x, y, psi)`` (K,) after holding ``bank_rad`` for each of ``times_s`` (K,) s in level flight:
    psi = psi0 + w t with w = g tan(phi) / v, x = x0 + v t cos(psi0 + w t / 2) sinc(w t / 2) (same
    for y with sin): a circle of radius v^2 / (g tan phi), exact for phi = 0 too. Metres, radians."""
    t = np.asarray(times_s, dtype=float)
    w = G0_MPS2 * math.tan(bank_rad) / v_mps
    half = 0.5 * w * t
    chord = v_mps * t * np.sinc(half / np.pi)
    return x_m + chord * np.cos(psi_rad + half), y_m + chord * np.sin(psi_rad + half), psi_rad + w * t


class RecedingHorizonPlanner:
    """The receding-horizon planner on an :class:`~uasim.flightsim.mapping.OccupancyGrid` (module doc).

    ``map_reach_m`` (m): how far from the vehicle the map can have changed since the previous decision
    (the sensors' reach plus the distance flown between decisions); ``None`` re-examines the whole
    planning reach each time. ``pursuit_gain``: the guidance's bank per radian of heading error.

    ``decide(...)`` has the signature of :meth:`uasim.flightsim.avoidance.ArcAvoidance.decide`: the bank
    (rad) to fly now and whether it overrides the guidance. ``maneuvers`` counts the overrides that
    began after a stretch without one; ``plan`` holds the banks of the last plan flown (NaN for a
    primitive that follows the guidance's pursuit law).
    """

    def __init__(self, grid: OccupancyGrid, config: PlannerConfig = PlannerConfig(), *, max_bank_rad: float,
                 collision_radius_m: float, margin_m: float = 1.0, hysteresis_m: float = 0.5,
                 pursuit_gain: float = 1.0, map_reach_m: float | None = None) -> None:
        if not isinstance(grid, OccupancyGrid):
            raise InputError(f"grid must be an OccupancyGrid, got {type(grid).__name__}")
        if not isinstance(config, PlannerConfig):
            raise InputError(f"config must be a PlannerConfig, got {type(config).__name__}")
        self.grid = grid
        self.config = config
        self.max_bank_rad = check_range("max_bank_rad", max_bank_rad, 0.0, math.pi / 2, lo_open=True, hi_open=True)
        self.collision_radius_m = check_positive("collision_radius_m", collision_radius_m)
        self.margin_m = check_positive("margin_m", margin_m, allow_zero=True)
        self.hysteresis_m = check_positive("hysteresis_m", hysteresis_m, allow_zero=True)
        self.pursuit_gain = check_positive("pursuit_gain", pursuit_gain)
        self.map_reach_m = None if map_reach_m is None else check_positive("map_reach_m", map_reach_m)
        self.inflated_radius_m = collision_radius_m + margin_m + grid.resolution_m * math.sqrt(0.5)
        self.banks_rad = np.linspace(-self.max_bank_rad, self.max_bank_rad, config.n_banks)
        # The search's options per primitive: each bank held, and (NaN) the guidance's pursuit law.
        self._options = np.append(self.banks_rad, np.nan)
        # The distance field: per map cell, the distance (m) from its centre to the nearest occupied
        # cell centre within _stamp_r, and that centre, so a lookup anywhere gives the exact distance
        # (_lookup); kept up to date near the vehicle as the map changes (_sync).
        self._field: np.ndarray | None = None
        self._stamped: np.ndarray | None = None
        self._stamp_r = self.inflated_radius_m + config.comfort_m + self.hysteresis_m
        self.overriding = False
        self.maneuvers = 0
        self.decisions = 0
        self.searches = 0
        self.safe_plans = 0
        self.clear_plans = 0
        self.blocked_plans = 0
        self.last_clearance_m = math.inf
        self.plan = np.zeros(config.depth)
        self._side = 0.0  # sign of the last plan's first turn (memory of the side chosen)

    def statistics(self) -> dict:
        """Plain counts: decisions, searches, and how the searches ended (safe / clear only / blocked)."""
        return {"decisions": int(self.decisions), "searches": int(self.searches), "safe": int(self.safe_plans),
                "clear_without_escape": int(self.clear_plans), "blocked": int(self.blocked_plans),
                "maneuvers": int(self.maneuvers)}

    def decide(self, x_m: float, y_m: float, psi_rad: float, v_mps: float, guidance_bank_rad: float,
               target_xy_m, acceptance_radius_m: float = 0.0, *, next_target_xy_m=None) -> tuple[float, bool]:
        """Bank (rad) to fly now and whether it overrides ``guidance_bank_rad`` (module doc).

        ``next_target_xy_m``: the target after this one (``None`` on the last leg); the guidance's
        predicted path turns for it once it enters the acceptance radius of this one."""
        self.decisions += 1
        cfg = self.config
        r_inf = self.inflated_radius_m
        turn_r = v_mps**2 / (G0_MPS2 * math.tan(self.max_bank_rad))
        horizon_m = v_mps * cfg.horizon_s
        escape_m = turn_r * math.radians(cfg.escape_turn_deg)
        reach = horizon_m + min(escape_m, 2.0 * turn_r) + r_inf + cfg.comfort_m + 1.0
        if not self._sync(x_m, y_m, reach):
            self.last_clearance_m = math.inf
            return self._keep_guidance(guidance_bank_rad)
        dist, res = self._field, self.grid.resolution_m
        x0w, y0w = self.grid.xmin_m, self.grid.ymin_m
        obs, ox0, oy0 = self._observed_window(x_m, y_m, cfg.known_free_m + r_inf)
        tx, ty = float(target_xy_m[0]), float(target_xy_m[1])
        nxt = (tx, ty) if next_target_xy_m is None else (float(next_target_xy_m[0]), float(next_target_xy_m[1]))
        n_per = max(2, int(math.ceil(v_mps * cfg.primitive_s / cfg.sample_spacing_m)))
        n_esc = max(2, int(math.ceil(escape_m / cfg.sample_spacing_m))) if cfg.escape_turn_deg > 0 else 0
        params = np.array([x_m, y_m, psi_rad, v_mps, cfg.primitive_s, r_inf, cfg.comfort_m, cfg.known_free_m,
                           tx, ty, self.max_bank_rad, escape_m, x0w, y0w, res, self._side, cfg.switch_cost,
                           cfg.bank_cost, cfg.heading_cost, cfg.clearance_cost, self.grid.resolution_m, ox0, oy0,
                           self.hysteresis_m if self.overriding else 0.0, max(acceptance_radius_m, 0.0),
                           float(n_per), nxt[0], nxt[1], 1.0 if next_target_xy_m is not None else 0.0,
                           self.pursuit_gain])
        # The guidance's own bank held for the whole horizon first: most decisions end there.
        g_status, g_clear = _guidance_check(params, dist, obs, self.banks_rad, cfg.depth, n_esc)
        self.last_clearance_m = g_clear
        if g_status == 2:
            return self._keep_guidance(guidance_bank_rad)
        self.searches += 1
        status, first = _search(params, dist, obs, self._options, self.banks_rad, cfg.depth, n_per, n_esc)
        if status == 2:
            self.safe_plans += 1
        elif g_status == 1:
            # Nothing safe: the guidance's clear path is as good as any other clear one.
            self.clear_plans += 1
            return self._keep_guidance(guidance_bank_rad)
        elif status == 1:
            self.clear_plans += 1
        else:
            self.blocked_plans += 1
        self.plan = self._options[first]
        if math.isnan(self.plan[0]):
            # The pursuit law as the plan predicted it, not the guidance's own PID output.
            bank = _pursuit_bank(x_m, y_m, psi_rad, tx, ty, self.pursuit_gain, self.max_bank_rad)
        else:
            bank = float(self.plan[0])
        if bank != 0.0:
            self._side = math.copysign(1.0, bank)
        if not self.overriding:
            self.maneuvers += 1
        self.overriding = True
        return bank, True

    def predicted_path_m(self, x_m: float, y_m: float, psi_rad: float, v_mps: float, bank_rad: float,
                         target_xy_m, *, spacing_m: float = 2.0) -> np.ndarray:
        """(K, 2) the path (m, world) of the last plan from (x, y, psi): each primitive of :attr:`plan`
        held for ``primitive_s`` (a NaN one flown by the pursuit law toward ``target_xy_m``), sampled
        about every ``spacing_m`` of path, the start first. ``bank_rad`` (the bank flown now) is not
        needed: the plan holds it."""
        cfg = self.config
        n = max(2, int(math.ceil(v_mps * cfg.primitive_s / spacing_m)))
        dt = cfg.primitive_s / n
        tx, ty = float(target_xy_m[0]), float(target_xy_m[1])
        out = [(x_m, y_m)]
        x, y, psi = x_m, y_m, psi_rad
        for bank in self.plan.tolist():
            if math.isnan(bank):
                for _ in range(n):
                    x, y, psi = _pursuit_step(x, y, psi, tx, ty, v_mps, self.pursuit_gain, self.max_bank_rad, dt)
                    out.append((x, y))
            else:
                xs, ys, ps = primitive_path(x, y, psi, v_mps, bank, dt * np.arange(1, n + 1))
                out.extend(zip(xs.tolist(), ys.tolist()))
                x, y, psi = float(xs[-1]), float(ys[-1]), float(ps[-1])
        return np.asarray(out, dtype=float)

    def _keep_guidance(self, guidance_bank_rad: float) -> tuple[float, bool]:
        """Leave control to the guidance: no override, and no side remembered."""
        self.overriding = False
        self._side = 0.0
        return guidance_bank_rad, False

    def _sync(self, x_m: float, y_m: float, reach_m: float) -> bool:
        """Bring the distance field up to date with the map and say whether any occupied cell lies within
        ``reach_m`` of (x, y).

        Newly occupied cells are stamped (those with a 4-neighbour not occupied: the nearest occupied
        cell to any free point is one of them) and the field is recomputed around cells no longer
        occupied. Only cells within ``map_reach_m`` of the vehicle are examined (the map changes only
        within the sensors' reach of the vehicle's positions since the last decision); without it,
        the whole ``reach_m``.
        """
        g = self.grid
        if g._log is None:
            return False
        if self._field is None:
            self._field = np.zeros((3, g.ny, g.nx), dtype=np.float64)
            self._field[0] = _BIG
            self._stamped = np.zeros((g.ny, g.nx), dtype=np.uint8)
        sync_m = reach_m if self.map_reach_m is None else self.map_reach_m
        res = g.resolution_m
        ix0 = max(int(math.floor((x_m - sync_m - g.xmin_m) / res)), 0)
        ix1 = min(int(math.floor((x_m + sync_m - g.xmin_m) / res)), g.nx - 1)
        iy0 = max(int(math.floor((y_m - sync_m - g.ymin_m) / res)), 0)
        iy1 = min(int(math.floor((y_m + sync_m - g.ymin_m) / res)), g.ny - 1)
        if ix0 <= ix1 and iy0 <= iy1:
            _sync_field(g.log_odds, g._blocks, _BLOCK, np.float32(g.l_occupied), self._stamped, self._field,
                        ix0, ix1, iy0, iy1, self._stamp_r, res)
        return g.occupied_centers_near(x_m, y_m, reach_m).shape[0] > 0

    def _observed_window(self, x_m: float, y_m: float, radius_m: float) -> tuple[np.ndarray, float, float]:
        """A bool window (map cells) of observed space around (x, y), dilated by ``observed_dilation_m``,
        and its lower-left corner (m)."""
        g = self.grid
        res = g.resolution_m
        pad = int(math.ceil(self.config.observed_dilation_m / res))
        ix0 = int(math.floor((x_m - radius_m - g.xmin_m) / res)) - pad
        iy0 = int(math.floor((y_m - radius_m - g.ymin_m) / res)) - pad
        n = int(math.ceil(2 * radius_m / res)) + 2 * pad + 1
        lo = g.log_odds
        window = np.zeros((n, n), dtype=np.bool_)
        sx0, sy0 = max(ix0, 0), max(iy0, 0)
        sx1, sy1 = min(ix0 + n, g.nx), min(iy0 + n, g.ny)
        if sx0 < sx1 and sy0 < sy1:
            window[sy0 - iy0: sy1 - iy0, sx0 - ix0: sx1 - ix0] = lo[sy0:sy1, sx0:sx1] != 0.0
        if pad:
            window = _dilate(window, pad)
        return window, g.xmin_m + ix0 * res, g.ymin_m + iy0 * res


# ---- compiled kernels (numba) ---------------------------------------------------------------------
_BIG = 1.0e9


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _stamp(field, ix, iy, res, radius, jx0, jx1, jy0, jy1):  # pragma: no cover - compiled
    """Lower ``field[0]`` (cells jx0..jx1, jy0..jy1 inclusive) to the distance (m) from each cell centre
    to the centre of map cell (ix, iy), within ``radius`` (m); ``field[1:3]`` keep the nearest centre
    (m from the grid's corner). Cells of ``res`` (m)."""
    cx = (ix + 0.5) * res
    cy = (iy + 0.5) * res
    rc = int(math.ceil(radius / res)) + 1
    for jy in range(max(iy - rc, jy0), min(iy + rc, jy1) + 1):
        dy = (jy + 0.5) * res - cy
        for jx in range(max(ix - rc, jx0), min(ix + rc, jx1) + 1):
            dx = (jx + 0.5) * res - cx
            d = math.sqrt(dx * dx + dy * dy)
            if d <= radius and d < field[0, jy, jx]:
                field[0, jy, jx] = d
                field[1, jy, jx] = cx
                field[2, jy, jx] = cy


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _sync_field(lo, blocks, bs, l_occ, stamped, field, ix0, ix1, iy0, iy1, radius, res):  # pragma: no cover - compiled
    """:meth:`RecedingHorizonPlanner._sync` over map cells ix0..ix1, iy0..iy1 (inclusive). Only the
    map's blocks of ``bs`` x ``bs`` cells flagged in ``blocks`` (ever hit) can hold occupied cells."""
    ny, nx = lo.shape
    rc = int(math.ceil(radius / res)) + 1
    for by in range(iy0 // bs, iy1 // bs + 1):
        for bx in range(ix0 // bs, ix1 // bs + 1):
            if not blocks[by, bx]:
                continue
            # Cells of this block no longer occupied: unstamp them, then recompute the field around
            # them (the box they span, plus the stamp radius) from the cells still stamped.
            rx0, rx1, ry0, ry1 = nx, -1, ny, -1
            for iy in range(max(by * bs, iy0), min(by * bs + bs - 1, iy1) + 1):
                for ix in range(max(bx * bs, ix0), min(bx * bs + bs - 1, ix1) + 1):
                    if stamped[iy, ix] and not lo[iy, ix] > l_occ:
                        stamped[iy, ix] = 0
                        rx0, rx1 = min(rx0, ix), max(rx1, ix)
                        ry0, ry1 = min(ry0, iy), max(ry1, iy)
            if rx1 < 0:
                continue
            jx0, jx1 = max(rx0 - rc, 0), min(rx1 + rc + 1, nx - 1)
            jy0, jy1 = max(ry0 - rc, 0), min(ry1 + rc + 1, ny - 1)
            for jy in range(jy0, jy1 + 1):
                for jx in range(jx0, jx1 + 1):
                    field[0, jy, jx] = _BIG
            for iy in range(max(ry0 - 2 * rc, 0), min(ry1 + 2 * rc, ny - 1) + 1):
                for ix in range(max(rx0 - 2 * rc, 0), min(rx1 + 2 * rc, nx - 1) + 1):
                    if stamped[iy, ix]:
                        _stamp(field, ix, iy, res, radius, jx0, jx1, jy0, jy1)
    # Newly occupied cells on the edge of what is occupied: stamp them.
    for by in range(iy0 // bs, iy1 // bs + 1):
        for bx in range(ix0 // bs, ix1 // bs + 1):
            if not blocks[by, bx]:
                continue
            for iy in range(max(by * bs, iy0), min(by * bs + bs - 1, iy1) + 1):
                for ix in range(max(bx * bs, ix0), min(bx * bs + bs - 1, ix1) + 1):
                    if stamped[iy, ix] or not lo[iy, ix] > l_occ:
                        continue
                    inner = (ix > 0 and lo[iy, ix - 1] > l_occ and ix < nx - 1 and lo[iy, ix + 1] > l_occ
                             and iy > 0 and lo[iy - 1, ix] > l_occ and iy < ny - 1 and lo[iy + 1, ix] > l_occ)
                    if inner:
                        continue
                    stamped[iy, ix] = 1
                    _stamp(field, ix, iy, res, radius, 0, nx - 1, 0, ny - 1)


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _dilate(mask, pad):  # pragma: no cover - compiled
    """``mask`` dilated by a square of half side ``pad`` cells (separable: rows, then columns)."""
    ny, nx = mask.shape
    tmp = np.zeros_like(mask)
    for iy in range(ny):
        for ix in range(nx):
            if mask[iy, ix]:
                for j in range(max(ix - pad, 0), min(ix + pad + 1, nx)):
                    tmp[iy, j] = True
    out = np.zeros_like(mask)
    for ix in range(nx):
        for iy in range(ny):
            if tmp[iy, ix]:
                for j in range(max(iy - pad, 0), min(iy + pad + 1, ny)):
                    out[j, ix] = True
    return out


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _lookup(field, x0, y0, res, x, y):  # pragma: no cover - compiled
    """Distance (m) from (x, y) to the nearest stamped occupied cell centre: the smallest distance to
    the nearest centres recorded in the 3 x 3 field cells around it (the nearest centre of a point is
    that of a cell within one cell of it; the tests check this against brute force), or a large
    number when none is within the stamp radius."""
    ix = int(math.floor((x - x0) / res))
    iy = int(math.floor((y - y0) / res))
    ny, nx = field.shape[1], field.shape[2]
    if ix < 0 or iy < 0 or iy >= ny or ix >= nx:
        return _BIG
    px, py = x - x0, y - y0
    best = _BIG
    for jy in range(max(iy - 1, 0), min(iy + 1, ny - 1) + 1):
        for jx in range(max(ix - 1, 0), min(ix + 1, nx - 1) + 1):
            if field[0, jy, jx] < _BIG:
                d = math.hypot(px - field[1, jy, jx], py - field[2, jy, jx])
                if d < best:
                    best = d
    return best


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _observed(obs, ox0, oy0, res, x, y):  # pragma: no cover - compiled
    ix = int(math.floor((x - ox0) / res))
    iy = int(math.floor((y - oy0) / res))
    if ix < 0 or iy < 0 or iy >= obs.shape[0] or ix >= obs.shape[1]:
        return False
    return obs[iy, ix]


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _arc(x, y, psi, v, bank, t):  # pragma: no cover - compiled
    """The state after holding ``bank`` for ``t`` s from (x, y, psi): :func:`primitive_path`."""
    w = 9.80665 * math.tan(bank) / v
    half = 0.5 * w * t
    if half == 0.0:
        chord = v * t
    else:
        chord = v * t * math.sin(half) / half
    return x + chord * math.cos(psi + half), y + chord * math.sin(psi + half), psi + w * t


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _pursuit_bank(x, y, psi, tx, ty, gain, bank_max):  # pragma: no cover - compiled
    """The guidance's pursuit law: bank (rad) = ``gain`` x the heading error to (tx, ty), saturated."""
    err = math.atan2(ty - y, tx - x) - psi
    err = (err + math.pi) % (2.0 * math.pi) - math.pi
    return min(max(gain * err, -bank_max), bank_max)


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _pursuit_step(x, y, psi, tx, ty, v, gain, bank_max, dt):  # pragma: no cover - compiled
    """One Euler step of ``dt`` s at airspeed ``v`` under :func:`_pursuit_bank` (the heading's
    midpoint for the position): the new (x, y, psi)."""
    w = 9.80665 * math.tan(_pursuit_bank(x, y, psi, tx, ty, gain, bank_max)) / v
    mid = psi + 0.5 * w * dt
    return x + v * dt * math.cos(mid), y + v * dt * math.sin(mid), psi + w * dt


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _primitive(p, dist, obs, x, y, psi, bank, s0, n):  # pragma: no cover - compiled
    """Check one primitive from (x, y, psi), path distance ``s0`` (m) at its start, ``n`` samples.

    Returns (x, y, psi at its end, smallest clearance beyond the inflated radius (m), path distance (m)
    of the first blocked sample or -1, whether an unknown sample lay within ``known_free_m``, whether
    a sample before any blocked one entered the target's acceptance radius)."""
    v, tp, r_inf, known_m = p[3], p[4], p[5], p[7]
    x0w, y0w, res, gres, ox0, oy0 = p[12], p[13], p[14], p[20], p[21], p[22]
    extra = p[23]
    tx, ty, acc = p[8], p[9], p[24]
    best = _BIG
    blocked_at = -1.0
    unknown = False
    reached = False
    xe, ye, pe = x, y, psi
    pursuit = math.isnan(bank)
    dt = tp / n
    for k in range(1, n + 1):
        t = tp * k / n
        if pursuit:
            xe, ye, pe = _pursuit_step(xe, ye, pe, tx, ty, v, p[29], p[10], dt)
        else:
            xe, ye, pe = _arc(x, y, psi, v, bank, t)
        if acc > 0.0 and blocked_at < 0.0 and math.hypot(tx - xe, ty - ye) <= acc:
            reached = True
        d = _lookup(dist, x0w, y0w, res, xe, ye) - r_inf
        if d < best:
            best = d
        s = s0 + v * t
        if d < extra and blocked_at < 0.0:
            blocked_at = s
        if s <= known_m and not _observed(obs, ox0, oy0, gres, xe, ye):
            unknown = True
    return xe, ye, pe, best, blocked_at, unknown, reached


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _arc_clear(p, dist, x, y, psi, bank, t_s, n):  # pragma: no cover - compiled
    """Whether holding ``bank`` for ``t_s`` s from (x, y, psi) stays clear (``n`` samples)."""
    v, r_inf = p[3], p[5]
    x0w, y0w, res = p[12], p[13], p[14]
    for k in range(1, n + 1):
        xe, ye, _ = _arc(x, y, psi, v, bank, t_s * k / n)
        if _lookup(dist, x0w, y0w, res, xe, ye) < r_inf:
            return False
    return True


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _tightest_first(banks, i):  # pragma: no cover - compiled
    """The i-th of ``banks`` (sorted, symmetric) in the order tightest left, tightest right, ..., level."""
    a = banks.shape[0]
    return banks[i // 2] if i % 2 == 0 else banks[a - 1 - i // 2]


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _escape_clear(p, dist, banks, x, y, psi, n_esc):  # pragma: no cover - compiled
    """Whether the vehicle can leave (x, y, psi) clear for the escape distance: two constant-bank arcs
    of half of it each, any of ``banks`` (the first tried from the tightest turns, which leave a
    pocket soonest, to wings level)."""
    if n_esc == 0:
        return True
    v, escape_m = p[3], p[11]
    t_half = 0.5 * escape_m / v
    n_half = max(2, (n_esc + 1) // 2)
    a = banks.shape[0]
    for i in range(a):
        b1 = _tightest_first(banks, i)
        if not _arc_clear(p, dist, x, y, psi, b1, t_half, n_half):
            continue
        x1, y1, psi1 = _arc(x, y, psi, v, b1, t_half)
        for j in range(a):
            if _arc_clear(p, dist, x1, y1, psi1, _tightest_first(banks, j), t_half, n_half):
                return True
    return False


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _dubins_to_disc(x, y, psi, tx, ty, radius, accept):  # pragma: no cover - compiled
    """Length (m) of the shortest turn-then-straight path (at turn radius ``radius``) from the pose
    (x, y, psi) into the disc of radius ``accept`` around (tx, ty): the Dubins distance to a point
    (Bui, Soueres, Boissonnat and Laumond, "Shortest path synthesis for Dubins non-holonomic robot",
    ICRA 1994: a circular arc, then a straight tangent, on one side or the other), less the disc's
    radius. A disc inside the turning circle on one side is reached by the other. Unlike the straight
    distance, it knows that a target just beside the vehicle takes a loop to reach."""
    best = _BIG
    for side in (1.0, -1.0):  # +1 left (counter-clockwise), -1 right
        cx = x - side * radius * math.sin(psi)
        cy = y + side * radius * math.cos(psi)
        d = math.hypot(tx - cx, ty - cy)
        a_v = math.atan2(y - cy, x - cx)
        a_p = math.atan2(ty - cy, tx - cx)
        if abs(d - radius) <= accept:
            # The turning circle itself passes through the disc: fly the arc to the point nearest it.
            theta = ((a_p - a_v) * side) % (2.0 * math.pi)
            length = max(radius * theta - accept, 0.0)
        elif d > radius:
            a_t = a_p - side * math.acos(radius / d)
            theta = ((a_t - a_v) * side) % (2.0 * math.pi)
            length = max(radius * theta + math.sqrt(d * d - radius * radius) - accept, 0.0)
        else:
            continue  # the disc lies inside this turning circle
        if length < best:
            best = length
    if best == _BIG:
        best = math.hypot(tx - x, ty - y) + math.pi * radius
    return best


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _cost(p, x_end, y_end, psi_end, banks_sum, first_bank, min_clear, horizon_m, reached):  # pragma: no cover - compiled
    """A plan's cost (module doc): progress is the drop in the Dubins distance to the target's
    acceptance disc (:func:`_dubins_to_disc`) per metre of horizon. A plan that enters the disc scores
    -1 for it, and its progress is then measured toward the next target."""
    x, y, psi, tx, ty = p[0], p[1], p[2], p[8], p[9]
    bank_max, side = p[10], p[15]
    w_switch, w_bank, w_head, w_clear, comfort = p[16], p[17], p[18], p[19], p[6]
    acc = p[24]
    turn_r = p[3] * p[3] / (9.80665 * math.tan(bank_max))
    c = 0.0
    if reached:
        c = -1.0
        x, y = tx, ty
        psi = math.atan2(ty - p[1], tx - p[0])  # arriving roughly along the line from here
        tx, ty = p[26], p[27]
        if p[28] == 0.0:  # the last target: nothing further to steer for
            tx, ty = x_end + math.cos(psi_end), y_end + math.sin(psi_end)
        acc = 0.0
    d_now = _dubins_to_disc(x, y, psi, tx, ty, turn_r, acc)
    d_end = _dubins_to_disc(x_end, y_end, psi_end, tx, ty, turn_r, acc)
    c += (d_end - d_now) / horizon_m
    if w_head > 0.0:
        err = math.atan2(ty - y_end, tx - x_end) - psi_end
        err = (err + math.pi) % (2.0 * math.pi) - math.pi
        c += w_head * abs(err) / math.pi
    c += w_bank * banks_sum / bank_max
    if side != 0.0 and first_bank * side < 0.0:
        c += w_switch
    if comfort > 0.0 and min_clear < comfort:
        c += w_clear * (1.0 - max(min_clear, 0.0) / comfort)
    return c


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _guidance_check(p, dist, obs, banks, n_total, n_esc):  # pragma: no cover - compiled
    """The guidance's own path over the ``n_total`` primitives of the horizon, predicted as pure
    pursuit of the target (:func:`_pursuit_step`, Euler steps of one sample spacing),
    ending early where it enters the target's acceptance radius. Returns (2 safe | 1 clear without
    escape | 0 blocked, its smallest clearance (m))."""
    x, y, psi = p[0], p[1], p[2]
    v, tp, r_inf, known_m = p[3], p[4], p[5], p[7]
    tx, ty, bank_max = p[8], p[9], p[10]
    x0w, y0w, res, gres, ox0, oy0, extra, acc = p[12], p[13], p[14], p[20], p[21], p[22], p[23], p[24]
    horizon_m = v * tp * n_total
    n = int(math.ceil(horizon_m / (v * tp) * p[25]))
    ds = horizon_m / n
    dt = ds / v
    best = _BIG
    switched = 0
    for k in range(1, n + 1):
        x, y, psi = _pursuit_step(x, y, psi, tx, ty, v, p[29], bank_max, dt)
        d = _lookup(dist, x0w, y0w, res, x, y) - r_inf
        if d < best:
            best = d
        if d < extra:
            return 0, best + r_inf
        if k * ds <= known_m and not _observed(obs, ox0, oy0, gres, x, y):
            return 0, best + r_inf
        if acc > 0.0 and switched == 0 and math.hypot(tx - x, ty - y) <= acc:
            # The guidance turns for the next target here; on the last leg the mission ends.
            if p[28] == 0.0:
                return 2, best + r_inf
            tx, ty = p[26], p[27]
            switched = 1
    if _escape_clear(p, dist, banks, x, y, psi, n_esc):
        return 2, best + r_inf
    return 1, best + r_inf


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _search(p, dist, obs, options, banks, depth, n_per, n_esc):  # pragma: no cover - compiled
    """Breadth-first search over ``len(options) ** depth`` plans (module doc; an option is a bank held,
    or NaN for the guidance's pursuit law; escapes use ``banks``). Returns (status: 2 safe, 1 clear, 0
    none clear; the option indices (depth,) of the plan chosen)."""
    a = options.shape[0]
    v, tp = p[3], p[4]
    seg_m = v * tp
    # Nodes of every level in one array: level L holds a**(L+1) nodes, node j's parent is j // a.
    total = 0
    size = 1
    for _ in range(depth):
        size *= a
        total += size
    nx_ = np.empty(total)
    ny_ = np.empty(total)
    npsi = np.empty(total)
    nclear = np.empty(total)
    reach = np.empty(total)  # path distance clear (m), the whole plan so far when not blocked
    ok = np.zeros(total, dtype=np.bool_)  # clear (and known where it must be) so far
    bsum = np.empty(total)
    got = np.zeros(total, dtype=np.bool_)  # entered the target's acceptance radius
    start = 0
    size = a
    parent_start = -1
    for level in range(depth):
        for j in range(size):
            node = start + j
            b = j % a
            if level == 0:
                px, py, ppsi, pc, preach, pok, pb, pg = p[0], p[1], p[2], _BIG, 0.0, True, 0.0, False
            else:
                par = parent_start + j // a
                px, py, ppsi, pc, preach = nx_[par], ny_[par], npsi[par], nclear[par], reach[par]
                pok, pb, pg = ok[par], bsum[par], got[par]
            if not pok and preach < level * seg_m:
                # Blocked earlier: carries its parent's reach.
                nx_[node], ny_[node], npsi[node] = px, py, ppsi
                nclear[node], reach[node], ok[node], bsum[node], got[node] = pc, preach, False, pb, pg
                continue
            xe, ye, pe, c, blocked, unk, hit_t = _primitive(p, dist, obs, px, py, ppsi, options[b], level * seg_m, n_per)
            got[node] = pg or hit_t
            nx_[node], ny_[node], npsi[node] = xe, ye, pe
            nclear[node] = min(pc, c)
            bsum[node] = pb + (0.0 if math.isnan(options[b]) else abs(options[b]))
            if blocked >= 0.0:
                reach[node] = blocked
                ok[node] = False
            else:
                reach[node] = (level + 1) * seg_m
                ok[node] = pok and not unk
        parent_start = start
        start += size
        size *= a
    # Leaves: the last level.
    n_leaf = size // a
    leaf0 = total - n_leaf
    horizon_m = depth * seg_m
    costs = np.empty(n_leaf)
    for j in range(n_leaf):
        node = leaf0 + j
        first = j
        for _ in range(depth - 1):
            first //= a
        first_bank = 0.0 if math.isnan(options[first]) else options[first]
        costs[j] = _cost(p, nx_[node], ny_[node], npsi[node], bsum[node], first_bank, nclear[node], horizon_m,
                         got[node])
    order = np.argsort(costs)
    best_clear = -1
    for jj in range(n_leaf):
        j = order[jj]
        node = leaf0 + j
        if not ok[node] or reach[node] < horizon_m:
            continue
        if best_clear < 0:
            best_clear = j
        if _escape_clear(p, dist, banks, nx_[node], ny_[node], npsi[node], n_esc):
            return 2, _indices(j, a, depth)
    if best_clear >= 0:
        return 1, _indices(best_clear, a, depth)
    # None clear: the plan that stays clear longest (then the cheapest).
    best = order[0]
    for jj in range(n_leaf):
        j = order[jj]
        if reach[leaf0 + j] > reach[leaf0 + best]:
            best = j
    return 0, _indices(best, a, depth)


@numba.njit(cache=NUMBA_CACHE, nogil=True)
def _indices(j, a, depth):  # pragma: no cover - compiled
    out = np.empty(depth, dtype=np.int64)
    for level in range(depth - 1, -1, -1):
        out[level] = j % a
        j //= a
    return out
