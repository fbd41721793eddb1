"""The fused numba shading kernels against the numpy reference path, on random scenes and inputs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from uasim.scenes import camera, shading
from uasim.scenes.camera import CameraConfig, render_frame
from uasim.scenes.materials import Material
from uasim.scenes.raycast import Scene, SceneMesh
from uasim.frames import world_from_body

BARK = Material("Bark_conifer", (0.2, 0.15, 0.11), 0.35)
LEAVES = Material("Foliage_broadleaf", (0.08, 0.16, 0.05), 0.45)
SOIL = Material("Ground", (0.20, 0.16, 0.11), 0.3)
PAINT = Material("paint", (0.5, 0.1, 0.1), 0.3)  # no telling name: kind from the class name, else plain
FIELDS = ("depth_z_m", "range_m", "valid", "hit", "normal_w", "class_id", "instance_id")


@dataclasses.dataclass
class Trees:
    """The columns of a forestgen tree table the shading reads."""

    id: np.ndarray
    base_z_m: np.ndarray
    crown_base_m: np.ndarray
    height_m: np.ndarray

    def __len__(self) -> int:
        return len(self.id)


def box(lo, hi, instance_id, class_name, material, uv=False) -> SceneMesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    coords = None
    if uv:  # u around, v up the box (a trunk's convention)
        coords = np.stack([np.arctan2(corners[:, 1] - lo[1], corners[:, 0] - lo[0]) / (2 * np.pi) % 1.0,
                           (corners[:, 2] - lo[2]) / max(hi[2] - lo[2], 1e-9)], 1)
    return SceneMesh(corners, faces, instance_id, class_name, material, uv=coords)


def random_scene(rng: np.random.Generator, tree_ids_dense: bool) -> Scene:
    meshes = [SceneMesh(np.array([[-80, -80, 0], [80, -80, 0], [80, 80, 0], [-80, 80, 0.5]], float),
                        np.array([[0, 1, 2], [0, 2, 3]]), 1, "ground", SOIL)]
    base = 100 if tree_ids_dense else 3_000_000_000  # above 2^31: both hash words matter
    ids = []
    for k in range(12):
        x, y = rng.uniform(-30, 30, 2)
        tid = base + (k * (1 if tree_ids_dense else 7919))
        ids.append(tid)
        r, h = rng.uniform(0.1, 0.4), rng.uniform(3, 9)
        meshes.append(box((x - r, y - r, 0), (x + r, y + r, h), tid, "tree", BARK, uv=bool(k % 2)))
        c = rng.uniform(1, 3)
        meshes.append(box((x - c, y - c, h * 0.4), (x + c, y + c, h * 1.2), tid, "tree", LEAVES))
    meshes.append(box((40, -5, 0), (42, 5, 2), 7, "trunk", PAINT))  # kind from the class name: bark
    meshes.append(box((40, 8, 0), (42, 12, 2), 8, "wall", PAINT))  # plain
    ids = np.array(ids[:-1] + [999_999], np.int64)  # one tree missing from the table, one absent id
    table = Trees(ids, np.zeros(len(ids)), np.full(len(ids), 1.5), np.full(len(ids), 8.0))
    return Scene.from_meshes(meshes, tree_table=table)


def reference(scene, cfg, pose, seed=0):
    """The frame through the numpy paths (the kernels turned off)."""
    kern, labels = shading._render_rgb_kernels, camera._labels_and_depth
    shading._render_rgb_kernels = lambda *a, **k: None
    camera._labels_and_depth = lambda *a, **k: None
    try:
        return render_frame(scene, cfg, pose, np.random.default_rng(seed))
    finally:
        shading._render_rgb_kernels, camera._labels_and_depth = kern, labels


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernels_match_the_numpy_reference_on_random_scenes(seed):
    rng = np.random.default_rng(seed)
    scene = random_scene(rng, tree_ids_dense=seed != 1)
    worst, differing, total = 0, 0, 0
    for _ in range(3):
        cfg = CameraConfig(width_px=96, height_px=64, hfov_deg=float(rng.uniform(40, 100)),
                           sun_azimuth_deg=float(rng.uniform(0, 360)), sun_elevation_deg=float(rng.uniform(-5, 80)),
                           haze_visibility_m=float(rng.choice([0.0, 300.0, 4000.0])),
                           exposure_ev=float(rng.uniform(-1, 1)), sun_disk=bool(rng.integers(2)),
                           range_min_m=float(rng.choice([0.0, 4.0])), k1=float(rng.choice([0.0, -0.05])))
        pose = world_from_body(*rng.uniform(-40, -20, 2), rng.uniform(1.5, 20), rng.uniform(-0.5, 0.5),
                               rng.uniform(-0.3, 0.1))
        render_frame(scene, cfg, pose, np.random.default_rng(0))  # the same geometry for both
        ref = reference(scene, cfg, pose)
        got = render_frame(scene, cfg, pose, np.random.default_rng(0))
        for f in FIELDS:  # depth and labels: the same bytes
            a, b = getattr(got, f), getattr(ref, f)
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), f
        assert got.hit.any() and (~got.hit).any()
        d = np.abs(got.rgb.astype(int) - ref.rgb.astype(int))
        worst, differing, total = max(worst, int(d.max())), differing + int((d > 0).sum()), total + d.size
    # exact bilinear lookups instead of cv2.remap's 1/32-texel weights: an 8-bit step at most, rarely
    assert worst <= 1
    assert differing <= 0.002 * total


def test_texture_and_hash_primitives_match_numpy():
    rng = np.random.default_rng(7)
    q = rng.uniform(-1000, 1000, (300, 2)).astype(np.float32)
    tex2 = shading._texture2_u8()
    got2 = np.array([shading._nb_tex2(tex2, x, y) for x, y in q])
    np.testing.assert_allclose(got2, shading.texture2(q), atol=2e-3)
    p = rng.uniform(-200, 200, (300, 3)).astype(np.float32)
    tex3 = shading._texture3_zyx()
    got3 = np.array([shading._nb_tex3(tex3, x, y, z) for x, y, z in p])
    np.testing.assert_allclose(got3, shading.texture3(p), atol=2e-4)
    ids = np.concatenate([rng.integers(-2**40, 2**40, 200), [0, -1, 2**32, 2**33 + 5]])
    want = shading._hash01(ids & 0xFFFFFFFF, ids >> 32, np.int64(1), 0x51A3)
    got = np.array([shading._nb_hash01(np.int64(i) & 0xFFFFFFFF, np.int64(i) >> 32, 1, 0x51A3) for i in ids],
                   np.float32)
    assert got.tobytes() == want.tobytes()


def test_kernel_textures_are_the_baked_8_bit_levels():
    """The kernels' uint8 textures hold exactly the baked values (which are k / 255)."""
    tex2, tex3 = shading._texture2(), shading._bake((64, 64, 64), ((16, 8, 4), (2, 1), (8, 4), (8, 4)), 0x3D)
    for grid, kernel in ((tex2, shading._texture2_u8()), (tex3.transpose(2, 1, 0, 3), shading._texture3_zyx())):
        assert kernel.dtype == np.uint8 and kernel.shape == grid.shape and not kernel.flags.writeable
        assert (kernel.astype(np.float32) / np.float32(255.0)).tobytes() == np.ascontiguousarray(grid).tobytes()
        assert 40 < len(np.unique(kernel)) and kernel.min() < 64 and kernel.max() > 191  # the noise spans the range


