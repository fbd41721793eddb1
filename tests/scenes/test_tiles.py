"""Instanced forests: tiles around the query, low detail far away, bounded cost, exact answers."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSemantics, Vt

from uasim.scenes.loading import load_scene
from uasim.errors import InputError

TRUNK_RADIUS_M = 0.3
TRUNK_HEIGHT_M = 10.0


def cylinder_arrays(segments: int, radius: float, height: float):
    """A closed vertical cylinder: quad sides and two n-gon caps (so loading must fan-triangulate)."""
    a = np.arange(segments) * 2 * np.pi / segments
    ring = np.column_stack([radius * np.cos(a), radius * np.sin(a)])
    points = np.vstack([np.column_stack([ring, np.zeros(segments)]), np.column_stack([ring, np.full(segments, height)])])
    i = np.arange(segments)
    j = (i + 1) % segments
    quads = np.column_stack([i, j, j + segments, i + segments])
    bottom = i[::-1]
    top = i + segments
    counts = [4] * segments + [segments, segments]
    indices = np.concatenate([quads.ravel(), bottom, top])
    return points, counts, indices


def triangles_of(segments: int) -> int:
    return 2 * segments + 2 * (segments - 2)


def write_forest(path, xy, ids, *, full_segments=32, low_segments=6, ground_half_m=None, yaw_rad=None):
    """A forestgen-contract stage: /World/Forest PointInstancer, one cylinder-trunk prototype with lod."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    if ground_half_m is not None:
        g = ground_half_m
        ground = UsdGeom.Mesh.Define(stage, "/World/Terrain")
        ground.CreatePointsAttr([(-g, -g, 0), (g, -g, 0), (g, g, 0), (-g, g, 0)])
        ground.CreateFaceVertexCountsAttr([4])
        ground.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        UsdSemantics.LabelsAPI.Apply(ground.GetPrim(), "class").CreateLabelsAttr(["ground"])
    inst = UsdGeom.PointInstancer.Define(stage, "/World/Forest")
    UsdGeom.Scope.Define(stage, "/World/Forest/Prototypes")
    proto = UsdGeom.Xform.Define(stage, "/World/Forest/Prototypes/pine")
    prim = proto.GetPrim()
    UsdSemantics.LabelsAPI.Apply(prim, "class").CreateLabelsAttr(["tree"])
    UsdSemantics.LabelsAPI.Apply(prim, "species").CreateLabelsAttr(["pine"])
    for name, value in (("uasim:refHeight", TRUNK_HEIGHT_M), ("uasim:refCrownRadius", 2.0),
                        ("uasim:refTrunkRadius", TRUNK_RADIUS_M), ("uasim:refCrownBase", 4.0)):
        prim.CreateAttribute(name, Sdf.ValueTypeNames.Float, custom=True).Set(value)
    vset = prim.GetVariantSets().AddVariantSet("lod")
    for detail, segments in (("low", low_segments), ("full", full_segments)):
        vset.AddVariant(detail)
        vset.SetVariantSelection(detail)
        with vset.GetVariantEditContext():
            points, counts, indices = cylinder_arrays(segments, TRUNK_RADIUS_M, TRUNK_HEIGHT_M)
            mesh = UsdGeom.Mesh.Define(stage, "/World/Forest/Prototypes/pine/Trunk")
            mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
            mesh.CreateFaceVertexCountsAttr(counts)
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices.astype(np.int32)))
    inst.CreatePrototypesRel().SetTargets([proto.GetPath()])
    n = len(xy)
    positions = np.column_stack([xy, np.zeros(n)]).astype(np.float32)
    inst.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(positions))
    yaw = np.zeros(n) if yaw_rad is None else np.asarray(yaw_rad)
    quats = np.zeros((n, 4), np.float16)
    quats[:, 2], quats[:, 3] = np.sin(yaw / 2), np.cos(yaw / 2)
    inst.CreateOrientationsAttr(Vt.QuathArray.FromNumpy(quats))
    inst.CreateScalesAttr(Vt.Vec3fArray.FromNumpy(np.ones((n, 3), np.float32)))
    inst.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(np.zeros(n, np.int32)))
    inst.CreateIdsAttr(Vt.Int64Array.FromNumpy(np.asarray(ids, np.int64)))
    stage.GetRootLayer().Save()
    return path


