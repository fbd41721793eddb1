"""LIDAR model: exact geometry with realism off, realism statistics, labels, motion, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from uasim.scenes.lidar import Lidar, LidarConfig, LidarRangeSensor, subray_offsets
from uasim.scenes.materials import Material
from uasim.scenes.raycast import Scene, SceneMesh
from uasim.scenes.sensors import load_sensor
from uasim.config import from_mapping
from uasim.errors import InputError
from uasim.frames import world_from_body

WALL = Material("wall", (0.5, 0.5, 0.5), 0.6)
TRUNK = Material("trunk", (0.3, 0.2, 0.1), 0.4)
ROOM_LO, ROOM_HI = np.array([-6.0, -4.0, -1.0]), np.array([10.0, 5.0, 3.0])


def box_mesh(lo, hi, instance_id, class_name="building", material=WALL) -> SceneMesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    box = trimesh.creation.box(extents=hi - lo)
    box.apply_translation((lo + hi) / 2)
    return SceneMesh(box.vertices, box.faces, instance_id, class_name, material)


def cylinder_mesh(center_xy, radius, z0, z1, instance_id, sections=1024) -> SceneMesh:
    cyl = trimesh.creation.cylinder(radius=radius, height=z1 - z0, sections=sections)
    cyl.apply_translation((center_xy[0], center_xy[1], (z0 + z1) / 2))
    return SceneMesh(cyl.vertices, cyl.faces, instance_id, "tree", TRUNK)


@pytest.fixture(scope="module")
def room() -> Scene:
    return Scene.from_meshes([box_mesh(ROOM_LO, ROOM_HI, 7)])


def box_exit_m(origin, dirs, lo, hi) -> np.ndarray:
    """Closed form: distance from a point inside an axis-aligned box to its boundary along unit dirs."""
    with np.errstate(divide="ignore"):
        t = np.where(dirs > 0, (hi - origin) / dirs, np.where(dirs < 0, (lo - origin) / dirs, np.inf))
    return t.min(axis=1)


def ideal(**kw) -> LidarConfig:
    """A LIDAR with every realism feature off."""
    base = dict(name="ideal", noise_stddev_m=0.0, dropout_rate=0.0, beam_divergence_mrad=0.0, range_max_m=100.0)
    return LidarConfig(**{**base, **kw})


def pose(x=0.0, y=0.0, z=0.0, yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0) -> np.ndarray:
    return world_from_body(x, y, z, np.radians(yaw_deg), np.radians(pitch_deg), np.radians(roll_deg))


RNG = np.random.default_rng


# ---------------------------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("horizontal_resolution_deg", 0, "horizontal_resolution_deg must be > 0, got 0"),
        ("horizontal_resolution_deg", -1, "horizontal_resolution_deg must be > 0, got -1"),
        ("horizontal_fov_deg", 400, "horizontal_fov_deg must satisfy"),
        ("rate_hz", 0, "rate_hz must be > 0"),
        ("dropout_rate", 1.0, "dropout_rate must satisfy 0.0 <= dropout_rate < 1.0"),
        ("noise_stddev_m", -0.1, "noise_stddev_m must be >= 0"),
        ("subrays", 8, "subrays must be one of 1, 7, 19, 37, 61, 91, .*, 331, got 8"),
        ("returns", "second", "unknown returns 'second'; choose one of: first, last, strongest, all"),
        ("pattern", "zigzag", "unknown pattern 'zigzag'"),
        ("range_min_m", 200.0, r"range_min_m must be < range_max_m \(30.0\), got 200.0"),
        ("channels", 0, "channels must be in 1..4096, got 0"),
        ("mount_xyz_m", (0, 0), "mount_xyz_m must be 3 numbers"),
        ("name", "a/b", "sensor name must be letters"),
        ("channels_deg", (0.0, 95.0), r"channels_deg\[1\] must satisfy -90.0 <= channels_deg\[1\] <= 90.0"),
    ],
)
def test_bad_field_is_named(field, value, message):
    with pytest.raises(InputError, match=message):
        LidarConfig(**{field: value})


def test_unknown_key_named_by_from_mapping():
    with pytest.raises(InputError, match="unknown key 'horizontal_res' in test.toml"):
        from_mapping(LidarConfig, {"type": "lidar", "horizontal_res": 1.0}, source="test.toml")


def test_single_channel_with_a_vertical_span_is_rejected():
    with pytest.raises(InputError, match="spans an angle but channels = 1"):
        LidarConfig(vertical_fov_deg=(-10.0, 10.0), channels=1)


def test_rosette_fov_must_be_a_cone():
    with pytest.raises(InputError, match="horizontal_fov_deg must satisfy 0.0 < horizontal_fov_deg < 180.0"):
        LidarConfig(pattern="rosette", horizontal_fov_deg=360.0)


# ---------------------------------------------------------------------------------------------- pattern


@pytest.mark.parametrize(("res_deg", "count"), [(1.0, 360), (5.0, 72), (0.25, 1440)])
def test_360_degree_azimuths_are_exact_multiples(res_deg, count):
    dirs, t, ring = Lidar(ideal(horizontal_resolution_deg=res_deg)).pattern()
    assert dirs.shape == (count, 3)
    az_deg = np.degrees(np.arctan2(dirs[:, 1], dirs[:, 0])) % 360.0
    np.testing.assert_allclose(az_deg, np.arange(count) * res_deg, atol=1e-9)
    np.testing.assert_allclose(dirs[:, 2], 0.0, atol=1e-15)
    np.testing.assert_allclose(t, np.arange(count) * res_deg / 360.0 / 10.0, rtol=1e-12)
    assert set(ring.tolist()) == {0}


def test_partial_fov_spans_both_ends_like_the_hokuyo():
    cfg = load_sensor("hokuyo-utm-30lx")
    dirs, t, _ = Lidar(cfg).pattern()
    # Hokuyo UTM-30LX specification: 270 deg in 0.25 deg steps = 1081 steps, 25 ms per turn.
    assert len(dirs) == 1081
    az = np.degrees(np.arctan2(dirs[:, 1], dirs[:, 0]))
    np.testing.assert_allclose(az, -135.0 + 0.25 * np.arange(1081), atol=1e-9)
    assert t[-1] == pytest.approx(270.0 / 360.0 * 0.025)


def test_channels_elevations_and_rings():
    cfg = ideal(vertical_fov_deg=(-15.0, 15.0), channels=16, horizontal_resolution_deg=0.2)
    dirs, t, ring = Lidar(cfg).pattern()
    assert len(dirs) == 16 * 1800  # VLP-16 at 10 Hz: 1800 azimuths per turn, 16 lasers
    el = np.degrees(np.arcsin(dirs[:, 2]))
    np.testing.assert_allclose(el, -15.0 + 2.0 * ring, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-12)
    # all channels of one azimuth fire together
    assert np.all(t.reshape(1800, 16) == t.reshape(1800, 16)[:, :1])


def test_explicit_channel_list():
    cfg = ideal(channels_deg=(-3.0, 7.5, 0.0), horizontal_resolution_deg=90.0)
    dirs, _, ring = Lidar(cfg).pattern()
    np.testing.assert_allclose(np.degrees(np.arcsin(dirs[:, 2])), np.array([-3.0, 7.5, 0.0])[ring], atol=1e-9)


def test_subray_layout():
    for count in (7, 19, 37):
        alpha, beta, energy = subray_offsets(4.0, count)
        assert len(alpha) == count
        assert energy.sum() == pytest.approx(1.0)
        assert alpha.max() == pytest.approx(2e-3)  # the 1/e^2 half angle of a 4 mrad beam
        rings = {7: 1, 19: 2, 37: 3}[count]
        assert alpha[0] == 0.0
        # Gaussian profile exp(-2 (alpha / w)^2) times ring-cell area (pi/3 vs pi/4 for the centre disc)
        np.testing.assert_allclose(energy[1] / energy[0], (4.0 / 3.0) * np.exp(-2.0 / rings**2), rtol=1e-12)
    alpha, _, energy = subray_offsets(0.0, 19)
    assert alpha.tolist() == [0.0] and energy.tolist() == [1.0]


def test_pattern_is_cached():
    lidar = Lidar(ideal())
    assert lidar.pattern()[0] is lidar.pattern()[0]


# ---------------------------------------------------------------------------------------------- exact geometry


@pytest.mark.parametrize(("preset", "count"), [("generic-2d", 360), ("generic-2d-5deg", 72)])
def test_closed_room_one_point_per_beam_at_exact_range(room, preset, count):
    cfg = load_sensor(preset)
    origin = np.array([1.3, -0.7, 0.4])
    cloud = Lidar(cfg).scan(room, pose(*origin, yaw_deg=17.0), rng=RNG(0))
    assert len(cloud) == count
    dirs = cloud.xyz - origin
    r = np.linalg.norm(dirs, axis=1)
    expected = box_exit_m(origin, dirs / r[:, None], ROOM_LO, ROOM_HI)
    np.testing.assert_allclose(r, expected, atol=1e-3)
    np.testing.assert_allclose(cloud.range_m, expected, atol=1e-3)
    # beam directions: yaw 17 deg plus exact multiples of the resolution
    az = np.degrees(np.arctan2(dirs[:, 1], dirs[:, 0])) - 17.0
    step = 360.0 / count
    np.testing.assert_allclose((az + 360.0) % 360.0, np.arange(count) * step, atol=1e-4)
    assert np.all(cloud.instance_id == 7) and cloud.class_names == ("building",)
    assert np.all(cloud.return_number == 1) and np.all(cloud.num_returns == 1)


def test_ranges_to_a_plane(room):
    cfg = ideal(vertical_fov_deg=(-15.0, 15.0), channels=16, horizontal_resolution_deg=10.0)
    origin = np.array([0.5, 0.2, -0.4])  # 0.6 m above the floor at z = -1
    cloud = Lidar(cfg).scan(room, pose(*origin), rng=RNG(0))
    el_deg = -15.0 + 2.0 * cloud.ring
    down = el_deg < 0
    floor_hits = down & (cloud.z < -0.999)
    assert floor_hits.sum() > 100
    np.testing.assert_allclose(cloud.range_m[floor_hits], 0.6 / np.sin(np.radians(-el_deg[floor_hits])), atol=1e-3)
    np.testing.assert_allclose(cloud.z[floor_hits], -1.0, atol=1e-3)


def test_ranges_to_a_cylinder():
    center, radius = np.array([6.0, 1.0]), 0.5
    scene = Scene.from_meshes([cylinder_mesh(center, radius, -2.0, 2.0, 42)])
    cfg = ideal(horizontal_resolution_deg=0.1, horizontal_fov_deg=30.0)
    cloud = Lidar(cfg).scan(scene, pose(0.0, 0.0, 0.0, yaw_deg=np.degrees(np.arctan2(1.0, 6.0))), rng=RNG(0))
    d = cloud.xyz[:, :2] / np.linalg.norm(cloud.xyz[:, :2], axis=1, keepdims=True)
    b = d @ -center
    t_expected = -b - np.sqrt(b**2 - (center @ center - radius**2))  # ray-circle intersection
    assert len(cloud) > 30
    np.testing.assert_allclose(cloud.range_m, t_expected, atol=1e-3)
    assert np.all(cloud.instance_id == 42)


def test_mount_pose_is_applied(room):
    origin = np.array([0.0, 0.0, 0.0])
    # yawed 90 deg: beam 0 points along body +y, to the wall at y = 5
    cloud = Lidar(ideal(mount_rpy_deg=(0.0, 0.0, 90.0))).scan(room, pose(*origin), rng=RNG(0))
    first = cloud.t_s == 0
    np.testing.assert_allclose(cloud.xyz[first], [[0.0, 5.0, 0.0]], atol=1e-3)
    # pitched -90 deg (looking down) and raised 0.5 m: beam 0 points down to the floor at z = -1
    cloud = Lidar(ideal(mount_rpy_deg=(0.0, -90.0, 0.0), mount_xyz_m=(0.0, 0.0, 0.5))).scan(room, pose(*origin), rng=RNG(0))
    first = cloud.t_s == 0
    np.testing.assert_allclose(cloud.xyz[first], [[0.0, 0.0, -1.0]], atol=1e-3)
    assert cloud.range_m[first] == pytest.approx(1.5, abs=1e-3)
    # general mount: the same as an unmounted LIDAR at world_from_body @ body_from_sensor
    cfg = ideal(mount_xyz_m=(0.3, -0.2, 0.1), mount_rpy_deg=(10.0, -20.0, 30.0), channels=4, vertical_fov_deg=(-9.0, 9.0),
                horizontal_resolution_deg=5.0)
    w = pose(1.0, 0.5, 0.2, yaw_deg=40.0, pitch_deg=5.0, roll_deg=-3.0)
    mounted = Lidar(cfg).scan(room, w, rng=RNG(0))
    plain = Lidar(dataclasses.replace(cfg, mount_xyz_m=(0, 0, 0), mount_rpy_deg=(0, 0, 0))).scan(
        room, w @ cfg.body_from_sensor(), rng=RNG(0))
    np.testing.assert_allclose(mounted.xyz, plain.xyz, atol=1e-9)


def test_sensor_frame_output(room):
    cfg = ideal(horizontal_resolution_deg=5.0, mount_rpy_deg=(0.0, 0.0, 30.0))
    w = pose(1.0, 2.0, 0.5, yaw_deg=25.0)
    world = Lidar(cfg).scan(room, w, rng=RNG(0))
    sensor = Lidar(cfg).scan(room, w, rng=RNG(0), frame="sensor")
    w_s = w @ cfg.body_from_sensor()
    np.testing.assert_allclose(sensor.xyz @ w_s[:3, :3].T + w_s[:3, 3], world.xyz, atol=1e-9)
    assert sensor.frame == "sensor" and world.frame == "world"


def test_labels_are_the_object_hit():
    boxes = {11: ([3.0, -1.0, -1.0], [4.0, 1.0, 1.0]), 12: ([-1.0, 3.0, -1.0], [1.0, 4.0, 1.0]),
             13: ([-5.0, -1.0, -1.0], [-4.0, 1.0, 1.0])}
    meshes = [box_mesh(lo, hi, i, "crate") for i, (lo, hi) in boxes.items()]
    meshes.append(cylinder_mesh((0.0, -3.0), 0.4, -1.0, 1.0, 99))
    scene = Scene.from_meshes(meshes)
    cloud = Lidar(ideal(horizontal_resolution_deg=0.5)).scan(scene, np.eye(4), rng=RNG(0))
    assert set(cloud.instance_id.tolist()) == {11, 12, 13, 99}
    for i, (lo, hi) in boxes.items():
        sel = cloud.instance_id == i
        assert np.all((cloud.xyz[sel] >= np.array(lo) - 1e-3) & (cloud.xyz[sel] <= np.array(hi) + 1e-3))
    trunk = cloud.instance_id == 99
    np.testing.assert_allclose(np.hypot(cloud.x[trunk], cloud.y[trunk] + 3.0), 0.4, atol=2e-3)
    assert set(cloud.class_name[trunk]) == {"tree"} and set(cloud.class_name[~trunk]) == {"crate"}


def test_range_window(room):
    near = Lidar(ideal(range_min_m=5.5)).scan(room, np.eye(4), rng=RNG(0))
    assert len(near) > 0 and near.range_m.min() >= 5.5
    far = Lidar(ideal(range_max_m=5.0)).scan(room, np.eye(4), rng=RNG(0))
    expected = box_exit_m(np.zeros(3), Lidar(ideal()).pattern()[0], ROOM_LO, ROOM_HI)
    assert len(far) == int((expected <= 5.0).sum())


def test_nothing_in_view_gives_typed_empty_cloud(room):
    scene = Scene.from_meshes([box_mesh([50, 50, 50], [51, 51, 51], 1)])
    cloud = Lidar(ideal(range_max_m=10.0)).scan(scene, np.eye(4), rng=RNG(0))
    assert len(cloud) == 0 and cloud.xyz.shape == (0, 3) and cloud.instance_id.dtype == np.int64


# ---------------------------------------------------------------------------------------------- intensity


def test_intensity_is_lambertian_with_range_normalisation():
    # A wall x = d facing the sensor: incidence angle = azimuth; reflectance 0.6.
    for d_m, gain in ((4.0, 1.0), (20.0, (10.0 / 20.0) ** 2)):
        scene = Scene.from_meshes([box_mesh([d_m, -50.0, -5.0], [d_m + 1.0, 50.0, 5.0], 1)])
        cfg = ideal(horizontal_fov_deg=90.0, horizontal_resolution_deg=5.0, intensity_reference_range_m=10.0)
        cloud = Lidar(cfg).scan(scene, np.eye(4), rng=RNG(0))
        cos_inc = cloud.x / cloud.range_m
        r_gain = np.minimum(1.0, (10.0 / cloud.range_m) ** 2)
        np.testing.assert_allclose(cloud.intensity, 0.6 * cos_inc * r_gain, rtol=1e-4)
        assert cloud.intensity[np.argmin(np.abs(cloud.y))] == pytest.approx(0.6 * gain, rel=1e-5)


def test_weak_returns_are_lost():
    scene = Scene.from_meshes([box_mesh([20.0, -50.0, -5.0], [21.0, 50.0, 5.0], 1)])
    cfg = ideal(horizontal_fov_deg=120.0, horizontal_resolution_deg=1.0, min_return_intensity=0.1)
    full = Lidar(dataclasses.replace(cfg, min_return_intensity=0.0)).scan(scene, np.eye(4), rng=RNG(0))
    kept = Lidar(cfg).scan(scene, np.eye(4), rng=RNG(0))
    assert 0 < len(kept) < len(full)
    assert np.all(kept.intensity >= 0.1)
    assert np.array_equal(np.sort(kept.t_s), np.sort(full.t_s[full.intensity >= 0.1]))


# ---------------------------------------------------------------------------------------------- realism statistics


def test_range_noise_has_the_configured_std(room):
    sigma = 0.05
    cfg = ideal(channels=8, vertical_fov_deg=(-20.0, 20.0), horizontal_resolution_deg=0.5, noise_stddev_m=sigma)
    origin = np.array([0.5, 0.5, 0.5])
    cloud = Lidar(cfg).scan(room, pose(*origin), rng=RNG(3))
    dirs, _, _ = Lidar(cfg).pattern()
    truth = box_exit_m(origin, dirs, ROOM_LO, ROOM_HI)  # every beam hits (closed room)
    assert len(cloud) == len(dirs)
    err = cloud.range_m - truth  # points keep the pattern's beam order
    n = len(err)
    assert abs(err.mean()) < 4 * sigma / np.sqrt(n)
    assert abs(err.std() / sigma - 1.0) < 4 / np.sqrt(2 * n)
    # the point moves along its beam by the noise
    np.testing.assert_allclose(np.linalg.norm(cloud.xyz - origin, axis=1), cloud.range_m, atol=1e-5)


def test_dropout_rate_as_configured(room):
    rate = 0.2
    cfg = ideal(channels=8, vertical_fov_deg=(-20.0, 20.0), horizontal_resolution_deg=0.5, dropout_rate=rate)
    n = Lidar(cfg).config.beams_per_scan
    kept = len(Lidar(cfg).scan(room, np.eye(4), rng=RNG(5)))
    lost = 1.0 - kept / n
    assert abs(lost - rate) < 4 * np.sqrt(rate * (1 - rate) / n)


def test_divergence_gives_two_returns_at_a_trunk_edge():
    # A trunk of radius 0.3 m at 8 m in front of a wall at 15 m; beams sweep across its edge.
    center, radius = np.array([8.0, 0.0]), 0.3
    scene = Scene.from_meshes([cylinder_mesh(center, radius, -3.0, 3.0, 5),
                               box_mesh([15.0, -20.0, -3.0], [16.0, 20.0, 3.0], 6, "building")])
    edge_deg = np.degrees(np.arcsin(radius / 8.0))
    cfg = ideal(horizontal_fov_deg=2.0, horizontal_resolution_deg=0.01, beam_divergence_mrad=10.0, subrays=19,
                returns="all", max_returns=4, pulse_length_ns=3.0,
                mount_rpy_deg=(0.0, 0.0, edge_deg))
    cloud = Lidar(cfg).scan(scene, np.eye(4), rng=RNG(0))
    two = cloud.num_returns == 2
    assert two.any()
    first = two & (cloud.return_number == 1)
    second = two & (cloud.return_number == 2)
    assert set(cloud.instance_id[first].tolist()) == {5} and set(cloud.instance_id[second].tolist()) == {6}
    assert np.all(cloud.range_m[first] < 9.0) and np.all(cloud.range_m[second] > 14.9)
    # the pulse energy splits between the echoes: together at most what the wall alone returns
    assert np.all(cloud.intensity[first] + cloud.intensity[second] <= 0.6 * (10.0 / 15.0) ** 2 + 1e-6)
    # single-return modes keep one echo of each such pulse, numbered 1 of 1: what the output holds
    split = set(zip(cloud.t_s[first].tolist(), cloud.ring[first].tolist()))
    for mode, inst in (("first", 5), ("last", 6)):
        one = Lidar(dataclasses.replace(cfg, returns=mode)).scan(scene, np.eye(4), rng=RNG(0))
        sel = np.array([(t, r) in split for t, r in zip(one.t_s.tolist(), one.ring.tolist())])
        assert sel.sum() == len(split) and set(one.instance_id[sel].tolist()) == {inst}
        assert np.all(one.return_number == 1) and np.all(one.num_returns == 1)
    strong = Lidar(dataclasses.replace(cfg, returns="strongest")).scan(scene, np.eye(4), rng=RNG(0))
    assert len(strong) == len(cloud) - second.sum()
    assert np.all(strong.return_number == 1) and np.all(strong.num_returns == 1)


def test_divergence_on_a_flat_wall_is_one_echo_at_the_true_range():
    scene = Scene.from_meshes([box_mesh([10.0, -5.0, -5.0], [11.0, 5.0, 5.0], 1)])
    cfg = ideal(horizontal_fov_deg=10.0, horizontal_resolution_deg=1.0, beam_divergence_mrad=3.0, subrays=19)
    cloud = Lidar(cfg).scan(scene, np.eye(4), rng=RNG(0))
    assert len(cloud) == 11 and np.all(cloud.num_returns == 1)
    np.testing.assert_allclose(cloud.x, 10.0, atol=1e-3)
    # energy-weighted intensity of the footprint: ~ rho cos(az) min(1, (10 m / r)^2) (sub-ray tilts
    # change cos and r by < 1e-5)
    expected = 0.6 * cloud.x / cloud.range_m * np.minimum(1.0, (10.0 / cloud.range_m) ** 2)
    np.testing.assert_allclose(cloud.intensity, expected, rtol=1e-4)


# ---------------------------------------------------------------------------------------------- motion


def test_motion_distortion_uses_the_pose_at_each_firing_time(room):
    cfg = ideal(horizontal_resolution_deg=5.0, rate_hz=5.0, channels=3, vertical_fov_deg=(-10.0, 10.0))

    def moving(t):  # 4 m/s east while turning at 90 deg/s
        return world_from_body(-2.0 + 4.0 * t, 0.5, 0.2, np.radians(90.0) * t)

    lidar = Lidar(cfg)
    cloud = lidar.scan(room, moving, t0_s=0.1, rng=RNG(0))
    static0 = lidar.scan(room, moving(0.1), t0_s=0.1, rng=RNG(0))
    assert len(cloud) == len(static0) == cfg.beams_per_scan
    assert np.abs(cloud.xyz - static0.xyz).max() > 0.5  # the distortion is real
    for i in np.linspace(0, len(cloud) - 1, 7).astype(int):
        at = lidar.scan(room, moving(0.1 + cloud.t_s[i]), t0_s=0.1, rng=RNG(0))
        j = np.flatnonzero((at.t_s == cloud.t_s[i]) & (at.ring == cloud.ring[i]))
        np.testing.assert_allclose(cloud.xyz[i], at.xyz[j[0]], atol=1e-9)


def test_moving_scan_with_divergence_is_each_columns_fixed_pose_scan(room):
    """Every point of a scan along a moving, rolling pose (7 sub-rays, echoes) is the point the same
    pulse gives in a scan held at that column's pose."""
    cfg = dataclasses.replace(ideal(horizontal_resolution_deg=10.0, rate_hz=5.0, channels=4,
                                    vertical_fov_deg=(-12.0, 12.0)), beam_divergence_mrad=3.0, subrays=7)

    def moving(t):
        return world_from_body(-2.0 + 3.0 * t, 0.5 - 1.0 * t, 0.2 + 0.5 * t, np.radians(60.0) * t,
                               np.radians(5.0) * t, np.radians(20.0) * t)

    lidar = Lidar(cfg)
    cloud = lidar.scan(room, moving, t0_s=0.05, rng=RNG(0))
    assert len(cloud) >= cfg.beams_per_scan
    for t in np.unique(cloud.t_s):
        held = lidar.scan(room, moving(0.05 + t), t0_s=0.05, rng=RNG(0))
        here, there = cloud.t_s == t, held.t_s == t
        np.testing.assert_array_equal(cloud.ring[here], held.ring[there])
        np.testing.assert_allclose(cloud.xyz[here], held.xyz[there], atol=1e-6)
        np.testing.assert_allclose(cloud.intensity[here], held.intensity[there], rtol=1e-5)


