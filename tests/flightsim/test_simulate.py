"""The flight loop on the analytic world: waypoints, detours, collisions, energy, outcomes, determinism."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from uasim.flightsim.aircraft import load_aircraft
from uasim.flightsim.avoidance import AvoidanceConfig
from uasim.flightsim.guidance import GuidanceConfig
from uasim.flightsim.mapping import tree_detection_stats
from uasim.flightsim.mission import Mission, default_mission
from uasim.flightsim.navsensors import load_nav_sensor
from uasim.flightsim.protocols import SensorLoad
from uasim.flightsim.simulate import OUTCOMES, SimConfig, simulate
from uasim.flightsim.trajectory import TRAJECTORY_COLUMNS, write_trajectory_csv
from uasim.flightsim.wind import WindConfig
from uasim.flightsim.worlds import AnalyticLidar2D, CylinderWorld
from uasim.errors import InputError

G = 9.80665
AIRCRAFT = load_aircraft("default")
EMPTY = CylinderWorld(np.zeros((0, 2)), np.zeros(0))
LINE = Mission(waypoints_m=[(0.0, 0.0, 10.0), (250.0, 0.0, 10.0)], return_to_origin=False)


def isa_rho(h_m):
    """ISA troposphere density (U.S. Standard Atmosphere 1976, R* = 8.31432, M0 = 0.0289644), written out."""
    r_air = 8.31432 / 0.0289644
    t = 288.15 - 0.0065 * h_m
    return 101325.0 * (t / 288.15) ** (G / (0.0065 * r_air)) / (r_air * t)


def row_of_trees():
    ys = np.arange(-60.0, 60.1, 10.0)  # one tree exactly on the path, the others 10 m apart
    return CylinderWorld(np.column_stack([np.full(ys.size, 120.0), ys]), 0.3)


def test_empty_scene_square_reaches_every_waypoint_within_the_bank_limit():
    r = simulate(AIRCRAFT, default_mission(), range_sensors=[AnalyticLidar2D(EMPTY)], clearance=EMPTY,
                 rng=np.random.default_rng(0))
    assert r.outcome == "completed"
    assert r.waypoints_reached == r.waypoints_total == 4
    phi = r.trajectory["phi_rad"]
    assert np.abs(phi).max() <= math.radians(AIRCRAFT.max_bank_deg) + 1e-12
    assert np.abs(phi).max() > math.radians(30.0)  # the corners were turned banked
    assert r.avoidance_maneuvers == 0
    assert r.min_clearance_m == pytest.approx(10.0, abs=0.5)  # the ground, 10 m below
    end = np.array([r.trajectory[c][-1] for c in ("x_m", "y_m")])
    assert np.hypot(*(end - default_mission().origin_m[:2])) <= 10.0


@pytest.mark.parametrize("lateral", ["pid", "l1"])
def test_tree_row_across_the_path_is_avoided_with_the_lidar(lateral):
    world = row_of_trees()
    cfg = SimConfig(guidance=GuidanceConfig(lateral=lateral))
    r = simulate(AIRCRAFT, LINE, range_sensors=[AnalyticLidar2D(world)], clearance=world, config=cfg,
                 rng=np.random.default_rng(1))
    assert r.outcome == "completed"
    assert r.min_clearance_m > r.collision_radius_m
    assert r.avoidance_maneuvers >= 1
    tr = r.trajectory
    at_row = np.abs(tr["x_m"] - 120.0) < 1.0
    # A detour: at the row the vehicle is off the straight line by more than the tree plus half the span.
    assert np.abs(tr["y_m"][at_row]).min() > 0.3 + r.collision_radius_m


def test_tree_row_without_the_lidar_is_a_collision():
    world = row_of_trees()
    r = simulate(AIRCRAFT, LINE, range_sensors=[], clearance=world, rng=np.random.default_rng(1))
    assert r.outcome == "collision"
    assert r.min_clearance_m < r.collision_radius_m == pytest.approx(0.5 * AIRCRAFT.span_m)
    assert r.trajectory["x_m"][-1] == pytest.approx(120.0 - 0.3 - r.collision_radius_m, abs=15.0 * 0.05 + 1e-9)
    assert r.avoidance_maneuvers == 0


def test_coarser_lidar_builds_a_poorer_map():
    rng = np.random.default_rng(1)
    centers = rng.uniform(-150, 150, (90, 2))
    radii = rng.uniform(0.1, 0.2, 90)  # trunks of 20-40 cm diameter
    world = CylinderWorld(centers, radii)
    cfg = SimConfig(avoidance=AvoidanceConfig(enabled=False))  # the same path for both sensors
    stats = {}
    for res in (1.0, 5.0):
        r = simulate(AIRCRAFT, default_mission(), range_sensors=[AnalyticLidar2D(world, horizontal_resolution_deg=res)],
                     config=cfg, rng=np.random.default_rng(2))
        path = np.column_stack([r.trajectory["x_m"], r.trajectory["y_m"]])
        stats[res] = (tree_detection_stats(r.grid, centers, radii, path, 30.0), r.grid.statistics())
    (fine, fine_map), (coarse, coarse_map) = stats[1.0], stats[5.0]
    assert fine["trees_in_range"] == coarse["trees_in_range"] > 20
    assert coarse["trees_detected"] < fine["trees_detected"]
    assert coarse_map["cells_occupied"] < fine_map["cells_occupied"]
    assert coarse_map["beams"] * 5 == fine_map["beams"]


def test_energy_is_the_integral_of_the_closed_form_power_in_level_flight():
    lidar = AnalyticLidar2D(EMPTY)
    camera = SensorLoad("camera", 0.1, 2.0, "camera")
    r = simulate(AIRCRAFT, LINE, range_sensors=[lidar], loads=[camera], clearance=EMPTY, rng=np.random.default_rng(0))
    m = AIRCRAFT.mass_kg + 0.21 + 0.1
    v, s = AIRCRAFT.airspeed_mps, AIRCRAFT.wing_area_m2
    rho = isa_rho(10.0)
    cl = 2 * m * G / (rho * v**2 * s)
    k = 1 / (math.pi * AIRCRAFT.aspect_ratio * AIRCRAFT.oswald_efficiency)
    drag = 0.5 * rho * v**2 * s * (AIRCRAFT.cd0 + k * cl**2)
    power = v * drag / AIRCRAFT.propulsive_efficiency + 8.4 + 2.0
    assert r.outcome == "completed"
    assert r.total_mass_kg == pytest.approx(m)
    assert r.sensor_power_w == pytest.approx(10.4)
    np.testing.assert_allclose(r.trajectory["power_w"], power, rtol=1e-9)
    np.testing.assert_allclose(r.trajectory["phi_rad"], 0.0)
    assert r.energy_used_j == pytest.approx(power * r.duration_s, rel=1e-9)
    assert r.sensor_energy_j == pytest.approx(10.4 * r.duration_s, rel=1e-12)
    assert r.distance_m == pytest.approx(v * r.duration_s, rel=1e-9)
    e = r.trajectory["energy_j"]
    np.testing.assert_allclose(e, AIRCRAFT.battery_j - power * r.trajectory["t_s"], rtol=1e-9)
    assert [s["name"] for s in r.sensors] == ["analytic_lidar_2d", "camera"]


def test_heavy_or_slow_configurations_are_rejected_before_flight():
    with pytest.raises(InputError, match=r"airspeed_mps 5\.0 is below the stall speed [\d.]+ m/s of aircraft 'default'"):
        simulate(AIRCRAFT, dataclasses.replace(LINE, airspeed_mps=5.0), rng=np.random.default_rng(0))
    brick = SensorLoad("brick", 20.0, 0.0)
    with pytest.raises(InputError, match=r"below the stall speed .* at total mass 23\.364 kg \(sensors included\)"):
        simulate(AIRCRAFT, LINE, loads=[brick], rng=np.random.default_rng(0))
    with pytest.raises(InputError, match="rng must be a numpy.random.Generator"):
        simulate(AIRCRAFT, LINE, rng=0)
    with pytest.raises(InputError, match="does not implement RangeSensor"):
        simulate(AIRCRAFT, LINE, range_sensors=[object()], rng=np.random.default_rng(0))
    with pytest.raises(InputError, match=r"dt_s must satisfy 0.0 < dt_s <= 1.0, got 0"):
        SimConfig(dt_s=0)
    with pytest.raises(InputError, match=r"unknown integrator 'rk45'; choose one of: rk4, euler"):
        SimConfig(integrator="rk45")


def test_stall_in_a_turn_ends_the_run():
    # Level C_L is 0.34 at 15 m/s; C_L / cos(phi) passes 0.4 beyond 32 deg of bank.
    marginal = dataclasses.replace(AIRCRAFT, cl_max=0.4)
    r = simulate(marginal, default_mission(), rng=np.random.default_rng(0))
    assert r.outcome == "stall"
    assert r.waypoints_reached == 1  # the stall comes in the turn at the first corner
    assert r.duration_s < 190.0 / 15.0 + 2.0


def test_energy_exhausted_at_the_reserve():
    small = dataclasses.replace(AIRCRAFT, battery_wh=0.5, reserve_fraction=0.25)
    far = Mission(waypoints_m=[(0.0, 0.0, 10.0), (5000.0, 0.0, 10.0)], return_to_origin=False)
    r = simulate(small, far, rng=np.random.default_rng(0))
    assert r.outcome == "energy_exhausted"
    power = r.trajectory["power_w"][0]
    assert r.duration_s == pytest.approx(0.75 * 1800.0 / power, abs=0.05 + 1e-9)
    assert r.trajectory["energy_j"][-1] <= 0.25 * 1800.0


def test_timeout():
    r = simulate(AIRCRAFT, dataclasses.replace(LINE, max_duration_s=5.0), rng=np.random.default_rng(0))
    assert r.outcome == "timeout" and r.duration_s == pytest.approx(5.0)
    assert r.outcome in OUTCOMES


def run_logged(seed, tmp_path, name):
    world = row_of_trees()
    cfg = SimConfig(wind=WindConfig(steady_mps=(1.0, -2.0, 0.0), turbulence="light"))
    r = simulate(AIRCRAFT, LINE, range_sensors=[AnalyticLidar2D(world, noise_stddev_m=0.03)],
                 nav_sensors=[load_nav_sensor("mems-imu"), load_nav_sensor("gnss-m8n")], clearance=world,
                 config=cfg, rng=np.random.default_rng(seed))
    return r, write_trajectory_csv(tmp_path / name, r.trajectory).read_bytes()


def test_same_seed_same_trajectory_bytes(tmp_path):
    r1, a = run_logged(7, tmp_path, "a.csv")
    r2, b = run_logged(7, tmp_path, "b.csv")
    _, c = run_logged(8, tmp_path, "c.csv")
    assert a == b
    assert a != c  # the seed drives the wind, the LIDAR noise and the navigation sensors
    assert r1.summary() == r2.summary()
    np.testing.assert_array_equal(r1.nav_log["mems-imu"]["accel_b_mps2"], r2.nav_log["mems-imu"]["accel_b_mps2"])


def test_navigation_sensors_are_logged_and_counted(tmp_path):
    imu, gnss = load_nav_sensor("mems-imu"), load_nav_sensor("gnss-m8n")
    r = simulate(AIRCRAFT, LINE, nav_sensors=[imu, gnss], rng=np.random.default_rng(3))
    assert r.total_mass_kg == pytest.approx(AIRCRAFT.mass_kg + imu.mass_kg + gnss.mass_kg)
    assert r.sensor_power_w == pytest.approx(imu.power_w + gnss.power_w)
    log_imu, log_gnss = r.nav_log["mems-imu"], r.nav_log["gnss-m8n"]
    assert log_imu["t_s"].size == pytest.approx(r.duration_s * 10.0, abs=1.5)  # capped at nav_log_rate_hz
    assert log_gnss["t_s"].size == pytest.approx(r.duration_s * 5.0, abs=1.5)  # the receiver's own 5 Hz
    # Level, straight, unaccelerated flight: the accelerometer reads +g up, the gyro about zero.
    np.testing.assert_allclose(log_imu["accel_b_mps2"].mean(axis=0), [0.0, 0.0, G], atol=0.01)
    np.testing.assert_allclose(log_imu["gyro_b_rad_s"].mean(axis=0), 0.0, atol=0.005)
    truth_x = 15.0 * log_gnss["t_s"]
    assert np.abs(log_gnss["position_w_m"][:, 0] - truth_x).mean() < 10.0


def test_summary_is_json_and_progress_is_reported():
    seen = []
    r = simulate(AIRCRAFT, LINE, range_sensors=[AnalyticLidar2D(EMPTY)], clearance=None, rng=np.random.default_rng(0),
                 progress=seen.append)
    assert seen[-1] == 1.0 and len(seen) >= r.duration_s - 1
    assert all(b >= a for a, b in zip(seen, seen[1:])) and 0.0 <= seen[0] < 1.0
    summary = json.loads(json.dumps(r.summary(), allow_nan=False))
    assert summary["outcome"] == "completed" and summary["min_clearance_m"] is None
    for key in ("waypoints_reached", "waypoints_total", "energy_used_j", "sensor_energy_j", "distance_m", "duration_s",
                "avoidance_maneuvers", "total_mass_kg", "sensors", "aircraft", "map", "site_altitude_m"):
        assert key in summary
    assert summary["aircraft"]["mass_kg"] == AIRCRAFT.mass_kg
    assert summary["sensors"][0] == {"name": "analytic_lidar_2d", "type": "range", "mass_kg": 0.21, "power_w": 8.4}
    assert set(r.trajectory) == set(TRAJECTORY_COLUMNS)
    assert r.lidar_hits_w.shape[1] == 3


@pytest.mark.parametrize(
    "cfg",
    [
        SimConfig(wind=WindConfig(steady_mps=(0.0, 3.0, 0.0))),
        SimConfig(bank_lag_s=0.4, airspeed_lag_s=1.0),
        SimConfig(integrator="euler", dt_s=0.02),
        SimConfig(site_altitude_m=1500.0),
    ],
)
def test_variants_still_fly_the_square(cfg):
    r = simulate(AIRCRAFT, default_mission(), config=cfg, rng=np.random.default_rng(0))
    assert r.outcome == "completed" and r.waypoints_reached == 4
    assert np.abs(r.trajectory["phi_rad"]).max() <= math.radians(AIRCRAFT.max_bank_deg) + 1e-12


def test_site_altitude_sets_the_air_density_of_the_power_model():
    low = simulate(AIRCRAFT, LINE, rng=np.random.default_rng(0))
    high = simulate(AIRCRAFT, LINE, config=SimConfig(site_altitude_m=2000.0), rng=np.random.default_rng(0))
    ratio = high.trajectory["power_w"][0] / low.trajectory["power_w"][0]
    # Without sensors P = a rho + b / rho (parasite + induced); at 15 m/s the parasite part dominates.
    r = isa_rho(2010.0) / isa_rho(10.0)
    m, v, s = AIRCRAFT.mass_kg, AIRCRAFT.airspeed_mps, AIRCRAFT.wing_area_m2
    k = 1 / (math.pi * AIRCRAFT.aspect_ratio * AIRCRAFT.oswald_efficiency)
    a = 0.5 * v**3 * s * AIRCRAFT.cd0 * isa_rho(10.0)
    b = k * (m * G) ** 2 / (0.5 * v * s * isa_rho(10.0))
    assert ratio == pytest.approx((a * r + b / r) / (a + b), rel=1e-9)
    assert r < ratio < 1.0


def test_flightsim_imports_no_open3d_usd_or_scenes():
    code = (
        "import sys, numpy as np\n"
        "from uasim.flightsim import simulate, load_aircraft, default_mission, CylinderWorld, AnalyticLidar2D\n"
        "w = CylinderWorld([[50.0, 50.0]], [0.3])\n"
        "simulate(load_aircraft(), default_mission(side_m=60), range_sensors=[AnalyticLidar2D(w)], clearance=w,\n"
        "         rng=np.random.default_rng(0))\n"
        "bad = [m for m in ('open3d', 'pxr', 'uasim.scenes') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_start_inside_an_obstacle_is_a_collision_at_once():
    world = CylinderWorld([[0.0, 0.5]], 1.0)
    r = simulate(AIRCRAFT, LINE, clearance=world, rng=np.random.default_rng(0))
    assert r.outcome == "collision" and r.duration_s == 0.0 and r.min_clearance_m == 0.0
    assert r.trajectory["t_s"].tolist() == [0.0]


def test_compiled_kernels_fly_the_same_flight_as_the_numpy_references(tmp_path, monkeypatch):
    """End to end: the flight with every compiled kernel and with every numpy / Python reference path in
    its place gives the same trajectory.csv bytes, map and hits."""
    from uasim.flightsim.avoidance import ArcAvoidance, _min_distance
    from uasim.flightsim.dynamics import PointMassModel
    from uasim.flightsim.integrators import get_scalar_integrator
    from uasim.flightsim.mapping import OccupancyGrid

    world = CylinderWorld([(120.0, y) for y in np.arange(-60.0, 60.1, 10.0)] + [(60.0, 25.0), (180.0, -8.0)],
                          [0.3] * 13 + [2.0, 1.5])

    def fly(name):
        r = simulate(AIRCRAFT, LINE, range_sensors=[AnalyticLidar2D(world, noise_stddev_m=0.02)],
                     nav_sensors=[load_nav_sensor("mems-imu")], clearance=world,
                     config=SimConfig(bank_lag_s=0.2), rng=np.random.default_rng(5))
        return r, write_trajectory_csv(tmp_path / name, r.trajectory).read_bytes()

    compiled, a = fly("compiled.csv")

    def python_step(self, state, bank, gamma, airspeed, wind, dt, integrator="rk4"):
        f = lambda t, s: self.derivatives_scalar(s, bank, gamma, airspeed, wind)  # noqa: E731
        return get_scalar_integrator(integrator)(f, 0.0, list(state), dt)

    def numpy_clearance(self, x, y, psi, v, bank, n_use, occ):
        return float(_min_distance(*self._path(x, y, psi, v, bank, n_use), occ).min())

    monkeypatch.setattr(OccupancyGrid, "update", OccupancyGrid._update_reference)
    monkeypatch.setattr(OccupancyGrid, "occupied_centers_near", OccupancyGrid._occupied_centers_near_reference)
    monkeypatch.setattr(AnalyticLidar2D, "_cast", lambda self, o, d: (
        t := self.cast_reference(o, d), o + d * np.where(np.isfinite(t), t, self.range_max_m)[:, None]))
    monkeypatch.setattr(ArcAvoidance, "_path_clearance", numpy_clearance)
    monkeypatch.setattr(PointMassModel, "step_scalar", python_step)
    reference, b = fly("reference.csv")
    assert compiled.avoidance_maneuvers >= 1 and compiled.lidar_hits_w.shape[0] > 100
    assert a == b
    assert compiled.summary() == reference.summary()
    np.testing.assert_array_equal(compiled.lidar_hits_w, reference.lidar_hits_w)
    np.testing.assert_array_equal(compiled.grid.log_odds, reference.grid.log_odds)