def grid(n_side: int, spacing_m: float) -> np.ndarray:
    """Tree bases on a square grid centred on the origin."""
    c = (np.arange(n_side) - (n_side - 1) / 2) * spacing_m
    x, y = np.meshgrid(c, c, indexing="ij")
    return np.column_stack([x.ravel(), y.ravel()])


@pytest.fixture(scope="module")
def forest(tmp_path_factory):
    xy = grid(12, 5.0)  # 144 trees, 55 m across
    ids = 1000 + 7 * np.arange(len(xy))
    path = write_forest(tmp_path_factory.mktemp("forest") / "forest.usdc", xy, ids, ground_half_m=40.0)
    return path, xy, ids


def rays_at_trees(xy, from_offset_m=(-2.0, 0.0), z_m=1.5):
    """Horizontal rays from beside each tree toward its axis."""
    off = np.asarray(from_offset_m, float)
    o = np.column_stack([xy + off, np.full(len(xy), z_m)])
    d = np.column_stack([np.broadcast_to(-off, (len(xy), 2)), np.zeros(len(xy))])
    return o, d


def test_forest_hits_report_tree_ids_and_ranges(forest):
    path, xy, ids = forest
    scene = load_scene(path, tile_size_m=16.0, lod_distance_m=1000.0)
    o, d = rays_at_trees(xy)
    hits = scene.cast(o, d, range_max_m=5.0)
    assert hits.hit.all()
    assert (hits.instance_id == ids).all()
    assert all(scene.class_names[c] == "tree" for c in hits.class_id)
    # 32 segments have a vertex at angle 180 deg: the ray meets the polygon exactly at the radius
    np.testing.assert_allclose(hits.t_m, 2.0 - TRUNK_RADIUS_M, atol=1e-3)
    assert scene.instance_names[int(ids[5])] == f"tree {ids[5]}"
    assert len(scene.instance_names) == len(ids) + 1  # the trees and the terrain
    down = scene.cast([0.0, 2.5, 5.0], [[0, 0, -1.0]])
    assert scene.class_names[down.class_id[0]] == "ground" and down.instance_id[0] == ids.max() + 1


def test_far_apart_origins_build_different_tile_sets(forest):
    path, xy, ids = forest
    scene = load_scene(path, tile_size_m=16.0)
    west = np.array([-25.0, 0.0, 1.5])
    east = np.array([25.0, 0.0, 1.5])
    a = scene.cast(west, [[1.0, 1.0, 0]], range_max_m=8.0)  # toward the tree at (-22.5, 2.5)
    tiles_west = set(scene.active_tiles)
    b = scene.cast(east, [[-1.0, 1.0, 0]], range_max_m=8.0)  # toward the tree at (22.5, 2.5)
    tiles_east = set(scene.active_tiles)
    assert tiles_west and tiles_east and not (tiles_west & tiles_east)
    assert a.hit[0] and b.hit[0]
    # each origin's hit is the nearest tree on its side of the forest
    assert xy[np.flatnonzero(ids == a.instance_id[0])[0], 0] < 0 < xy[np.flatnonzero(ids == b.instance_id[0])[0], 0]


def test_far_tiles_use_low_detail(forest):
    path, xy, ids = forest
    scene = load_scene(path, tile_size_m=16.0, lod_distance_m=10.0)
    origin = np.array([-27.5 - 2.0, -27.5 - 2.5, 1.5])  # beside the south-west corner tree
    scene.cast(origin, [[1.0, 0, 0]], range_max_m=200.0)
    details = {d for *_, d in scene.active_tiles}
    assert details == {"full", "low"}
    # count: full trunks in full tiles, low trunks in low tiles, plus the terrain's 2 triangles
    layer = scene._layers[0]
    n_full = sum(int(layer.counts[t]) for (li, t), d in scene._active.tiles.items() if d == "full")
    n_low = len(ids) - n_full
    assert scene.triangle_count() == n_full * triangles_of(32) + n_low * triangles_of(6) + 2
    # From 32.5 m south of the south-east tree, a ray along +y meets the low hexagon's flat side
    # (apothem r cos 30 deg); in full detail it meets the 32-gon's vertex at the radius.
    probe_o, probe_d = [27.5, -60.0, 1.5], [[0, 1.0, 0]]
    far = np.flatnonzero((xy[:, 0] == 27.5) & (xy[:, 1] == -27.5))[0]
    hits = scene.cast(probe_o, probe_d)
    assert hits.instance_id[0] == ids[far]
    assert hits.t_m[0] == pytest.approx(32.5 - TRUNK_RADIUS_M * np.cos(np.pi / 6), abs=1e-3)
    full = load_scene(path, tile_size_m=16.0, lod_distance_m=1000.0).cast(probe_o, probe_d)
    assert full.t_m[0] == pytest.approx(32.5 - TRUNK_RADIUS_M, abs=1e-3)