def test_scalar_only_pose_function_is_called_per_time(room):
    calls = []

    def scalar_only(t):
        calls.append(t)
        x = float(t)  # fails for arrays of more than one time
        return world_from_body(x, 0.0, 0.0, 0.0)

    cfg = ideal(horizontal_resolution_deg=30.0)
    cloud = Lidar(cfg).scan(room, scalar_only, rng=RNG(0))
    assert len(cloud) == 12 and len(calls) >= 12
    with pytest.raises(InputError, match=r"pose function must return finite \(4, 4\) matrices"):
        Lidar(cfg).scan(room, lambda t: np.eye(3), rng=RNG(0))


# ---------------------------------------------------------------------------------------------- rosette


def test_rosette_fills_its_cone_and_accumulates_coverage(room):
    cfg = load_sensor("livox-mid40")
    lidar = Lidar(cfg)
    dirs, t, _ = lidar.pattern()
    assert len(dirs) == 10_000  # 100,000 points/s at 10 Hz (Livox Mid-40 specification)
    off_axis_deg = np.degrees(np.arccos(np.clip(dirs[:, 0], -1, 1)))
    assert off_axis_deg.max() <= 38.4 / 2 + 1e-9 and off_axis_deg.max() > 38.4 / 2 - 0.5
    np.testing.assert_allclose(np.diff(t), 1e-5)
    # successive scans continue the curve: coverage of a 0.5-deg grid grows with integration time
    seen, counts = set(), []
    for k in range(4):
        d, _, _ = lidar.pattern(t0_s=0.1 * k)
        cells = np.floor(np.degrees(np.arctan2(d[:, 1:], d[:, :1])) / 0.5).astype(int)
        seen |= set(map(tuple, cells))
        counts.append(len(seen))
    assert counts[0] < counts[1] < counts[2] < counts[3]


