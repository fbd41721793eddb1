"""The composition every flight goes through: config -> forest -> scene -> sensors -> mission -> results.

``uasim fly`` and every sweep worker call :func:`run_flight` with a :class:`FlyConfig`; a run is a pure
function of its config, seeds included, and returns plain data. :func:`write_flight_outputs` turns a
result into the report folder and :func:`run_record` into one flat row of scalars (a sweep's results).

Seeds: the run ``seed`` spawns two child streams of ``SeedSequence(seed)``, in this order: the forest
and the noise. Each is drawn as a 63-bit integer: ``forest_seed`` (the generated forest's own seed,
the one ``uasim forest generate --seed`` takes and the USD file records) and ``noise_seed`` (the root of
the sensor-noise and wind streams: ``SeedSequence(noise_seed).spawn(2)``). Either can be given
explicitly to hold it fixed while the other changes. A run's result does not depend on which worker,
or how many workers, ran it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uasim import __version__
from uasim.config import MAX_SEED, check_seed
from uasim.errors import InputError
from uasim.progress import Phase, no_phase, renamed

__all__ = [
    "BAG_RECORD",
    "DEFAULT_SENSORS",
    "MAX_SEED",
    "RECORD_FIELDS",
    "FlightRun",
    "FlyConfig",
    "default_fly_forest",
    "default_fly_mission",
    "derive_seed",
    "feasibility_inputs",
    "resolve_sensor",
    "run_flight",
    "run_record",
    "seed_streams",
    "write_flight_outputs",
]

# The embedded default suite: an IMU, the paper's 1-degree 2-D LIDAR and a camera (SWaP counted).
DEFAULT_SENSORS = ("mems-imu", "generic-2d", "mv-global-shutter")
NAV_TYPES = ("imu", "gnss", "oracle")  # flightsim's own sensor types
CAMERA_TYPES = ("camera", "depth_camera")


def default_fly_forest(seed: int = 0):
    """The default forest: 1 km x 1 km at the paper's 0.001 trees/m^2, conifers, a clearing at the start."""
    from uasim.forestgen.forest import ForestConfig

    return ForestConfig(size_m=(1000.0, 1000.0), density_per_m2=0.001, species=("conifer",), seed=seed,
                        clearing_radius_m=25.0)


def default_fly_mission():
    """The default mission (``flightsim/data/missions/default.toml``, the name ``"default"``): a 200 m
    square waypoint loop at 10 m, started from the origin heading south-east, and back (Fig. 4)."""
    from uasim.flightsim.mission import load_mission

    return load_mission("default")


def derive_seed(seq: np.random.SeedSequence) -> int:
    """A 63-bit integer seed drawn from ``seq`` (so it fits a signed 64-bit field)."""
    return int(seq.generate_state(1, np.uint64)[0] >> np.uint64(1))


def seed_streams(seed: int) -> tuple[int, int]:
    """(forest_seed, noise_seed) that the run seed ``seed`` flies when neither is given."""
    forest_child, noise_child = np.random.SeedSequence(check_seed("seed", seed)).spawn(2)
    return derive_seed(forest_child), derive_seed(noise_child)


def _set_seeds(config, seed, forest_seed, noise_seed, forest) -> None:
    """Check and set a FlyConfig's seeds and what they resolve to: ``forest_config`` (``forest``, a
    ForestConfig or None for a scene, with its seed), ``forest_seed_used`` and ``noise_seed_used``."""
    set_ = lambda k, v: object.__setattr__(config, k, v)  # noqa: E731 (frozen dataclass)
    seed = check_seed("seed", seed)
    forest_default, noise_default = seed_streams(seed)
    set_("seed", seed)
    set_("forest_seed", None if forest_seed is None else check_seed("forest_seed", forest_seed))
    set_("noise_seed", None if noise_seed is None else check_seed("noise_seed", noise_seed))
    if forest is None:
        if forest_seed is not None:
            raise InputError(f"forest_seed applies to generated forests; this run flies the scene {str(config.scene)!r}")
        set_("forest_config", None)
        set_("forest_seed_used", None)
    else:
        used = forest_default if forest_seed is None else config.forest_seed
        set_("forest_config", dataclasses.replace(forest, seed=used))
        set_("forest_seed_used", used)
    set_("noise_seed_used", noise_default if noise_seed is None else config.noise_seed)


def _fields(obj) -> dict[str, Any]:
    """A config dataclass's init fields, shallow (nested configs and tuples stay as they are)."""
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.init}


