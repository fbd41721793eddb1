"""What a collision struck and whether the vehicle's map held it, checked against the true forest."""

import json
import math

import numpy as np
import pytest

from uasim.pipeline import FlyConfig, run_flight, run_record, write_flight_outputs

# A dense stand and one straight 250 m leg with avoidance off: the vehicle flies into a tree.
DENSE = {"size_m": (400.0, 400.0), "density_per_m2": 0.01, "clearing_radius_m": 40.0}
STRAIGHT = {"waypoints_m": ((180.0, 0.0, 10.0),), "start_m": (0.0, 0.0, 10.0), "start_heading_deg": 0.0,
            "return_to_origin": False}
NO_AVOIDANCE = {"avoidance": {"enabled": False}}


def _fly(sensors, **kw):
    kw.setdefault("forest", DENSE)
    kw.setdefault("mission_overrides", STRAIGHT)
    kw.setdefault("sim", NO_AVOIDANCE)
    return run_flight(FlyConfig(sensors=sensors, forest_seed=4, seed=1, **kw))


@pytest.fixture(scope="module")
def with_lidar():
    return _fly(("mems-imu", "generic-2d"))


def test_collision_names_the_tree_struck_and_when_the_lidar_saw_it(with_lidar, tmp_path):
    s = with_lidar.summary
    assert s["outcome"] == "collision"
    c = s["collision"]
    assert c["what"] in ("trunk", "crown") and c["t_s"] == pytest.approx(s["duration_s"])
    # The struck tree, from the true tree table: the vehicle's sphere reached into its trunk or crown.
    table = with_lidar.tree_table
    k = int(np.flatnonzero(table.id == c["instance_id"])[0])
    x, y, z = c["position_m"]
    axis = math.hypot(x - table.x_m[k], y - table.y_m[k])
    reach = table.trunk_radius_m[k] if c["what"] == "trunk" else table.crown_radius_m[k]
    assert axis <= reach + s["collision_radius_m"] + 0.1
    assert math.dist(c["surface_point_m"], c["position_m"]) <= s["collision_radius_m"]
    # Flying straight at it with a 30 m scanner, the tree was in the map for over a second.
    assert c["in_map_before_s"] > 1.0 and c["returns_on_obstacle"] > 0
    rec = run_record(with_lidar)
    assert rec["collision_what"] == c["what"] and rec["collision_seen"] == 1
    assert rec["collision_in_map_s"] == pytest.approx(c["in_map_before_s"])
    out = write_flight_outputs(with_lidar, tmp_path / "run")
    assert json.loads((out / "summary.json").read_text())["collision"]["instance_id"] == c["instance_id"]


def test_without_a_range_sensor_the_same_collision_was_never_in_the_map(with_lidar):
    blind = _fly(("mems-imu",))
    c, seen = blind.summary["collision"], with_lidar.summary["collision"]
    assert c["instance_id"] == seen["instance_id"] and c["what"] == seen["what"]  # same forest, same path
    assert c["in_map_before_s"] is None and c["returns_on_obstacle"] == 0
    rec = run_record(blind)
    assert rec["collision_seen"] == 0 and math.isnan(rec["collision_in_map_s"])


def test_flying_into_the_ground_is_a_ground_collision():
    down = dict(STRAIGHT, waypoints_m=((180.0, 0.0, -20.0),))
    run = _fly(("mems-imu", "generic-2d"), forest={**DENSE, "clearing_radius_m": 190.0}, mission_overrides=down)
    assert run.summary["outcome"] == "collision" and run.summary["collision"]["what"] == "ground"


def test_a_completed_flight_has_no_collision_report():
    run = _fly(("mems-imu", "generic-2d"), forest={**DENSE, "clearing_radius_m": 190.0})
    assert run.summary["outcome"] == "completed" and run.summary["collision"] is None
    rec = run_record(run)
    assert rec["collision_what"] == "" and rec["collision_seen"] == 0 and math.isnan(rec["collision_in_map_s"])