# ---------------------------------------------------------------------------------------------- range sensor, determinism


def test_range_sensor_protocol(room):
    scene = Scene.from_meshes([box_mesh([3.0, -10.0, -1.0], [4.0, 10.0, 1.0], 1)])  # a wall east only
    cfg = dataclasses.replace(load_sensor("generic-2d"), name="scanner")
    sensor = LidarRangeSensor(scene, cfg)
    protocols = pytest.importorskip("uasim.flightsim.protocols")
    assert isinstance(sensor, protocols.RangeSensor)
    assert (sensor.name, sensor.mass_kg, sensor.power_w, sensor.range_max_m, sensor.rate_hz) == (
        "scanner", cfg.mass_kg, cfg.power_w, 30.0, 10.0)
    w = pose(0.0, 0.0, 0.0, yaw_deg=0.0)
    scan = sensor.sense(w, 0.0, RNG(0))
    assert scan.endpoints_w.shape == (360, 3) and scan.hit.shape == (360,)
    np.testing.assert_allclose(scan.origin_w, 0.0)
    np.testing.assert_allclose(scan.endpoints_w[scan.hit][:, 0], 3.0, atol=1e-3)
    miss = scan.endpoints_w[~scan.hit]
    np.testing.assert_allclose(np.linalg.norm(miss, axis=1), 30.0, atol=1e-9)
    assert scan.hit.sum() == len(Lidar(cfg).scan(scene, w, rng=RNG(0)))