def test_triangle_count_bounded_when_forest_grows_10x(tmp_path):
    spacing = 5.0
    counts = []
    for n_side in (12, 38):  # 144 and 1444 trees at the same density
        xy = grid(n_side, spacing)
        path = write_forest(tmp_path / f"f{n_side}.usdc", xy, np.arange(len(xy)))
        scene = load_scene(path, tile_size_m=16.0, lod_distance_m=10.0)
        hits = scene.cast([2.5, 2.5, 1.5], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], range_max_m=20.0)
        assert hits.hit.all()
        counts.append((scene.triangle_count(), len(xy) * triangles_of(32)))
    (small, _), (big, big_total) = counts
    assert big <= 1.5 * small
    assert big < big_total / 5


def test_tile_cache_and_rebuilds(forest):
    path, xy, ids = forest
    scene = load_scene(path, tile_size_m=16.0)
    a, b = np.array([-20.0, 0, 1.5]), np.array([20.0, 0, 1.5])
    scene.cast(a, [[1.0, 0, 0]], range_max_m=6.0)
    builds, tiles = scene.scene_builds, scene.tile_builds
    scene.cast(a + [0.5, 0, 0], [[1.0, 0, 0]], range_max_m=6.0)  # same tiles: no rebuild
    assert (scene.scene_builds, scene.tile_builds) == (builds, tiles)
    scene.cast(b, [[1.0, 0, 0]], range_max_m=6.0)
    assert scene.scene_builds == builds + 1 and scene.tile_builds > tiles
    tiles = scene.tile_builds
    scene.cast(a, [[1.0, 0, 0]], range_max_m=6.0)  # back west: a new scene, tiles from the cache
    assert scene.scene_builds == builds + 2 and scene.tile_builds == tiles


def test_results_do_not_depend_on_history(forest):
    path, xy, ids = forest
    rng = np.random.default_rng(11)
    d = rng.normal(size=(2000, 3))
    a, b = np.array([-20.0, 3.0, 2.0]), np.array([21.0, -4.0, 2.0])
    fresh = load_scene(path, tile_size_m=16.0, lod_distance_m=12.0)
    first = fresh.cast(a, d, range_max_m=30.0)
    fresh.cast(b, d, range_max_m=30.0)
    fresh.cast(np.vstack([a, b]), d[:2], range_max_m=60.0)  # a superset of tiles
    again = fresh.cast(a, d, range_max_m=30.0)
    other = load_scene(path, tile_size_m=16.0, lod_distance_m=12.0)
    other.nthreads = 1
    third = other.cast(a, d, range_max_m=30.0)
    for name in ("t_m", "instance_id", "point_w", "normal_w", "class_id"):
        assert getattr(first, name).tobytes() == getattr(again, name).tobytes() == getattr(third, name).tobytes()


def test_clearance_over_tiles_is_exact(forest):
    path, xy, ids = forest
    scene = load_scene(path, tile_size_m=16.0)
    rng = np.random.default_rng(12)
    p = np.column_stack([rng.uniform(-30, 30, (200, 2)), np.full(200, 5.0)])
    far = np.array([[80.0, 0.0, 5.0], [0.0, -70.0, 5.0]])  # outside the forest: the second pass
    p = np.vstack([p, far])
    axis = np.min(np.linalg.norm(p[:, None, :2] - xy[None], axis=2), axis=1)
    p, axis = p[axis > TRUNK_RADIUS_M + 0.05], axis[axis > TRUNK_RADIUS_M + 0.05]  # outside the trunks
    to_trunk = axis - TRUNK_RADIUS_M
    # ground plane z = 0 within +-40 m
    gx = np.maximum(np.abs(p[:, 0]) - 40.0, 0.0)
    gy = np.maximum(np.abs(p[:, 1]) - 40.0, 0.0)
    to_ground = np.sqrt(gx**2 + gy**2 + p[:, 2] ** 2)
    expected = np.minimum(to_trunk, to_ground)
    # the 32-gon lies inside the circle by at most r (1 - cos(pi / 32)) = 1.4 mm
    np.testing.assert_allclose(scene.clearance_m(p), expected, atol=2e-3)


