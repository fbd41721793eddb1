"""The receding-horizon planner: primitive kinematics, the escape check (pockets), gaps, the distance
field it keeps, determinism, and the altitude band."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uasim.flightsim.aircraft import load_aircraft
from uasim.flightsim.atmosphere import G0_MPS2
from uasim.flightsim.avoidance import AvoidanceConfig
from uasim.flightsim.feasibility import check_feasibility
from uasim.flightsim.mapping import OccupancyGrid
from uasim.flightsim.mission import Mission
from uasim.flightsim.oracle import OracleConfig, OracleSensor
from uasim.flightsim.planner import PlannerConfig, RecedingHorizonPlanner, _arc, _lookup, primitive_path
from uasim.flightsim.protocols import RangeScan
from uasim.flightsim.simulate import SimConfig, simulate
from uasim.flightsim.wind import WindConfig
from uasim.flightsim.worlds import AnalyticLidar2D, CylinderWorld
from uasim.errors import InputError

V = 15.0
MAX_BANK = math.radians(45.0)
AIRCRAFT = load_aircraft("default")
EAST = Mission(waypoints_m=((400.0, 0.0, 10.0),), start_m=(0.0, 0.0, 10.0), start_heading_deg=0.0,
               return_to_origin=False)


def fly(world, method="receding-horizon", range_m=150.0, mission=EAST, **sim):
    sensor = OracleSensor(world, OracleConfig(range_max_m=range_m))
    return simulate(AIRCRAFT, mission, range_sensors=[sensor], clearance=world,
                    config=SimConfig(avoidance=AvoidanceConfig(method=method), **sim), rng=np.random.default_rng(0))


def pocket(depth_m=75.0, width_m=30.0, x_m=100.0):
    """A cul-de-sac of trunks open toward the start: narrower than a turn diameter (45.9 m), deeper
    than the arc fan's 4 s look-ahead (60 m), so a vehicle that enters it cannot turn out."""
    ys = np.arange(-width_m / 2, width_m / 2 + 1e-9, 1.5)
    xs = np.arange(x_m, x_m + depth_m + 1e-9, 1.5)
    pts = ([(x_m + depth_m, y) for y in ys] + [(x, -width_m / 2) for x in xs] + [(x, width_m / 2) for x in xs])
    return CylinderWorld(np.array(pts), 0.5)


def entered(result, depth_m=75.0, width_m=30.0, x_m=100.0):
    x, y = result.trajectory["x_m"], result.trajectory["y_m"]
    return bool(np.any((x > x_m + 5.0) & (x < x_m + depth_m) & (np.abs(y) < width_m / 2)))


def test_primitives_are_circles_of_radius_v2_over_g_tan_bank():
    for bank_deg in (15.0, 30.0, 45.0):
        bank = math.radians(bank_deg)
        t = np.linspace(0.0, 6.0, 50)
        x, y, psi = primitive_path(3.0, -2.0, 0.4, V, bank, t)
        radius = V**2 / (G0_MPS2 * math.tan(bank))
        cx, cy = 3.0 - radius * math.sin(0.4), -2.0 + radius * math.cos(0.4)
        assert np.allclose(np.hypot(x - cx, y - cy), radius, rtol=0, atol=1e-9)
        assert np.allclose(psi, 0.4 + G0_MPS2 * math.tan(bank) / V * t)
        # The compiled step gives the same states.
        for k in (7, 31, 49):
            assert np.allclose(_arc(3.0, -2.0, 0.4, V, bank, float(t[k])), (x[k], y[k], psi[k]), atol=1e-9)
    x, y, _ = primitive_path(0.0, 0.0, 0.0, V, 0.0, np.array([2.0]))
    assert (x[0], y[0]) == (30.0, 0.0)