def test_same_seed_same_bytes_whatever_the_thread_count():
    scene = Scene.from_meshes([box_mesh(ROOM_LO, ROOM_HI, 7), cylinder_mesh((3.0, 1.0), 0.3, -1.0, 3.0, 8, 64)])
    cfg = dataclasses.replace(load_sensor("velodyne-vlp16"), horizontal_resolution_deg=2.0, dropout_rate=0.1)
    runs = []
    for nthreads in (0, 1, 0):
        scene.nthreads = nthreads
        runs.append(Lidar(cfg).scan(scene, pose(0.2, 0.1, 0.3, yaw_deg=10.0), rng=RNG(42)).to_records().tobytes())
    scene.nthreads = 0
    assert runs[0] == runs[1] == runs[2]
    other = Lidar(cfg).scan(scene, pose(0.2, 0.1, 0.3, yaw_deg=10.0), rng=RNG(43)).to_records().tobytes()
    assert other != runs[0]


def test_bad_scan_arguments(room):
    lidar = Lidar(ideal())
    with pytest.raises(InputError, match="rng must be a numpy.random.Generator"):
        lidar.scan(room, np.eye(4), rng=0)
    with pytest.raises(InputError, match=r"world_from_body must be a finite \(4, 4\) matrix, got shape \(3, 3\)"):
        lidar.scan(room, np.eye(3), rng=RNG(0))
    with pytest.raises(InputError, match="unknown frame 'body'"):
        lidar.scan(room, np.eye(4), rng=RNG(0), frame="body")


