"""The composition config -> forest -> scene -> sensors -> mission -> results, and ``uasim fly``."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from uasim.forestgen.forest import ForestConfig
from uasim.forestgen.usd import validate_stage
from uasim.errors import InputError
from uasim.pipeline import FlyConfig, run_flight, write_flight_outputs

SUMMARY_KEYS = {
    "outcome", "waypoints_reached", "waypoints_total", "energy_used_j", "sensor_energy_j", "distance_m",
    "duration_s", "min_clearance_m", "avoidance_maneuvers", "map", "total_mass_kg", "aircraft", "sensors",
    "site_altitude_m", "seed", "versions",
}
_DEFAULT_AIRCRAFT = (Path(__file__).parents[2] / "flightsim/data/aircraft/default.toml").read_text()
CSV_HEADER = "t_s,x_m,y_m,z_m,psi_rad,phi_rad,gamma_rad,v_mps,power_w,sensor_power_w,energy_j"


def _small(seed=0, **kw):
    forest = ForestConfig(size_m=(400.0, 400.0), density_per_m2=0.001, clearing_radius_m=25.0)
    return FlyConfig(forest=forest, forest_seed=seed, seed=seed, **kw)


@pytest.fixture(scope="module")
def default_run():
    return run_flight(_small())


def test_default_suite_completes_and_reports(default_run, tmp_path):
    s = default_run.summary
    assert SUMMARY_KEYS <= set(s)
    assert s["outcome"] == "completed"
    assert s["waypoints_reached"] == s["waypoints_total"] == 5
    names = [x["name"] for x in s["sensors"]]
    assert names == ["mems-imu", "generic-2d", "mv-global-shutter"]
    # The suite's SWaP is counted: mass adds to the airframe, power to P_sensor.
    assert s["total_mass_kg"] == pytest.approx(s["aircraft"]["mass_kg"] + sum(x["mass_kg"] for x in s["sensors"]))
    sensor_w = sum(x["power_w"] for x in s["sensors"])
    assert s["sensor_energy_j"] == pytest.approx(sensor_w * s["duration_s"], rel=0.01)
    assert 0 < s["map"]["fraction_detected"] <= 1
    out = write_flight_outputs(default_run, tmp_path / "run")
    files = sorted(p.name for p in out.iterdir())
    assert files == ["forest.usdc", "forest_textures", "lidar_map.ply", "map.png", "mems-imu.csv", "power.png",
                     "summary.json", "trajectory.csv", "uasim-manifest.json"]
    assert validate_stage(out / "forest.usdc") == []  # its texture maps came along
    imu = np.genfromtxt(out / "mems-imu.csv", delimiter=",", names=True)
    assert imu.dtype.names[:4] == ("t_s", "accel_b_mps2_x", "accel_b_mps2_y", "accel_b_mps2_z")
    # Level flight: the accelerometer reads about +g on the body z axis.
    assert np.median(imu["accel_b_mps2_z"]) == pytest.approx(9.81, abs=0.3)
    assert json.loads((out / "summary.json").read_text())["outcome"] == "completed"
    assert (out / "trajectory.csv").read_text().splitlines()[0] == CSV_HEADER
    for png in ("map.png", "power.png"):
        img = cv2.imread(str(out / png))
        assert img is not None and img.shape[0] > 400
    ply = (out / "lidar_map.ply").read_bytes()
    assert f"element vertex {len(default_run.lidar_hits_w)}".encode() in ply[:300]


def test_energy_is_the_integral_of_power(default_run):
    t = default_run.trajectory
    used = t["energy_j"][0] - t["energy_j"][-1]
    assert used == pytest.approx(default_run.summary["energy_used_j"], rel=1e-6)
    assert np.trapezoid(t["power_w"], t["t_s"]) == pytest.approx(used, rel=0.01)


def test_same_seed_same_bytes(default_run, tmp_path):
    again = run_flight(_small())
    a = write_flight_outputs(default_run, tmp_path / "a")
    b = write_flight_outputs(again, tmp_path / "b")
    assert (a / "trajectory.csv").read_bytes() == (b / "trajectory.csv").read_bytes()
    assert (a / "lidar_map.ply").read_bytes() == (b / "lidar_map.ply").read_bytes()


def test_coarser_lidar_builds_a_poorer_map(default_run):
    coarse = run_flight(_small(sensors=("mems-imu", "generic-2d-5deg", "mv-global-shutter")))
    fine_map, coarse_map = default_run.summary["map"], coarse.summary["map"]
    assert len(coarse.lidar_hits_w) < len(default_run.lidar_hits_w) / 3
    # Fewer beams: fewer returns on each tree, so a map with less information (the paper's Fig. 4).
    assert coarse_map["hits_per_detected_tree"] < fine_map["hits_per_detected_tree"] / 3
    assert coarse_map["fraction_detected"] <= fine_map["fraction_detected"] + 0.05


def test_heavier_hungrier_sensor_costs_energy(default_run):
    heavy = run_flight(_small(sensors=("mems-imu", "hokuyo-utm-30lx", "mv-global-shutter")))
    s0, s1 = default_run.summary, heavy.summary
    assert s1["total_mass_kg"] > s0["total_mass_kg"]
    assert s1["sensor_energy_j"] / s1["duration_s"] > s0["sensor_energy_j"] / s0["duration_s"]


def test_bad_inputs_name_the_value(tmp_path):
    with pytest.raises(InputError, match="unknown sensor 'lidar-x'; presets: .*generic-2d"):
        run_flight(_small(sensors=("lidar-x",)))
    far = tmp_path / "far.toml"
    far.write_text("waypoints = [[0, 0, 10], [5000, 0, 10]]\n")
    with pytest.raises(InputError, match=r"waypoint 2 \(5000.0, 0.0, 10.0\) is outside the scene bounds"):
        run_flight(_small(mission=str(far)))
    with pytest.raises(InputError, match=r"seed must be an integer with 0 <= seed < 2\*\*63, got -3"):
        FlyConfig(seed=-3)
    with pytest.raises(InputError, match=r"seed must be an integer with 0 <= seed < 2\*\*63"):
        FlyConfig(seed=2**63)


def test_fly_cli_writes_the_report(run_cli, tmp_path):
    scene = tmp_path / "forest.usdc"
    r = run_cli("forest", "generate", "-o", scene, "--size", "400", "400", "--clearing-radius", "25")
    assert r.code == 0, r.err
    out = tmp_path / "report"
    r = run_cli("fly", "--scene", scene, "--quiet", "-o", out, "--seed", "2")
    assert r.code == 0, r.err
    assert "outcome            completed" in r.out and str(out / "summary.json") in r.out
    assert {"summary.json", "trajectory.csv", "lidar_map.ply", "map.png", "power.png"} <= {p.name for p in out.iterdir()}


@pytest.mark.parametrize(
    "setup, args, message",
    [
        (None, ["--sensor", "nope"], "unknown sensor 'nope'"),
        ("aircraft.toml:mass_kg = 3.0\nwing_aera_m2 = 0.5\n", ["--aircraft", "{f}"], "unknown key 'wing_aera_m2'"),
        ("aircraft.toml:mass_kg = 3.0\n", ["--aircraft", "{f}"], "is missing required key(s): wing_area_m2, aspect_ratio"),
        ("aircraft.toml:" + _DEFAULT_AIRCRAFT.replace("mass_kg = 3.364", "mass_kg = -1.0"), ["--aircraft", "{f}"],
         "mass_kg must be > 0"),
        ("slow.toml:waypoints = [[0, 0, 10], [50, 0, 10]]\nairspeed_mps = 4.0\n", ["--mission", "{f}"],
         "below the stall speed"),
        ("lidar.toml:type = \"lidar\"\npreset = \"generic-2d\"\nhorizontal_resolution_deg = 0\n", ["--sensor", "{f}"],
         "horizontal_resolution_deg must be > 0"),
        (None, ["--scene", "/nonexistent.usda"], "does not exist"),
    ],
)
def test_fly_bad_input_one_line_exit_2_nothing_written(run_cli, tmp_path, setup, args, message):
    if setup:
        name, text = setup.split(":", 1)
        f = tmp_path / name
        f.write_text(text)
        args = [a.replace("{f}", str(f)) for a in args]
    out = tmp_path / "out"
    r = run_cli("fly", "--quiet", "-o", out, *args)
    assert r.code == 2, r.err
    assert message in r.err and len(r.err.strip().splitlines()) == 1 and "Traceback" not in r.err
    assert not out.exists()


def test_fly_bad_input_with_progress_bar_is_still_one_line(run_cli, tmp_path):
    r = run_cli("fly", "--mission", tmp_path / "none.toml", "-o", tmp_path / "out")
    assert r.code == 2
    assert r.err.strip().splitlines() == [f"uasim: error: file '{tmp_path / 'none.toml'}' does not exist"]
    assert not (tmp_path / "out").exists()


def test_hits_on_trees_counts_every_pair_in_sparse_and_dense_stands():
    """Against the brute-force count of every (hit, tree) pair, with per-tree radii and height bands."""
    from uasim.treehits import hits_on_trees

    rng = np.random.default_rng(5)
    sparse = rng.uniform(-300.0, 300.0, (400, 2))
    dense = rng.uniform(-10.0, 10.0, (60, 2))  # dozens of trees within reach of most hits here
    trees = np.vstack([sparse, dense])
    reach = rng.uniform(0.5, 12.0, len(trees))
    z_lo, z_hi = rng.uniform(-1.0, 2.0, len(trees)), rng.uniform(5.0, 30.0, len(trees))
    hits = np.vstack([np.column_stack([rng.uniform(-300.0, 300.0, (3000, 2)), rng.uniform(-2.0, 35.0, 3000)]),
                      np.column_stack([rng.uniform(-12.0, 12.0, (300, 2)), rng.uniform(-2.0, 35.0, 300)])])
    d = np.hypot(hits[:, None, 0] - trees[None, :, 0], hits[:, None, 1] - trees[None, :, 1])
    on = (d <= reach) & (hits[:, None, 2] >= z_lo) & (hits[:, None, 2] <= z_hi)
    got = hits_on_trees(hits, trees, reach, z_lo, z_hi)
    np.testing.assert_array_equal(got, on.sum(axis=0))
    assert got.sum() > 1000 and (got[400:] > 0).sum() > 50
    assert hits_on_trees(hits[:0], trees, reach, z_lo, z_hi).tolist() == [0] * len(trees)
    assert hits_on_trees(hits, trees[:0], reach[:0], z_lo[:0], z_hi[:0]).shape == (0,)