def test_exact_trilinear_lookup_in_the_kernels():
    """The kernels' texture lookup is trilinear interpolation of the baked grid, written out."""
    rng = np.random.default_rng(3)
    grid = shading._bake((64, 64, 64), ((16, 8, 4), (2, 1), (8, 4), (8, 4)), 0x3D)  # [x, y, z]
    p = rng.uniform(-100, 100, (200, 3)).astype(np.float32)
    i0 = np.floor(p).astype(int)
    f = p - i0
    want = np.zeros((200, 4))
    for corner in range(8):
        off = np.array([(corner >> k) & 1 for k in range(3)])
        w = np.prod(np.where(off, f, 1 - f), axis=1)
        idx = (i0 + off) % 64
        want += w[:, None] * grid[idx[:, 0], idx[:, 1], idx[:, 2]]
    tex3 = shading._texture3_zyx()
    got = np.array([shading._nb_tex3(tex3, x, y, z) for x, y, z in p])
    np.testing.assert_allclose(got, want, atol=2e-5)


def test_kernels_run_for_a_cast_and_are_deterministic_over_thread_counts():
    import numba

    rng = np.random.default_rng(4)
    scene = random_scene(rng, tree_ids_dense=True)
    cfg = CameraConfig(width_px=80, height_px=60, hfov_deg=80.0, sun_azimuth_deg=200.0, sun_elevation_deg=35.0)
    pose = world_from_body(-35.0, -30.0, 2.0, math.radians(40.0))
    calls = []
    kern = shading._render_rgb_kernels

    def spy(*a, **k):
        out = kern(*a, **k)
        calls.append(out is not None)
        return out

    shading._render_rgb_kernels = spy
    threads = numba.get_num_threads()
    try:
        a = render_frame(scene, cfg, pose, np.random.default_rng(0))
        numba.set_num_threads(1)
        b = render_frame(scene, cfg, pose, np.random.default_rng(0))
    finally:
        numba.set_num_threads(threads)
        shading._render_rgb_kernels = kern
    assert calls == [True, True]
    for f in FIELDS + ("rgb",):
        assert getattr(a, f).tobytes() == getattr(b, f).tobytes(), f