# ---------------------------------------------------------------------------------------------- forest labels


@pytest.fixture(scope="module")
def small_forest(tmp_path_factory):
    forestgen = pytest.importorskip("uasim.forestgen")
    from uasim.scenes.loading import load_scene

    forest = forestgen.generate_forest(forestgen.ForestConfig(size_m=(60.0, 60.0), density_per_m2=0.01, seed=3))
    path = forestgen.write_usd(forest, tmp_path_factory.mktemp("forest") / "forest.usdc")
    return load_scene(path)


def test_each_point_carries_the_id_of_the_tree_it_hit(small_forest):
    scene = small_forest
    table = scene.tree_table
    cfg = ideal(channels=16, vertical_fov_deg=(-15.0, 15.0), horizontal_resolution_deg=1.0, range_max_m=60.0)
    cloud = Lidar(cfg).scan(scene, pose(0.0, 0.0, 2.0), rng=RNG(0))
    names = cloud.class_name
    trees = names == "tree"
    assert trees.sum() > 100 and (names == "ground").sum() > 100
    row = {int(i): k for k, i in enumerate(table.id)}
    k = np.array([row[int(i)] for i in cloud.instance_id[trees]])
    horizontal = np.hypot(cloud.x[trees] - table.x_m[k], cloud.y[trees] - table.y_m[k])
    reach = np.maximum(table.crown_radius_m[k], table.trunk_radius_m[k])
    assert np.all(horizontal <= reach * 1.05 + 0.05)  # on that tree, not a neighbour
    assert np.all((cloud.z[trees] >= table.base_z_m[k] - 0.05) & (cloud.z[trees] <= table.base_z_m[k] + table.height_m[k] + 0.05))
    np.testing.assert_allclose(cloud.z[names == "ground"], 0.0, atol=1e-3)  # flat terrain at z = 0


