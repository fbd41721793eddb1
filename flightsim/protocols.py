"""The two small interfaces through which flightsim sees the world, and SWaP-only sensor loads.

flightsim never imports open3d, pxr or scenes. A world is anything that answers

- :class:`RangeSensor`: "what does this sensor see from this pose at this time?" (a :class:`RangeScan`),
- :class:`ClearanceQuery`: "how far is each of these points from the nearest surface?".

``uasim.scenes.LidarRangeSensor`` and ``uasim.scenes.Scene`` implement them with Open3D ray casting;
:mod:`uasim.flightsim.worlds` implements them analytically for vertical cylinders (tests, no Open3D).
World frame: ENU (x east, y north, z up), metres.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from uasim.config import check_positive
from uasim.errors import InputError

__all__ = ["ClearanceQuery", "FlightMonitor", "RangeScan", "RangeSensor", "SensorLoad", "clearance_within"]


@dataclass(frozen=True)
class RangeScan:
    """One scan of a range sensor, in the world frame (ENU, metres).

    ``origin_w`` (3,) is the sensor origin; ``endpoints_w`` (M, 3) holds, per beam, the hit point or,
    for a beam that hit nothing, the point at ``range_max_m`` along it; ``hit`` (M,) says which.
    ``attributes``: optional per-return arrays, one entry per hit in the order of :attr:`hits_w`
    (a LIDAR model that knows them gives ``intensity``, ``ring``, ``t_s`` from the scan start,
    ``return_number``, ``instance_id``); the map ignores them, a recording keeps them.
    """

    origin_w: np.ndarray
    endpoints_w: np.ndarray
    hit: np.ndarray
    attributes: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        origin = np.asarray(self.origin_w, dtype=float).reshape(-1)
        endpoints = np.asarray(self.endpoints_w, dtype=float)
        hit = np.asarray(self.hit, dtype=bool)
        if origin.shape != (3,):
            raise InputError(f"RangeScan.origin_w must have shape (3,), got {origin.shape}")
        if endpoints.size == 0:
            endpoints = endpoints.reshape(0, 3)
        if endpoints.ndim != 2 or endpoints.shape[1] != 3:
            raise InputError(f"RangeScan.endpoints_w must have shape (M, 3), got {endpoints.shape}")
        if hit.shape != (endpoints.shape[0],):
            raise InputError(
                f"RangeScan.hit must have shape ({endpoints.shape[0]},) to match endpoints_w, got {hit.shape}"
            )
        object.__setattr__(self, "origin_w", origin)
        object.__setattr__(self, "endpoints_w", endpoints)
        object.__setattr__(self, "hit", hit)
        n_hits = int(np.count_nonzero(hit))
        for key, value in dict(self.attributes).items():
            if np.shape(value) != (n_hits,):
                raise InputError(f"RangeScan.attributes[{key!r}] must have one entry per hit ({n_hits}), "
                                 f"got shape {np.shape(value)}")

    @property
    def hits_w(self) -> np.ndarray:
        """(K, 3) the endpoints of the beams that hit something (world, metres)."""
        return self.endpoints_w[self.hit]


@runtime_checkable
class RangeSensor(Protocol):
    """A range sensor (LIDAR): its SWaP, its maximum range (m), its scan rate (Hz) and a scan for a pose."""

    name: str
    mass_kg: float
    power_w: float
    range_max_m: float
    rate_hz: float

    def sense(self, world_from_body: np.ndarray, t_s: float, rng: np.random.Generator) -> RangeScan:
        """Scan from the vehicle pose ``world_from_body`` (4, 4) at time ``t_s`` (s)."""
        ...


class FlightMonitor(Protocol):
    """Told what a flight does while it flies (a recorder); ``simulate(..., monitor=)`` calls it.

    ``scanned(index, t_s, world_from_body, scan)``: range sensor ``index`` returned ``scan`` (a
    :class:`RangeScan`) at ``t_s`` s from the pose ``world_from_body`` (4, 4) it was taken at.
    ``ticked(t_s, position_m, grid)``: once per simulated second (t = 0, 1, 2, ... s), with the
    vehicle's position (x, y, z) and its :class:`~uasim.flightsim.mapping.OccupancyGrid` as it is
    then (read it, never change it).
    ``decided(t_s, plan_xy_m, waypoints_reached)``: the avoidance decided; ``plan_xy_m`` (K, 2) is the
    path it predicts (metres, world) while it overrides the guidance, empty (0, 2) while it does not.
    """

    def scanned(self, index: int, t_s: float, world_from_body: np.ndarray, scan: RangeScan) -> None: ...

    def ticked(self, t_s: float, position_m: tuple[float, float, float], grid) -> None: ...

    def decided(self, t_s: float, plan_xy_m: np.ndarray, waypoints_reached: int) -> None: ...


@runtime_checkable
class ClearanceQuery(Protocol):
    """The true geometry: distance (m) from each of the points (N, 3) to the nearest surface."""

    def clearance_m(self, points_w: np.ndarray) -> np.ndarray:
        """(N,) distances in metres from ``points_w`` (N, 3, world) to the nearest surface."""
        ...


def clearance_within(clearance: ClearanceQuery, points_w: np.ndarray, upto_m: float) -> np.ndarray:
    """(N,) float64 distances (m) from ``points_w`` (N, 3) to the nearest surface, exact below ``upto_m``
    and at least ``upto_m`` beyond it: the world's optional ``clearance_upto_m(points_w, upto_m)``
    where it has one (``uasim.scenes.Scene`` loads only the geometry within ``upto_m``), else the exact
    ``clearance_m``. For "is anything within this distance?" questions."""
    upto = getattr(clearance, "clearance_upto_m", None)
    d = upto(points_w, upto_m) if upto is not None else clearance.clearance_m(points_w)
    return np.asarray(d, dtype=float)


@dataclass(frozen=True)
class SensorLoad:
    """A sensor that only costs size, weight and power on board (camera, IMU, GNSS, ...).

    ``mass_kg`` adds to the vehicle mass and ``power_w`` to the sensor power P_sensor of eq. 7.
    """

    name: str
    mass_kg: float
    power_w: float
    type: str = "payload"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"SensorLoad.name must be a non-empty string, got {self.name!r}")
        object.__setattr__(self, "mass_kg", check_positive("mass_kg", self.mass_kg, allow_zero=True))
        object.__setattr__(self, "power_w", check_positive("power_w", self.power_w, allow_zero=True))
        if not isinstance(self.type, str) or not self.type:
            raise InputError(f"SensorLoad.type must be a non-empty string, got {self.type!r}")