def test_flat_mode_and_depth_noise_keep_the_numpy_path():
    rng = np.random.default_rng(5)
    scene = random_scene(rng, tree_ids_dense=True)
    pose = world_from_body(-35.0, -30.0, 2.0, 0.7)
    for cfg in (CameraConfig(width_px=48, height_px=32, shading_mode="flat"),
                CameraConfig(width_px=48, height_px=32, depth_noise_subpixel=0.08)):
        render_frame(scene, cfg, pose, np.random.default_rng(1))
        ref = reference(scene, cfg, pose, seed=1)
        got = render_frame(scene, cfg, pose, np.random.default_rng(1))
        for f in FIELDS:
            assert getattr(got, f).tobytes() == getattr(ref, f).tobytes(), f
        if cfg.shading_mode == "flat":
            assert got.rgb.tobytes() == ref.rgb.tobytes()


def test_label_pass_builds_the_same_shadow_segments_as_the_shading():
    rng = np.random.default_rng(6)
    scene = random_scene(rng, tree_ids_dense=True)
    cfg = CameraConfig(width_px=160, height_px=120, hfov_deg=80.0, sun_azimuth_deg=120.0, sun_elevation_deg=30.0)
    pose = world_from_body(-35.0, -30.0, 2.0, math.radians(40.0))
    lighting = shading.lighting_from_config(cfg)
    w_from_c = cfg.world_from_camera(pose)
    origin = w_from_c[:3, 3]
    rays = camera.primary_rays(scene, cfg, w_from_c)
    _, cos_axis, reach_m = camera._ray_tables(cfg)
    hits = scene.cast_unit_rays(rays, range_max_m=reach_m, origins_w=origin, raw_frame=True)
    assert camera._labels_and_depth(hits, cos_axis, cfg.range_min_m, (scene, lighting, origin)) is not None
    key, parts, box = hits.__dict__["_sun_segments"]
    n = len(rays)
    ref_seg, ref_reach, ref_li, ref_box = (np.empty((n, 6), np.float32), np.empty(n, np.float32),
                                           np.empty(n, np.int32), np.zeros((2, 3)))
    params = shading._segment_params(scene, lighting)
    ref_m = shading._k_segments(hits.hit, np.asarray(rays[:, 3:]), hits.t_m, origin, hits.normal_w, *params,
                                ref_seg, ref_reach, ref_li, ref_box)
    seg, reach, li = (np.concatenate([p[k] for p in parts]) for k in range(3))
    assert 1 <= len(parts) <= shading._segment_lanes() and all(np.all(np.diff(p[2]) > 0) for p in parts)
    order = np.argsort(li)  # the lanes hold interleaved chunks of pixels: compare in pixel order
    assert key == shading._params_key(params) and 0.2 * n < len(li) == ref_m < n
    assert seg[order].tobytes() == ref_seg[:ref_m].tobytes() and reach[order].tobytes() == ref_reach[:ref_m].tobytes()
    assert li[order].tobytes() == ref_li[:ref_m].tobytes() and box.tobytes() == ref_box.tobytes()
    # and the frame uses them: the shading builds none of its own
    segments, calls = shading._k_segments, []
    shading._k_segments = lambda *a: calls.append(1) or segments(*a)
    try:
        render_frame(scene, cfg, pose, np.random.default_rng(0))
    finally:
        shading._k_segments = segments
    assert not calls


def test_a_hit_mask_wider_than_the_casts_hits_stays_inside_the_tables():
    rng = np.random.default_rng(8)
    scene = random_scene(rng, tree_ids_dense=True)
    cfg = CameraConfig(width_px=64, height_px=48, hfov_deg=90.0, sun_azimuth_deg=200.0, sun_elevation_deg=35.0)
    w_from_c = cfg.world_from_camera(world_from_body(-35.0, -30.0, 2.0, 0.7, 0.3))
    rays = camera.primary_rays(scene, cfg, w_from_c)
    hits = scene.cast_unit_rays(rays, origins_w=w_from_c[:3, 3], raw_frame=True)
    assert (~hits.hit).any()  # some sky
    everything = np.ones(len(rays), bool)
    rgb = shading.render_rgb(scene, hits, everything, rays[:, 3:], np.where(hits.hit, hits.t_m, 1.0),
                             shading.lighting_from_config(cfg), origin_w=w_from_c[:3, 3])
    assert rgb.shape == (len(rays), 3) and rgb.dtype == np.uint8