# ---- memory ---------------------------------------------------------------------------------------
def test_a_scan_that_cannot_fit_is_counted_and_refused_before_any_allocation(monkeypatch, room):
    import tracemalloc

    from uasim import memory

    monkeypatch.setattr(memory, "available_bytes", lambda: 18 * 2**30)
    tracemalloc.start()
    cfg = LidarConfig(channels=16, vertical_fov_deg=(-15.0, 15.0), horizontal_resolution_deg=1e-7)
    assert cfg.beams_per_scan == 16 * 3_600_000_000 and cfg.rays_per_scan == cfg.beams_per_scan
    message = (r"^lidar 'lidar': a scan needs about 16 TiB \(5\.8e10 rays\), more than the 18 GiB this machine has "
               r"available; raise horizontal_resolution_deg or lower channels$")
    with pytest.raises(InputError, match=message):
        cfg.check_memory()
    with pytest.raises(InputError, match=message):
        Lidar(cfg)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 10e6  # counted, not built (building the azimuths took 27 GiB)
    diverging = dataclasses.replace(cfg, beam_divergence_mrad=3.0, subrays=7)
    assert diverging.rays_per_scan == 7 * diverging.beams_per_scan
    with pytest.raises(InputError, match=r"\(4e11 rays\).*; raise horizontal_resolution_deg, or lower channels or subrays$"):
        diverging.check_memory()
    rosette = LidarConfig(pattern="rosette", horizontal_fov_deg=38.4, points_per_s=1e12, rate_hz=1.0)
    with pytest.raises(InputError, match=r"\(1e12 rays\).*; lower points_per_s or raise rate_hz$"):
        Lidar(rosette)
    small = LidarConfig(horizontal_resolution_deg=1.0)
    assert small.check_memory() == pytest.approx(360 * (130.0 + 170.0))
    assert len(Lidar(small).scan(room, np.eye(4), rng=np.random.default_rng(0))) == 360


def test_absurd_resolutions_are_named():
    with pytest.raises(InputError, match=r"horizontal_resolution_deg 1e-300 gives 3\.6e\+302 azimuths per scan; at most"):
        LidarConfig(horizontal_resolution_deg=1e-300)
