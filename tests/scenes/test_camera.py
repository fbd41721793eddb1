"""Camera model: exact depth, OpenCV-consistent rays and projection, labels, noise, config errors."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from uasim.scenes._reference import reference_cast
from uasim.scenes.camera import CameraConfig, optical_rays, render_frame
from uasim.scenes.materials import Material
from uasim.scenes.raycast import Scene, SceneMesh
from uasim.config import from_mapping
from uasim.errors import InputError
from uasim.frames import world_from_body

GREY = Material("concrete", (0.5, 0.5, 0.5), 0.3)
RED = Material("paint", (0.6, 0.1, 0.1), 0.3)
# Rotation camera-from-world of a camera with zero mount on a body at yaw 0 (looking along +x):
# optical x (right) = -y world, optical y (down) = -z world, optical z (forward) = +x world.
R_CAM_FROM_WORLD_YAW0 = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def quad(corners, instance_id, class_name="wall", material=GREY) -> SceneMesh:
    return SceneMesh(np.asarray(corners, float), np.array([[0, 1, 2], [0, 2, 3]]), instance_id, class_name, material)


def wall_x(x_m: float, half_m: float = 100.0, instance_id: int = 1, class_name: str = "wall") -> SceneMesh:
    """A square in the plane x = x_m facing -x."""
    h = half_m
    return quad([[x_m, -h, -h], [x_m, h, -h], [x_m, h, h], [x_m, -h, h]], instance_id, class_name)


def box(center, size_m: float, yaw_rad: float, instance_id: int, class_name: str = "box") -> tuple[SceneMesh, np.ndarray]:
    """A cube as a SceneMesh and its 8 world corners."""
    s = size_m / 2.0
    local = np.array([[x, y, z] for x in (-s, s) for y in (-s, s) for z in (-s, s)])
    c, sn = math.cos(yaw_rad), math.sin(yaw_rad)
    rot = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    corners = local @ rot.T + np.asarray(center, float)
    faces = np.array([
        [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
        [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
    ])
    return SceneMesh(corners, faces, instance_id, class_name, RED), corners


def depth_cam(**kw) -> CameraConfig:
    base = dict(type="depth_camera", width_px=64, height_px=48, hfov_deg=90.0, range_max_m=500.0)
    base.update(kw)
    return CameraConfig(**base)


POSE0 = np.eye(4)


# ---- depth ---------------------------------------------------------------------------------------


def test_depth_of_a_fronto_parallel_plane_is_exact_for_every_pixel():
    scene = Scene.from_meshes([wall_x(7.25)])
    cfg = depth_cam()
    frame = render_frame(scene, cfg, POSE0, np.random.default_rng(0))
    assert frame.valid.all()
    np.testing.assert_allclose(frame.depth_z_m, 7.25, rtol=0, atol=5e-6)
    # Range along each pixel ray, closed form: z * sqrt(1 + x'^2 + y'^2) with x' = (u - cx) / fx.
    fx = 32.0 / math.tan(math.radians(45.0))
    u, v = np.meshgrid(np.arange(64.0), np.arange(48.0))
    xn, yn = (u - 31.5) / fx, (v - 23.5) / fx
    np.testing.assert_allclose(frame.range_m, 7.25 * np.sqrt(1 + xn**2 + yn**2), rtol=2e-6)


def test_nadir_camera_sees_the_ground_at_its_height():
    ground = quad([[-500, -500, 0], [500, -500, 0], [500, 500, 0], [-500, 500, 0]], 3, "ground")
    scene = Scene.from_meshes([ground])
    cfg = depth_cam(mount_rpy_deg=(0.0, -90.0, 0.0), mount_xyz_m=(0.2, 0.0, -0.1))
    pose = world_from_body(10.0, -4.0, 25.0, math.radians(33.0))
    frame = render_frame(scene, cfg, pose, np.random.default_rng(0))
    np.testing.assert_allclose(frame.depth_z_m, 24.9, atol=2e-5)  # body at 25 m, camera 0.1 m below
    # the optical axis points straight down; the image's up (-y optical) is the vehicle's forward
    R = frame.world_from_camera[:3, :3]
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(R @ [0, -1, 0], [math.cos(math.radians(33)), math.sin(math.radians(33)), 0], atol=1e-12)
    np.testing.assert_allclose(frame.world_from_camera[:3, 3], [10.0 + 0.2 * math.cos(math.radians(33)),
                                                                 -4.0 + 0.2 * math.sin(math.radians(33)), 24.9])


def test_default_camera_looks_along_the_vehicle_nose():
    east, north = wall_x(5.0, instance_id=10), quad([[-50, 5, -50], [50, 5, -50], [50, 5, 50], [-50, 5, 50]], 20)
    scene = Scene.from_meshes([east, north])
    cfg = depth_cam(width_px=9, height_px=9, hfov_deg=20.0)
    centre = (4, 4)
    f0 = render_frame(scene, cfg, world_from_body(0, 0, 0, 0.0), np.random.default_rng(0))
    f90 = render_frame(scene, cfg, world_from_body(0, 0, 0, math.pi / 2), np.random.default_rng(0))
    assert f0.instance_id[centre] == 10 and f90.instance_id[centre] == 20
    np.testing.assert_allclose(f0.world_from_camera[:3, :3], R_CAM_FROM_WORLD_YAW0.T, atol=1e-15)


def test_planar_depth_of_tilted_ground_matches_the_closed_form():
    ground = quad([[-5000, -5000, 0], [5000, -5000, 0], [5000, 5000, 0], [-5000, 5000, 0]], 3, "ground")
    scene = Scene.from_meshes([ground])
    cfg = depth_cam(width_px=40, height_px=30, mount_rpy_deg=(0.0, -15.0, 0.0), range_max_m=200.0)
    frame = render_frame(scene, cfg, world_from_body(0, 0, 12.0, 0.3), np.random.default_rng(0))
    R = frame.world_from_camera[:3, :3]
    rays = optical_rays(cfg)
    down = -(rays @ R.T)[:, 2]  # world -z component of each unit ray
    t = np.where(down > 1e-9, 12.0 / np.where(down > 1e-9, down, 1.0), np.inf)
    z = (t * rays[:, 2]).reshape(30, 40)
    ok = np.isfinite(z) & (z <= cfg.range_max_m)
    assert ok.sum() > 100 and (~ok).sum() > 100  # part ground, part sky
    np.testing.assert_array_equal(frame.valid, ok)
    np.testing.assert_allclose(frame.depth_z_m[ok], z[ok], rtol=3e-6)
    assert np.all(frame.depth_z_m[~ok] == 0) and np.all(frame.range_m[~ok] == 0)


def test_range_limits_of_a_depth_camera():
    near = Scene.from_meshes([wall_x(0.2)])
    cfg = depth_cam(range_min_m=0.3, range_max_m=10.0)
    f = render_frame(near, cfg, POSE0, np.random.default_rng(0))
    assert f.hit.all() and not f.valid.any() and (f.depth_z_m == 0).all() and (f.instance_id == 1).all()
    far = Scene.from_meshes([wall_x(12.0)])
    f = render_frame(far, cfg, POSE0, np.random.default_rng(0))
    assert not f.hit.any() and (f.instance_id == -1).all() and (f.class_id == -1).all()
    # planar clipping: z = 9.9 m is inside for every pixel although the corner rays are longer than 10 m
    f = render_frame(Scene.from_meshes([wall_x(9.9)]), cfg, POSE0, np.random.default_rng(0))
    assert f.valid.all() and f.range_m.max() > 10.0


# ---- rays and projection agree with OpenCV --------------------------------------------------------

DISTORTIONS = [
    dict(),
    dict(k1=-0.28, k2=0.07, p1=0.0012, p2=-0.0009, k3=-0.008),
    dict(k1=0.12, k2=-0.03, p1=-0.002, p2=0.001, k3=0.0),
]


@pytest.mark.parametrize("dist", DISTORTIONS)
def test_cv2_projectpoints_maps_points_on_each_ray_to_its_pixel(dist):
    cfg = depth_cam(width_px=80, height_px=60, fx=52.0, fy=50.0, cx=40.3, cy=28.9, **dist)
    rays = optical_rays(cfg)
    pts = rays * np.linspace(0.5, 40.0, len(rays))[:, None]
    pix, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cfg.camera_matrix, cfg.distortion)
    u, v = np.meshgrid(np.arange(80.0), np.arange(60.0))
    np.testing.assert_allclose(pix.reshape(-1, 2), np.stack([u.ravel(), v.ravel()], 1), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)


def _cv2_pixel(world_pts, cfg, R_cw, t_cw):
    rvec, _ = cv2.Rodrigues(R_cw)
    pix, _ = cv2.projectPoints(np.asarray(world_pts, float), rvec, t_cw, cfg.camera_matrix, cfg.distortion)
    return pix.reshape(-1, 2)


@pytest.mark.parametrize("dist", DISTORTIONS[:2])
def test_cube_appears_where_cv2_projects_its_corners(dist):
    cube, corners = box((9.0, 1.2, 0.6), 2.0, math.radians(30.0), instance_id=7, class_name="box")
    scene = Scene.from_meshes([cube, wall_x(60.0, instance_id=99, class_name="backdrop")])
    cfg = CameraConfig(width_px=160, height_px=120, hfov_deg=70.0, **dist)
    frame = render_frame(scene, cfg, POSE0, np.random.default_rng(0))
    R_cw, t_cw = R_CAM_FROM_WORLD_YAW0, np.zeros(3)
    # The silhouette of a convex solid is the convex hull of its projected corners (in undistorted
    # normalised coordinates, where projection is a straight-line map).
    cam = corners @ R_cw.T + t_cw
    xy = cam[:, :2] / cam[:, 2:]
    hull = cv2.convexHull(xy.astype(np.float32)).reshape(-1, 2).astype(float)
    delta = 2.5 / cfg.fx_px  # 2.5 px (before distortion) off the silhouette
    inside, outside = [], []
    for k in range(len(hull)):  # one point per silhouette corner, a few per hull vertex
        a, b, c = hull[k - 1], hull[k], hull[(k + 1) % len(hull)]
        e1, e2 = (a - b) / np.linalg.norm(a - b), (c - b) / np.linalg.norm(c - b)
        bis = (e1 + e2) / np.linalg.norm(e1 + e2)  # points into the polygon
        half = math.acos(np.clip(e1 @ e2, -1, 1)) / 2
        step = delta / math.sin(half)
        inside.append(b + step * bis)
        outside.append(b - step * bis)
        mid, edge = (b + c) / 2, (c - b) / np.linalg.norm(c - b)
        to_centre = hull.mean(0) - b
        normal_in = np.array([-edge[1], edge[0]]) * np.sign(edge[0] * to_centre[1] - edge[1] * to_centre[0])
        inside.append(mid + delta * normal_in)
        outside.append(mid - delta * normal_in)

    def to_pixels(points_xy):
        p = np.concatenate([np.asarray(points_xy), np.ones((len(points_xy), 1))], axis=1)
        return np.rint(_cv2_pixel(p, cfg, np.eye(3), np.zeros(3))).astype(int)

    # the corners themselves land where cv2 puts them: the visible corners' pixels (rounded
    # outward-safe by testing slightly inside) are the cube
    for u, v in to_pixels(inside):
        assert frame.instance_id[v, u] == 7, (u, v)
    for u, v in to_pixels(outside):
        assert frame.instance_id[v, u] == 99, (u, v)
    # and the cube covers as many pixels as the hull's area predicts (no distortion case)
    if not dist:
        area_px = cv2.contourArea((hull * cfg.fx_px).astype(np.float32))
        assert abs((frame.instance_id == 7).sum() - area_px) < 0.1 * area_px


def test_labels_and_depth_match_an_independent_ray_caster():
    cube, _ = box((6.0, -1.0, 0.0), 1.5, 0.4, instance_id=5, class_name="box")
    cube2, _ = box((8.0, 1.5, 0.5), 1.0, -0.2, instance_id=6, class_name="crate")
    ground = quad([[-50, -50, -1], [50, -50, -1], [50, 50, -1], [-50, 50, -1]], 2, "ground")
    meshes = [cube, cube2, ground]
    scene = Scene.from_meshes(meshes)
    cfg = CameraConfig(width_px=48, height_px=36, hfov_deg=75.0, k1=-0.1, k2=0.01)
    pose = world_from_body(0.0, 0.0, 0.5, 0.05, math.radians(-5.0))
    frame = render_frame(scene, cfg, pose, np.random.default_rng(0))
    R, o = frame.world_from_camera[:3, :3], frame.world_from_camera[:3, 3]
    dirs = optical_rays(cfg) @ R.T
    verts = np.concatenate([m.vertices for m in meshes])
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    faces = np.concatenate([m.faces + off for m, off in zip(meshes, offsets)])
    owner = np.repeat([m.instance_id for m in meshes], [len(m.faces) for m in meshes])
    owner_class = np.repeat([scene.class_names.index(m.class_name) for m in meshes], [len(m.faces) for m in meshes])
    t, face = reference_cast(verts, faces, np.broadcast_to(o, dirs.shape), dirs)
    hit = face >= 0
    want_inst = np.where(hit, owner[np.maximum(face, 0)], -1).reshape(36, 48)
    want_class = np.where(hit, owner_class[np.maximum(face, 0)], -1).reshape(36, 48)
    # pixels whose ray grazes an edge may go either way in float32; allow a handful
    assert (frame.instance_id != want_inst).sum() <= 3
    assert (frame.class_id != want_class).sum() <= 3
    agree = (frame.instance_id == want_inst) & hit.reshape(36, 48)
    z_ref = (t * optical_rays(cfg)[:, 2]).reshape(36, 48)
    np.testing.assert_allclose(frame.depth_z_m[agree], z_ref[agree], rtol=1e-5)
    assert {scene.class_names[c] for c in np.unique(frame.class_id[frame.class_id >= 0])} == {"box", "crate", "ground"}


def test_normals_face_the_camera_in_world_and_optical_frames():
    frame = render_frame(Scene.from_meshes([wall_x(4.0)]), depth_cam(), POSE0, np.random.default_rng(0))
    n_w, n_c = frame.normal_w.reshape(-1, 3), frame.normal_camera().reshape(-1, 3)
    np.testing.assert_allclose(n_w, np.broadcast_to([-1.0, 0.0, 0.0], n_w.shape), atol=1e-6)
    np.testing.assert_allclose(n_c, np.broadcast_to([0.0, 0.0, -1.0], n_c.shape), atol=1e-6)


# ---- depth noise ---------------------------------------------------------------------------------


def test_depth_noise_std_grows_with_range_squared():
    cfg = depth_cam(width_px=160, height_px=120, hfov_deg=87.0, depth_noise_subpixel=0.08, stereo_baseline_m=0.05)
    fx = 80.0 / math.tan(math.radians(87.0 / 2))
    a = 0.08 / (fx * 0.05)  # Intel D400 datasheet: RMS = z^2 * subpixel / (f_px * baseline)
    assert cfg.depth_noise_a_per_m == pytest.approx(a, rel=1e-12)
    for z in (1.0, 3.0):
        frame = render_frame(Scene.from_meshes([wall_x(z)]), cfg, POSE0, np.random.default_rng(4))
        err = frame.depth_z_m.astype(float) - z
        assert err.std() == pytest.approx(a * z * z, rel=0.03)  # 19 200 samples: ~0.5 % standard error
        assert abs(err.mean()) < 4 * a * z * z / math.sqrt(err.size)
        rays = optical_rays(cfg)[:, 2].reshape(120, 160)
        np.testing.assert_allclose(frame.range_m, frame.depth_z_m / rays, rtol=1e-6)


def test_same_seed_same_bytes_and_noise_off_is_exact():
    scene = Scene.from_meshes([wall_x(2.0)])
    cfg = depth_cam(depth_noise_subpixel=0.08)
    a = render_frame(scene, cfg, POSE0, np.random.default_rng(11))
    b = render_frame(scene, cfg, POSE0, np.random.default_rng(11))
    c = render_frame(scene, cfg, POSE0, np.random.default_rng(12))
    assert a.depth_z_m.tobytes() == b.depth_z_m.tobytes()
    assert a.depth_z_m.tobytes() != c.depth_z_m.tobytes()
    exact = render_frame(scene, dataclasses.replace(cfg, depth_noise_subpixel=0.0), POSE0, np.random.default_rng(11))
    np.testing.assert_allclose(exact.depth_z_m, 2.0, atol=2e-6)


# ---- intrinsics and config -----------------------------------------------------------------------


def test_intrinsics_defaults_follow_the_documented_convention():
    cfg = CameraConfig(width_px=640, height_px=480, hfov_deg=60.0)
    assert cfg.fx_px == pytest.approx(320.0 / math.tan(math.radians(30.0)))
    assert cfg.fy_px == cfg.fx_px and cfg.cx_px == 319.5 and cfg.cy_px == 239.5
    assert CameraConfig(width_px=100, height_px=50).fx_px == pytest.approx(50.0)  # 90 deg default
    given = CameraConfig(width_px=100, height_px=50, hfov_deg=60.0, fx=80.0, cx=10.0)
    assert (given.fx_px, given.fy_px, given.cx_px, given.cy_px) == (80.0, 80.0, 10.0, 24.5)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(hfov_deg=-1.0), r"hfov_deg must satisfy 0.0 < hfov_deg < 180.0, got -1.0"),
        (dict(hfov_deg=180.0), r"hfov_deg must satisfy .* < 180.0, got 180.0"),
        (dict(width_px=0), r"width_px must be an integer in 1..16384, got 0"),
        (dict(height_px=2.5), r"height_px must be an integer in 1..16384, got 2.5"),
        (dict(type="lidar"), r"unknown type 'lidar'; choose one of: camera, depth_camera"),
        (dict(shading_mode="toon"), r"unknown shading_mode 'toon'; choose one of: full, flat"),
        (dict(fx=-3.0), r"fx must be > 0, got -3.0"),
        (dict(fy=300.0), r"fy is given \(300.0\) but fx is not"),
        (dict(k1=float("nan")), r"k1 must be finite"),
        (dict(range_min_m=5.0, range_max_m=2.0), r"range_max_m must be > range_min_m \(5.0\), got 2.0"),
        (dict(rate_hz=0.0), r"rate_hz must be > 0, got 0.0"),
        (dict(mass_kg=-0.1), r"mass_kg must be >= 0, got -0.1"),
        (dict(mount_xyz_m=(0.0, 1.0)), r"mount_xyz_m must be 3 numbers, got \(0.0, 1.0\)"),
        (dict(mount_rpy_deg=(0.0, "a", 0.0)), r"mount_rpy_deg\[1\] must be a number, got 'a'"),
        (dict(time_of_day_h=10.0, sun_elevation_deg=30.0), r"time_of_day_h \(10.0\) and sun_elevation_deg \(30.0\) both place"),
        (dict(time_of_day_h=24.0), r"time_of_day_h must satisfy 0.0 <= time_of_day_h < 24.0, got 24.0"),
        (dict(sun_elevation_deg=95.0), r"sun_elevation_deg must satisfy -90.0 <= sun_elevation_deg <= 90.0"),
        (dict(latitude_deg=91.0), r"latitude_deg must satisfy"),
        (dict(day_of_year=0), r"day_of_year must be an integer in 1..366, got 0"),
        (dict(haze_visibility_m=-5.0), r"haze_visibility_m must be >= 0, got -5.0"),
        (dict(depth_noise_subpixel=-0.1), r"depth_noise_subpixel must be >= 0, got -0.1"),
        (dict(stereo_baseline_m=0.0), r"stereo_baseline_m must be > 0, got 0.0"),
        (dict(name="my cam/1"), r"sensor name must be letters, digits"),
        (dict(k1=-5.0, k2=0.0, width_px=64, height_px=48), r"distortion .* cannot be inverted over the 64x48 image"),
    ],
)
def test_bad_camera_fields_raise_named_errors(kwargs, match):
    with pytest.raises(InputError, match=match):
        CameraConfig(**kwargs)


def test_sensor_file_fields_are_checked_by_name(tmp_path):
    from uasim.scenes.sensors import load_sensor

    path = tmp_path / "cam.toml"
    path.write_text('type = "camera"\npreset = "mv-global-shutter"\nhfov_dg = 50\n')
    with pytest.raises(InputError, match=r"unknown key 'hfov_dg' in .*cam.toml.*allowed keys: .*hfov_deg"):
        load_sensor(path)
    path.write_text('type = "camera"\nwidth_px = "wide"\n')
    with pytest.raises(InputError, match=r"width_px must be int, got 'wide'"):
        load_sensor(path)
    path.write_text('type = "depth_camera"\npreset = "realsense-d435"\nrange_max_m = 6.0\n')
    cfg = load_sensor(path)
    assert (cfg.name, cfg.type, cfg.range_max_m, cfg.width_px) == ("cam", "depth_camera", 6.0, 1280)


def test_presets_load_with_their_datasheet_numbers():
    from uasim.scenes.sensors import load_sensor

    d435 = load_sensor("realsense-d435")
    assert (d435.type, d435.width_px, d435.height_px, d435.range_min_m, d435.range_max_m) == ("depth_camera", 1280, 720, 0.3, 10.0)
    hfov, vfov = d435.summary()["fov_deg"]
    assert hfov == pytest.approx(87.0, abs=0.01) and vfov == pytest.approx(58.0, abs=0.01)
    assert d435.mass_kg == 0.072
    assert d435.depth_noise_a_per_m * 4.0 < 0.02 * 2.0  # datasheet: < 2 % RMS error at 2 m
    mv = load_sensor("mv-global-shutter")
    assert (mv.type, mv.width_px, mv.height_px) == ("camera", 1440, 1080)
    gimbal = load_sensor("gimbal-camera")
    assert gimbal.type == "camera" and gimbal.mount_rpy_deg[1] < 0
    assert from_mapping(CameraConfig, {"type": "camera"}).type == "camera"


# ---- memory --------------------------------------------------------------------------------------
def test_a_frame_that_cannot_fit_is_refused_before_any_allocation(monkeypatch):
    from uasim import memory

    monkeypatch.setattr(memory, "available_bytes", lambda: 2**30)
    big = CameraConfig(name="big", width_px=16384, height_px=16384)  # the config itself is fine (a SWaP load)
    message = (r"^camera 'big' \(16384x16384 px\): a frame needs about 45 GiB \(2\.7e8 pixels\), more than the 1 GiB "
               r"this machine has available; lower width_px and height_px$")
    with pytest.raises(InputError, match=message):
        big.check_memory()
    scene = Scene.from_meshes([wall_x(5.0)])
    with pytest.raises(InputError, match=message):
        render_frame(scene, big, POSE0, np.random.default_rng(0))
    with pytest.raises(InputError, match=r"camera 'camera' \(16384x16384 px\): a frame needs"):
        CameraConfig(width_px=16384, height_px=16384, k1=0.01)  # inverting the distortion allocates per pixel
    assert depth_cam().check_memory() == pytest.approx(64 * 48 * 180.0)
