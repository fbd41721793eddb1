"""The flight loop: sense, map, guide, avoid, integrate, check collisions; a :class:`FlightResult` out.

One run flies an :class:`~uasim.flightsim.aircraft.Aircraft` carrying a sensor suite through a mission:

1. each range sensor scans at its ``rate_hz`` from the true pose (``uasim.frames.world_from_body``),
   and its scan is folded into the vehicle's own :class:`~uasim.flightsim.mapping.OccupancyGrid`;
2. the waypoint guidance (true state, the paper's setup) commands bank and flight-path angle;
3. the arc avoidance may override the bank, looking only at the map;
4. the point-mass model (eqs. 2-6) is integrated by the named fixed-step integrator;
5. the new position is checked against the TRUE geometry (``clearance``), never the map.

The sensor suite is a design variable: every sensor's mass adds to the vehicle's and its power to
P_sensor. A run ends as ``completed`` (every target reached), ``collision`` (clearance below the
collision radius, half the span by default), ``altitude_violation`` (outside the mission's altitude
band for the leg being flown), ``stall`` (C_L above ``cl_max``), ``energy_exhausted`` (on-board
energy down to the reserve) or ``timeout``. SI units; ENU world frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, is_dataclass

import numpy as np

from uasim.flightsim.aircraft import Aircraft
from uasim.flightsim.atmosphere import G0_MPS2, density_scalar_kg_m3
from uasim.flightsim.avoidance import ArcAvoidance, AvoidanceConfig
from uasim.flightsim.dynamics import PointMassModel
from uasim.flightsim.guidance import GuidanceConfig, WaypointGuidance
from uasim.flightsim.mapping import OccupancyGrid
from uasim.flightsim.mission import Mission
from uasim.flightsim.navsensors import Gnss, GnssConfig, Imu, ImuConfig, body_rates_and_specific_force
from uasim.flightsim.planner import PlannerConfig, RecedingHorizonPlanner
from uasim.flightsim.protocols import ClearanceQuery, FlightMonitor, RangeSensor
from uasim.flightsim.trajectory import TRAJECTORY_COLUMNS
from uasim.flightsim.wind import Wind, WindConfig
from uasim.config import check_choice, check_positive, check_range, from_mapping
from uasim.errors import InputError
from uasim.frames import world_from_body

__all__ = ["OUTCOMES", "FlightResult", "SimConfig", "check_mission_airspeed", "simulate", "sim_config_from_mapping"]

OUTCOMES = ("completed", "collision", "altitude_violation", "energy_exhausted", "stall", "timeout")

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class SimConfig:
    """Settings of one simulated flight (SI units).

    ``dt_s``: integration step (s); ``integrator``: ``"rk4"`` or ``"euler"``; ``guidance`` /
    ``avoidance`` / ``planner``: their configs (``avoidance.enabled = False`` flies the guidance alone,
    ``avoidance.method`` picks the receding-horizon planner, set by ``planner``, or the arc fan);
    ``map_resolution_m``: occupancy cell size (m); ``map_bounds_m``: (xmin, ymin, xmax, ymax) of the
    map, ``None`` for the route's bounding box padded by the sensor range and a few turn radii;
    ``obstacle_band_m``: height band (m) around the sensor within which hits are obstacles;
    ``site_altitude_m``: altitude of the world origin above sea level (ISA density); ``wind``: steady
    wind and Dryden turbulence; ``bank_lag_s`` / ``airspeed_lag_s``: first-order lags (0 = the paper);
    ``max_duration_s``: overrides the mission's; ``log_rate_hz``: trajectory log rate (at most one
    row per step); ``collision_radius_m``: vehicle sphere radius, ``None`` = half the wing span;
    ``clearance_margin_m``: the true clearance is queried every step while it is below the collision
    radius plus this margin (m), and farther out only once the vehicle has moved far enough to get
    that close (a distance field changes no faster than the distance moved), so collisions are never
    missed and ``min_clearance_m`` is exact whenever it is below that level; ``inf`` = every step;
    ``nav_log_rate_hz``: IMU / GNSS measurements are logged at the lower of their own rate and this.
    """

    dt_s: float = 0.05
    integrator: str = "rk4"
    guidance: GuidanceConfig = GuidanceConfig()
    avoidance: AvoidanceConfig = AvoidanceConfig()
    planner: PlannerConfig = PlannerConfig()
    map_resolution_m: float = 0.5
    map_bounds_m: tuple[float, float, float, float] | None = None
    obstacle_band_m: float = 5.0
    site_altitude_m: float = 0.0
    wind: WindConfig = WindConfig()
    bank_lag_s: float = 0.0
    airspeed_lag_s: float = 0.0
    max_duration_s: float | None = None
    log_rate_hz: float = 20.0
    collision_radius_m: float | None = None
    clearance_margin_m: float = 2.0
    nav_log_rate_hz: float = 10.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "dt_s", check_range("dt_s", self.dt_s, 0.0, 1.0, lo_open=True))
        check_choice("integrator", self.integrator, ("rk4", "euler"))
        if not isinstance(self.guidance, GuidanceConfig):
            raise InputError(f"guidance must be a GuidanceConfig, got {type(self.guidance).__name__}")
        if not isinstance(self.avoidance, AvoidanceConfig):
            raise InputError(f"avoidance must be an AvoidanceConfig, got {type(self.avoidance).__name__}")
        if not isinstance(self.planner, PlannerConfig):
            raise InputError(f"planner must be a PlannerConfig, got {type(self.planner).__name__}")
        if not isinstance(self.wind, WindConfig):
            raise InputError(f"wind must be a WindConfig, got {type(self.wind).__name__}")
        object.__setattr__(self, "map_resolution_m", check_positive("map_resolution_m", self.map_resolution_m))
        if self.map_bounds_m is not None:
            b = np.asarray(self.map_bounds_m, dtype=float).reshape(-1)
            if b.size != 4 or not np.all(np.isfinite(b)) or not (b[0] < b[2] and b[1] < b[3]):
                raise InputError(
                    f"map_bounds_m must be (xmin, ymin, xmax, ymax) with min < max, got {self.map_bounds_m!r}"
                )
            object.__setattr__(self, "map_bounds_m", tuple(float(v) for v in b))
        object.__setattr__(self, "obstacle_band_m", check_positive("obstacle_band_m", self.obstacle_band_m))
        object.__setattr__(
            self, "site_altitude_m", check_range("site_altitude_m", self.site_altitude_m, -500.0, 20000.0)
        )
        for name in ("bank_lag_s", "airspeed_lag_s"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name), allow_zero=True))
        if self.max_duration_s is not None:
            object.__setattr__(self, "max_duration_s", check_positive("max_duration_s", self.max_duration_s))
        object.__setattr__(self, "log_rate_hz", check_positive("log_rate_hz", self.log_rate_hz))
        object.__setattr__(self, "nav_log_rate_hz", check_positive("nav_log_rate_hz", self.nav_log_rate_hz))
        if self.collision_radius_m is not None:
            object.__setattr__(
                self, "collision_radius_m", check_positive("collision_radius_m", self.collision_radius_m)
            )
        if self.clearance_margin_m != math.inf:
            margin = check_positive("clearance_margin_m", self.clearance_margin_m, allow_zero=True)
            object.__setattr__(self, "clearance_margin_m", margin)


    def collision_radius_for(self, aircraft: Aircraft) -> float:
        """The vehicle sphere's radius (m): ``collision_radius_m``, or half the aircraft's wing span."""
        return self.collision_radius_m if self.collision_radius_m is not None else 0.5 * aircraft.span_m


# The nested configs of a SimConfig, by field name: a mapping given for one of them builds that class.
_SIM_PARTS = {"guidance": GuidanceConfig, "avoidance": AvoidanceConfig, "planner": PlannerConfig,
              "wind": WindConfig}


def sim_config_from_mapping(data, *, source: str = "sim", base: SimConfig | None = None) -> SimConfig:
    """A :class:`SimConfig` from plain data (a TOML table), nested tables for ``guidance``,
    ``avoidance`` and ``wind``; keys not given keep their values in ``base`` (default: the defaults).

    Unknown keys, at either level, raise InputError naming the key, where it was and the allowed keys.
    """
    base = SimConfig() if base is None else base
    if not isinstance(data, Mapping):
        raise InputError(f"{source} must be a table of SimConfig fields, got {data!r}")
    merged = {f.name: getattr(base, f.name) for f in fields(SimConfig)}
    allowed = sorted(merged)
    for key, value in data.items():
        if key not in merged:
            raise InputError(f"unknown key {key!r} in {source}; allowed keys: {', '.join(allowed)}")
        part = _SIM_PARTS.get(key)
        if part is not None and isinstance(value, Mapping):
            current = getattr(base, key)
            value = from_mapping(part, {**{f.name: getattr(current, f.name) for f in fields(part)}, **value},
                                 source=f"{source}.{key}")
        merged[key] = value
    return from_mapping(SimConfig, merged, source=source)


@dataclass
class FlightResult:
    """What one flight did and cost: plain data (numbers, arrays, the map).

    Energies in J, distance in m (3-D path length), duration in s, ``min_clearance_m`` the smallest
    true clearance met (``inf`` without a clearance query). ``trajectory`` maps the
    ``trajectory.csv`` columns to 1-D arrays; ``lidar_hits_w`` (N, 3) every range-sensor hit (world)
    and ``lidar_hit_times_s`` (N,) the time of the scan each came from;
    ``nav_log`` maps each navigation sensor's name to its logged measurements.
    """

    outcome: str
    waypoints_reached: int
    waypoints_total: int
    energy_used_j: float
    sensor_energy_j: float
    distance_m: float
    duration_s: float
    min_clearance_m: float
    avoidance_maneuvers: int
    total_mass_kg: float
    sensor_power_w: float
    collision_radius_m: float
    site_altitude_m: float
    trajectory: dict[str, np.ndarray]
    lidar_hits_w: np.ndarray
    grid: OccupancyGrid
    nav_log: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    lidar_hit_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sensors: list[dict] = field(default_factory=list)
    aircraft: dict = field(default_factory=dict)
    mission_name: str = "mission"
    waypoints_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def summary(self) -> dict:
        """A JSON-able dict of the scalar results, the sensors, the aircraft and the map statistics."""

        def num(v: float):
            return float(v) if math.isfinite(v) else None

        return {
            "outcome": self.outcome,
            "waypoints_reached": int(self.waypoints_reached),
            "waypoints_total": int(self.waypoints_total),
            "energy_used_j": float(self.energy_used_j),
            "sensor_energy_j": float(self.sensor_energy_j),
            "distance_m": float(self.distance_m),
            "duration_s": float(self.duration_s),
            "min_clearance_m": num(self.min_clearance_m),
            "avoidance_maneuvers": int(self.avoidance_maneuvers),
            "total_mass_kg": float(self.total_mass_kg),
            "sensor_power_w": float(self.sensor_power_w),
            "collision_radius_m": float(self.collision_radius_m),
            "site_altitude_m": float(self.site_altitude_m),
            "mission": self.mission_name,
            "lidar_hits": int(self.lidar_hits_w.shape[0]),
            "map": self.grid.statistics(),
            "sensors": [dict(s) for s in self.sensors],
            "aircraft": dict(self.aircraft),
        }


def _sensor_entry(obj, kind: str) -> dict:
    name = getattr(obj, "name", None) or type(obj).__name__
    mass = check_positive(f"mass_kg of sensor {name!r}", getattr(obj, "mass_kg", None), allow_zero=True)
    power = check_positive(f"power_w of sensor {name!r}", getattr(obj, "power_w", None), allow_zero=True)
    return {"name": str(name), "type": str(getattr(obj, "type", kind)), "mass_kg": mass, "power_w": power}


def _plain(value):
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return str(value)


def check_mission_airspeed(aircraft: Aircraft, mission: Mission, total_mass_kg: float, site_altitude_m: float) -> float:
    """The airspeed the mission flies (its own, or the aircraft's cruise), m/s; InputError if it is at or
    below the level-flight stall speed at ``total_mass_kg`` (sensors included) and the start's air density."""
    airspeed = mission.airspeed_mps if mission.airspeed_mps is not None else aircraft.airspeed_mps
    rho0 = density_scalar_kg_m3(site_altitude_m + mission.origin_m[2])
    v_stall = aircraft.stall_speed_mps(total_mass_kg, rho0)
    if airspeed <= v_stall:
        raise InputError(
            f"airspeed_mps {airspeed!r} is below the stall speed {v_stall:.4g} m/s of aircraft {aircraft.name!r} "
            f"at total mass {total_mass_kg:.6g} kg (sensors included) and air density {rho0:.4g} kg/m^3; "
            f"choose airspeed_mps > {v_stall:.4g}"
        )
    return airspeed


def simulate(
    aircraft: Aircraft,
    mission: Mission,
    *,
    range_sensors: Sequence[RangeSensor] = (),
    loads: Sequence = (),
    nav_sensors: Sequence[ImuConfig | GnssConfig] = (),
    clearance: ClearanceQuery | None = None,
    config: SimConfig = SimConfig(),
    rng: np.random.Generator,
    wind_rng: np.random.Generator | None = None,
    progress: Callable[[float], None] | None = None,
    monitor: FlightMonitor | None = None,
) -> FlightResult:
    """Fly ``mission`` with ``aircraft`` and the given sensors; return a :class:`FlightResult`.

    ``range_sensors`` are :class:`~uasim.flightsim.protocols.RangeSensor` s (they build the map; one with
    an ``observe(grid, world_from_body, t_s, rng)`` method, such as
    :class:`~uasim.flightsim.oracle.OracleSensor`, writes the map itself instead of returning scans);
    ``loads`` anything with ``name``, ``mass_kg`` and ``power_w`` (cameras,
    :class:`~uasim.flightsim.protocols.SensorLoad`); ``nav_sensors`` IMU / GNSS configs whose
    measurements are logged. All count in the mass and the sensor power. ``clearance`` is the true
    geometry for collision checks (``None``: nothing to hit). ``rng`` drives the sensors (one child
    stream per range and navigation sensor, in that order) and, unless ``wind_rng`` is given, the
    wind turbulence (a last child); with ``wind_rng`` the wind has its own stream, so a caller can
    hold one fixed while the other changes. ``progress(fraction)`` is called about once per simulated second and with 1.0 at the end.
    ``monitor`` (a :class:`~uasim.flightsim.protocols.FlightMonitor`, e.g. a recorder) is told every
    scan, the map once per simulated second and every avoidance decision; it changes nothing flown.

    Raises InputError for bad inputs, among them an airspeed at or below the stall speed at the
    total mass and the start's air density.
    """
    if not isinstance(aircraft, Aircraft):
        raise InputError(f"aircraft must be an Aircraft, got {type(aircraft).__name__}")
    if not isinstance(mission, Mission):
        raise InputError(f"mission must be a Mission, got {type(mission).__name__}")
    if not isinstance(config, SimConfig):
        raise InputError(f"config must be a SimConfig, got {type(config).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise InputError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if wind_rng is not None and not isinstance(wind_rng, np.random.Generator):
        raise InputError(f"wind_rng must be a numpy.random.Generator or None, got {type(wind_rng).__name__}")
    range_sensors = tuple(range_sensors)
    nav_sensors = tuple(nav_sensors)
    loads = tuple(loads)
    for s in range_sensors:
        if not isinstance(s, RangeSensor):
            raise InputError(f"range sensor {s!r} does not implement RangeSensor (name, mass_kg, power_w, "
                             "range_max_m, rate_hz, sense)")
        check_positive(f"rate_hz of range sensor {s.name!r}", s.rate_hz)
    for s in nav_sensors:
        if not isinstance(s, (ImuConfig, GnssConfig)):
            raise InputError(f"nav_sensors takes ImuConfig or GnssConfig objects, got {type(s).__name__}")
    if clearance is not None and not isinstance(clearance, ClearanceQuery):
        raise InputError(f"clearance must implement ClearanceQuery (clearance_m), got {type(clearance).__name__}")

    sensors = ([_sensor_entry(s, "range") for s in range_sensors] + [_sensor_entry(s, "payload") for s in loads]
               + [_sensor_entry(s, s.type) for s in nav_sensors])
    total_mass = aircraft.mass_kg + sum(s["mass_kg"] for s in sensors)
    sensor_power = sum(s["power_w"] for s in sensors)
    airspeed = check_mission_airspeed(aircraft, mission, total_mass, config.site_altitude_m)
    x0, y0, z0 = mission.origin_m
    model = PointMassModel(
        aircraft, total_mass_kg=total_mass, sensor_power_w=sensor_power, site_altitude_m=config.site_altitude_m,
        bank_lag_s=config.bank_lag_s, airspeed_lag_s=config.airspeed_lag_s,
    )
    route = mission.route_m()
    bands = mission.altitude_bands_m().tolist()
    max_bank = aircraft.max_bank_rad
    guidance = WaypointGuidance(
        route, config=config.guidance, max_bank_rad=max_bank, acceptance_radius_m=mission.acceptance_radius_m,
        start_xy_m=(x0, y0),
    )
    r_collision = config.collision_radius_for(aircraft)
    turn_radius = airspeed**2 / (G0_MPS2 * math.tan(max_bank))
    if config.map_bounds_m is not None:
        map_bounds = config.map_bounds_m
    else:
        pts = np.vstack([np.asarray(mission.origin_m)[None, :], route])
        sensor_reach = max([s.range_max_m for s in range_sensors if math.isfinite(s.range_max_m)] + [0.0])
        pad = sensor_reach + 4.0 * turn_radius + 50.0
        map_bounds = (pts[:, 0].min() - pad, pts[:, 1].min() - pad, pts[:, 0].max() + pad, pts[:, 1].max() + pad)
    try:
        grid = OccupancyGrid(map_bounds, config.map_resolution_m, obstacle_band_m=config.obstacle_band_m)
    except InputError as exc:
        if config.map_bounds_m is not None:
            raise
        raise InputError(
            f"the map around the route (padded by the sensor reach and 4 turn radii of {turn_radius:.4g} m at "
            f"airspeed_mps {airspeed:g} and max_bank_deg {aircraft.max_bank_deg:g}) is too large: {exc}; "
            "lower airspeed_mps, raise max_bank_deg or map_resolution_m, or give map_bounds_m"
        ) from None
    avoid_cfg = config.avoidance
    avoidance = None
    if avoid_cfg.enabled and range_sensors:
        if avoid_cfg.method == "arc-fan":
            avoidance = ArcAvoidance(grid, avoid_cfg, max_bank_rad=max_bank, collision_radius_m=r_collision)
        else:
            avoidance = RecedingHorizonPlanner(grid, config.planner, max_bank_rad=max_bank,
                                               collision_radius_m=r_collision, margin_m=avoid_cfg.margin_m,
                                               hysteresis_m=avoid_cfg.hysteresis_m,
                                               pursuit_gain=config.guidance.heading_kp,
                                               map_reach_m=_map_reach_m(range_sensors, airspeed, config))
    max_duration = config.max_duration_s or mission.max_duration_s or (
        3.0 * mission.route_length_m() / airspeed + 120.0)

    # Child generators, in a fixed order: range sensors, navigation sensors, wind (unless given).
    children = rng.spawn(len(range_sensors) + len(nav_sensors) + 1)
    if wind_rng is not None:
        children[-1] = wind_rng
    sensor_rngs = children[: len(range_sensors)]
    nav_models = [
        (Imu(c, r) if isinstance(c, ImuConfig) else Gnss(c, r))
        for c, r in zip(nav_sensors, children[len(range_sensors): len(range_sensors) + len(nav_sensors)])
    ]
    wind_cfg = config.wind
    windy = wind_cfg.turbulence != "none" or any(v != 0.0 for v in wind_cfg.steady_mps)
    wind = Wind(wind_cfg, airspeed_mps=airspeed, rng=children[-1], dt_s=config.dt_s) if windy else None

    dt = config.dt_s
    cl_max = aircraft.cl_max
    reserve_j = aircraft.reserve_j
    bank_lag = config.bank_lag_s > 0.0
    air_lag = config.airspeed_lag_s > 0.0
    # The state is a list of 7 Python floats (order flightsim.dynamics.STATE), stepped by the model's
    # compiled step (the float twin of the named integrator, bit for bit; no numpy per-call cost).
    state = model.initial_state(x0, y0, z0, mission.start_heading_rad()).tolist()
    if not air_lag:
        state[6] = airspeed
    energy0 = state[4]
    n_max_steps = int(math.ceil(max_duration / dt))
    log_every = max(1, int(round(1.0 / (config.log_rate_hz * dt))))
    progress_every = max(1, int(round(1.0 / dt)))
    tick_every = progress_every if monitor is not None else 0
    # Each sensor fires at the first step at or after its next due time (s), so its mean rate is its own.
    sense_period = [1.0 / s.rate_hz for s in range_sensors]
    sense_due = [0.0] * len(range_sensors)
    # Sensors that know the geometry (the oracle) write the map themselves instead of returning scans.
    map_writers = [callable(getattr(s, "observe", None)) for s in range_sensors]
    nav_period = [1.0 / min(c.rate_hz, config.nav_log_rate_hz) for c in nav_sensors]
    nav_due = [0.0] * len(nav_sensors)
    t_tol = 1e-9 * dt
    avoid_every = max(1, int(round(1.0 / (avoid_cfg.rate_hz * dt))))
    log_rows: list[tuple] = []  # one tuple of TRAJECTORY_COLUMNS per logged step
    log_row = log_rows.append
    hits: list[np.ndarray] = []
    hit_times: list[tuple[float, int]] = []  # (scan time s, returns) per entry of hits
    nav_logs: list[dict[str, list]] = [
        ({"t_s": [], "accel_b_mps2": [], "gyro_b_rad_s": []} if isinstance(c, ImuConfig)
         else {"t_s": [], "position_w_m": [], "velocity_w_mps": []})
        for c in nav_sensors
    ]
    clear_pt = np.zeros((1, 3))
    min_clearance = math.inf
    if clearance is not None:
        clear_pt[0] = (x0, y0, z0)
        min_clearance = float(clearance.clearance_m(clear_pt)[0])
    distance = 0.0
    moved_since_query = 0.0
    query_after_m = 0.0  # distance the vehicle may move before the clearance must be queried again
    margin = config.clearance_margin_m
    if clearance is not None and math.isfinite(min_clearance) and math.isfinite(margin):
        query_after_m = min_clearance - r_collision - margin
    outcome = "timeout"
    avoid_bank = 0.0
    overriding = False
    gamma = 0.0
    phi_prev = 0.0
    gamma_prev = 0.0
    wind_w = (0.0, 0.0, 0.0)
    cmd_bank = 0.0  # the commands of the current step (bank rad, flight-path rad); airspeed is fixed
    cmd_gamma = 0.0
    last_logged = -1
    best_progress = 0.0
    t = 0.0

    step_model = model.step_scalar
    integrator = config.integrator

    step = 0
    # The loop checks the true clearance after each step; a start inside an obstacle ends at once.
    started_inside = min_clearance < r_collision
    while not started_inside:
        t = step * dt
        x, y, z, psi, energy, phi_state, v_state = state
        v_air = v_state if air_lag else airspeed
        # Sense and map (true pose; the attitude flown during the last step).
        for i, sensor in enumerate(range_sensors):
            if t >= sense_due[i] - t_tol:
                sense_due[i] += sense_period[i]
                pose = world_from_body(x, y, z, psi, gamma, phi_state)
                if map_writers[i]:
                    sensor.observe(grid, pose, t, sensor_rngs[i])
                    continue
                scan = sensor.sense(pose, t, sensor_rngs[i])
                grid.update(scan)
                if monitor is not None:
                    monitor.scanned(i, t, pose, scan)
                if scan.hit.any():
                    hits.append(scan.endpoints_w[scan.hit])
                    hit_times.append((t, len(hits[-1])))
        if tick_every and step % tick_every == 0:
            monitor.ticked(t, (x, y, z), grid)
        # Ground velocity for the guidance (air velocity plus wind).
        cos_g = math.cos(gamma)
        vg_x = v_air * cos_g * math.cos(psi) + wind_w[0]
        vg_y = v_air * cos_g * math.sin(psi) + wind_w[1]
        bank_g, gamma_c = guidance.update(x, y, z, psi, vg_x, vg_y, dt)
        if guidance.done:
            outcome = "completed"
            break
        bank = bank_g
        if avoidance is not None:
            if step % avoid_every == 0:
                avoid_bank, overriding = avoidance.decide(
                    x, y, psi, v_air, bank_g, guidance.target_m, mission.acceptance_radius_m,
                    next_target_xy_m=guidance.next_target_m,
                )
                if monitor is not None:
                    plan = (avoidance.predicted_path_m(x, y, psi, v_air, avoid_bank, guidance.target_m)
                            if overriding else np.zeros((0, 2)))
                    monitor.decided(t, plan, guidance.waypoints_reached)
            if overriding:
                bank = avoid_bank
        cmd_bank, cmd_gamma = bank, gamma_c
        gamma = gamma_c
        if not bank_lag:
            state[5] = phi_state = bank
        power_w, cl = model.power_scalar(state, bank, gamma_c, airspeed)
        if cl > cl_max:
            outcome = "stall"
            break
        if energy <= reserve_j:
            outcome = "energy_exhausted"
            break
        if step >= n_max_steps:
            outcome = "timeout"
            break
        if step % log_every == 0:
            log_row((t, x, y, z, (psi + math.pi) % _TWO_PI - math.pi, phi_state, gamma, v_air, power_w,
                     sensor_power, energy))
            last_logged = step
        for j, nav in enumerate(nav_models):
            if t >= nav_due[j] - t_tol:
                nav_due[j] += nav_period[j]
                _log_nav(nav, nav_logs[j], t, x, y, z, psi, phi_state, gamma, v_air, phi_prev, gamma_prev, dt, wind_w)
        if progress is not None and step % progress_every == 0:
            best_progress = max(best_progress, guidance.progress(x, y), min(t / max_duration, 1.0) * 0.999)
            progress(min(best_progress, 0.999))
        phi_prev, gamma_prev = phi_state, gamma
        if wind is not None:
            w = wind.sample(t, z)
            wind_w = (float(w[0]), float(w[1]), float(w[2]))
        state = step_model(state, cmd_bank, cmd_gamma, airspeed, wind_w, dt, integrator)
        # The lag-free entries record the commands flown (PointMassModel.write_commands).
        if not bank_lag:
            state[5] = bank
        if not air_lag:
            state[6] = airspeed
        step += 1
        nx_, ny_, nz_ = state[0], state[1], state[2]
        lo_z, hi_z = bands[min(guidance.waypoints_reached, len(bands) - 1)]
        if not lo_z <= nz_ <= hi_z:
            outcome = "altitude_violation"
            t = step * dt
            distance += math.sqrt((nx_ - x) ** 2 + (ny_ - y) ** 2 + (nz_ - z) ** 2)
            break
        moved = math.sqrt((nx_ - x) ** 2 + (ny_ - y) ** 2 + (nz_ - z) ** 2)
        distance += moved
        moved_since_query += moved
        if clearance is not None and moved_since_query >= query_after_m:
            clear_pt[0, 0], clear_pt[0, 1], clear_pt[0, 2] = nx_, ny_, nz_
            c = float(clearance.clearance_m(clear_pt)[0])
            moved_since_query = 0.0
            query_after_m = c - r_collision - margin if math.isfinite(margin) else 0.0
            if c < min_clearance:
                min_clearance = c
            if c < r_collision:
                outcome = "collision"
                t = step * dt
                break

    if started_inside:
        outcome = "collision"
    # Final row: the state where the run ended.
    x, y, z, psi, energy, phi_state, v_state = state
    t = step * dt
    if last_logged != step:
        p_end = model.power_scalar(state, cmd_bank, cmd_gamma, airspeed)[0]
        log_row((t, x, y, z, (psi + math.pi) % _TWO_PI - math.pi, phi_state, gamma,
                 v_state if air_lag else airspeed, p_end, sensor_power, energy))
    if progress is not None:
        progress(1.0)
    table = np.array(log_rows, dtype=float).reshape(-1, len(TRAJECTORY_COLUMNS))
    trajectory = {name: np.ascontiguousarray(table[:, i]) for i, name in enumerate(TRAJECTORY_COLUMNS)}
    lidar_hits = np.vstack(hits) if hits else np.zeros((0, 3))
    lidar_hit_times = np.repeat([tt for tt, _ in hit_times], [k for _, k in hit_times]).astype(float)
    nav_log = {}
    for c, entries in zip(nav_sensors, nav_logs):
        name = c.name if c.name not in nav_log else f"{c.name}_{len(nav_log)}"
        nav_log[name] = {k: (np.asarray(v, dtype=float) if k == "t_s" else np.asarray(v, dtype=float).reshape(-1, 3))
                         for k, v in entries.items()}
    aircraft_fields = ({f.name: _plain(getattr(aircraft, f.name)) for f in fields(aircraft)}
                       if is_dataclass(aircraft) else {})
    return FlightResult(
        outcome=outcome,
        waypoints_reached=guidance.waypoints_reached,
        waypoints_total=guidance.waypoints_total,
        energy_used_j=energy0 - energy,
        sensor_energy_j=sensor_power * t,
        distance_m=distance,
        duration_s=t,
        min_clearance_m=min_clearance,
        avoidance_maneuvers=avoidance.maneuvers if avoidance is not None else 0,
        total_mass_kg=total_mass,
        sensor_power_w=sensor_power,
        collision_radius_m=r_collision,
        site_altitude_m=config.site_altitude_m,
        trajectory=trajectory,
        lidar_hits_w=lidar_hits,
        lidar_hit_times_s=lidar_hit_times,
        grid=grid,
        nav_log=nav_log,
        sensors=sensors,
        aircraft=aircraft_fields,
        mission_name=mission.name,
        waypoints_m=np.asarray(mission.waypoints_m, dtype=float),
        origin_m=mission.origin_m,
    )


def _map_reach_m(range_sensors, airspeed_mps: float, config: SimConfig) -> float | None:
    """How far from the vehicle the map can change between two planner decisions (m): the farthest a
    sensor writes (its ``map_reach_m``, else its range), plus twice the distance flown between decisions
    at the airspeed plus the steady wind plus 5 m/s of gusts, plus two cells; None if unbounded."""
    ranges = [float(s.map_reach_m(config.map_resolution_m)) if callable(getattr(s, "map_reach_m", None))
              else float(s.range_max_m) for s in range_sensors]
    if not ranges or not all(math.isfinite(r) for r in ranges):
        return None
    ground_mps = airspeed_mps + math.hypot(*config.wind.steady_mps) + 5.0
    return max(ranges) + 2.0 * ground_mps / config.avoidance.rate_hz + 2.0 * config.map_resolution_m


def _log_nav(nav, entry, t, x, y, z, psi, phi, gamma, v, phi_prev, gamma_prev, dt, wind_w) -> None:
    """One measurement of an IMU or GNSS model from the true state, appended to ``entry``."""
    if isinstance(nav, Imu):
        f_b, w_b = body_rates_and_specific_force(
            psi, phi, gamma, v, psi_dot_rad_s=G0_MPS2 * math.tan(phi) / v,
            phi_dot_rad_s=(phi - phi_prev) / dt, gamma_dot_rad_s=(gamma - gamma_prev) / dt,
        )
        accel, gyro = nav.measure(t, f_b, w_b)
        entry["t_s"].append(t)
        entry["accel_b_mps2"].append(accel)
        entry["gyro_b_rad_s"].append(gyro)
    else:
        cg = math.cos(gamma)
        vel = (v * cg * math.cos(psi) + wind_w[0], v * cg * math.sin(psi) + wind_w[1], v * math.sin(gamma) + wind_w[2])
        pos, vel_m = nav.measure(t, (x, y, z), vel)
        entry["t_s"].append(t)
        entry["position_w_m"].append(pos)
        entry["velocity_w_mps"].append(vel_m)