def test_planner_banks_within_the_limit_and_plans_hold_only_its_banks():
    grid = OccupancyGrid((-200, -200, 200, 200), 0.5)
    wall = np.column_stack([np.full(40, 30.0), np.linspace(-10, 10, 40), np.full(40, 10.0)])
    grid.update(RangeScan(origin_w=(0.0, 0.0, 10.0), endpoints_w=wall, hit=np.ones(40, bool)))
    planner = RecedingHorizonPlanner(grid, max_bank_rad=MAX_BANK, collision_radius_m=1.05)
    assert np.allclose(planner.banks_rad, np.linspace(-MAX_BANK, MAX_BANK, 7))
    bank, overriding = planner.decide(0.0, 0.0, 0.0, V, 0.0, (300.0, 0.0), 10.0)
    assert overriding and abs(bank) <= MAX_BANK and bank != 0.0
    assert planner.maneuvers == 1 and planner.statistics()["searches"] == 1
    held = planner.plan[~np.isnan(planner.plan)]  # NaN: a primitive that follows the pursuit law
    assert set(np.round(held, 12)) <= set(np.round(planner.banks_rad, 12))
    # An empty map keeps the guidance.
    free = RecedingHorizonPlanner(OccupancyGrid((-200, -200, 200, 200), 0.5), max_bank_rad=MAX_BANK,
                                  collision_radius_m=1.05)
    assert free.decide(0.0, 0.0, 0.0, V, 0.2, (300.0, 0.0), 10.0) == (0.2, False)


def test_a_pocket_the_arc_fan_enters_is_not_entered_by_the_planner():
    world = pocket()
    fan = fly(world, "arc-fan")
    assert entered(fan) and fan.outcome == "collision"
    rh = fly(world)
    assert not entered(rh) and rh.outcome == "completed"


def test_the_oracle_flight_goes_through_a_gap_the_reference_calls_feasible():
    turn_r = V**2 / (G0_MPS2 * math.tan(MAX_BANK))
    ys = np.arange(-200.0, 200.0 + 1e-9, 1.5)
    edge = turn_r + 2.0 + 0.5  # a gap of a turn diameter plus 4 m between the trunk surfaces, at y = 40
    ys = np.concatenate([ys[np.abs(ys - 40.0) >= edge + 1.5], [40.0 - edge, 40.0 + edge]])
    world = CylinderWorld(np.column_stack([np.full(ys.size, 150.0), ys]), 0.5)
    ref = check_feasibility(world, EAST, airspeed_mps=V, max_bank_rad=MAX_BANK, collision_radius_m=1.05)
    assert ref.feasible == "true"
    run = fly(world, range_m=60.0)
    assert run.outcome == "completed"
    x, y = run.trajectory["x_m"], run.trajectory["y_m"]
    k = int(np.argmin(np.abs(x - 150.0)))
    assert abs(y[k] - 40.0) < edge


def test_the_distance_field_matches_brute_force_after_cells_appear_and_clear():
    grid = OccupancyGrid((-100, -100, 100, 100), 0.5)
    rng = np.random.default_rng(5)
    planner = RecedingHorizonPlanner(grid, max_bank_rad=MAX_BANK, collision_radius_m=1.05)
    for step in range(3):
        pts = rng.uniform(-40, 40, size=(60, 2))
        grid.update(RangeScan(origin_w=(0.0, 0.0, 10.0), endpoints_w=np.column_stack([pts, np.full(60, 10.0)]),
                              hit=np.ones(60, bool)))
        if step == 2:  # clear a stripe: beams through it carve free space
            ends = np.column_stack([np.full(200, 45.0), np.linspace(-45, 45, 200), np.full(200, 10.0)])
            for _ in range(6):
                grid.update(RangeScan(origin_w=(-45.0, 0.0, 10.0), endpoints_w=ends, hit=np.zeros(200, bool)))
        planner._sync(0.0, 0.0, 60.0)
        occ = grid.occupied_centers()
        fy, fx = np.meshgrid(np.arange(100, 300, 3), np.arange(100, 300, 3), indexing="ij")
        cx = grid.xmin_m + (fx + 0.5) * grid.resolution_m
        cy = grid.ymin_m + (fy + 0.5) * grid.resolution_m
        d = np.min(np.hypot(cx[..., None] - occ[:, 0], cy[..., None] - occ[:, 1]), axis=-1)
        got = planner._field[0, fy, fx].astype(float)
        near = d <= planner._stamp_r
        assert np.allclose(got[near], d[near], atol=1e-5)
        assert np.all(got[~near] > planner._stamp_r)
        # Lookups at arbitrary points give the exact distance to the nearest occupied cell centre.
        pts = rng.uniform(-45, 45, size=(3000, 2))
        exact = np.min(np.hypot(pts[:, None, 0] - occ[:, 0], pts[:, None, 1] - occ[:, 1]), axis=1)
        looked = np.array([_lookup(planner._field, grid.xmin_m, grid.ymin_m, grid.resolution_m, x, y) for x, y in pts])
        inside = exact <= planner._stamp_r - grid.resolution_m
        assert inside.sum() > 300 and np.allclose(looked[inside], exact[inside], atol=1e-9)


