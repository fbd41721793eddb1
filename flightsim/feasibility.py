"""Feasibility reference: with full knowledge of the forest, can the aircraft fly the mission at all?

A planner can only be blamed for a crash, and a sensor only credited with a success, if some path
exists. This module answers that with a hybrid A* search (Dolgov, Thrun, Montemerlo and Diebel,
"Practical search techniques in path planning for autonomous driving", AAAI Workshop 2008; the same
idea as a state lattice, with continuous states and a discretised closed set), over the kinematics of
the flight model:

- **Motion**: level flight at the airspeed the mission flies, constant-curvature steps of ``step_m``
  with curvature in ``curvatures`` x kappa_max, kappa_max = g tan(phi_max) / v^2 (the turn radius
  v^2 / (g tan phi_max) of the aircraft's bank limit): a Dubins car, the plan-view projection of the
  Dubins airplane (Chitsaz and LaValle, "Time-optimal paths for a Dubins airplane", CDC 2007) for
  level legs. Each leg is flown at its target's altitude (climbs between legs are not modelled; the
  shipped missions are level).
- **Clearance**: every sample along a step (at most ``sample_m`` apart) must be at least the collision
  radius plus ``margin_m`` from the true geometry. The geometry is asked of the world's clearance query
  once, on a grid of ``resolution_m`` cells at each leg altitude; a cell is free when its centre's
  clearance exceeds that distance plus half the cell's diagonal, so a free cell is free everywhere
  inside it (the distance to a surface changes no faster than the distance moved).
- **Mission**: the state carries the index of the next target; a step that ends within the mission's
  acceptance radius of it advances the index, as the guidance does. The search starts from the
  mission's start position and heading and succeeds when every target is reached.
- **Search**: A* on path length with an admissible heuristic (the straight-line distance to the next
  acceptance circle plus the straight legs from there through the remaining targets); the closed set
  is (cell of ``cell_m``, heading bin of ``heading_bins``, target index), the first node to reach a
  cell closes it. The search region is the route's bounding box padded by ``pad_m`` (default: two
  turn diameters plus 20 m).

Outcome: ``"true"`` with the path found (its length and time at the airspeed: an upper bound on the
shortest, since the closed set prunes); ``"false"`` when every reachable state was expanded without
reaching the last target (with this discretisation: a hybrid A* is resolution-complete only in the
limit, so ``false`` means no path at this resolution); ``"unknown"`` when ``max_expansions`` ran out.

Why our own search instead of OMPL (``ompl`` 2.0 wheels do install here): OMPL's sampling-based
planners (RRT*, BIT*) are probabilistically complete, so on a forest with no path they run out of
time without ever answering "no", and they draw random samples, so the same forest can give
different answers; a sweep needs ``false`` to mean something and the same seed to give the same
bytes. Their Dubins state spaces also plan between two poses, while a mission passes through a
sequence of acceptance discs in any heading. An exhaustive search over the flight model's own
primitives answers all three: deterministic, it proves infeasibility at its resolution, and the
target index is part of its state. It is tested here against closed-form cases (a wall, a gap
narrower than the clearance, a gap wider than the turn diameter, an open field whose path length is
the straight line, a target behind the start within the Dubins bound), and against OMPL on the same
worlds and forests (:mod:`uasim.flightsim.ompl_reference`: a witness chain from OMPL's Dubins RRT, checked
against the exact clearance, where ours must not say ``false``; ``benchmarks/bench_feasibility.py``).
World frame ENU, metres.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field

import numpy as np

from uasim.flightsim.atmosphere import G0_MPS2
from uasim.flightsim.mission import Mission
from uasim.flightsim.protocols import ClearanceQuery, clearance_within
from uasim._numba import NUMBA_CACHE, numba
from uasim.config import check_positive, check_range
from uasim.errors import InputError

__all__ = ["FEASIBILITY", "FeasibilityConfig", "FeasibilityResult", "check_feasibility"]

FEASIBILITY = ("true", "false", "unknown")


@dataclass(frozen=True)
class FeasibilityConfig:
    """Settings of the feasibility search (SI units; see the module doc)."""

    margin_m: float = 1.0
    resolution_m: float = 0.5
    step_m: float = 3.0
    sample_m: float = 0.5
    cell_m: float = 1.0
    heading_bins: int = 72
    curvatures: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)
    pad_m: float | None = None
    max_expansions: int = 3_000_000

    def __post_init__(self) -> None:
        object.__setattr__(self, "margin_m", check_positive("margin_m", self.margin_m, allow_zero=True))
        for name, hi in (("resolution_m", 10.0), ("step_m", 50.0), ("sample_m", 10.0), ("cell_m", 50.0)):
            object.__setattr__(self, name, check_range(name, getattr(self, name), 0.0, hi, lo_open=True))
        if isinstance(self.heading_bins, bool) or not isinstance(self.heading_bins, int) or not 4 <= self.heading_bins <= 720:
            raise InputError(f"heading_bins must be an integer from 4 to 720, got {self.heading_bins!r}")
        try:
            curv = tuple(float(c) for c in self.curvatures)
        except (TypeError, ValueError):
            raise InputError(f"curvatures must be numbers in [-1, 1], got {self.curvatures!r}") from None
        if not curv or any(not -1.0 <= c <= 1.0 for c in curv):
            raise InputError(f"curvatures must be numbers in [-1, 1] (fractions of the tightest turn), got {self.curvatures!r}")
        object.__setattr__(self, "curvatures", curv)
        if self.pad_m is not None:
            object.__setattr__(self, "pad_m", check_range("pad_m", self.pad_m, 0.0, 10_000.0))
        if isinstance(self.max_expansions, bool) or not isinstance(self.max_expansions, int) or self.max_expansions < 1:
            raise InputError(f"max_expansions must be a positive integer, got {self.max_expansions!r}")


@dataclass
class FeasibilityResult:
    """The answer: ``feasible`` ("true" | "false" | "unknown"), the path found (K, 3) metres with its
    length (m) and time (s) at the airspeed, the nodes expanded and the wall time (s)."""

    feasible: str
    path_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    path_length_m: float = math.nan
    path_time_s: float = math.nan
    expansions: int = 0
    wall_s: float = 0.0
    turn_radius_m: float = math.nan
    clearance_required_m: float = math.nan

    def summary(self) -> dict:
        """JSON-able: everything but the path points."""

        def num(v):
            return float(v) if math.isfinite(v) else None

        return {"feasible": self.feasible, "path_length_m": num(self.path_length_m),
                "path_time_s": num(self.path_time_s), "expansions": int(self.expansions),
                "wall_s": float(self.wall_s), "turn_radius_m": num(self.turn_radius_m),
                "clearance_required_m": num(self.clearance_required_m)}


def check_question(clearance, mission, airspeed_mps: float, max_bank_rad: float,
                   collision_radius_m: float) -> tuple[float, float, float]:
    """Check the inputs of a feasibility question (a world, a mission, the aircraft's airspeed in m/s,
    bank limit in rad and collision radius in m); return the airspeed, the collision radius and the
    turn radius v^2 / (g tan phi_max) in metres."""
    if not isinstance(clearance, ClearanceQuery):
        raise InputError(f"clearance must implement ClearanceQuery (clearance_m), got {type(clearance).__name__}")
    if not isinstance(mission, Mission):
        raise InputError(f"mission must be a Mission, got {type(mission).__name__}")
    v = check_positive("airspeed_mps", airspeed_mps)
    phi = check_range("max_bank_rad", max_bank_rad, 0.0, math.pi / 2, lo_open=True, hi_open=True)
    r_col = check_positive("collision_radius_m", collision_radius_m)
    return v, r_col, v * v / (G0_MPS2 * math.tan(phi))


def check_feasibility(
    clearance: ClearanceQuery,
    mission: Mission,
    *,
    airspeed_mps: float,
    max_bank_rad: float,
    collision_radius_m: float,
    config: FeasibilityConfig = FeasibilityConfig(),
) -> FeasibilityResult:
    """Whether ``mission`` can be flown through the world of ``clearance`` (module doc)."""
    if not isinstance(config, FeasibilityConfig):
        raise InputError(f"config must be a FeasibilityConfig, got {type(config).__name__}")
    v, r_col, turn_r = check_question(clearance, mission, airspeed_mps, max_bank_rad, collision_radius_m)
    t0 = time.perf_counter()
    need = r_col + config.margin_m
    route = mission.route_m()
    origin = np.asarray(mission.origin_m, dtype=float)
    pts = np.vstack([origin[None, :], route])
    pad = config.pad_m if config.pad_m is not None else 4.0 * turn_r + 20.0
    res = config.resolution_m
    x0, y0 = float(pts[:, 0].min() - pad), float(pts[:, 1].min() - pad)
    nx = int(math.ceil((pts[:, 0].max() + pad - x0) / res))
    ny = int(math.ceil((pts[:, 1].max() + pad - y0) / res))
    if nx * ny > 40_000_000:
        raise InputError(f"the feasibility grid would have {nx * ny} cells (at most 40000000); "
                         f"use a coarser resolution_m than {res!r}")
    # One free-space grid per leg altitude (the start's altitude for the first leg's start).
    altitudes = sorted({float(z) for z in route[:, 2]})
    half_diag = res * math.sqrt(0.5)
    xs = x0 + (np.arange(nx) + 0.5) * res
    ys = y0 + (np.arange(ny) + 0.5) * res
    gx, gy = np.meshgrid(xs, ys)
    free = np.empty((len(altitudes), ny, nx), dtype=np.bool_)
    threshold = need + half_diag
    for a, z in enumerate(altitudes):
        q = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])
        free[a] = (clearance_within(clearance, q, threshold + 1.0) > threshold).reshape(ny, nx)
    leg_alt = np.array([altitudes.index(float(z)) for z in route[:, 2]], dtype=np.int64)
    # Remaining straight-line length from each target through the rest (the heuristic's tail).
    legs = np.linalg.norm(np.diff(route[:, :2], axis=0), axis=1) if len(route) > 1 else np.zeros(0)
    tail = np.concatenate([np.cumsum(legs[::-1])[::-1], [0.0]]) if len(route) > 1 else np.zeros(1)
    kappa = np.asarray(config.curvatures, dtype=float) / turn_r
    params = np.array([x0, y0, res, config.step_m, config.sample_m, config.cell_m, float(config.heading_bins),
                       mission.acceptance_radius_m])
    status, path, expansions = _hybrid_astar(
        free, leg_alt, np.ascontiguousarray(route[:, :2]), tail, kappa, params,
        float(origin[0]), float(origin[1]), mission.start_heading_rad(), config.max_expansions,
    )
    wall = time.perf_counter() - t0
    feasible = FEASIBILITY[status]
    if status == 0:
        path3 = np.column_stack([path, _path_altitudes(path, route, origin, mission.acceptance_radius_m)])
        length = float(np.sum(np.hypot(np.diff(path[:, 0]), np.diff(path[:, 1]))))
        return FeasibilityResult(feasible, path3, length, length / v, int(expansions), wall, turn_r, need)
    return FeasibilityResult(feasible, np.zeros((0, 3)), math.nan, math.nan, int(expansions), wall, turn_r, need)


def _path_altitudes(path: np.ndarray, route: np.ndarray, origin: np.ndarray, acceptance_m: float) -> np.ndarray:
    """The altitude of each path point: the start's, then each leg's target altitude once the path has
    entered the previous target's acceptance radius (the order the search reached them)."""
    z = np.empty(path.shape[0])
    k = 0
    current = float(origin[2])
    for i, (x, y) in enumerate(path):
        z[i] = current if k == 0 else float(route[k - 1, 2])
        while k < len(route) and math.hypot(route[k, 0] - x, route[k, 1] - y) <= acceptance_m:
            k += 1
    return z


