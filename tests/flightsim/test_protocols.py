"""The world protocols, RangeScan validation, SensorLoad, and the analytic cylinder world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uasim.flightsim.protocols import ClearanceQuery, RangeScan, RangeSensor, SensorLoad
from uasim.flightsim.worlds import AnalyticLidar2D, CylinderWorld
from uasim.errors import InputError
from uasim.frames import world_from_body


def test_range_scan_normalises_and_exposes_hits():
    scan = RangeScan(origin_w=[1, 2, 3], endpoints_w=[[2, 2, 3], [1, 5, 3]], hit=[True, False])
    assert scan.origin_w.dtype == float and scan.origin_w.shape == (3,)
    np.testing.assert_array_equal(scan.hits_w, [[2.0, 2.0, 3.0]])
    empty = RangeScan(origin_w=(0, 0, 0), endpoints_w=np.zeros((0, 3)), hit=np.zeros(0, bool))
    assert empty.hits_w.shape == (0, 3)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"origin_w": [0, 0], "endpoints_w": np.zeros((1, 3)), "hit": [True]}, r"origin_w must have shape \(3,\)"),
        ({"origin_w": [0, 0, 0], "endpoints_w": np.zeros((2, 2)), "hit": [True, True]}, r"endpoints_w must have shape \(M, 3\)"),
        ({"origin_w": [0, 0, 0], "endpoints_w": np.zeros((2, 3)), "hit": [True]}, r"hit must have shape \(2,\)"),
    ],
)
def test_range_scan_rejects_bad_shapes(kwargs, match):
    with pytest.raises(InputError, match=match):
        RangeScan(**kwargs)


def test_sensor_load_validates():
    load = SensorLoad("camera", 0.1, 2.5, "camera")
    assert (load.mass_kg, load.power_w, load.type) == (0.1, 2.5, "camera")
    with pytest.raises(InputError, match=r"mass_kg must be >= 0, got -1"):
        SensorLoad("camera", -1, 2.5)
    with pytest.raises(InputError, match=r"power_w must be a number, got 'lots'"):
        SensorLoad("camera", 0.1, "lots")
    with pytest.raises(InputError, match="name must be a non-empty string"):
        SensorLoad("", 0.1, 1.0)


def test_analytic_world_implements_the_protocols():
    world = CylinderWorld([[10.0, 0.0]], [1.0])
    lidar = AnalyticLidar2D(world)
    assert isinstance(world, ClearanceQuery)
    assert isinstance(lidar, RangeSensor)
    assert not isinstance(object(), RangeSensor)
    assert not isinstance(object(), ClearanceQuery)


def test_clearance_closed_form():
    world = CylinderWorld([[10.0, 0.0], [0.0, 20.0]], [1.0, 2.0], height_m=30.0, ground_z_m=0.0)
    pts = np.array(
        [
            [0.0, 0.0, 50.0],  # above both tops: hypot(wall distance, height above top) vs ground 50
            [5.0, 0.0, 10.0],  # 4 m from the first wall, 10 m above ground
            [10.0, 0.0, 10.0],  # inside the first cylinder
            [0.0, 14.0, 3.0],  # 3 m above ground, 4 m from the second wall
            [0.0, 0.0, -1.0],  # below the ground
        ]
    )
    expected = [min(50.0, math.hypot(9.0, 20.0), math.hypot(18.0, 20.0)), 4.0, 0.0, 3.0, 0.0]
    np.testing.assert_allclose(world.clearance_m(pts), expected, atol=1e-12)


def test_clearance_is_exact_with_many_cylinders_of_varied_radius():
    rng = np.random.default_rng(7)
    centers = rng.uniform(-50, 50, (200, 2))
    radii = rng.uniform(0.1, 6.0, 200)  # wide spread: nearest axis is often not the nearest wall
    world = CylinderWorld(centers, radii, height_m=1e3)
    pts = np.column_stack([rng.uniform(-60, 60, (500, 2)), np.full(500, 500.0)])
    brute = np.min(np.linalg.norm(pts[:, None, :2] - centers[None], axis=2) - radii[None], axis=1)
    expected = np.minimum(np.maximum(brute, 0.0), 500.0)
    np.testing.assert_allclose(world.clearance_m(pts), expected, atol=1e-9)


def test_empty_world_clearance_is_height_above_ground():
    world = CylinderWorld(np.zeros((0, 2)), np.zeros(0), ground_z_m=2.0)
    np.testing.assert_allclose(world.clearance_m([[0, 0, 12.0], [5, 5, 1.0]]), [10.0, 0.0])


def test_lidar_ranges_match_closed_form_ray_circle_intersection():
    # Sensor at the origin, one cylinder of radius 1 centred 10 m east: range(theta) = 10 cos - sqrt(1 - 100 sin^2).
    world = CylinderWorld([[10.0, 0.0]], [1.0], height_m=200.0, ground_z_m=-100.0)
    lidar = AnalyticLidar2D(world, horizontal_resolution_deg=0.5, range_max_m=30.0)
    scan = lidar.sense(world_from_body(0.0, 0.0, 5.0, 0.0), 0.0, np.random.default_rng(0))
    az = lidar.azimuths_rad
    ranges = np.linalg.norm(scan.endpoints_w - scan.origin_w, axis=1)
    inside = 100.0 * np.sin(az) ** 2 <= 1.0
    inside &= np.cos(az) > 0
    expected = 10.0 * np.cos(az[inside]) - np.sqrt(1.0 - 100.0 * np.sin(az[inside]) ** 2)
    np.testing.assert_array_equal(scan.hit, inside)
    np.testing.assert_allclose(ranges[inside], expected, atol=1e-9)
    np.testing.assert_allclose(ranges[~inside], 30.0)
    assert lidar.n_beams == 720


def test_lidar_beams_follow_the_pose_and_see_the_ground_when_banked():
    world = CylinderWorld(np.zeros((0, 2)), np.zeros(0), ground_z_m=0.0)
    lidar = AnalyticLidar2D(world, horizontal_resolution_deg=90.0, range_max_m=30.0)
    # Banked 30 deg (positive bank: left wing down): the beam to the left (+90 deg) dips by 30 deg.
    pose = world_from_body(0.0, 0.0, 10.0, 0.0, 0.0, math.radians(30.0))
    scan = lidar.sense(pose, 0.0, np.random.default_rng(0))
    az = np.degrees(lidar.azimuths_rad)
    left = int(np.argmin(np.abs(az - 90.0)))
    assert scan.hit[left]
    np.testing.assert_allclose(scan.endpoints_w[left], [0.0, 10.0 / math.tan(math.radians(30.0)), 0.0], atol=1e-9)
    assert scan.hit.sum() == 1  # the right beam points up, fore and aft stay level


def test_lidar_noise_is_seeded_and_only_on_hits():
    world = CylinderWorld([[10.0, 0.0]], [2.0])
    lidar = AnalyticLidar2D(world, noise_stddev_m=0.05)
    pose = world_from_body(0.0, 0.0, 5.0, 0.0)
    a = lidar.sense(pose, 0.0, np.random.default_rng(3))
    b = lidar.sense(pose, 0.0, np.random.default_rng(3))
    c = lidar.sense(pose, 0.0, np.random.default_rng(4))
    np.testing.assert_array_equal(a.endpoints_w, b.endpoints_w)
    assert not np.array_equal(a.endpoints_w[a.hit], c.endpoints_w[c.hit])
    np.testing.assert_allclose(np.linalg.norm(a.endpoints_w[~a.hit] - a.origin_w, axis=1), 30.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"horizontal_resolution_deg": -1}, r"horizontal_resolution_deg must satisfy 0.0 < horizontal_resolution_deg"),
        ({"range_max_m": 0}, r"range_max_m must be > 0, got 0"),
        ({"rate_hz": -5}, r"rate_hz must be > 0, got -5"),
        ({"noise_stddev_m": -0.1}, r"noise_stddev_m must be >= 0, got -0.1"),
    ],
)
def test_lidar_rejects_bad_settings(kwargs, match):
    with pytest.raises(InputError, match=match):
        AnalyticLidar2D(CylinderWorld([[0, 0]], [1]), **kwargs)


def test_world_rejects_bad_input():
    with pytest.raises(InputError, match=r"centers_xy_m must have shape \(N, 2\)"):
        CylinderWorld([[0, 0, 0]], [1])
    with pytest.raises(InputError, match=r"radii_m must be > 0, got -1.0"):
        CylinderWorld([[0, 0]], [-1])
    with pytest.raises(InputError, match=r"height_m must be > 0, got 0"):
        CylinderWorld([[0, 0]], [1], height_m=0)


def test_lidar_pitched_down_hits_a_cylinder_top_and_side():
    world = CylinderWorld([[10.0, 0.0]], [3.0], height_m=30.0, ground_z_m=0.0)
    lidar = AnalyticLidar2D(world, horizontal_resolution_deg=90.0, range_max_m=30.0)
    fwd = int(np.argmin(np.abs(lidar.azimuths_rad)))
    # Nose down 45 deg from 40 m: the forward beam reaches z = 30 at x = 10, the middle of the top cap.
    cap = lidar.sense(world_from_body(0.0, 0.0, 40.0, 0.0, math.radians(-45.0)), 0.0, np.random.default_rng(0))
    np.testing.assert_allclose(cap.endpoints_w[fwd], [10.0, 0.0, 30.0], atol=1e-9)
    # Nose down 60 deg: it passes the top at x = 5.8 (short of the cap) and meets the wall x = 7.
    side = lidar.sense(world_from_body(0.0, 0.0, 40.0, 0.0, math.radians(-60.0)), 0.0, np.random.default_rng(0))
    np.testing.assert_allclose(side.endpoints_w[fwd], [7.0, 0.0, 40.0 - 14.0 * math.sin(math.radians(60.0))], atol=1e-9)


def test_compiled_lidar_cast_matches_the_numpy_reference_bit_for_bit():
    rng = np.random.default_rng(3)
    compared = hits = 0
    for _ in range(12):
        n = int(rng.integers(0, 300))  # an empty world too
        world = CylinderWorld(rng.uniform(-100, 100, (n, 2)), rng.uniform(0.3, 3.0, n), height_m=rng.uniform(5, 30))
        lidar = AnalyticLidar2D(world, horizontal_resolution_deg=float(rng.choice([0.5, 1.0, 7.0])),
                                range_max_m=float(rng.uniform(5.0, 60.0)))
        for _ in range(8):
            # Origins above the tops, inside the slab and below the ground; level, vertical and random beams.
            o = np.array([rng.uniform(-90, 90), rng.uniform(-90, 90), rng.uniform(-2.0, 35.0)])
            d = rng.normal(size=(120, 3))
            d[:40, 2] = 0.0
            d[40:50, :2] = 0.0
            d /= np.linalg.norm(d, axis=1)[:, None]
            t = lidar.cast(o, d)
            np.testing.assert_array_equal(t, lidar.cast_reference(o, d))
            # sense(): the reference's ranges, hits and end points (range limit on a miss).
            pose = world_from_body(*o, rng.uniform(-3, 3), rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5))
            s = lidar.sense(pose, 0.0, rng)
            dirs = lidar.directions_b @ pose[:3, :3].T
            t_ref = lidar.cast_reference(pose[:3, 3], dirs)
            hit = np.isfinite(t_ref)
            np.testing.assert_array_equal(s.hit, hit)
            np.testing.assert_array_equal(s.endpoints_w, pose[:3, 3] + dirs * np.where(hit, t_ref, lidar.range_max_m)[:, None])
            compared += 1
            hits += int(np.isfinite(t).sum())
    assert compared == 96 and hits > 500
