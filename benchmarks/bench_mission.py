"""Mission benchmark: simulated seconds per wall second of the default mission, and where its time goes.

The default ``uasim fly`` mission (1 km forest at 0.001 trees/m^2, 200 m loop) is flown with the 1-degree
2-D LIDAR (with the receding-horizon planner, and with the arc fan for comparison), with a VLP-16
and with the oracle; ``mission_planner_share`` is the part of the flight's
wall time inside the receding-horizon planner, and ``feasibility_s`` the feasibility reference's time
per default forest. Wall time counts the flight only (``FlightRun.timings_s["flight"]``; forest
generation and scene loading are reported separately as ``mission_setup_s``; the one-off build of
the ray-casting geometry along the route, ``Scene.prepare``, is part of the flight and also reported
alone as ``mission_prepare_s``). Within it:

- ``mission_raycast_share``: time inside the scene's ray-casting and clearance queries
  (``Scene.cast``, ``cast_unit_rays``, ``cast_any``, ``cast_any_segments``, ``clearance_m``), counted at
  the outermost of those calls only, so a query that calls another is not counted twice;
- ``mission_sensing_share``: time inside the range sensors' ``sense`` (the LIDAR model: pattern, ray
  casting, echoes) plus the clearance queries made outside it;
- ``flight_loop_realtime_factor``: simulated seconds per wall second spent outside that sensing and the
  prepare step, i.e. what the flight model (dynamics, guidance, mapping, avoidance, navigation-sensor
  logs) allows alone.

``flightsim_realtime_factor`` flies the same route through an analytic forest (``uasim.flightsim.worlds``:
vertical cylinders at the same density, the exact ray-circle 2-D LIDAR, no Open3D), which times the flight
model with a cheap sensor, independently of the scene code.
"""

from __future__ import annotations

import statistics
import time

REPEATS = 3
REPEATS_2D = 9  # the 2-D flights take well under a second: more repeats, a steadier median
_SCENE_QUERIES = ("cast", "cast_unit_rays", "cast_any", "cast_any_segments", "clearance_m")