@numba.njit(cache=NUMBA_CACHE)
def _free_at(free, a, x0, y0, res, x, y):  # pragma: no cover - compiled
    ix = int(math.floor((x - x0) / res))
    iy = int(math.floor((y - y0) / res))
    if ix < 0 or iy < 0 or iy >= free.shape[1] or ix >= free.shape[2]:
        return False
    return free[a, iy, ix]


@numba.njit(cache=NUMBA_CACHE)
def _hybrid_astar(free, leg_alt, targets, tail, kappa, p, sx, sy, spsi, max_exp):  # pragma: no cover - compiled
    """The search of :func:`check_feasibility`: (status 0 true | 1 false | 2 unknown, path (K, 2), expansions)."""
    x0, y0, res, step, sample, cell, nh, acc = p[0], p[1], p[2], p[3], p[4], p[5], int(p[6]), p[7]
    n_t = targets.shape[0]
    ny, nx = free.shape[1], free.shape[2]
    cx_n = int(math.ceil(nx * res / cell)) + 1
    cy_n = int(math.ceil(ny * res / cell)) + 1
    closed = np.zeros((n_t, cy_n, cx_n, nh), dtype=np.bool_)
    cap = 1 << 16
    nxs = np.empty(cap)
    nys = np.empty(cap)
    npsi = np.empty(cap)
    nk = np.empty(cap, dtype=np.int64)
    ng = np.empty(cap)
    npar = np.empty(cap, dtype=np.int64)
    empty_path = np.zeros((0, 2))
    # The start: reached targets it already lies in (as the guidance would).
    k0 = 0
    while k0 < n_t and math.hypot(targets[k0, 0] - sx, targets[k0, 1] - sy) <= acc:
        k0 += 1
    if not _free_at(free, leg_alt[min(k0, n_t - 1)], x0, y0, res, sx, sy):
        return 1, empty_path, 0
    nxs[0], nys[0], npsi[0], nk[0], ng[0], npar[0] = sx, sy, spsi, k0, 0.0, -1
    count = 1
    heap = [(0.0, 0)]
    heapq.heapify(heap)
    n_samples = max(1, int(math.ceil(step / sample)))
    expansions = 0
    goal = -1
    if k0 >= n_t:
        goal = 0
    while len(heap) > 0 and goal < 0:
        f, node = heapq.heappop(heap)
        x, y, psi, k, g = nxs[node], nys[node], npsi[node], nk[node], ng[node]
        ih = int(math.floor(((psi % (2.0 * math.pi)) / (2.0 * math.pi)) * nh)) % nh
        icx = int(math.floor((x - x0) / cell))
        icy = int(math.floor((y - y0) / cell))
        if closed[k, icy, icx, ih]:
            continue
        closed[k, icy, icx, ih] = True
        expansions += 1
        if expansions > max_exp:
            return 2, empty_path, expansions
        a = leg_alt[k]
        for c in range(kappa.shape[0]):
            kap = kappa[c]
            ok = True
            kk = k
            xe, ye, pe = x, y, psi
            for s_i in range(1, n_samples + 1):
                s = step * s_i / n_samples
                if kap == 0.0:
                    xe = x + s * math.cos(psi)
                    ye = y + s * math.sin(psi)
                    pe = psi
                else:
                    pe = psi + kap * s
                    xe = x + (math.sin(pe) - math.sin(psi)) / kap
                    ye = y - (math.cos(pe) - math.cos(psi)) / kap
                if not _free_at(free, leg_alt[min(kk, n_t - 1)], x0, y0, res, xe, ye):
                    ok = False
                    break
                while kk < n_t and math.hypot(targets[kk, 0] - xe, targets[kk, 1] - ye) <= acc:
                    kk += 1
            if not ok:
                continue
            if kk < n_t:
                jh = int(math.floor(((pe % (2.0 * math.pi)) / (2.0 * math.pi)) * nh)) % nh
                jcx = int(math.floor((xe - x0) / cell))
                jcy = int(math.floor((ye - y0) / cell))
                if jcx < 0 or jcy < 0 or jcx >= cx_n or jcy >= cy_n or closed[kk, jcy, jcx, jh]:
                    continue
            if count >= cap:
                cap *= 2
                nxs = _grow(nxs, cap)
                nys = _grow(nys, cap)
                npsi = _grow(npsi, cap)
                ng = _grow(ng, cap)
                nk = _grow_i(nk, cap)
                npar = _grow_i(npar, cap)
            child = count
            count += 1
            nxs[child], nys[child], npsi[child], nk[child], ng[child], npar[child] = xe, ye, pe, kk, g + step, node
            if kk >= n_t:
                goal = child
                break
            h = max(math.hypot(targets[kk, 0] - xe, targets[kk, 1] - ye) - acc, 0.0) + tail[kk]
            heapq.heappush(heap, (g + step + h, child))
    if goal < 0:
        return 1, empty_path, expansions
    # Walk back from the goal.
    n = 0
    j = goal
    while j >= 0:
        n += 1
        j = npar[j]
    path = np.empty((n, 2))
    j = goal
    for i in range(n - 1, -1, -1):
        path[i, 0] = nxs[j]
        path[i, 1] = nys[j]
        j = npar[j]
    return 0, path, expansions


@numba.njit(cache=NUMBA_CACHE)
def _grow(a, cap):  # pragma: no cover - compiled
    out = np.empty(cap)
    out[: a.shape[0]] = a
    return out


@numba.njit(cache=NUMBA_CACHE)
def _grow_i(a, cap):  # pragma: no cover - compiled
    out = np.empty(cap, dtype=np.int64)
    out[: a.shape[0]] = a
    return out
