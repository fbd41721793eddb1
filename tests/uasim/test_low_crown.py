"""A crown whose base is just above the flight level: a 2-D scanner in the flight plane sees only the
trunk, so the collision is a sensor limit (reported as a crown the map never held); a VLP-16 sees the
crown's underside and the planner flies around it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from uasim.forestgen.forest import ForestConfig, TreeTable, generate_forest
from uasim.forestgen.species import get_species
from uasim.forestgen.usd import write_usd
from uasim.pipeline import FlyConfig, run_flight, run_record

STRAIGHT = {"waypoints_m": ((180.0, 0.0, 10.0),), "start_m": (0.0, 0.0, 10.0), "start_heading_deg": 0.0,
            "return_to_origin": False}


@pytest.fixture(scope="module")
def one_tree(tmp_path_factory):
    """One conifer beside the route: trunk axis 2.8 m from it, crown base 0.6 m above the flight level
    (less than the 1.05 m collision radius), crown radius 4 m at its base."""
    base = generate_forest(ForestConfig(size_m=(400.0, 400.0), density_per_m2=1e-5, seed=0))
    proto = get_species("conifer").prototype("full")
    s_z = 10.6 / proto.ref_crown_base_m
    s_xy = 4.0 / proto.ref_crown_radius_m
    one = lambda v, dtype=float: np.array([v], dtype=dtype)  # noqa: E731
    table = TreeTable(id=one(0, np.int64), species=np.array(["conifer"]), x_m=one(90.0), y_m=one(2.8),
                      base_z_m=one(0.0), height_m=one(s_z * proto.ref_height_m),
                      crown_radius_m=one(s_xy * proto.ref_crown_radius_m),
                      trunk_radius_m=one(s_xy * proto.ref_trunk_radius_m),
                      crown_base_m=one(s_z * proto.ref_crown_base_m), yaw_rad=one(0.0))
    forest = dataclasses.replace(base, table=table, scale_xy=one(s_xy), scale_z=one(s_z))
    path = tmp_path_factory.mktemp("crown") / "one-tree.usdc"
    write_usd(forest, path)
    return path


def _fly(scene, sensor):
    return run_flight(FlyConfig(scene=str(scene), sensors=("mems-imu", sensor), mission_overrides=STRAIGHT, seed=2))


def test_a_2d_lidar_misses_the_low_crown_and_the_collision_is_a_crown_not_in_the_map(one_tree):
    run = _fly(one_tree, "generic-2d")
    c = run.summary["collision"]
    assert run.summary["outcome"] == "collision" and c["what"] == "crown"
    assert c["surface_point_m"][2] > 10.0  # above the scan plane
    # The scan plane never reached the crown until the vehicle banked away from the trunk, a moment
    # before the strike: far less than the second it takes to turn away.
    assert c["in_map_before_s"] is None or c["in_map_before_s"] < 0.2
    rec = run_record(run)
    assert rec["collision_what"] == "crown" and not rec["collision_in_map_s"] >= 0.2


def test_a_vlp16_sees_the_crown_and_the_planner_avoids_it(one_tree):
    run = _fly(one_tree, "velodyne-vlp16")
    assert run.summary["outcome"] == "completed", run.summary["collision"]
    assert run.summary["avoidance_maneuvers"] >= 1
    assert run.summary["min_clearance_m"] > run.summary["collision_radius_m"]


def test_the_feasibility_reference_rides_along_and_lands_in_the_record(one_tree, tmp_path):
    from uasim.pipeline import write_flight_outputs

    run = run_flight(FlyConfig(scene=str(one_tree), sensors=("oracle",), mission_overrides=STRAIGHT, seed=2,
                               feasibility=True))
    f = run.summary["feasibility"]
    assert f["feasible"] == "true" and 160.0 <= f["path_length_m"] <= 190.0
    assert run.reference_path_m.shape[1] == 3 and len(run.reference_path_m) > 10
    rec = run_record(run)
    assert rec["feasible"] == "true" and rec["reference_time_s"] == pytest.approx(f["path_length_m"] / 15.0)
    assert run.summary["outcome"] == "completed"  # the oracle knows the crown is there
    out = write_flight_outputs(run, tmp_path / "run")
    assert (out / "map.png").stat().st_size > 10_000
    plain = run_record(_fly(one_tree, "generic-2d"))
    assert plain["feasible"] == "" and np.isnan(plain["reference_length_m"])