class _Timer:
    """Seconds spent in instrumented calls, counting a call only when no other instrumented call (of
    the same timer) is running, so nested calls are not counted twice."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._depth = 0
        self._t0 = 0.0

    def wrap(self, fn):
        def timed(*args, **kwargs):
            if self._depth == 0:
                self._t0 = time.perf_counter()
            self._depth += 1
            try:
                return fn(*args, **kwargs)
            finally:
                self._depth -= 1
                if self._depth == 0:
                    self.seconds += time.perf_counter() - self._t0

        return timed


def _patch(cls, names, timer: _Timer) -> list:
    """Wrap the methods ``names`` of ``cls`` with ``timer``; return what :func:`_unpatch` needs."""
    saved = []
    for name in names:
        if not hasattr(cls, name):
            continue
        saved.append((name, cls.__dict__.get(name)))
        setattr(cls, name, timer.wrap(getattr(cls, name)))
    return saved


def _unpatch(cls, saved) -> None:
    for name, original in saved:
        if original is None:
            delattr(cls, name)
        else:
            setattr(cls, name, original)


def _fly_pipeline(sensors, sim=None):
    """One default mission through the real pipeline: (duration s, flight wall s, ray-casting s, sensing s,
    setup s, outcome, prepare s)."""
    from uasim.scenes.lidar import LidarRangeSensor
    from uasim.scenes.raycast import Scene
    from uasim.pipeline import FlyConfig, run_flight

    from uasim.flightsim.avoidance import ArcAvoidance
    from uasim.flightsim.oracle import OracleSensor
    from uasim.flightsim.planner import RecedingHorizonPlanner

    raycast, sensing, planning = _Timer(), _Timer(), _Timer()
    # One timer for the LIDAR model and the clearance queries: the casts inside sense() are nested in it.
    saved_scene = _patch(Scene, _SCENE_QUERIES, raycast)
    saved_clear = _patch(Scene, ("clearance_m", "clearance_upto_m"), sensing)
    saved_sense = _patch(LidarRangeSensor, ("sense",), sensing)
    saved_oracle = _patch(OracleSensor, ("observe",), sensing)
    saved_plan = _patch(RecedingHorizonPlanner, ("decide",), planning)
    saved_arc = _patch(ArcAvoidance, ("decide",), planning)
    try:
        flight = run_flight(FlyConfig(sensors=sensors, sim=sim))
    finally:
        _unpatch(ArcAvoidance, saved_arc)
        _unpatch(RecedingHorizonPlanner, saved_plan)
        _unpatch(OracleSensor, saved_oracle)
        _unpatch(LidarRangeSensor, saved_sense)
        _unpatch(Scene, saved_clear)
        _unpatch(Scene, saved_scene)
    return (flight.summary["duration_s"], flight.timings_s["flight"], raycast.seconds, sensing.seconds,
            flight.timings_s["setup"], flight.summary["outcome"], flight.timings_s["prepare"], planning.seconds)


def _feasibility_times(seeds=range(5)) -> list[tuple[float, str]]:
    """The feasibility reference as a flight asks it (``uasim.pipeline._feasibility``: the planner's
    clearance) on default forests (seeds 0..4): (wall s, answer) each, scene loaded and prepared
    beforehand, the clearance grid included, the per-forest cache emptied."""
    import tempfile
    from pathlib import Path

    from uasim.forestgen.forest import generate_forest
    from uasim.forestgen.usd import write_usd
    from uasim.scenes.loading import load_scene
    from uasim import pipeline
    from uasim.pipeline import FlyConfig

    out = []
    for seed in seeds:
        cfg = FlyConfig(seed=seed)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "forest.usdc"
            write_usd(generate_forest(cfg.forest_config), path)
            scene = load_scene(path)
            scene.prepare(cfg.mission_config.path_points_m(), 60.0)
            pipeline._FEASIBILITY_CACHE.clear()
            t0 = time.perf_counter()
            r = pipeline._feasibility(cfg, scene)
            out.append((time.perf_counter() - t0, r.feasible))
    return out


def _fly_analytic() -> tuple[float, float, str]:
    """The default route through an analytic forest with the 1-degree 2-D LIDAR; (duration s, wall s, outcome)."""
    import numpy as np

    from uasim.flightsim.aircraft import load_aircraft
    from uasim.flightsim.navsensors import load_nav_sensor
    from uasim.flightsim.protocols import SensorLoad
    from uasim.flightsim.simulate import simulate
    from uasim.flightsim.worlds import AnalyticLidar2D, CylinderWorld
    from uasim.pipeline import default_fly_mission

    rng = np.random.default_rng(0)
    # 0.001 trees/m^2 over 1 km^2 with a 25 m clearing at the start, as the default forest; trunks and
    # crowns as cylinders of 0.8-2.5 m radius, 20 m tall.
    xy = rng.uniform(-500.0, 500.0, size=(rng.poisson(1000), 2))
    xy = xy[np.hypot(xy[:, 0], xy[:, 1]) > 25.0]
    world = CylinderWorld(xy, rng.uniform(0.8, 2.5, size=len(xy)), height_m=20.0)
    # The generic-2d preset's pattern and SWaP (scenes/data/sensors/generic-2d.toml).
    lidar = AnalyticLidar2D(world, horizontal_resolution_deg=1.0, range_max_m=30.0, rate_hz=10.0, mass_kg=0.19,
                            power_w=3.0, name="generic-2d")
    camera = SensorLoad(name="mv-global-shutter", mass_kg=0.1, power_w=2.0, type="camera")
    t0 = time.perf_counter()
    result = simulate(load_aircraft("default"), default_fly_mission(), range_sensors=[lidar], loads=[camera],
                      nav_sensors=[load_nav_sensor("mems-imu")], clearance=world, rng=np.random.default_rng(1))
    return result.duration_s, time.perf_counter() - t0, result.outcome


def run() -> list[dict]:
    from uasim.pipeline import DEFAULT_SENSORS

    rows = []
    runs = [_fly_analytic() for _ in range(REPEATS_2D)]
    rows.append({"name": "flightsim_realtime_factor", "lidar": "analytic-2d",
                 "value": round(statistics.median(d / w for d, w, _ in runs), 1), "unit": "sim s / wall s",
                 "outcome": runs[-1][2], "duration_s": runs[-1][0],
                 "note": "flightsim alone: analytic cylinder forest and exact 2-D LIDAR, no Open3D"})
    arc_fan = {"avoidance": {"method": "arc-fan"}}
    suites = {"generic-2d": (DEFAULT_SENSORS, None),
              "generic-2d, arc fan": (DEFAULT_SENSORS, arc_fan),
              "velodyne-vlp16": (("mems-imu", "velodyne-vlp16", "mv-global-shutter"), None),
              "oracle": (("mems-imu", "oracle"), None)}
    for lidar, (sensors, sim) in suites.items():
        runs = [_fly_pipeline(sensors, sim) for _ in range(REPEATS_2D if lidar.startswith("generic-2d") else REPEATS)]
        duration, _, _, _, _, outcome, _, _ = runs[-1]
        factor = statistics.median(r[0] / r[1] for r in runs)
        raycast = statistics.median(r[2] / r[1] for r in runs)
        sensing = statistics.median(r[3] / r[1] for r in runs)
        loop = statistics.median(r[0] / max(r[1] - r[3] - r[6], 1e-9) for r in runs)
        rows.append({"name": "mission_realtime_factor", "lidar": lidar, "value": round(factor, 1),
                     "unit": "sim s / wall s", "target": ">= 150" if lidar == "generic-2d" else None,
                     "outcome": outcome, "duration_s": duration})
        rows.append({"name": "mission_planner_share", "lidar": lidar,
                     "value": round(statistics.median(r[7] / r[1] for r in runs), 3),
                     "unit": "fraction of flight wall time", "target": "<= 0.5",
                     "note": "inside the avoidance's decide (receding horizon: map sync, guidance check, search)"})
        rows.append({"name": "mission_raycast_share", "lidar": lidar, "value": round(raycast, 3),
                     "unit": "fraction of flight wall time",
                     "note": "inside Scene cast / cast_unit_rays / cast_any / clearance_m, outermost calls only"})
        rows.append({"name": "mission_sensing_share", "lidar": lidar, "value": round(sensing, 3),
                     "unit": "fraction of flight wall time", "note": "inside LidarRangeSensor.sense and clearance_m"})
        rows.append({"name": "flight_loop_realtime_factor", "lidar": lidar, "value": round(loop, 1),
                     "unit": "sim s / wall s",
                     "note": "flight wall time outside the sensing, the clearance queries and Scene.prepare"})
        rows.append({"name": "mission_prepare_s", "lidar": lidar, "value": round(statistics.median(r[6] for r in runs), 3),
                     "unit": "s", "note": "Scene.prepare along the route (inside the flight wall time)"})
        setup = statistics.median(r[4] for r in runs)
        rows.append({"name": "mission_setup_s", "lidar": lidar, "value": round(setup, 2), "unit": "s",
                     "note": "forest generation, USD write and scene load"})
    feas = _feasibility_times()
    rows.append({"name": "feasibility_s", "value": round(statistics.median(w for w, _ in feas), 2), "unit": "s",
                 "target": "< 5", "max": round(max(w for w, _ in feas), 2),
                 "answers": [a for _, a in feas],
                 "note": "feasibility reference per default forest (seeds 0-4), clearance grid included"})
    return rows


if __name__ == "__main__":
    import json

    for row in run():
        print(json.dumps(row))
