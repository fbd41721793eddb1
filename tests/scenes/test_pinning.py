"""Fast paths of the ray-casting core: occlusion segments, lazy hit selection, pinned geometry."""

import numpy as np
import pytest
import trimesh

from uasim.forestgen.forest import ForestConfig, generate_forest
from uasim.forestgen.usd import write_usd
from uasim.scenes.loading import load_scene
from uasim.scenes.materials import Material
from uasim.scenes.raycast import Scene, SceneMesh

BARK = Material("bark", (0.3, 0.2, 0.1), 0.4)


@pytest.fixture(scope="module")
def posts():
    meshes = []
    for i, (x, y) in enumerate([(5, 0), (0, 5), (-5, -5), (8, 8)]):
        m = trimesh.creation.cylinder(radius=0.5, height=10.0, sections=32)
        m.apply_translation((x, y, 5.0))
        meshes.append(SceneMesh(np.asarray(m.vertices), np.asarray(m.faces), i + 1, "tree", BARK))
    return Scene.from_meshes(meshes)


@pytest.fixture(scope="module")
def forest_path(tmp_path_factory):
    config = ForestConfig(size_m=(600.0, 600.0), density_per_m2=0.004, seed=5)
    return write_usd(generate_forest(config), tmp_path_factory.mktemp("f") / "forest.usdc")


def test_segments_agree_with_cast_any(posts):
    rng = np.random.default_rng(0)
    starts = rng.uniform(-10, 10, size=(500, 3)) * [1, 1, 0.4] + [0, 0, 5]
    vec = rng.normal(size=(500, 3)) * rng.uniform(0.5, 15, size=(500, 1))
    length = np.linalg.norm(vec, axis=1)
    want = posts.cast_any(starts, vec / length[:, None], length)
    got = posts.cast_any_segments(np.hstack([starts, vec]).astype(np.float32))
    assert want.any() and not want.all()
    np.testing.assert_array_equal(got, want)


def test_lazy_take_equals_eager_selection(posts):
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(400, 3))
    hits = posts.cast(np.zeros(3) + [0, 0, 5], dirs)
    mask = rng.random(400) < 0.5
    lazy = hits.take(mask)  # before any field is read
    eager = posts.cast(np.zeros(3) + [0, 0, 5], dirs)
    for name in ("t_m", "hit", "point_w", "normal_w", "instance_id", "class_id", "material_id", "cos_incidence"):
        np.testing.assert_array_equal(getattr(lazy, name), getattr(eager, name)[mask], err_msg=name)
    np.testing.assert_array_equal(lazy.reflectance, eager.reflectance[mask])


def _primary(scene, origin):
    dirs = np.random.default_rng(2).normal(size=(2000, 3)) * [1, 1, 0.2]
    return scene.cast(origin, dirs, range_max_m=150.0)


def _shadows(scene, hits):
    sun = np.array([0.3, 0.2, 0.9]) / np.linalg.norm([0.3, 0.2, 0.9])
    starts = hits.point_w[hits.hit] + 1e-3 * hits.normal_w[hits.hit]
    return scene.cast_any(starts, np.tile(sun, (len(starts), 1)), 60.0)


def _details(scene):
    return {tile[:3]: tile[3] for tile in scene.active_tiles}


def test_pinned_block_keeps_the_first_querys_detail_and_ignores_history(forest_path):
    origin = np.array([0.0, 0.0, 8.0])
    fresh = load_scene(forest_path)
    with fresh.pin_geometry():
        hits_a = _primary(fresh, origin)
        first = _details(fresh)
        assert "low" in first.values() and "full" in first.values()
        shadow_a = _shadows(fresh, hits_a)
        after = _details(fresh)
        # Shadow rays from far (low-detail) hits test the same low-detail trees the primary rays hit.
        assert all(after[k] == v for k, v in first.items())
    unpinned = load_scene(forest_path)
    _shadows(unpinned, _primary(unpinned, origin))
    assert any(_details(unpinned).get(k) != v for k, v in first.items())  # without the pin, detail changes
    used = load_scene(forest_path)
    used.cast(np.array([250.0, 250.0, 8.0]), np.array([[1.0, 0.0, 0.0]]), range_max_m=40.0)  # other history
    with used.pin_geometry():
        hits_b = _primary(used, origin)
        shadow_b = _shadows(used, hits_b)
    np.testing.assert_array_equal(hits_a.t_m, hits_b.t_m)
    np.testing.assert_array_equal(hits_a.instance_id, hits_b.instance_id)
    np.testing.assert_array_equal(shadow_a, shadow_b)
