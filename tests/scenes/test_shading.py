"""RGB shading: shadows, sky where there is no depth, sun position, tone curve, textures, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from uasim.scenes import shading
from uasim.scenes.camera import CameraConfig, optical_rays, render_frame
from uasim.scenes.materials import Material
from uasim.scenes.raycast import Scene, SceneMesh
from uasim.errors import InputError
from uasim.frames import world_from_body

PAINT = Material("paint", (0.5, 0.1, 0.1), 0.3)  # "plain" kind: no procedural texture
SOIL = Material("Ground", (0.20, 0.16, 0.11), 0.3)


def quad(corners, instance_id, class_name, material) -> SceneMesh:
    return SceneMesh(np.asarray(corners, float), np.array([[0, 1, 2], [0, 2, 3]]), instance_id, class_name, material)


def ground(material=PAINT, half=200.0) -> SceneMesh:
    h = half
    return quad([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], 1, "deck", material)


def slab(lo, hi, instance_id=2) -> SceneMesh:
    """A horizontal square at height lo[2] spanning lo..hi in x and y (a floating roof)."""
    x0, y0, z = lo
    x1, y1, _ = hi
    return quad([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], instance_id, "roof", Material("roof", (0.4, 0.4, 0.4), 0.3))


def luminance(rgb):
    return rgb.astype(float) @ [0.2126, 0.7152, 0.0722]


def looking_down(**kw) -> CameraConfig:
    base = dict(width_px=96, height_px=72, hfov_deg=80.0, mount_rpy_deg=(0.0, -70.0, 0.0), haze_visibility_m=0.0,
                sun_azimuth_deg=0.0, sun_elevation_deg=60.0)
    base.update(kw)
    return CameraConfig(**base)


def shadow_mask(frame, cfg, sun, lo, hi):
    """Analytic: ground pixels whose ray toward the sun crosses the slab (independent of the renderer)."""
    R, o = frame.world_from_camera[:3, :3], frame.world_from_camera[:3, 3]
    d = optical_rays(cfg) @ R.T
    t = -o[2] / d[:, 2]
    p = o + t[:, None] * d  # points on z = 0
    k = (lo[2] - p[:, 2]) / sun[2]
    q = p + k[:, None] * sun  # where the sun ray reaches the slab's height
    inside = (q[:, 0] > lo[0]) & (q[:, 0] < hi[0]) & (q[:, 1] > lo[1]) & (q[:, 1] < hi[1])
    margin = np.minimum.reduce([q[:, 0] - lo[0], hi[0] - q[:, 0], q[:, 1] - lo[1], hi[1] - q[:, 1]])
    return inside.reshape(frame.hit.shape), np.abs(margin).reshape(frame.hit.shape)


def test_shadowed_ground_is_darker_than_sunlit_ground():
    lo, hi = (4.0, -3.0, 6.0), (7.0, 3.0, 6.0)
    scene = Scene.from_meshes([ground(), slab(lo, hi)])
    cfg = looking_down()
    pose = world_from_body(-4.0, 0.0, 12.0, 0.0)
    frame = render_frame(scene, cfg, pose, np.random.default_rng(0))
    sun = cfg.sun_direction_w()
    shadowed, margin = shadow_mask(frame, cfg, sun, lo, hi)
    on_ground = frame.instance_id == 1
    clear = margin > 0.05  # 5 cm away from the shadow's edge
    shade = on_ground & shadowed & clear
    lit = on_ground & ~shadowed & clear
    assert shade.sum() > 50 and lit.sum() > 500
    lum = luminance(frame.rgb)
    assert lum[shade].max() < lum[lit].min()  # plain paint: every shadowed pixel darker than every lit one
    assert lum[shade].mean() < 0.6 * lum[lit].mean()


def test_textured_ground_is_darker_in_shadow_on_average():
    lo, hi = (4.0, -3.0, 6.0), (7.0, 3.0, 6.0)
    scene = Scene.from_meshes([ground(SOIL), slab(lo, hi)])
    cfg = looking_down()
    frame = render_frame(scene, cfg, world_from_body(-4.0, 0.0, 12.0, 0.0), np.random.default_rng(0))
    shadowed, margin = shadow_mask(frame, cfg, cfg.sun_direction_w(), lo, hi)
    on_ground = (frame.instance_id == 1) & (margin > 0.05)
    lum = luminance(frame.rgb)
    assert lum[on_ground & shadowed].mean() < 0.6 * lum[on_ground & ~shadowed].mean()
    # the texture varies the lit ground (it is not flat shaded)
    assert lum[on_ground & ~shadowed].std() > 5.0


def test_no_shadows_when_the_sun_is_below_the_occluder_plane_side():
    # sun low from the west: the slab's shadow falls far east, out of view
    lo, hi = (4.0, -3.0, 6.0), (7.0, 3.0, 6.0)
    scene = Scene.from_meshes([ground(), slab(lo, hi)])
    cfg = looking_down(sun_azimuth_deg=180.0, sun_elevation_deg=10.0)
    frame = render_frame(scene, cfg, world_from_body(-20.0, 0.0, 12.0, 0.0), np.random.default_rng(0))
    shadowed, _ = shadow_mask(frame, cfg, cfg.sun_direction_w(), lo, hi)
    on_ground = frame.instance_id == 1
    lum = luminance(frame.rgb)
    assert not (shadowed & on_ground).any()
    assert lum[on_ground].max() - lum[on_ground].min() <= 2  # uniform paint, uniform light


def test_sky_pixels_are_exactly_where_depth_is_empty():
    scene = Scene.from_meshes([ground()])
    cfg = CameraConfig(width_px=80, height_px=60, hfov_deg=90.0, mount_rpy_deg=(0.0, 10.0, 0.0), haze_visibility_m=0.0,
                       range_max_m=150.0)
    frame = render_frame(scene, cfg, world_from_body(0.0, 0.0, 2.0, 0.7), np.random.default_rng(0))
    empty = frame.depth_z_m == 0
    assert 100 < empty.sum() < empty.size - 100
    r, b = frame.rgb[..., 0].astype(int), frame.rgb[..., 2].astype(int)
    np.testing.assert_array_equal(b > r, empty)  # blue sky exactly where there is no depth, red paint elsewhere
    np.testing.assert_array_equal(empty, ~frame.hit)


def test_sky_is_brighter_toward_the_sun_and_bluer_overhead():
    light = shading.Lighting(sun_direction_w=tuple(shading.sun_direction_w(90.0, 30.0)), sun_disk=False)
    el = math.radians(10.0)
    toward = [0.0, math.cos(el), math.sin(el)]
    away = [0.0, -math.cos(el), math.sin(el)]
    zenith = [0.0, 0.0, 1.0]
    sky = shading.sky_radiance(np.array([toward, away, zenith]), light)
    assert sky[0].sum() > 1.3 * sky[1].sum()
    assert sky[2, 2] / sky[2, 0] > sky[1, 2] / sky[1, 0]  # bluer overhead than at the horizon
    disk = shading.sky_radiance(np.array([shading.sun_direction_w(90.0, 30.0)]), dataclasses.replace(light, sun_disk=True))
    assert disk.min() > 10 * sky.max()


def test_haze_pulls_distant_surfaces_to_the_horizon_colour():
    scene = Scene.from_meshes([ground(half=3000.0)])
    cfg = CameraConfig(width_px=40, height_px=60, hfov_deg=40.0, haze_visibility_m=500.0, range_max_m=3000.0)
    frame = render_frame(scene, cfg, world_from_body(0.0, 0.0, 3.0, 0.0), np.random.default_rng(0))
    rows = [r for r in range(60) if frame.hit[r].all()]
    near, far = frame.rgb[rows[-1]].astype(float).mean(0), frame.rgb[rows[0]].astype(float).mean(0)
    assert frame.range_m[rows[0]].mean() > 10 * frame.range_m[rows[-1]].mean()
    assert near[0] > near[2] + 20  # red paint up close
    assert abs(far[0] - far[2]) < abs(near[0] - near[2]) / 2  # greyish-blue far away
    clear = render_frame(scene, dataclasses.replace(cfg, haze_visibility_m=0.0), world_from_body(0.0, 0.0, 3.0, 0.0),
                         np.random.default_rng(0))
    clear_far = clear.rgb[rows[0]].astype(float).mean(0)
    assert clear_far[0] - clear_far[2] > far[0] - far[2] + 20  # without haze the far paint stays red


# ---- the sun ------------------------------------------------------------------------------------


def test_solar_position_closed_forms():
    # day 81: Cooper's declination is exactly 0 (the equinox)
    np.testing.assert_allclose(shading.solar_direction_w(12.0, 0.0, 81), [0, 0, 1], atol=1e-12)
    s = math.sqrt(0.5)
    np.testing.assert_allclose(shading.solar_direction_w(12.0, 45.0, 81), [0, -s, s], atol=1e-12)  # due south, 45 deg
    np.testing.assert_allclose(shading.solar_direction_w(6.0, 45.0, 81), [1, 0, 0], atol=1e-12)  # sunrise due east
    np.testing.assert_allclose(shading.solar_direction_w(18.0, -30.0, 81), [-1, 0, 0], atol=1e-12)  # sunset due west
    # June solstice (day 172) at the Tropic of Cancer: the noon sun is (within 0.01 deg) overhead
    el = math.degrees(math.asin(shading.solar_direction_w(12.0, 23.45, 172)[2]))
    assert el == pytest.approx(90.0, abs=0.01)
    cfg = CameraConfig(time_of_day_h=6.0, latitude_deg=45.0, day_of_year=81)
    np.testing.assert_allclose(cfg.sun_direction_w(), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(shading.sun_direction_w(90.0, 0.0), [0, 1, 0], atol=1e-15)  # azimuth ccw from east


def test_sun_reddens_toward_the_horizon():
    high, low = shading.sun_transmittance(math.radians(90.0)), shading.sun_transmittance(math.radians(5.0))
    np.testing.assert_allclose(high, 1.0, rtol=1e-3)
    assert low[0] / low[2] > 2.0 and low.max() < 1.0
    assert shading.sun_transmittance(math.radians(-2.0)).max() == 0.0


# ---- image formation ----------------------------------------------------------------------------


def test_tone_map_is_the_aces_curve_and_srgb():
    x = np.array([0.0, 0.001, 0.01, 0.05, 0.18, 0.5, 1.0, 4.0, 100.0])
    aces = np.clip(x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14), 0, 1)  # Narkowicz 2015
    srgb = np.where(aces <= 0.0031308, 12.92 * aces, 1.055 * aces ** (1 / 2.4) - 0.055)  # IEC 61966-2-1
    want = np.round(255 * srgb)
    got = shading.tone_map(np.repeat(x[:, None], 3, axis=1))[:, 0].astype(int)
    assert np.abs(got - want).max() <= 1
    assert shading.srgb_encode(np.array([0.5]))[0] == pytest.approx(0.735357, abs=1e-6)
    assert shading.tone_map(np.full((1, 3), 0.18), exposure_ev=1.0)[0, 0] == shading.tone_map(np.full((1, 3), 0.36))[0, 0]


def test_texture_lookups_interpolate_the_baked_grid_and_tile():
    rng = np.random.default_rng(3)
    grid3 = shading._bake((64, 64, 64), ((16, 8, 4), (2, 1), (8, 4), (8, 4)), 0x3D)
    p = rng.uniform(-200, 200, (500, 3))
    i0 = np.floor(p).astype(int)
    f = p - i0
    want = np.zeros((500, 4))
    for corner in range(8):  # trilinear interpolation, written out
        off = np.array([(corner >> k) & 1 for k in range(3)])
        w = np.prod(np.where(off, f, 1 - f), axis=1)
        idx = (i0 + off) % 64
        want += w[:, None] * grid3[idx[:, 0], idx[:, 1], idx[:, 2]]
    np.testing.assert_allclose(shading.texture3(p), want, atol=2e-5)
    np.testing.assert_allclose(shading.texture3(p + 64.0), shading.texture3(p), atol=2e-5)
    grid2 = shading._texture2()  # indexed [row = y, column = x]
    q = rng.uniform(-1000, 1000, (500, 2))
    j0 = np.floor(q).astype(int)
    g = q - j0
    want2 = np.zeros((500, 4))
    for ox in (0, 1):
        for oy in (0, 1):
            w = np.where(ox, g[:, 0], 1 - g[:, 0]) * np.where(oy, g[:, 1], 1 - g[:, 1])
            want2 += w[:, None] * grid2[(j0[:, 1] + oy) % 256, (j0[:, 0] + ox) % 256]
    np.testing.assert_allclose(shading.texture2(q), want2, atol=5e-4)
    assert 0.0 <= grid3.min() and grid3.max() <= 1.0


def test_per_tree_tint_is_a_deterministic_function_of_the_id():
    ids = np.arange(1000, dtype=np.int64)
    a, b = shading.tree_tint(ids), shading.tree_tint(ids.copy())
    np.testing.assert_array_equal(a, b)
    assert a.min() >= 0.75 * 0.85 - 1e-6 and a.max() <= 1.25 * 1.15 + 1e-6
    assert a[:, 1].std() > 0.1  # trees differ in brightness
    big = shading.tree_tint(np.array([2**40 + 5, 5]))
    assert not np.array_equal(big[0], big[1])  # the high bits count


def test_trees_of_one_stand_differ_in_colour_and_are_textured():
    bark = Material("Bark_conifer", (0.2, 0.15, 0.11), 0.35)
    leaves = Material("Foliage_conifer", (0.08, 0.16, 0.05), 0.45)
    meshes = [ground(SOIL)]
    for k, y in enumerate((-2.0, 2.0)):
        meshes.append(quad([[10, y - 1.5, 0], [10, y + 1.5, 0], [10, y + 1.5, 6], [10, y - 1.5, 6]], 100 + k, "tree", leaves))
    meshes.append(quad([[9.5, -0.3, 0], [9.5, 0.3, 0], [9.5, 0.3, 3], [9.5, -0.3, 3]], 200, "tree", bark))
    scene = Scene.from_meshes(meshes)
    cfg = CameraConfig(width_px=120, height_px=80, hfov_deg=60.0, sun_azimuth_deg=180.0, sun_elevation_deg=30.0)
    frame = render_frame(scene, cfg, world_from_body(0.0, 0.0, 3.0, 0.0), np.random.default_rng(0))
    m0, m1 = frame.instance_id == 100, frame.instance_id == 101
    assert m0.sum() > 200 and m1.sum() > 200
    c0, c1 = frame.rgb[m0].astype(float).mean(0), frame.rgb[m1].astype(float).mean(0)
    assert np.abs(c0 - c1).max() > 3.0
    assert luminance(frame.rgb)[m0].std() > 4.0  # leafy texture, not a flat fill
    flat = render_frame(scene, dataclasses.replace(cfg, shading_mode="flat"), world_from_body(0, 0, 3.0, 0.0),
                        np.random.default_rng(0))
    assert len(np.unique(flat.rgb[m0].reshape(-1, 3), axis=0)) == 1  # flat albedo: one colour per material
    assert frame.rgb[m0, 1].mean() > frame.rgb[m0, 0].mean()  # foliage is green


def test_rgb_same_seed_same_bytes():
    lo, hi = (4.0, -3.0, 6.0), (7.0, 3.0, 6.0)
    scene = Scene.from_meshes([ground(SOIL), slab(lo, hi)])
    cfg = looking_down(haze_visibility_m=2000.0)
    pose = world_from_body(-4.0, 0.0, 12.0, 0.2)
    a = render_frame(scene, cfg, pose, np.random.default_rng(5)).rgb
    b = render_frame(Scene.from_meshes([ground(SOIL), slab(lo, hi)]), cfg, pose, np.random.default_rng(99)).rgb
    assert a.tobytes() == b.tobytes()  # RGB has no random stream: textures are functions of position


def test_bad_lighting_raises():
    with pytest.raises(InputError, match=r"unknown shading mode 'neon'; choose one of: full, flat"):
        shading.Lighting(sun_direction_w=(0.0, 0.0, 1.0), mode="neon")
    with pytest.raises(InputError, match=r"sun_direction_w must be a non-zero 3-vector"):
        shading.Lighting(sun_direction_w=(0.0, 0.0, 0.0))


@pytest.mark.parametrize("kind", ["bark", "ground"])
def test_the_baked_maps_hold_what_the_camera_shades(kind):
    """The albedo PNG a USD file references for bark and ground is the camera's texture, per pixel."""
    from uasim.forestgen.textures import GROUND_TILE_M, bake_maps

    albedo = (0.25, 0.2, 0.15)
    srgb = bake_maps(kind, albedo)["albedo"].astype(np.float64) / 255.0
    baked = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4).reshape(-1, 3)
    h, w = srgb.shape[:2]
    s, t = np.meshgrid((np.arange(w) + 0.5) / w, 1.0 - (np.arange(h) + 0.5) / h)
    uv = np.column_stack([s.ravel(), t.ravel()]).astype(np.float32)
    n = len(uv)
    point = np.zeros((n, 3), np.float32)
    if kind == "ground":
        point[:, :2] = uv * GROUND_TILE_M + np.float32(3 * GROUND_TILE_M)  # any whole number of repeats away
    kinds = np.full(n, shading.KINDS.index(kind), np.int8)
    ids = np.zeros(n, np.int64)
    camera = shading.textured_albedo(kinds, np.tile(albedo, (n, 1)), uv, point, ids)
    if kind == "bark":  # the camera's per-tree tint (bark: 0.4 of it) is not in the map
        camera = camera / (1.0 + 0.4 * (shading.tree_tint(ids) - 1.0))
    # 8-bit sRGB steps, and cv2.remap's 1/32-texel interpolation weights in the camera's lookups.
    np.testing.assert_allclose(camera, baked, rtol=0.04, atol=2e-3)