def test_cast_any_and_infinite_range_over_forest(forest):
    path, xy, ids = forest
    scene = load_scene(path, tile_size_m=16.0)
    o, d = rays_at_trees(xy[:10])
    assert not scene.cast_any(o, d, 1.65).any()  # 2 - r = 1.7 m to the trunk
    assert scene.cast_any(o, d, 1.75).all()
    assert scene.cast_any(o, d, np.inf).all()
    scene.cast([0, 0, 50.0], [[0, 0, 1.0]])  # infinite range: every tile
    assert len(scene.active_tiles) == scene._layers[0].tile_count


def test_bad_tile_parameters(forest):
    path, *_ = forest
    with pytest.raises(InputError, match=r"tile_size_m must be > 0, got 0"):
        load_scene(path, tile_size_m=0)
    with pytest.raises(InputError, match=r"lod_distance_m must be >= 0, got -5"):
        load_scene(path, lod_distance_m=-5)


def test_yawed_instances_and_tree_table(tmp_path):
    xy = np.array([[0.0, 0.0], [6.0, 0.0]])
    path = write_forest(tmp_path / "yaw.usda", xy, [4, 9], yaw_rad=[0.0, np.pi / 2])
    scene = load_scene(path)
    table = scene.tree_table
    assert table is not None and list(table.id) == [4, 9]
    np.testing.assert_allclose(table.yaw_rad, [0.0, np.pi / 2], atol=1e-3)
    # Low-detail hexagons (vertices at 0, 60, ... deg), the second turned by 90 deg: rays along +y
    # from far south meet the first on a flat side (apothem r cos 30 deg), the second on a vertex.
    low = load_scene(path, lod_distance_m=0.0)
    hits = low.cast([[0.0, -40, 1], [6.0, -40, 1]], [[0, 1.0, 0], [0, 1.0, 0]])
    assert {d for *_, d in low.active_tiles} == {"low"}
    assert hits.instance_id.tolist() == [4, 9]
    np.testing.assert_allclose(hits.t_m, [40.0 - TRUNK_RADIUS_M * np.cos(np.pi / 6), 40.0 - TRUNK_RADIUS_M], atol=2e-3)


def test_gf_quaternion_order_assumption():
    # the loader reads (i, j, k, real) from Gf quaternion arrays; pin it
    q = np.asarray(Vt.QuathArray([Gf.Quath(0.5, 0.1, 0.2, 0.3)]), np.float64)
    np.testing.assert_allclose(q[0], [0.1, 0.2, 0.3, 0.5], atol=1e-3)


# -- Scene.prepare: one Open3D scene along a planned route --------------------------------------------


def _route(n: int = 12):
    """A straight west-east route through the forest at 1.5 m, 4 m between points."""
    return np.column_stack([np.linspace(-22.0, 22.0, n), np.zeros(n), np.full(n, 1.5)])


def test_prepared_scene_answers_queries_near_the_route_exactly(forest):
    path, xy, ids = forest
    # Reference: no tiles reused, every tree in full detail (lod beyond the forest).
    reference = load_scene(path, tile_size_m=16.0, lod_distance_m=1000.0)
    scene = load_scene(path, tile_size_m=16.0, lod_distance_m=5.0)  # alone, far trees would be low detail
    assert scene.prepare(_route(), 17.0)  # clearance's first pass reaches 16 m
    builds = scene.scene_builds
    rng = np.random.default_rng(3)
    d = rng.normal(size=(500, 3))
    for origin in ([-20.0, 0.5, 1.5], [3.0, -1.0, 1.5], [21.0, 1.0, 2.0]):
        got = scene.cast(origin, d, range_max_m=8.0)  # within 17 - 8 m of a route point: prepared
        want = reference.cast(origin, d, range_max_m=8.0)
        # The same triangles in another Embree scene: ranges to the float32 rounding of the hit
        assert (got.hit == want.hit).all() and 0 < got.hit.sum() < len(d)
        np.testing.assert_allclose(got.t_m[got.hit], want.t_m[want.hit], rtol=1e-6)
        np.testing.assert_allclose(got.normal_w, want.normal_w, atol=1e-6)
        for name in ("instance_id", "class_id"):
            assert getattr(got, name).tobytes() == getattr(want, name).tobytes()
    for p in ([[-10.0, 0.5, 1.5]], [[10.0, -0.5, 3.0]]):  # clearance's first pass reaches 16 m
        np.testing.assert_allclose(scene.clearance_m(p), reference.clearance_m(p), rtol=1e-6)
    assert scene.scene_builds == builds  # no scene built after prepare()


