"""The composition every flight goes through: config -> forest -> scene -> sensors -> mission -> results.

``uasim fly`` and any batch worker (a Monte Carlo sweep over sensor suites) call :func:`run_flight`
with a :class:`FlyConfig`; a run is a pure function of its config, seed included, and returns plain
data. :func:`write_flight_outputs` turns a result into the report folder.

Seeds: one ``SeedSequence(config.seed)`` spawns the child streams (forest, sensors, flight) in a fixed
order, so a run's result does not depend on which worker or how many workers ran it.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uasim import __version__
from uasim.errors import InputError

__all__ = [
    "DEFAULT_SENSORS",
    "FlightRun",
    "FlyConfig",
    "default_fly_forest",
    "default_fly_mission",
    "resolve_sensor",
    "run_flight",
    "write_flight_outputs",
]

# The embedded default suite: an IMU, the paper's 1-degree 2-D LIDAR and a camera (SWaP counted).
DEFAULT_SENSORS = ("mems-imu", "generic-2d", "mv-global-shutter")
NAV_TYPES = ("imu", "gnss")
CAMERA_TYPES = ("camera", "depth_camera")


def default_fly_forest(seed: int = 0):
    """The default forest: 1 km x 1 km at the paper's 0.001 trees/m^2, conifers, a clearing at the start."""
    from forestgen.forest import ForestConfig

    return ForestConfig(size_m=(1000.0, 1000.0), density_per_m2=0.001, species=("conifer",), seed=seed,
                        clearing_radius_m=25.0)


def default_fly_mission():
    """The default mission: a 200 m square waypoint loop at 10 m from and back to the origin (Fig. 4)."""
    from flightsim.mission import Mission

    return Mission(
        waypoints_m=((100.0, -100.0, 10.0), (100.0, 100.0, 10.0), (-100.0, 100.0, 10.0), (-100.0, -100.0, 10.0)),
        start_m=(0.0, 0.0, 10.0),
        start_heading_deg=-45.0,
        return_to_origin=True,
        name="default",
    )


@dataclass(frozen=True)
class FlyConfig:
    """One flight. ``scene`` None generates ``forest``; ``mission`` None flies the default loop.

    ``sensors`` are preset names or sensor TOML files (LIDARs, cameras, IMU, GNSS); ``aircraft`` a
    shipped aircraft name or TOML file. ``sim`` is a :class:`flightsim.simulate.SimConfig` (None = defaults).
    """

    scene: str | None = None
    mission: str | None = None
    aircraft: str = "default"
    sensors: tuple[str, ...] = DEFAULT_SENSORS
    seed: int = 0
    forest: Any = None
    sim: Any = None

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise InputError(f"seed must be an integer >= 0, got {self.seed!r}")
        object.__setattr__(self, "sensors", tuple(self.sensors))
        if self.scene is None and self.forest is None:
            object.__setattr__(self, "forest", default_fly_forest(int(self.seed)))
        if self.sim is None:
            from flightsim.simulate import SimConfig

            object.__setattr__(self, "sim", SimConfig())


def resolve_sensor(name_or_path: str):
    """A sensor preset name or TOML file -> its config (scenes' LIDAR/camera or flightsim's IMU/GNSS)."""
    from flightsim.navsensors import list_presets as nav_presets
    from flightsim.navsensors import load_nav_sensor
    from scenes.sensors import list_presets as scene_presets
    from scenes.sensors import load_sensor
    from uasim.config import load_toml

    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        kind = load_toml(path).get("type")
        if kind in NAV_TYPES:
            return load_nav_sensor(path)
        return load_sensor(path)
    nav_names = [c.name for c in nav_presets()]
    if name_or_path in nav_names:
        return load_nav_sensor(name_or_path)
    scene_names = [c.name for c in scene_presets()]
    if name_or_path in scene_names:
        return load_sensor(name_or_path)
    raise InputError(
        f"unknown sensor {name_or_path!r}; presets: {', '.join(sorted(scene_names + nav_names))} (or a .toml file)"
    )


