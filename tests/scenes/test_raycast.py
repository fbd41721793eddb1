"""The ray-casting layer: exact against closed forms and the pure-numpy reference, labels, errors."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from uasim.scenes._open3d import o3d
from uasim.scenes._reference import reference_cast, reference_distance
from uasim.scenes.materials import DEFAULT_MATERIALS, Material, default_material
from uasim.scenes.raycast import Hits, Scene, SceneMesh
from uasim.errors import InputError

MM = 1e-3


def plane(z_m=0.0, half_m=50.0, instance_id=1, class_name="ground", material=None, offset=(0.0, 0.0)):
    x0, y0 = offset
    v = np.array([[-half_m, -half_m, z_m], [half_m, -half_m, z_m], [half_m, half_m, z_m], [-half_m, half_m, z_m]], float)
    v[:, 0] += x0
    v[:, 1] += y0
    uv = (v[:, :2] - [x0 - half_m, y0 - half_m]) / (2 * half_m)
    return SceneMesh(v, [[0, 1, 2], [0, 2, 3]], instance_id, class_name, material or default_material(class_name), uv)


def cylinder(center_xy, radius_m, height_m, segments, instance_id, class_name="trunk"):
    """A vertical open cylinder (no caps) from z=0 to height_m, vertices on the circle."""
    a = np.arange(segments) * 2 * np.pi / segments
    ring = np.column_stack([center_xy[0] + radius_m * np.cos(a), center_xy[1] + radius_m * np.sin(a)])
    v = np.vstack([np.column_stack([ring, np.zeros(segments)]), np.column_stack([ring, np.full(segments, height_m)])])
    i = np.arange(segments)
    j = (i + 1) % segments
    f = np.vstack([np.column_stack([i, j, j + segments]), np.column_stack([i, j + segments, i + segments])])
    return SceneMesh(v, f, instance_id, class_name, default_material(class_name), name=f"cyl{instance_id}")


def ray_cylinder_t(o, d, c_xy, r):
    """Closed-form first positive distance from o along unit d to the infinite vertical cylinder."""
    p = o[:, :2] - c_xy
    dd = d[:, :2]
    a = np.sum(dd * dd, 1)
    b = 2 * np.sum(p * dd, 1)
    c = np.sum(p * p, 1) - r * r
    disc = b * b - 4 * a * c
    return (-b - np.sqrt(disc)) / (2 * a)


def test_plane_ranges_within_1mm():
    rng = np.random.default_rng(1)
    scene = Scene.from_meshes([plane(z_m=0.0, half_m=1000.0)])
    n = 2000
    d = rng.normal(size=(n, 3))
    d[:, 2] = -np.abs(d[:, 2]) - 0.3  # all downward, not grazing
    o = np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(1, 40, n)])
    hits = scene.cast(o, d)
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    expected = o[:, 2] / -unit[:, 2]
    assert hits.hit.all()
    np.testing.assert_allclose(hits.t_m, expected, atol=MM)
    np.testing.assert_allclose(hits.point_w[:, 2], 0.0, atol=MM)
    np.testing.assert_allclose(hits.cos_incidence, -unit[:, 2], atol=1e-5)
    assert hits.t_m.dtype == np.float32 and hits.point_w.dtype == np.float64


def test_vertical_cylinder_ranges_within_1mm():
    # 512 segments of radius 0.4 m: the chord sags r (1 - cos(pi / 512)) = 7.5e-6 m, far below 1 mm.
    rng = np.random.default_rng(2)
    c, r = np.array([3.0, -2.0]), 0.4
    scene = Scene.from_meshes([cylinder(c, r, 10.0, 512, 7)])
    n = 1000
    az = rng.uniform(0, 2 * np.pi, n)
    dist = rng.uniform(2, 30, n)
    o = np.column_stack([c[0] + dist * np.cos(az), c[1] + dist * np.sin(az), rng.uniform(2, 8, n)])
    # aim at a point inside the cylinder, at most 0.9 r off the axis (no grazing rays)
    target = np.column_stack([c + (0.9 * r * rng.uniform(-1, 1, n))[:, None] * np.column_stack([-np.sin(az), np.cos(az)]),
                              o[:, 2] + rng.uniform(-0.5, 0.5, n)])
    d = target - o
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    hits = scene.cast(o, d)
    assert hits.hit.all()
    np.testing.assert_allclose(hits.t_m, ray_cylinder_t(o, unit, c, r), atol=MM)
    assert (hits.instance_id == 7).all()


def test_matches_reference_on_random_rays():
    rng = np.random.default_rng(3)
    tm = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    tm.apply_translation([1.0, 0.5, 0.0])
    box = trimesh.creation.box(extents=[1, 2, 3])
    box.apply_translation([-3.0, 0, 0])
    meshes = [SceneMesh(tm.vertices, tm.faces, 1, "sphere", default_material("x")),
              SceneMesh(box.vertices, box.faces, 2, "box", default_material("building"))]
    scene = Scene.from_meshes(meshes)
    n = 600
    o = rng.uniform(-8, 8, (n, 3))
    d = rng.uniform(-4, 4, (n, 3)) - o  # toward the middle, most rays hit
    v = np.vstack([tm.vertices, box.vertices])
    f = np.vstack([tm.faces, box.faces + len(tm.vertices)])
    t_ref, face_ref = reference_cast(v, f, o, d / np.linalg.norm(d, axis=1, keepdims=True))
    hits = scene.cast(o, d)
    assert (hits.hit == np.isfinite(t_ref)).all()
    assert hits.hit.sum() > n // 3
    np.testing.assert_allclose(hits.t_m[hits.hit], t_ref[hits.hit], atol=MM)
    owner = np.where(face_ref < len(tm.faces), 1, 2)
    assert (hits.instance_id[hits.hit] == owner[hits.hit]).all()
    assert (hits.class_id[hits.hit] == np.where(owner == 1, 0, 1)[hits.hit]).all()
    assert scene.class_names == ["sphere", "box"]
    # normals: unit, facing the ray, equal to the reference face normal up to sign
    normals = hits.normal_w[hits.hit]
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    assert (np.einsum("ij,ij->i", normals, unit[hits.hit]) <= 1e-6).all()
    tri = v[f[face_ref[hits.hit]]]
    ref_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ref_n /= np.linalg.norm(ref_n, axis=1, keepdims=True)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", normals, ref_n)), 1.0, atol=1e-5)
    np.testing.assert_allclose(hits.cos_incidence[hits.hit], np.abs(np.einsum("ij,ij->i", ref_n, unit[hits.hit])), atol=1e-5)
    assert (hits.normal_w[~hits.hit] == 0).all() and (hits.instance_id[~hits.hit] == -1).all()


def test_labels_materials_and_reflectance_per_ray():
    red = Material("red", (0.9, 0.1, 0.1), 0.8)
    blue = Material("blue", (0.1, 0.1, 0.9), 0.2)
    left = plane(z_m=0.0, half_m=1.0, instance_id=10, class_name="left", material=red, offset=(-5, 0))
    right = plane(z_m=0.0, half_m=1.0, instance_id=20, class_name="right", material=blue, offset=(5, 0))
    scene = Scene.from_meshes([left, right])
    o = np.array([[-5.0, 0, 1], [5.0, 0, 1], [0.0, 0, 1]])
    hits = scene.cast(o, [[0, 0, -1]] * 3)
    assert hits.instance_id.tolist() == [10, 20, -1]
    assert [scene.class_names[c] for c in hits.class_id[:2]] == ["left", "right"] and hits.class_id[2] == -1
    assert [scene.materials[m] for m in hits.material_id[:2]] == [red, blue] and hits.material_id[2] == -1
    np.testing.assert_allclose(hits.reflectance, [0.8, 0.2, 0.0], atol=1e-7)
    np.testing.assert_allclose(hits.albedo, [red.albedo, blue.albedo, (0, 0, 0)], atol=1e-7)
    assert scene.instance_names == {10: "left 10", 20: "right 20"}
    sub = hits.take(hits.hit)
    assert isinstance(sub, Hits) and len(sub) == 2 and sub.reflectance.tolist() == pytest.approx([0.8, 0.2])


def test_uv_is_interpolated_at_the_hit():
    rng = np.random.default_rng(4)
    scene = Scene.from_meshes([plane(z_m=0.0, half_m=10.0)])  # uv = (x + 10, y + 10) / 20
    o = np.column_stack([rng.uniform(-9, 9, (50, 2)), np.full(50, 3.0)])
    hits = scene.cast(o, [[0, 0, -1]] * 50)
    np.testing.assert_allclose(hits.uv, (o[:, :2] + 10) / 20, atol=1e-5)
    plain = Scene.from_meshes([SceneMesh(plane().vertices, plane().faces, 1, "g", default_material("g"))])
    assert np.isnan(plain.cast([0, 0, 1.0], [[0, 0, -1]]).uv).all()


def test_range_max_cuts_hits():
    scene = Scene.from_meshes([plane(z_m=0.0)])
    o = np.array([[0, 0, 5.0], [0, 0, 15.0], [0, 0, 10.0]])
    hits = scene.cast(o, [[0, 0, -2.0]] * 3, range_max_m=10.0)
    assert hits.hit.tolist() == [True, False, True]
    assert np.isinf(hits.t_m[1]) and np.isnan(hits.point_w[1]).all() and hits.instance_id[1] == -1
    per_ray = scene.cast(o, [[0, 0, -1.0]] * 3, range_max_m=[4.0, 20.0, 10.0])
    assert per_ray.hit.tolist() == [False, True, True]


def test_cast_any_segment_lengths():
    scene = Scene.from_meshes([plane(z_m=0.0)])
    o = np.array([[0, 0, 5.0]] * 4)
    d = np.array([[0, 0, -3.0], [0, 0, -1.0], [0, 0, -1.0], [0, 0, 1.0]])
    assert scene.cast_any(o, d, [4.9, 5.1, np.inf, np.inf]).tolist() == [False, True, True, False]
    assert scene.cast_any(o, d, 0.0).tolist() == [False] * 4


def test_clearance_against_plane_and_sphere_closed_forms():
    rng = np.random.default_rng(5)
    tm = trimesh.creation.icosphere(subdivisions=5, radius=3.0)  # facets within 1 mm of the sphere
    scene = Scene.from_meshes([SceneMesh(tm.vertices, tm.faces, 1, "ball", default_material("x")), plane(z_m=-20, half_m=500)])
    p = rng.normal(size=(300, 3))
    p = p / np.linalg.norm(p, axis=1, keepdims=True) * rng.uniform(3.5, 10, (300, 1))
    expected = np.minimum(np.linalg.norm(p, axis=1) - 3.0, p[:, 2] + 20.0)
    np.testing.assert_allclose(scene.clearance_m(p), expected, atol=2 * MM)
    small = trimesh.creation.box(extents=[1, 2, 3])
    q = rng.uniform(-4, 4, (200, 3))
    got = Scene.from_meshes([SceneMesh(small.vertices, small.faces, 0, "b", default_material("b"))]).clearance_m(q)
    outside = np.any(np.abs(q) > [0.5, 1, 1.5], axis=1)
    np.testing.assert_allclose(got[outside], reference_distance(small.vertices, small.faces, q[outside]), atol=1e-5)
    assert scene.clearance_m(np.zeros((0, 3))).shape == (0,)


def test_nearest_surface_labels_and_distances_against_closed_forms():
    rng = np.random.default_rng(8)
    tm = trimesh.creation.icosphere(subdivisions=5, radius=3.0)
    ball = Material("Foliage_test", (0.1, 0.4, 0.1), 0.45)
    scene = Scene.from_meshes([SceneMesh(tm.vertices, tm.faces, 7, "tree", ball), plane(z_m=-20, half_m=500)])
    p = rng.normal(size=(300, 3))
    p = p / np.linalg.norm(p, axis=1, keepdims=True) * rng.uniform(3.5, 10, (300, 1))
    to_ball, to_ground = np.linalg.norm(p, axis=1) - 3.0, p[:, 2] + 20.0
    got = scene.nearest_surface(p)
    np.testing.assert_allclose(got.distance_m, np.minimum(to_ball, to_ground), atol=2 * MM)
    np.testing.assert_allclose(got.distance_m, scene.clearance_m(p), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(got.point_w - p, axis=1), got.distance_m, atol=1e-9)
    on_ball = to_ball < to_ground
    assert (got.instance_id[on_ball] == 7).all() and (got.instance_id[~on_ball] == 1).all()
    names = np.array(scene.class_names)[got.class_id]
    assert (names[on_ball] == "tree").all() and (names[~on_ball] == "ground").all()
    assert {scene.materials[m].name for m in got.material_id[on_ball]} == {"Foliage_test"}
    # The nearest points lie on the (faceted) sphere and on the ground plane.
    np.testing.assert_allclose(np.linalg.norm(got.point_w[on_ball], axis=1), 3.0, atol=2 * MM)
    np.testing.assert_allclose(got.point_w[~on_ball, 2], -20.0, atol=MM)
    empty = scene.nearest_surface(np.zeros((0, 3)))
    assert empty.distance_m.shape == (0,) and empty.point_w.shape == (0, 3)


def test_far_from_origin_scene_keeps_millimetres():
    # UTM-like coordinates: float32 spacing at 5e5 m is 3 cm, so the scene must be cast shifted.
    east, north = 512_345.0, 5_432_100.0
    scene = Scene.from_meshes([plane(z_m=300.0, half_m=100.0, offset=(east, north))])
    assert np.abs(scene.raw_offset_m).max() > 0
    rng = np.random.default_rng(6)
    o = np.column_stack([east + rng.uniform(-20, 20, 100), north + rng.uniform(-20, 20, 100), np.full(100, 340.123)])
    d = np.column_stack([rng.uniform(-0.3, 0.3, (100, 2)), -np.ones(100)])
    hits = scene.cast(o, d)
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(hits.t_m, 40.123 / -unit[:, 2], atol=MM)
    np.testing.assert_allclose(hits.point_w[:, 2], 300.0, atol=MM)
    raw = scene.raw_scene_for(o, np.inf).cast_rays(o3d.core.Tensor.from_numpy(scene.raw_rays(o, d)))
    np.testing.assert_array_equal(raw["t_hit"].numpy(), hits.t_m)


def test_near_origin_scene_is_cast_in_world_coordinates():
    scene = Scene.from_meshes([plane(z_m=0.0)])
    assert (scene.raw_offset_m == 0).all()
    rays = np.array([[0, 0, 2, 0, 0, -1]], np.float32)
    raw = scene.raw_scene_for(np.array([0, 0, 2.0]), 10.0).cast_rays(o3d.core.Tensor(rays))
    assert raw["t_hit"].numpy()[0] == pytest.approx(2.0)


def test_deterministic_and_thread_count_independent():
    rng = np.random.default_rng(7)
    tm = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    meshes = [SceneMesh(tm.vertices, tm.faces, 3, "ball", default_material("x")), plane(z_m=-3)]
    o = rng.uniform(-6, 6, (3000, 3))
    d = rng.normal(size=(3000, 3))
    a = Scene.from_meshes(meshes)
    b = Scene.from_meshes(meshes)
    b.nthreads = 1
    ha, hb = a.cast(o, d), b.cast(o, d)
    for name in ("t_m", "hit", "point_w", "normal_w", "instance_id", "class_id", "material_id", "uv", "cos_incidence"):
        assert getattr(ha, name).tobytes() == getattr(hb, name).tobytes(), name
    assert a.clearance_m(o).tobytes() == b.clearance_m(o).tobytes()
    assert a.cast_any(o, d, 3.0).tobytes() == b.cast_any(o, d, 3.0).tobytes()


def test_empty_batch_and_shared_origin():
    scene = Scene.from_meshes([plane()])
    hits = scene.cast(np.zeros((0, 3)), np.zeros((0, 3)))
    assert hits.t_m.shape == (0,) and hits.point_w.shape == (0, 3) and hits.uv.shape == (0, 2)
    assert hits.instance_id.dtype == np.int64 and hits.class_id.dtype == np.int32
    shared = scene.cast([0, 0, 1.0], [[0, 0, -1], [0.1, 0, -1]])
    assert shared.hit.all()


def test_triangle_count_and_bounds():
    box = trimesh.creation.box(extents=[2, 4, 6])
    scene = Scene.from_meshes([box])  # a plain trimesh is accepted, labelled by index
    assert scene.triangle_count() == 12
    assert scene.bounds_m == pytest.approx((-1, -2, -3, 1, 2, 3))
    assert scene.class_names == ["default"] and scene.materials == [DEFAULT_MATERIALS["default"]]


def test_bad_input_is_named():
    scene = Scene.from_meshes([plane()])
    with pytest.raises(InputError, match=r"directions_w must be finite and non-zero; row 1"):
        scene.cast([0, 0, 1.0], [[0, 0, -1], [0, 0, 0]])
    with pytest.raises(InputError, match=r"directions_w must have shape \(N, 3\), got \(4, 2\)"):
        scene.cast([0, 0, 1.0], np.ones((4, 2)))
    with pytest.raises(InputError, match=r"origins_w has 2 rows, expected 3"):
        scene.cast(np.zeros((2, 3)), np.ones((3, 3)))
    with pytest.raises(InputError, match=r"origins_w must be finite"):
        scene.cast([[np.nan, 0, 0]], [[0, 0, 1.0]])
    with pytest.raises(InputError, match=r"range_max_m must be >= 0, got -1"):
        scene.cast([0, 0, 1.0], [[0, 0, -1]], range_max_m=-1)
    with pytest.raises(InputError, match=r"t_max must be >= 0, got nan"):
        scene.cast_any([0, 0, 1.0], [[0, 0, -1]], np.nan)
    with pytest.raises(InputError, match=r"points_w must have shape \(N, 3\)"):
        scene.clearance_m([1.0, 2.0])
    with pytest.raises(InputError, match=r"scene has no geometry"):
        Scene.from_meshes([])
    with pytest.raises(InputError, match=r"scene has no geometry"):
        Scene.from_meshes([SceneMesh(np.zeros((3, 3)), np.zeros((0, 3), int), 0, "x", default_material("x"))])
    with pytest.raises(InputError, match=r"mesh 'm': face indices must be in 0\.\.2, got 0\.\.3"):
        SceneMesh(np.zeros((3, 3)), [[0, 1, 3]], 0, "x", default_material("x"), name="m")
    with pytest.raises(InputError, match=r"uv must have shape \(V, 2\) or \(F, 3, 2\)"):
        SceneMesh(np.zeros((3, 3)), [[0, 1, 2]], 0, "x", default_material("x"), uv=np.zeros((2, 2)))
    with pytest.raises(InputError, match=r"material 'm' reflectance must satisfy 0.0 <= .* <= 1.0, got 1.5"):
        Material("m", (0.1, 0.2, 0.3), 1.5)
    with pytest.raises(InputError, match=r"material 'm' albedo must be 3 numbers"):
        Material("m", (0.1, 0.2), 0.5)
    with pytest.raises(InputError, match=r"meshes\[0\] must be a SceneMesh or a trimesh.Trimesh, got str"):
        Scene.from_meshes(["not a mesh"])


def test_default_materials_cover_the_classes():
    for name in ("tree", "trunk", "bark", "foliage", "crown", "ground", "building"):
        m = default_material(name.upper())
        assert 0 < m.reflectance < 1 and m.name == name
    assert default_material("spaceship") is DEFAULT_MATERIALS["default"]
    assert DEFAULT_MATERIALS["foliage"].reflectance > DEFAULT_MATERIALS["bark"].reflectance  # NIR leaf plateau


def test_cast_unit_rays_matches_cast():
    rng = np.random.default_rng(8)
    tm = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    scene = Scene.from_meshes([SceneMesh(tm.vertices, tm.faces, 4, "ball", default_material("x")), plane(z_m=-3)])
    o = rng.uniform(-6, 6, (500, 3))
    d = rng.normal(size=(500, 3))
    rays = np.hstack([o, d / np.linalg.norm(d, axis=1, keepdims=True)]).astype(np.float32)
    a, b = scene.cast(o, d, range_max_m=7.0), scene.cast_unit_rays(rays, range_max_m=7.0)
    np.testing.assert_allclose(a.t_m, b.t_m, atol=1e-5)
    assert (a.instance_id == b.instance_id).all() and (a.hit == b.hit).all()
    with pytest.raises(InputError, match=r"rays_w must be a float32 array of shape \(N, 6\)"):
        scene.cast_unit_rays(rays.astype(np.float64))


def test_hits_is_a_frozen_dataclass_with_lazy_fields():
    import dataclasses

    scene = Scene.from_meshes([plane(z_m=0.0, instance_id=3)])
    hits = scene.cast([0, 0, 2.0], [[0, 0, -1.0], [0, 0, 1.0]])
    assert [f.name for f in dataclasses.fields(Hits)][:9] == [
        "t_m", "hit", "point_w", "normal_w", "instance_id", "class_id", "material_id", "uv", "cos_incidence"]
    from uasim.scenes.raycast import _LAZY

    assert hits.__dict__["instance_id"] is _LAZY  # not computed until read
    assert hits.instance_id.tolist() == [3, -1]
    with pytest.raises(dataclasses.FrozenInstanceError):
        hits.t_m = np.zeros(2)
    moved = dataclasses.replace(hits, t_m=hits.t_m + 1)
    assert moved.t_m[0] == pytest.approx(3.0) and moved.instance_id.tolist() == [3, -1]
    np.testing.assert_allclose(moved.point_w[0], [0, 0, 0], atol=1e-6)
    with pytest.raises(TypeError, match=r"Hits\(\) missing field\(s\): point_w"):
        Hits(np.zeros(1), np.zeros(1, bool))


def test_small_casts_with_a_range_match_the_reference_and_the_direct_cast(monkeypatch):
    # Small casts with a finite range take the bounded any-hit test first (Scene._cast_within).
    from uasim.scenes import raycast

    rng = np.random.default_rng(9)
    tm = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    box = trimesh.creation.box(extents=[1, 2, 3])
    box.apply_translation([-6.0, 0, 0])
    scene = Scene.from_meshes([SceneMesh(tm.vertices, tm.faces, 1, "sphere", default_material("x")),
                               SceneMesh(box.vertices, box.faces, 2, "box", default_material("building"))])
    n = 800
    o = rng.uniform(-9, 9, (n, 3))
    d = rng.uniform(-4, 4, (n, 3)) - o
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    v = np.vstack([tm.vertices, box.vertices])
    f = np.vstack([tm.faces, box.faces + len(tm.vertices)])
    t_ref, face_ref = reference_cast(v, f, o, unit)
    range_m = 6.5
    within = np.isfinite(t_ref) & (t_ref <= range_m)
    small = scene.cast(o, d, range_max_m=range_m)
    assert n <= raycast.SMALL_CAST_RAYS
    assert within.sum() > 80 and (np.isfinite(t_ref) & ~within).sum() > 80  # hits both near and beyond 6.5 m
    assert (small.hit == within).all()
    np.testing.assert_allclose(small.t_m[within], t_ref[within], atol=MM)
    assert (small.instance_id[within] == np.where(face_ref < len(tm.faces), 1, 2)[within]).all()
    monkeypatch.setattr(raycast, "SMALL_CAST_RAYS", 0)  # the same rays cast directly
    direct = scene.cast(o, d, range_max_m=range_m)
    for name in ("t_m", "hit", "instance_id", "class_id", "cos_incidence"):
        assert getattr(small, name).tobytes() == getattr(direct, name).tobytes(), name
    # equal values; a miss's 0 may carry the sign of the far triangle's normal in the direct cast
    np.testing.assert_array_equal(small.normal_w, direct.normal_w)
    np.testing.assert_array_equal(small.point_w, direct.point_w)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_bbox_kernel_equals_column_reductions(dtype):
    from uasim.scenes.raycast import _bbox

    rng = np.random.default_rng(7)
    pts = rng.normal(0.0, 1e3, (5000, 6)).astype(dtype)
    lo, hi = _bbox(pts)
    assert lo.dtype == hi.dtype == np.float64
    assert lo.tolist() == pts[:, :3].min(axis=0).tolist() and hi.tolist() == pts[:, :3].max(axis=0).tolist()
    for row in (0, 17):  # a NaN in a column (first row or later) makes that column's bounds NaN
        bad = pts.copy()
        bad[row, 1] = np.nan
        lo, hi = _bbox(bad)
        assert np.isnan(lo[1]) and np.isnan(hi[1])
        assert lo[[0, 2]].tolist() == pts[:, [0, 2]].min(axis=0).tolist()
        assert hi[[0, 2]].tolist() == pts[:, [0, 2]].max(axis=0).tolist()
    strided = pts[:, 3:]  # not C-contiguous: the column reductions
    assert _bbox(strided)[0].tolist() == strided.min(axis=0).tolist()


def test_length_arrays_are_checked_in_one_pass_and_by_numpy_alike():
    from uasim.scenes.raycast import _as_lengths

    good = np.linspace(0.0, 5.0, 1000)
    assert _as_lengths("r", good, 1000).tolist() == good.tolist()
    assert _as_lengths("r", np.r_[good, np.inf][1:], 1000)[-1] == np.inf
    for bad, word in ((-1.0, "-1.0"), (np.nan, "nan")):
        for arr in (np.r_[good[:-1], bad], np.repeat(np.r_[good[:-1], bad], 2)[::2]):  # contiguous, strided
            with pytest.raises(InputError, match=rf"r must be >= 0, got {word}"):
                _as_lengths("r", arr, 1000)
    with pytest.raises(InputError, match=r"r must be >= 0, got inf"):
        _as_lengths("r", np.r_[good[:-1], np.inf], 1000, allow_inf=False)


def test_openmp_threads_wait_passively_unless_the_user_says_otherwise():
    import os
    import subprocess
    import sys

    code = "import os, uasim._numba; print(os.environ['OMP_WAIT_POLICY'])"
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "PASSIVE"
    out = subprocess.run([sys.executable, "-c", code], env={**env, "OMP_WAIT_POLICY": "ACTIVE"}, capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == "ACTIVE"


def test_checked_lengths_are_checked_once_and_cast_like_an_array():
    from uasim.scenes.raycast import CheckedLengths

    v = np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], float)
    scene = Scene.from_meshes([SceneMesh(v, np.array([[0, 1, 2], [0, 2, 3]]), 1, "ground", default_material("ground"))])
    origins = np.array([[0.0, 0.0, 3.0], [1.0, 0.0, 5.0], [0.0, 1.0, 2.0]])
    down = np.tile([0.0, 0.0, -1.0], (3, 1))
    ranges = np.array([4.0, 4.0, 1.5])
    checked = CheckedLengths(ranges)
    ranges[0] = 0.1  # the table keeps its own copy
    a = scene.cast(origins, down, range_max_m=checked)
    b = scene.cast(origins, down, range_max_m=np.array([4.0, 4.0, 1.5]))
    assert a.hit.tolist() == b.hit.tolist() == [True, False, False] and a.t_m.tobytes() == b.t_m.tobytes()
    assert checked.max_m == 4.0 and not checked.values.flags.writeable and len(checked) == 3
    with pytest.raises(InputError, match=r"range_max_m must be >= 0, got -1.0"):
        CheckedLengths([1.0, -1.0])
    with pytest.raises(InputError, match=r"range_max_m holds 3 ranges for 2 rays"):
        scene.cast(origins[:2], down[:2], range_max_m=checked)


def test_is_rotation_checks_every_matrix_of_a_stack():
    from uasim.frames import world_from_body
    from uasim.scenes.raycast import is_rotation

    stack = np.stack([world_from_body(0.0, 0.0, 0.0, psi, 0.1 * psi, -0.05 * psi)[:3, :3]
                      for psi in np.linspace(-3.0, 3.0, 500)])
    assert is_rotation(stack) and is_rotation(stack[7])
    for bad in (2.0 * np.eye(3), np.diag([1.0, 1.0, -1.0]) @ np.array([[0, 1, 0], [1, 0, 0], [0, 0, 1.0]]) * 1.01,
                np.full((3, 3), np.nan)):
        broken = stack.copy()
        broken[321] = bad
        assert not is_rotation(broken) and not is_rotation(bad)
    assert not is_rotation(np.eye(4)) and not is_rotation(np.zeros((2, 2, 3, 3)))