def _check_overrides(label: str, value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise InputError(f"{label} must be a mapping of field names to values, got {value!r}")
    return dict(value)


def _override(obj, overrides: Mapping[str, Any], *, source: str):
    """``obj`` (a frozen config dataclass) with ``overrides`` applied and validated like a file's keys."""
    from uasim.config import from_mapping

    if not overrides:
        return obj
    return from_mapping(type(obj), {**_fields(obj), **overrides}, source=source)


def _mission_with(mission, overrides: Mapping[str, Any]):
    """The mission with ``overrides`` (any Mission field, or ``altitude_m``: the z of every waypoint and
    of the start) applied and validated."""
    from uasim.flightsim.mission import Mission
    from uasim.config import check_finite, from_mapping

    if not overrides:
        return mission
    over = dict(overrides)
    allowed = sorted([f.name for f in dataclasses.fields(Mission) if f.name != "name"] + ["altitude_m"])
    unknown = sorted(set(over) - set(allowed))
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} in mission_overrides; allowed keys: {', '.join(allowed)}")
    data = _fields(mission)
    if "altitude_m" in over:
        alt = check_finite("mission altitude_m", over.pop("altitude_m"))
        points = over.get("waypoints_m", data["waypoints_m"])
        try:
            over["waypoints_m"] = tuple((float(p[0]), float(p[1]), alt) for p in points)
        except (TypeError, ValueError, IndexError):
            raise InputError(f"waypoints_m must be a list of [x_m, y_m, z_m] points, got {points!r}") from None
        start = over.get("start_m", data["start_m"])
        if start is not None:
            over["start_m"] = (float(start[0]), float(start[1]), alt)
    return from_mapping(Mission, {**data, **over}, source="mission_overrides")