@dataclass
class FlightRun:
    """Everything a flight produced, as plain data (arrays, dicts, numbers)."""

    summary: dict[str, Any]
    trajectory: dict[str, np.ndarray]
    lidar_hits_w: np.ndarray
    tree_table: Any
    route_m: np.ndarray
    origin_m: tuple[float, float, float]
    scene_path: Path | None
    scene_bounds_m: tuple[float, ...]
    sensor_range_m: float
    forest_usd: bytes | None = field(default=None, repr=False)
    nav_log: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # IMU/GNSS measurements by sensor
    timings_s: dict[str, float] = field(default_factory=dict)  # wall clock, not part of the results


def _trees_near_hits(tree_index, hits_xy: np.ndarray, radius_m: float, k: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Every (hit, tree) pair with the tree's axis within ``radius_m`` of the hit: (hit rows, tree rows).

    The k nearest trees of every hit in one vectorised query; the few hits with k trees that close (a
    dense stand) are asked again for all of theirs, so no pair is missed.
    """
    k = min(k, tree_index.n)
    dist, idx = tree_index.query(hits_xy, k=k, distance_upper_bound=radius_m)
    dist, idx = dist.reshape(len(hits_xy), k), idx.reshape(len(hits_xy), k)
    full = np.isfinite(dist[:, -1]) if k < tree_index.n else np.zeros(len(hits_xy), bool)
    near = np.isfinite(dist) & ~full[:, None]
    hit_rows, cols = np.nonzero(near)
    pairs_hit, pairs_tree = [hit_rows], [idx[hit_rows, cols]]
    for h in np.flatnonzero(full):
        trees = np.asarray(tree_index.query_ball_point(hits_xy[h], r=radius_m), np.int64)
        pairs_hit.append(np.full(len(trees), h, np.int64))
        pairs_tree.append(trees)
    return np.concatenate(pairs_hit).astype(np.int64), np.concatenate(pairs_tree).astype(np.int64)


def _map_statistics(table, trajectory: dict[str, np.ndarray], hits_w: np.ndarray, range_m: float) -> dict[str, Any]:
    """Fraction of the trees within sensor range of the flown path that the LIDAR hit at least once,
    and the mean number of hits on each detected tree (the map's information content).

    A tree is within range when its trunk axis comes within ``range_m`` of the path (horizontal
    distance, at a sample of path points) and it reaches the flight altitude. It is detected when a hit
    lies within its crown radius (or trunk radius + 0.25 m) of its axis: an independent check of the
    hits against the true tree table, not the map.
    """
    from scipy.spatial import cKDTree

    if table is None or len(table) == 0:
        return {"trees_in_range": 0, "trees_detected": 0, "fraction_detected": None}
    path = np.column_stack([trajectory["x_m"], trajectory["y_m"]])[:: max(1, len(trajectory["t_s"]) // 4000)]
    z_max = float(np.max(trajectory["z_m"]))
    z_min = float(np.min(trajectory["z_m"]))
    xy = np.column_stack([table.x_m, table.y_m])
    tall = (table.base_z_m + table.height_m) >= z_min
    dist, _ = cKDTree(path).query(xy)
    in_range = tall & (dist - table.trunk_radius_m <= range_m)
    detected = np.zeros(len(table), bool)
    hits_on_tree = np.zeros(len(table), np.int64)
    if len(hits_w):
        reach = np.maximum(table.crown_radius_m, table.trunk_radius_m + 0.25)
        hit_rep, tree_ids = _trees_near_hits(cKDTree(xy), hits_w[:, :2], float(reach.max()))
        if len(tree_ids):
            d = np.hypot(*(hits_w[hit_rep, :2] - xy[tree_ids]).T)
            ok = (d <= reach[tree_ids]) & (hits_w[hit_rep, 2] >= table.base_z_m[tree_ids] - 0.5) & (
                hits_w[hit_rep, 2] <= table.base_z_m[tree_ids] + table.height_m[tree_ids] + 0.5
            )
            detected[tree_ids[ok]] = True
            hits_on_tree = np.bincount(tree_ids[ok], minlength=len(table))
    n_in = int(in_range.sum())
    seen = detected & in_range
    n_det = int(seen.sum())
    return {
        "trees_in_range": n_in,
        "trees_detected": n_det,
        "fraction_detected": n_det / n_in if n_in else None,
        "hits_per_detected_tree": float(hits_on_tree[seen].mean()) if n_det else 0.0,
        "altitude_band_m": [z_min, z_max],
        "sensor_range_m": range_m,
    }


def run_flight(config: FlyConfig, *, progress: Callable[[float], None] | None = None) -> FlightRun:
    """Fly ``config``: build or load the scene, resolve the sensors, simulate, and summarise."""
    from flightsim.aircraft import load_aircraft
    from flightsim.mission import load_mission
    from forestgen.forest import generate_forest
    from forestgen.usd import write_usd
    from scenes.loading import load_scene

    _forest_seq, _sensor_seq, flight_seq = np.random.SeedSequence(int(config.seed)).spawn(3)
    aircraft = load_aircraft(config.aircraft)
    mission = load_mission(config.mission) if config.mission is not None else default_fly_mission()
    sensor_configs = [resolve_sensor(s) for s in config.sensors]
    names = [c.name for c in sensor_configs]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(f"sensor name {dupes[0]!r} is used twice; give each sensor file its own name")

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="uasim-forest-") as tmp:
        forest_bytes = None
        if config.scene is not None:
            scene = load_scene(config.scene)
        else:
            generated = Path(tmp) / "forest.usdc"
            write_usd(generate_forest(config.forest), generated)
            forest_bytes = generated.read_bytes()
            scene = load_scene(generated)
        setup_s = time.perf_counter() - t0
        run = _fly(config, aircraft, mission, sensor_configs, scene, forest_bytes, flight_seq, progress)
    run.timings_s["setup"] = setup_s
    return run


def _prepare_scene(scene, mission, aircraft, range_sensors) -> bool:
    """Build the scene's ray-casting geometry once along the mission's planned path (Scene.prepare).

    Queries reach as far as the longest sensor range (at least the clearance query's first pass) from
    the vehicle, and the vehicle strays from the straight legs by up to a turn diameter at full bank
    (corner overshoot, avoidance arcs and their recovery); queries beyond that build their own
    geometry as without it. (On the default mission one turn radius left 5 scene builds, two none.)
    """
    from scenes.raycast import CLEARANCE_FIRST_PASS_M

    reach_m = max([float(s.range_max_m) for s in range_sensors] + [CLEARANCE_FIRST_PASS_M])
    stray_m = 2.0 * aircraft.turn_radius_m(mission.airspeed_mps)
    return scene.prepare(mission.path_points_m(), reach_m + stray_m)


def _fly(config, aircraft, mission, sensor_configs, scene, forest_bytes, flight_seq, progress) -> FlightRun:
    from flightsim.protocols import SensorLoad
    from flightsim.simulate import simulate
    from scenes.lidar import LidarConfig, LidarRangeSensor

    mission.check_inside(scene.bounds_m)

    range_sensors, loads, nav = [], [], []
    for c in sensor_configs:
        if isinstance(c, LidarConfig):
            range_sensors.append(LidarRangeSensor(scene, c))
        elif getattr(c, "type", None) in NAV_TYPES:
            nav.append(c)
        else:
            loads.append(SensorLoad(name=c.name, mass_kg=c.mass_kg, power_w=c.power_w, type=c.type))

    rng = np.random.default_rng(flight_seq)
    t0 = time.perf_counter()
    _prepare_scene(scene, mission, aircraft, range_sensors)
    prepare_s = time.perf_counter() - t0
    result = simulate(
        aircraft, mission, range_sensors=range_sensors, loads=loads, nav_sensors=nav, clearance=scene,
        config=config.sim, rng=rng, progress=progress,
    )
    flight_s = time.perf_counter() - t0
    range_m = max((s.range_max_m for s in range_sensors), default=0.0)
    summary = dict(result.summary())
    summary["map"] = _map_statistics(scene.tree_table, result.trajectory, result.lidar_hits_w, range_m)
    summary["aircraft"] = dataclasses.asdict(aircraft)
    summary["sensors"] = [
        {"name": c.name, "type": c.type, "mass_kg": float(c.mass_kg), "power_w": float(c.power_w)}
        for c in sensor_configs
    ]
    summary["site_altitude_m"] = float(config.sim.site_altitude_m)
    summary["seed"] = int(config.seed)
    summary["scene"] = str(config.scene) if config.scene is not None else "generated"
    if config.scene is None:
        summary["forest"] = config.forest.to_dict()
    summary["mission"] = {"name": mission.name, "waypoints_m": [list(p) for p in mission.waypoints_m],
                          "start_m": list(mission.origin_m), "return_to_origin": mission.return_to_origin}
    summary["versions"] = _versions()
    return FlightRun(
        summary=summary,
        trajectory=result.trajectory,
        lidar_hits_w=np.asarray(result.lidar_hits_w, float).reshape(-1, 3),
        tree_table=scene.tree_table,
        route_m=mission.route_m(),
        origin_m=mission.origin_m,
        scene_path=Path(config.scene) if config.scene is not None else None,
        scene_bounds_m=tuple(scene.bounds_m),
        sensor_range_m=range_m,
        forest_usd=forest_bytes,
        nav_log=dict(result.nav_log),
        timings_s={"flight": flight_s, "prepare": prepare_s},
    )


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {"uasim": __version__}
    for dist in ("numpy", "open3d-cpu", "usd-core", "trimesh"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return out


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (tuple, set)):
        return list(value)
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def write_flight_outputs(run: FlightRun, out_dir: str | Path) -> Path:
    """Write summary.json, trajectory.csv, lidar_map.ply, map.png, power.png, one CSV per IMU/GNSS
    (``<sensor name>.csv``) and forest.usdc when the forest was generated.

    Everything goes to a temporary folder first and is moved into ``out_dir`` at the end.
    """
    from flightsim.trajectory import write_trajectory_csv
    from uasim.fileio import atomic_dir
    from uasim.plots import plot_map, plot_power

    out_dir = Path(out_dir)
    with atomic_dir(out_dir) as tmp:
        (tmp / "summary.json").write_text(json.dumps(run.summary, indent=2, default=_json_default) + "\n")
        write_trajectory_csv(tmp / "trajectory.csv", run.trajectory)
        _write_xyz_ply(tmp / "lidar_map.ply", run.lidar_hits_w)
        plot_map(tmp / "map.png", run)
        plot_power(tmp / "power.png", run)
        if run.forest_usd is not None:
            (tmp / "forest.usdc").write_bytes(run.forest_usd)
        for name, log in run.nav_log.items():
            _write_nav_csv(tmp / f"{name}.csv", log)
    return out_dir


def _write_nav_csv(path: Path, log: dict[str, np.ndarray]) -> None:
    """One IMU or GNSS log as CSV: t_s, then each 3-vector as <name>_x, _y, _z (units in the name)."""
    columns, header = [np.asarray(log["t_s"], float)], ["t_s"]
    for key, value in log.items():
        if key == "t_s":
            continue
        value = np.asarray(value, float).reshape(len(columns[0]), -1)
        for i, axis in enumerate("xyz"[: value.shape[1]]):
            header.append(f"{key}_{axis}")
            columns.append(value[:, i])
    table = np.column_stack(columns) if len(columns[0]) else np.zeros((0, len(header)))
    with open(path, "w") as fh:
        fh.write(",".join(header) + "\n")
        np.savetxt(fh, table, fmt="%.9g", delimiter=",")


def _write_xyz_ply(path: Path, points_w: np.ndarray) -> None:
    """Binary little-endian PLY with float64 x, y, z vertices (world frame)."""
    pts = np.ascontiguousarray(points_w, "<f8").reshape(-1, 3)
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment uasim LIDAR map, world frame ENU metres\n"
        f"element vertex {len(pts)}\nproperty double x\nproperty double y\nproperty double z\nend_header\n"
    )
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(pts.tobytes())