def test_the_same_seed_gives_the_same_flight():
    rng = np.random.default_rng(11)
    world = CylinderWorld(rng.uniform(-50, 450, size=(300, 2)) * [1, 0.4], 0.4)
    lidar = AnalyticLidar2D(world, noise_stddev_m=0.02)
    runs = [simulate(AIRCRAFT, EAST, range_sensors=[lidar], clearance=world, rng=np.random.default_rng(4))
            for _ in range(2)]
    for key in runs[0].trajectory:
        assert runs[0].trajectory[key].tobytes() == runs[1].trajectory[key].tobytes()
    assert runs[0].outcome == runs[1].outcome


def test_leaving_the_altitude_band_ends_the_run():
    world = CylinderWorld(np.zeros((0, 2)), 1.0)
    tight = Mission(waypoints_m=((400.0, 0.0, 10.0),), start_m=(0.0, 0.0, 10.0), start_heading_deg=0.0,
                    return_to_origin=False, altitude_band_m=(9.8, 10.2))
    # A steady 1.5 m/s updraft lifts the vehicle out of a +-0.2 m band before the altitude loop catches it.
    run = simulate(AIRCRAFT, tight, clearance=world, config=SimConfig(wind=WindConfig(steady_mps=(0.0, 0.0, 1.5))),
                   rng=np.random.default_rng(0))
    assert run.outcome == "altitude_violation" and run.trajectory["z_m"][-1] > 10.2
    assert simulate(AIRCRAFT, EAST, clearance=world, config=SimConfig(wind=WindConfig(steady_mps=(0.0, 0.0, 1.5))),
                    rng=np.random.default_rng(0)).outcome == "completed"
    assert np.allclose(EAST.altitude_bands_m(), [[7.0, 13.0]])
    with pytest.raises(InputError, match="outside altitude_band_m"):
        Mission(waypoints_m=((400.0, 0.0, 20.0),), start_m=(0.0, 0.0, 10.0), altitude_band_m=(5.0, 15.0))


@pytest.mark.parametrize("kwargs, match", [({"n_banks": 4}, "n_banks"), ({"depth": 5}, "depth"),
                                           ({"primitive_s": 0.0}, "primitive_s"), ({"escape_turn_deg": 400}, "escape")])
def test_bad_planner_config(kwargs, match):
    with pytest.raises(InputError, match=match):
        PlannerConfig(**kwargs)
    with pytest.raises(InputError, match="method"):
        AvoidanceConfig(method="magic")


def test_predicted_paths_start_at_the_vehicle_and_fly_the_horizon():
    from uasim.flightsim.avoidance import ArcAvoidance

    grid = OccupancyGrid((-100.0, -100.0, 100.0, 100.0), 0.5)
    arc = ArcAvoidance(grid, AvoidanceConfig(), max_bank_rad=0.5, collision_radius_m=1.0)
    path = arc.predicted_path_m(1.0, 2.0, 0.3, 15.0, 0.4)
    assert np.allclose(path[0], (1.0, 2.0))
    length = np.hypot(*np.diff(path, axis=0).T).sum()
    assert length == pytest.approx(15.0 * AvoidanceConfig().horizon_s, rel=0.01)
    planner = RecedingHorizonPlanner(grid, PlannerConfig(), max_bank_rad=0.5, collision_radius_m=1.0)
    planner.plan = np.array([0.3, np.nan, -0.3])  # a held bank, the pursuit law, the other bank
    path = planner.predicted_path_m(0.0, 0.0, 0.0, 15.0, 0.3, (100.0, 0.0))
    assert np.allclose(path[0], (0.0, 0.0))
    length = np.hypot(*np.diff(path, axis=0).T).sum()
    assert length == pytest.approx(15.0 * PlannerConfig().horizon_s, rel=0.01)
    # the first primitive is the arc of radius v^2 / (g tan 0.3) turning left (psi grows)
    assert path[5, 1] > 0.0