@dataclass(frozen=True)
class FlyConfig:
    """One flight, checked in full when built: every name resolved, every field validated.

    ``scene``: a USD (or OBJ/PLY/GLB) file to fly in; None generates ``forest`` (a
    :class:`uasim.forestgen.forest.ForestConfig`, or a mapping of the fields that differ from the default
    forest's; None is the default forest).
    ``mission``: a mission TOML file or shipped mission name (None and ``"default"`` are the default
    loop). ``aircraft``: a shipped aircraft name or TOML file. ``sensors``: preset names or sensor TOML
    files (LIDARs, cameras, IMU, GNSS). ``sim``: a :class:`uasim.flightsim.simulate.SimConfig` or a mapping of
    its fields (nested tables for ``guidance``, ``avoidance``, ``wind``); None for the defaults.

    Overrides change single fields without a file, validated as a file's keys would be:
    ``sensor_overrides = {"generic-2d": {"horizontal_resolution_deg": 5.0}}`` (keyed by sensor name),
    ``aircraft_overrides = {"battery_wh": 100.0}``, ``mission_overrides = {"airspeed_mps": 16.0,
    "altitude_m": 15.0}`` (``altitude_m`` sets the z of every waypoint and of the start).

    ``feasibility``: before the flight, ask the feasibility reference (:mod:`uasim.flightsim.feasibility`)
    whether any path through the mission exists in the true geometry at the aircraft's turn radius,
    keeping clear by what the planner keeps from its map: the collision radius, the avoidance margin
    and half a map cell's diagonal (``summary["feasibility"]``).

    Seeds (module docstring): ``seed`` drives everything; ``forest_seed`` (the generated forest's own
    seed) and ``noise_seed`` (sensor noise and wind) default to streams drawn from it and can be given
    to hold one fixed. A ForestConfig's own ``seed`` is not used: give ``forest_seed`` instead.

    The resolved parts are attributes: ``aircraft_config``, ``mission_config``, ``sensor_configs``,
    ``forest_config`` (None with a scene), ``sim_config``, and the seeds in use, ``forest_seed_used``
    (None with a scene) and ``noise_seed_used``.
    """

    scene: str | None = None
    mission: str | None = None
    aircraft: str = "default"
    sensors: tuple[str, ...] = DEFAULT_SENSORS
    seed: int = 0
    forest: Any = None
    sim: Any = None
    sensor_overrides: Mapping[str, Mapping[str, Any]] | None = None
    aircraft_overrides: Mapping[str, Any] | None = None
    mission_overrides: Mapping[str, Any] | None = None
    forest_seed: int | None = None
    noise_seed: int | None = None
    feasibility: bool = False
    aircraft_config: Any = field(init=False, repr=False, compare=False)
    mission_config: Any = field(init=False, repr=False, compare=False)
    sensor_configs: tuple = field(init=False, repr=False, compare=False)
    forest_config: Any = field(init=False, repr=False, compare=False)
    sim_config: Any = field(init=False, repr=False, compare=False)
    forest_seed_used: int | None = field(init=False, repr=False, compare=False)
    noise_seed_used: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        from uasim.flightsim.aircraft import load_aircraft
        from uasim.flightsim.mission import load_mission
        from uasim.flightsim.simulate import SimConfig, check_mission_airspeed, sim_config_from_mapping
        from uasim.forestgen.forest import ForestConfig
        from uasim.config import from_mapping

        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        check_seed("seed", self.seed)  # a bad seed is reported before anything else (set with the others below)
        if not isinstance(self.feasibility, bool):
            raise InputError(f"feasibility must be true or false, got {self.feasibility!r}")
        for name in ("sensor_overrides", "aircraft_overrides", "mission_overrides"):
            set_(name, _check_overrides(name, getattr(self, name)))
        for name, value in self.sensor_overrides.items():  # the names are checked against the suite below
            if not isinstance(value, Mapping):
                raise InputError(f"sensor_overrides[{name!r}] must be a mapping of field names to values, got {value!r}")

        # Where to fly: a scene file, or a generated forest.
        if self.scene is not None:
            if self.forest is not None:
                raise InputError("give a scene or a forest to generate, not both")
            if not Path(self.scene).is_file():
                raise InputError(f"scene file {str(self.scene)!r} does not exist")
            forest = None
        else:
            forest = self.forest
            if forest is None:
                forest = default_fly_forest()
            elif isinstance(forest, Mapping):
                if "seed" in forest:
                    raise InputError("the forest's seed is drawn from the run seed; give forest_seed instead of forest.seed")
                forest = from_mapping(ForestConfig, {**_fields(default_fly_forest()), **forest}, source="forest")
            elif not isinstance(forest, ForestConfig):
                raise InputError(f"forest must be a ForestConfig or a mapping of its fields, got {type(forest).__name__}")
            elif forest.seed != 0:
                raise InputError(
                    f"the forest's seed is drawn from the run seed; give forest_seed={forest.seed} to fly that forest"
                )
        _set_seeds(self, self.seed, self.forest_seed, self.noise_seed, forest)

        if self.sim is None:
            sim = SimConfig()
        elif isinstance(self.sim, SimConfig):
            sim = self.sim
        elif isinstance(self.sim, Mapping):
            sim = sim_config_from_mapping(self.sim, source="sim")
        else:
            raise InputError(f"sim must be a SimConfig or a mapping of its fields, got {type(self.sim).__name__}")
        set_("sim_config", sim)

        aircraft = _override(load_aircraft(self.aircraft), self.aircraft_overrides, source="aircraft_overrides")
        set_("aircraft_config", aircraft)
        mission = load_mission("default" if self.mission is None else self.mission)
        mission = _mission_with(mission, self.mission_overrides)
        set_("mission_config", mission)

        if isinstance(self.sensors, (str, bytes)) or not all(isinstance(s, str) for s in self.sensors):
            raise InputError(f"sensors must be a list of preset names or sensor files, got {self.sensors!r}")
        set_("sensors", tuple(self.sensors))
        configs = [resolve_sensor(s) for s in self.sensors]
        names = [c.name for c in configs]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise InputError(f"sensor name {dupes[0]!r} is used twice; give each sensor file its own name")
        unknown = sorted(set(self.sensor_overrides) - set(names))
        if unknown:
            raise InputError(f"sensor_overrides names {unknown[0]!r}, which is not in the suite; sensors: {', '.join(names)}")
        resolved = []
        for c in configs:
            over = dict(self.sensor_overrides.get(c.name, {}))
            if "name" in over or "type" in over:
                raise InputError(f"sensor_overrides[{c.name!r}] cannot change 'name' or 'type'")
            resolved.append(_override(c, over, source=f"sensor_overrides[{c.name!r}]"))
        set_("sensor_configs", tuple(resolved))

        # What can be checked before the flight: the route inside a generated forest, the stall
        # speed at the suite's total mass (a scene's bounds are checked once it is loaded), and that
        # the forest and a LIDAR scan fit in memory (cameras only count for their SWaP here).
        if self.forest_config is not None:
            mission.check_inside(self.forest_config.bounds_m)
            self.forest_config.check_memory()
        check_mission_airspeed(aircraft, mission, self.total_mass_kg, sim.site_altitude_m)
        for c in resolved:
            if getattr(c, "type", None) == "lidar":
                c.check_memory()

    def with_seeds(self, seed: int, *, forest_seed: int | None = None, noise_seed: int | None = None) -> FlyConfig:
        """This flight with other seeds, without resolving its names and files again (a sweep builds
        each design point once and sends it to workers that may not see the same files)."""
        import copy

        out = copy.copy(self)
        _set_seeds(out, seed, forest_seed, noise_seed, self.forest_config)
        return out

    # -- what is known before any flight ---------------------------------------------------------
    @property
    def sensor_mass_kg(self) -> float:
        """Mass of the whole sensor suite, kg."""
        return float(sum(float(c.mass_kg) for c in self.sensor_configs))

    @property
    def sensor_power_w(self) -> float:
        """Electrical power of the whole sensor suite, W."""
        return float(sum(float(c.power_w) for c in self.sensor_configs))

    @property
    def total_mass_kg(self) -> float:
        """Take-off mass: the aircraft plus the sensor suite, kg."""
        return float(self.aircraft_config.mass_kg) + self.sensor_mass_kg

    def canonical(self) -> dict[str, Any]:
        """Every resolved value that defines the flight except its seeds, as plain JSON data.

        Two configs with the same canonical form fly the same flight for the same seeds, however they
        were written (a preset name or its file, an override or an edited file).
        """
        forest = None
        if self.forest_config is not None:
            forest = {k: v for k, v in self.forest_config.to_dict().items() if k != "seed"}
        return _plain({
            "scene": None if self.scene is None else str(Path(self.scene).resolve()),
            "forest": forest,
            "mission": _fields(self.mission_config),
            "aircraft": _fields(self.aircraft_config),
            "sensors": [{"class": type(c).__name__, **_fields(c)} for c in self.sensor_configs],
            "sim": dataclasses.asdict(self.sim_config),
            "feasibility": self.feasibility,
        })

    def case_id(self) -> str:
        """A short hash of :meth:`canonical` (16 hex digits): the same for every replicate of a design point."""
        text = json.dumps(self.canonical(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _plain(value):
    """Nested dataclasses, tuples and numpy scalars as JSON-ready lists, dicts and numbers."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {k: _plain(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def resolve_sensor(name_or_path: str):
    """A sensor preset name or TOML file -> its config (scenes' LIDAR/camera or flightsim's IMU/GNSS)."""
    from uasim.flightsim.navsensors import list_presets as nav_presets
    from uasim.flightsim.navsensors import load_nav_sensor
    from uasim.scenes.sensors import load_sensor, preset_names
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
    scene_names = preset_names()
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
    forest_textures: dict[str, bytes] = field(default_factory=dict, repr=False)  # its maps, by file name
    lidar_hit_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # scan time of each hit
    nav_log: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # IMU/GNSS measurements by sensor
    timings_s: dict[str, float] = field(default_factory=dict)  # wall clock, not part of the results
    reference_path_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # the feasibility path
    recording: Any = field(default=None, repr=False)  # uasim.ros.flight.FlightRecorder while a bag is written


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
        from uasim.treehits import hits_on_trees

        hits_on_tree = hits_on_trees(hits_w, xy, reach, table.base_z_m - 0.5, table.base_z_m + table.height_m + 0.5)
        detected = hits_on_tree > 0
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


# What a collision struck, from the class and material of the nearest surface: trunk | crown | ground | other.
_TRUNK_WORDS = ("bark", "trunk", "wood", "stem", "branch")
_CROWN_WORDS = ("foliage", "leaf", "leaves", "needle", "crown", "canopy")
# A LIDAR return counts as landing on a surface within this distance of it (float32 casts).
_ON_SURFACE_M = 0.05


def _surface_kind(class_name: str, material_name: str) -> str:
    if class_name == "ground":
        return "ground"
    name = material_name.lower()
    if any(w in name for w in _TRUNK_WORDS):
        return "trunk"
    if any(w in name for w in _CROWN_WORDS):
        return "crown"
    return "other"


def _collision_report(scene, result, obstacle_band_m: float, near_m: float) -> dict[str, Any] | None:
    """What a collision struck and whether the vehicle's map held it: None without a collision.

    ``t_s``, ``position_m``: where the run ended; ``what``: trunk | crown | ground | other (the class
    and material of the nearest surface; forestgen's Bark_* and Foliage_* materials, or words such as
    bark, leaf, needle in another tool's names); ``instance_id`` (the tree id in a forestgen forest);
    ``surface_point_m``: the point struck.

    Whether the map held it is asked of the struck point, not of the whole tree: a 2-D scanner that
    cuts a crown near its base maps a narrow outline while the vehicle strikes the crown's wider part
    just above the scan plane, which the map never held. ``in_map``: a range return (within the map's
    obstacle band) landed within ``near_m`` in plan of the struck point, or the map ends with an
    occupied cell centre within ``near_m`` plus half a cell diagonal of it. ``near_m`` is the
    avoidance margin: a planner that keeps the vehicle's centre the collision radius plus the margin
    from every mapped point cannot strike a surface within the margin of one, so a collision with a
    struck point that near is the planner's, and one farther from anything mapped is the map's (the
    sensor's). ``in_map_before_s``: how long before the collision the first
    such return landed (None if none did; a sensor that writes the map itself, the oracle, leaves no
    returns); ``returns_on_obstacle`` / ``obstacle_in_map_before_s``: the returns on the struck
    obstacle anywhere (same instance and class) and how long before the collision the first landed.
    """
    if result.outcome != "collision":
        return None
    traj = result.trajectory
    t_c = float(traj["t_s"][-1])
    where = np.array([[traj["x_m"][-1], traj["y_m"][-1], traj["z_m"][-1]]], float)
    struck = scene.nearest_surface(where)
    cls, mat, inst = int(struck.class_id[0]), int(struck.material_id[0]), int(struck.instance_id[0])
    what = "other" if cls < 0 else _surface_kind(scene.class_names[cls], scene.materials[mat].name if mat >= 0 else "")
    point = np.asarray(struck.point_w[0], float)
    if not np.all(np.isfinite(point)):
        point = where[0]
    hits, times = np.asarray(result.lidar_hits_w, float).reshape(-1, 3), np.asarray(result.lidar_hit_times_s, float)
    seen_at = near_at = None
    count = 0
    if len(hits) and len(times) == len(hits):
        z_vehicle = np.interp(times, traj["t_s"], traj["z_m"])
        in_band = np.abs(hits[:, 2] - z_vehicle) <= obstacle_band_m
        near = in_band & (np.hypot(hits[:, 0] - point[0], hits[:, 1] - point[1]) <= near_m)
        if near.any():
            near_at = float(times[near].min())
        box = scene.instance_plan_bounds(inst) if cls >= 0 else None
        if box is not None:
            # Only returns within the struck instance's plan-view box (plus the on-surface tolerance)
            # can lie on it: label those, not every return of the flight.
            lo, hi = box[0] - _ON_SURFACE_M, box[1] + _ON_SURFACE_M
            rows = np.flatnonzero(in_band & np.all((hits[:, :2] >= lo) & (hits[:, :2] <= hi), axis=1))
            labels = scene.nearest_surface(hits[rows])
            on = rows[(labels.instance_id == inst) & (labels.class_id == cls) & (labels.distance_m <= _ON_SURFACE_M)]
            count = int(on.size)
            if count:
                seen_at = float(times[on].min())
    near_cell = near_m + result.grid.resolution_m * math.sqrt(0.5)
    occ = result.grid.occupied_centers_near(float(point[0]), float(point[1]), near_cell)
    in_map = near_at is not None or bool(
        occ.shape[0] and np.min(np.hypot(occ[:, 0] - point[0], occ[:, 1] - point[1])) <= near_cell)
    return {
        "t_s": t_c,
        "position_m": [float(v) for v in where[0]],
        "what": what,
        "instance_id": inst,
        "surface_point_m": [float(v) for v in point],
        "in_map": in_map,
        "in_map_before_s": None if near_at is None else t_c - near_at,
        "returns_on_obstacle": count,
        "obstacle_in_map_before_s": None if seen_at is None else t_c - seen_at,
    }


BAG_RECORD = ("all", "failures")


def run_flight(config: FlyConfig, *, progress: Callable[[float], None] | None = None,
               phase: Phase | None = None, bag: str | Path | None = None, bag_record: str = "all",
               cameras: bool = False, overwrite: bool = False) -> FlightRun:
    """Fly ``config``: build or load the scene, place the sensors, simulate, and summarise.

    ``progress(fraction)``: the flight's progress, about once per simulated second. ``phase``: the
    :mod:`uasim.progress` callback, told "generating the forest" (without a scene file), "preparing the
    geometry" (loading the scene and building its ray-casting geometry along the route), "checking
    feasibility" (with ``feasibility=True``), "flying" (total 1.0, the fraction flown) and "summarising
    the flight".

    ``bag``: also record the flight as a ROS 2 bag there (a rosbag2 folder, or a ``.mcap`` file;
    :mod:`uasim.ros`), checked before any work and written atomically; ``overwrite`` lets it replace
    a folder uasim did not write. ``bag_record``: ``"all"`` writes it always, ``"failures"`` only when
    the outcome is not ``completed``. ``cameras``: render the suite's cameras along the flight at their
    rates into the bag (phases "writing the bag", "rendering <camera>"). Recording changes nothing
    flown: the summary is the same with or without it.
    """
    from uasim.config import check_choice

    if not isinstance(config, FlyConfig):
        raise InputError(f"config must be a FlyConfig, got {type(config).__name__}")
    check_choice("bag_record", bag_record, BAG_RECORD)
    if cameras and bag is None:
        raise InputError("cameras are rendered into the recording: give a bag (--bag OUT) with --cameras")
    if bag is not None:
        from uasim.ros.bag import check_bag_path

        bag = check_bag_path(bag, overwrite=overwrite)
    phase = phase or no_phase
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="uasim-forest-") as tmp:
        forest_bytes = None
        if config.scene is None:
            from uasim.forestgen.forest import generate_forest
            from uasim.forestgen.usd import write_usd

            generated = Path(tmp) / "forest.usdc"
            forest_phase = renamed(phase, "generating the forest")
            write_usd(generate_forest(config.forest_config, phase=forest_phase), generated, phase=forest_phase)
            forest_bytes = generated.read_bytes()
        phase("preparing the geometry")
        from uasim.scenes.loading import load_scene

        scene = load_scene(config.scene if config.scene is not None else generated)
        setup_s = time.perf_counter() - t0
        run = _fly(config, scene, forest_bytes, progress, phase, record=bag is not None)
        if forest_bytes is not None:
            from uasim.forestgen.usd import read_texture_files

            run.forest_textures = read_texture_files(generated)
        if bag is not None and (bag_record == "all" or run.summary["outcome"] != "completed"):
            from uasim.ros.record import write_flight_bag

            t1 = time.perf_counter()
            write_flight_bag(run, config, scene, bag, cameras=cameras, overwrite=overwrite, phase=phase)
            run.timings_s["bag"] = time.perf_counter() - t1
    run.timings_s["setup"] = setup_s
    run.recording = None  # scans and maps are large: the bag holds them
    return run


def _prepare_scene(scene, mission, aircraft, range_sensors) -> bool:
    """Build the scene's ray-casting geometry once along the mission's planned path (Scene.prepare).

    Queries reach as far as the longest sensor range (at least the clearance query's first pass) from
    the vehicle, and the vehicle strays from the straight legs by up to a turn diameter at full bank
    (corner overshoot, avoidance arcs and their recovery); queries beyond that build their own
    geometry as without it. (On the default mission one turn radius left 5 scene builds, two none.)
    """
    from uasim.scenes.raycast import CLEARANCE_FIRST_PASS_M

    reach_m = max([float(s.range_max_m) for s in range_sensors] + [CLEARANCE_FIRST_PASS_M])
    stray_m = 2.0 * aircraft.turn_radius_m(mission.airspeed_mps)
    return scene.prepare(mission.path_points_m(), reach_m + stray_m)


# The feasibility answer depends on the forest, the mission and the aircraft's limits only, not on the
# sensors: a sweep that flies several suites through the same forests asks it once per forest and
# process. Keyed by those inputs (generated forests only; a scene file may change under its name).
_FEASIBILITY_CACHE: dict[str, Any] = {}
_FEASIBILITY_CACHE_SIZE = 512


def _feasibility_key(config: FlyConfig, mission, kwargs) -> str | None:
    if config.forest_config is None:
        return None
    forest = {**config.forest_config.to_dict(), "seed": config.forest_seed_used}
    text = json.dumps(_plain({"forest": forest, "mission": _fields(mission), "site": config.sim_config.site_altitude_m,
                              **{k: (dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v)
                                 for k, v in kwargs.items()}}), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def feasibility_inputs(config: FlyConfig):
    """The mission and the keyword arguments with which a flight of ``config`` asks the feasibility
    reference (:func:`uasim.flightsim.feasibility.check_feasibility`): the mission's airspeed, the bank
    limit, the collision radius, and a margin of the avoidance margin plus half a map cell's diagonal.
    The OMPL cross-check (:mod:`uasim.flightsim.ompl_reference`) is asked with the same."""
    from uasim.flightsim.feasibility import FeasibilityConfig
    from uasim.flightsim.simulate import check_mission_airspeed

    aircraft, mission, sim_cfg = config.aircraft_config, config.mission_config, config.sim_config
    return mission, dict(
        airspeed_mps=check_mission_airspeed(aircraft, mission, config.total_mass_kg, sim_cfg.site_altitude_m),
        max_bank_rad=aircraft.max_bank_rad, collision_radius_m=sim_cfg.collision_radius_for(aircraft),
        config=FeasibilityConfig(margin_m=sim_cfg.avoidance.margin_m + sim_cfg.map_resolution_m * math.sqrt(0.5)),
    )


def _feasibility(config: FlyConfig, scene):
    """The feasibility reference's answer for this flight's forest, mission and aircraft (cached, see
    :data:`_FEASIBILITY_CACHE`). It keeps the clearance the planner keeps from its map: the collision
    radius, the avoidance margin, and half a map cell's diagonal (an occupied cell's centre may lie
    that far from its surface)."""
    from uasim.flightsim.feasibility import check_feasibility

    mission, kwargs = feasibility_inputs(config)
    key = _feasibility_key(config, mission, kwargs)
    reference = _FEASIBILITY_CACHE.get(key) if key is not None else None
    if reference is None:
        reference = check_feasibility(scene, mission, **kwargs)
        if key is not None:
            _FEASIBILITY_CACHE[key] = reference
            while len(_FEASIBILITY_CACHE) > _FEASIBILITY_CACHE_SIZE:
                _FEASIBILITY_CACHE.pop(next(iter(_FEASIBILITY_CACHE)))
    return reference


def _fly(config: FlyConfig, scene, forest_bytes, progress, phase: Phase, *, record: bool = False) -> FlightRun:
    from uasim.flightsim.oracle import OracleConfig, OracleSensor
    from uasim.flightsim.protocols import SensorLoad
    from uasim.flightsim.simulate import simulate
    from uasim.scenes.lidar import LidarConfig, LidarRangeSensor

    aircraft, mission, sensor_configs = config.aircraft_config, config.mission_config, config.sensor_configs
    mission.check_inside(scene.bounds_m)

    range_sensors, loads, nav = [], [], []
    for c in sensor_configs:
        if isinstance(c, LidarConfig):
            range_sensors.append(LidarRangeSensor(scene, c, detailed=record))
        elif isinstance(c, OracleConfig):
            range_sensors.append(OracleSensor(scene, c))
        elif getattr(c, "type", None) in NAV_TYPES:
            nav.append(c)
        else:
            loads.append(SensorLoad(name=c.name, mass_kg=c.mass_kg, power_w=c.power_w, type=c.type))

    sensor_seq, wind_seq = np.random.SeedSequence(config.noise_seed_used).spawn(2)
    t0 = time.perf_counter()
    _prepare_scene(scene, mission, aircraft, range_sensors)
    prepare_s = time.perf_counter() - t0
    reference = None
    if config.feasibility:
        phase("checking feasibility")
        t1 = time.perf_counter()
        reference = _feasibility(config, scene)
        feasibility_s = time.perf_counter() - t1
        t0 += feasibility_s
    recorder = None
    if record:
        from uasim.ros.record import flight_recorder

        recorder = flight_recorder(range_sensors, config.sim_config.map_resolution_m)
    flown = phase("flying", 1.0)

    def report(fraction: float) -> None:
        flown(fraction)
        if progress is not None:
            progress(fraction)

    result = simulate(
        aircraft, mission, range_sensors=range_sensors, loads=loads, nav_sensors=nav, clearance=scene,
        config=config.sim_config, rng=np.random.default_rng(sensor_seq), wind_rng=np.random.default_rng(wind_seq),
        progress=report, monitor=recorder,
    )
    flight_s = time.perf_counter() - t0
    phase("summarising the flight")
    range_m = max((s.range_max_m for s in range_sensors), default=0.0)
    summary = dict(result.summary())
    summary["map"] = _map_statistics(scene.tree_table, result.trajectory, result.lidar_hits_w, range_m)
    sim_cfg = config.sim_config
    summary["collision"] = _collision_report(scene, result, sim_cfg.obstacle_band_m, sim_cfg.avoidance.margin_m)
    summary["aircraft"] = dataclasses.asdict(aircraft)
    summary["sensors"] = [
        {"name": c.name, "type": c.type, "mass_kg": float(c.mass_kg), "power_w": float(c.power_w)}
        for c in sensor_configs
    ]
    summary["site_altitude_m"] = float(config.sim_config.site_altitude_m)
    summary["seed"] = int(config.seed)
    summary["forest_seed"] = config.forest_seed_used
    summary["noise_seed"] = int(config.noise_seed_used)
    summary["scene"] = str(config.scene) if config.scene is not None else "generated"
    if config.scene is None:
        summary["forest"] = config.forest_config.to_dict()
    summary["mission"] = {"name": mission.name, "waypoints_m": [list(p) for p in mission.waypoints_m],
                          "start_m": list(mission.origin_m), "return_to_origin": mission.return_to_origin}
    summary["feasibility"] = None if reference is None else reference.summary()
    summary["versions"] = _versions()
    return FlightRun(
        summary=summary,
        trajectory=result.trajectory,
        lidar_hits_w=np.asarray(result.lidar_hits_w, float).reshape(-1, 3),
        lidar_hit_times_s=np.asarray(result.lidar_hit_times_s, float),
        tree_table=scene.tree_table,
        route_m=mission.route_m(),
        origin_m=mission.origin_m,
        scene_path=Path(config.scene) if config.scene is not None else None,
        scene_bounds_m=tuple(scene.bounds_m),
        sensor_range_m=range_m,
        forest_usd=forest_bytes,
        nav_log=dict(result.nav_log),
        timings_s={"flight": flight_s, "prepare": prepare_s,
                   **({} if reference is None else {"feasibility": feasibility_s})},
        reference_path_m=np.zeros((0, 3)) if reference is None else reference.path_m,
        recording=recorder,
    )


# The flat record of one run (run_record), in column order, with what each holds.
RECORD_FIELDS: dict[str, str] = {
    "outcome": "completed | collision | altitude_violation | energy_exhausted | stall | timeout",
    "waypoints_reached": "targets reached, the return to the start included",
    "waypoints_total": "targets of the route",
    "energy_used_j": "on-board energy used, J",
    "sensor_energy_j": "energy the sensor suite used, J",
    "energy_per_km_j": "energy_used_j per km flown, J/km (NaN if nothing was flown)",
    "distance_m": "3-D path length flown, m",
    "duration_s": "flight time, s",
    "mean_power_w": "energy_used_j / duration_s, W",
    "endurance_s": "usable battery energy (above the reserve) / mean_power_w, s",
    "range_km": "endurance_s at the mean ground speed flown, km",
    "avoidance_maneuvers": "avoidance manoeuvres started",
    "maneuvers_per_km": "avoidance_maneuvers per km flown",
    "min_clearance_m": "smallest true clearance met, m (inf with nothing to hit)",
    "collision_what": "what a collision struck: trunk | crown | ground | other ('' without a collision)",
    "collision_seen": "1 if the map held the struck point (a return within the avoidance margin of it, in plan) "
                      "before the collision, else 0",
    "collision_in_map_s": "how long before the collision the first such return landed, s (NaN if none or no "
                          "collision)",
    "feasible": "the feasibility reference's answer: true | false | unknown ('' when not asked)",
    "reference_length_m": "length of the reference path through the mission, m (NaN unless feasible)",
    "reference_time_s": "its flight time at the mission airspeed, s (NaN unless feasible)",
    "map_detected_fraction": "share of the trees within sensor range of the path the LIDAR hit (NaN: none in range)",
    "trees_in_range": "trees within sensor range of the flown path",
    "trees_detected": "of those, trees with at least one LIDAR hit",
    "lidar_hits": "LIDAR returns in the map",
    "total_mass_kg": "take-off mass, sensors included, kg",
    "sensor_mass_kg": "mass of the sensor suite, kg",
    "sensor_power_w": "power of the sensor suite, W",
    "seed": "the run seed",
    "forest_seed": "the generated forest's seed (-1 for a scene file)",
    "noise_seed": "the root seed of the sensor noise and wind",
}


def run_record(run: FlightRun) -> dict[str, Any]:
    """One flat row of scalars (Python int, float, str) for a flight: the keys of :data:`RECORD_FIELDS`.

    Ratios with a zero denominator are NaN, never None, so a table of records has one numeric type
    per column.
    """
    s = run.summary
    nan = float("nan")
    km = float(s["distance_m"]) / 1000.0
    duration = float(s["duration_s"])
    used = float(s["energy_used_j"])
    mean_power = used / duration if duration > 0 else nan
    aircraft = s["aircraft"]
    usable_j = float(aircraft["battery_wh"]) * 3600.0 * (1.0 - float(aircraft["reserve_fraction"]))
    endurance = usable_j / mean_power if mean_power > 0 else nan
    ground_speed = float(s["distance_m"]) / duration if duration > 0 else nan
    m = s["map"]
    frac = m.get("fraction_detected")
    clearance = s["min_clearance_m"]
    collision = s.get("collision")
    seen_s = None if collision is None else collision.get("in_map_before_s")
    seen = collision is not None and bool(collision.get("in_map"))
    feas = s.get("feasibility")
    record = {
        "outcome": str(s["outcome"]),
        "waypoints_reached": int(s["waypoints_reached"]),
        "waypoints_total": int(s["waypoints_total"]),
        "energy_used_j": used,
        "sensor_energy_j": float(s["sensor_energy_j"]),
        "energy_per_km_j": used / km if km > 0 else nan,
        "distance_m": float(s["distance_m"]),
        "duration_s": duration,
        "mean_power_w": mean_power,
        "endurance_s": endurance,
        "range_km": endurance * ground_speed / 1000.0,
        "avoidance_maneuvers": int(s["avoidance_maneuvers"]),
        "maneuvers_per_km": int(s["avoidance_maneuvers"]) / km if km > 0 else nan,
        "min_clearance_m": float("inf") if clearance is None else float(clearance),
        "collision_what": "" if collision is None else str(collision["what"]),
        "collision_seen": int(seen),
        "collision_in_map_s": nan if seen_s is None else float(seen_s),
        "feasible": "" if feas is None else str(feas["feasible"]),
        "reference_length_m": nan if feas is None or feas["path_length_m"] is None else float(feas["path_length_m"]),
        "reference_time_s": nan if feas is None or feas["path_time_s"] is None else float(feas["path_time_s"]),
        "map_detected_fraction": nan if frac is None else float(frac),
        "trees_in_range": int(m.get("trees_in_range", 0)),
        "trees_detected": int(m.get("trees_detected", 0)),
        "lidar_hits": int(len(run.lidar_hits_w)),
        "total_mass_kg": float(s["total_mass_kg"]),
        "sensor_mass_kg": float(sum(float(x["mass_kg"]) for x in s["sensors"])),
        "sensor_power_w": float(s["sensor_power_w"]),
        "seed": int(s["seed"]),
        "forest_seed": -1 if s.get("forest_seed") is None else int(s["forest_seed"]),
        "noise_seed": int(s["noise_seed"]),
    }
    return record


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


def write_flight_outputs(run: FlightRun, out_dir: str | Path, *, overwrite: bool = False,
                         phase: Phase | None = None) -> Path:
    """Write summary.json, trajectory.csv, lidar_map.ply, map.png, power.png, one CSV per IMU/GNSS
    (``<sensor name>.csv``) and forest.usdc when the forest was generated.

    Everything goes to a temporary folder first, which then replaces ``out_dir`` whole
    (:func:`uasim.fileio.atomic_dir`, with ``uasim-manifest.json``): a folder uasim wrote before is
    replaced, any other non-empty folder refused unless ``overwrite``. Check the place before flying
    with :func:`uasim.fileio.check_output_dir`. ``phase`` (:mod:`uasim.progress`) is told "writing outputs".
    """
    from uasim.flightsim.trajectory import write_trajectory_csv
    from uasim.fileio import atomic_dir
    from uasim.plots import plot_map, plot_power

    (phase or no_phase)("writing outputs")
    out_dir = Path(out_dir)
    manifest = {"command": "fly", "seed": run.summary.get("seed")}
    with atomic_dir(out_dir, overwrite=overwrite, manifest=manifest) as tmp:
        (tmp / "summary.json").write_text(json.dumps(run.summary, indent=2, default=_json_default) + "\n")
        write_trajectory_csv(tmp / "trajectory.csv", run.trajectory)
        _write_xyz_ply(tmp / "lidar_map.ply", run.lidar_hits_w)
        plot_map(tmp / "map.png", run)
        plot_power(tmp / "power.png", run)
        if run.forest_usd is not None:
            from uasim.forestgen.usd import write_texture_files

            (tmp / "forest.usdc").write_bytes(run.forest_usd)
            write_texture_files(tmp / "forest.usdc", run.forest_textures)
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
