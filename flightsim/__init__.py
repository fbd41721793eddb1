"""flightsim: fixed-wing point-mass flight with a power model, guidance, mapping and avoidance.

Imports numpy and uasim only, never Open3D, USD or scenes: the world is seen through the two
protocols in :mod:`uasim.flightsim.protocols` (a range sensor, a clearance query), which ``uasim.scenes``
implements with ray casting and :mod:`uasim.flightsim.worlds` analytically. ENU world frame, SI units.
Names are imported from their modules on first use.

``uasim.flightsim.simulate`` and ``uasim.flightsim.power`` are the functions, not the modules of the same name:
import from those modules with ``from uasim.flightsim.simulate import SimConfig``.
"""

import sys
import types

from uasim._lazy import lazy_exports

_EXPORTS = {
    # protocols and loads
    "RangeScan": "uasim.flightsim.protocols",
    "RangeSensor": "uasim.flightsim.protocols",
    "ClearanceQuery": "uasim.flightsim.protocols",
    "SensorLoad": "uasim.flightsim.protocols",
    # vehicle
    "Aircraft": "uasim.flightsim.aircraft",
    "load_aircraft": "uasim.flightsim.aircraft",
    "list_aircraft": "uasim.flightsim.aircraft",
    "aircraft_fields": "uasim.flightsim.aircraft",
    "isa_density_kg_m3": "uasim.flightsim.atmosphere",
    "isa_pressure_pa": "uasim.flightsim.atmosphere",
    "isa_temperature_k": "uasim.flightsim.atmosphere",
    "PowerBreakdown": "uasim.flightsim.power",
    "power": "uasim.flightsim.power",
    "STATE": "uasim.flightsim.dynamics",
    "Controls": "uasim.flightsim.dynamics",
    "PointMassModel": "uasim.flightsim.dynamics",
    "rk4": "uasim.flightsim.integrators",
    "euler": "uasim.flightsim.integrators",
    "get_integrator": "uasim.flightsim.integrators",
    "WindConfig": "uasim.flightsim.wind",
    "Wind": "uasim.flightsim.wind",
    "ImuConfig": "uasim.flightsim.navsensors",
    "GnssConfig": "uasim.flightsim.navsensors",
    "Imu": "uasim.flightsim.navsensors",
    "Gnss": "uasim.flightsim.navsensors",
    "load_nav_sensor": "uasim.flightsim.navsensors",
    # missions, guidance, mapping, avoidance
    "Mission": "uasim.flightsim.mission",
    "SurveyConfig": "uasim.flightsim.mission",
    "load_mission": "uasim.flightsim.mission",
    "default_mission": "uasim.flightsim.mission",
    "lawnmower": "uasim.flightsim.mission",
    "list_missions": "uasim.flightsim.mission",
    "GuidanceConfig": "uasim.flightsim.guidance",
    "WaypointGuidance": "uasim.flightsim.guidance",
    "PID": "uasim.flightsim.guidance",
    "OccupancyGrid": "uasim.flightsim.mapping",
    "tree_detection_stats": "uasim.flightsim.mapping",
    "AvoidanceConfig": "uasim.flightsim.avoidance",
    "ArcAvoidance": "uasim.flightsim.avoidance",
    # the flight loop and its outputs
    "SimConfig": "uasim.flightsim.simulate",
    "FlightResult": "uasim.flightsim.simulate",
    "OUTCOMES": "uasim.flightsim.simulate",
    "simulate": "uasim.flightsim.simulate",
    "write_trajectory_csv": "uasim.flightsim.trajectory",
    "read_trajectory_csv": "uasim.flightsim.trajectory",
    "TRAJECTORY_COLUMNS": "uasim.flightsim.trajectory",
    # analytic worlds (no Open3D)
    "CylinderWorld": "uasim.flightsim.worlds",
    "AnalyticLidar2D": "uasim.flightsim.worlds",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

# Exported functions that share their module's name.
_SHADOWED = frozenset(name for name, module in _EXPORTS.items() if module == f"{__name__}.{name}")


class _Package(types.ModuleType):
    """The package module: keeps the import system from binding ``simulate`` / ``power`` to submodules.

    Loading ``uasim.flightsim.simulate`` makes the import system set the package attribute ``simulate`` to the
    submodule, which would hide the function of that name from ``from flightsim import simulate``.
    """

    def __setattr__(self, name: str, value) -> None:
        if name in _SHADOWED and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