def test_prepared_scene_holds_the_instances_within_reach(forest):
    path, xy, ids = forest
    scene = load_scene(path, tile_size_m=16.0)
    route = _route()
    assert scene.prepare(route, 6.0)
    pad = scene._layers[0].pad_m  # the trunk radius: the largest base-to-geometry distance
    near = np.min(np.linalg.norm(xy[:, None, :] - route[None, :, :2], axis=2), axis=1) <= 6.0 + pad
    # every chosen trunk plus the 2 terrain triangles; fewer than the whole forest
    assert scene._prepared.triangle_count == near.sum() * triangles_of(32) + 2
    assert 0 < near.sum() < len(xy) / 2
    assert set(np.unique(scene._prepared.instance[:-1])) == set(ids[near]) | {ids.max() + 1}


def test_queries_beyond_the_prepared_reach_build_their_own_scene(forest):
    path, xy, ids = forest
    scene = load_scene(path, tile_size_m=16.0, lod_distance_m=10.0)
    plain = load_scene(path, tile_size_m=16.0, lod_distance_m=10.0)
    assert scene.prepare(_route(), 10.0)
    builds = scene.scene_builds
    d = np.random.default_rng(4).normal(size=(300, 3))
    for origin, range_m in (([0.0, 25.0, 1.5], 4.0), ([0.0, 0.0, 1.5], 30.0)):  # too far off, too long
        got = scene.cast(origin, d, range_max_m=range_m)
        want = plain.cast(origin, d, range_max_m=range_m)  # the same tiles at the same detail
        assert got.t_m.tobytes() == want.t_m.tobytes()
        assert got.instance_id.tobytes() == want.instance_id.tobytes()
    assert scene.scene_builds == builds + 2
    # back near the route: the prepared scene again, whatever came before
    scene.cast([0.0, 0.0, 1.5], d, range_max_m=5.0)
    assert scene.scene_builds == builds + 2


def test_prepare_limits_and_bad_input(forest):
    path, *_ = forest
    scene = load_scene(path, tile_size_m=16.0)
    assert not scene.prepare(_route(), 12.0, max_triangles=1000)  # too big: nothing prepared
    assert scene._prepared is None
    with pytest.raises(InputError, match=r"range_m must be >= 0, got -1"):
        scene.prepare(_route(), -1.0)
    with pytest.raises(InputError, match=r"range_m must be finite, got inf"):
        scene.prepare(_route(), np.inf)
    with pytest.raises(InputError, match=r"points_w must have shape \(N, 3\)"):
        scene.prepare([[0.0, 1.0]], 5.0)


def test_instance_plan_bounds_hold_every_surface_of_the_instance(forest):
    """Trunks of radius 0.3 m at known bases, and a ground square (a static mesh)."""
    path, xy, ids = forest
    forest = load_scene(path)
    for k in (0, 77, 143):
        lo, hi = forest.instance_plan_bounds(int(ids[k]))
        # Contains the trunk's circle; no larger than the prototype's box corners (radius * sqrt 2).
        assert np.all(lo <= xy[k] - TRUNK_RADIUS_M + 1e-6) and np.all(hi >= xy[k] + TRUNK_RADIUS_M - 1e-6)
        assert np.all(lo >= xy[k] - TRUNK_RADIUS_M * np.sqrt(2) - 1e-6)
        assert np.all(hi <= xy[k] + TRUNK_RADIUS_M * np.sqrt(2) + 1e-6)
    # Every surface point a ray finds lies in the box of the instance it is labelled with.
    rng = np.random.default_rng(3)
    origins = np.column_stack([rng.uniform(-30.0, 30.0, (4000, 2)), rng.uniform(0.5, 9.0, 4000)])
    d = rng.normal(size=(4000, 3))
    hits = forest.cast(origins, d / np.linalg.norm(d, axis=1, keepdims=True), range_max_m=80.0)
    assert hits.hit.sum() > 1500 and len(np.unique(hits.instance_id[hits.hit])) > 100
    for inst in np.unique(hits.instance_id[hits.hit]):
        box = forest.instance_plan_bounds(int(inst))
        p = hits.point_w[hits.hit & (hits.instance_id == inst), :2]
        assert box is not None and np.all(p >= box[0] - 1e-4) and np.all(p <= box[1] + 1e-4)
    assert forest.instance_plan_bounds(999_999) is None
