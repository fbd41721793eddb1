"""Understory and deadwood: densities, determinism, their own classes, and no change to the trees."""

import numpy as np
import pytest

from uasim.errors import InputError
from uasim.forestgen.forest import ForestConfig, generate_forest
from uasim.forestgen.understory import CLASSES, understory_meshes
from uasim.forestgen.usd import read_tree_table, validate_stage, write_usd

BASE = dict(size_m=(200.0, 200.0), density_per_m2=0.003, seed=6)
UNDER = dict(shrub_density_per_m2=0.02, log_density_per_m2=0.004, rock_density_per_m2=0.01)


def test_counts_follow_the_densities_and_the_trees_stay_put():
    plain, rich = generate_forest(ForestConfig(**BASE)), generate_forest(ForestConfig(**BASE, **UNDER))
    area = 200.0 * 200.0
    for kind, field in (("shrub", "shrub_density_per_m2"), ("log", "log_density_per_m2"),
                        ("rock", "rock_density_per_m2")):
        n = int(np.sum(rich.understory.kind == kind))
        mean = UNDER[field] * area
        assert abs(n - mean) < 4 * np.sqrt(mean), kind  # Poisson: within 4 sigma
    np.testing.assert_array_equal(plain.table.x_m, rich.table.x_m)  # its own random stream
    assert plain.understory.count == 0
    # Off by default: the forest's parameters (and flight case ids) are those it had before.
    assert not any("density_per_m2" in k and k != "density_per_m2" for k in ForestConfig(**BASE).to_dict())


def test_understory_has_its_own_classes_in_the_file_and_the_scene(tmp_path):
    from uasim.scenes.loading import load_scene

    forest = generate_forest(ForestConfig(**BASE, **UNDER))
    path = write_usd(forest, tmp_path / "f.usdc")
    assert validate_stage(path) == []
    assert len(read_tree_table(path)) == len(forest.table)  # the tree table is the trees alone
    scene = load_scene(path)
    assert {"shrub", "deadwood", "rock"} <= set(scene.class_names)
    # A ray straight down on each object's centre hits that object's class (shrubs: their leaves or stems).
    u = forest.understory
    lift = {"shrub": 3.0, "log": 1.0, "rock": 1.5}
    origins = np.column_stack([u.x_m, u.y_m, u.base_z_m + np.vectorize(lift.get)(u.kind)])
    near = np.ones(u.count, bool)
    t = forest.table
    for x, y, r in zip(t.x_m, t.y_m, t.crown_radius_m):  # skip objects under a crown
        near &= np.hypot(u.x_m - x, u.y_m - y) > r + 1.0
    hits = scene.cast(origins[near], np.tile([0.0, 0.0, -1.0], (int(near.sum()), 1)))
    got = np.array(scene.class_names)[hits.class_id]
    want = np.vectorize(CLASSES.get)(u.kind[near])
    assert np.mean(got == want) > 0.8


def test_same_seed_same_understory_bytes(tmp_path):
    paths = []
    for i in range(2):
        (tmp_path / str(i)).mkdir()
        paths.append(write_usd(generate_forest(ForestConfig(**BASE, **UNDER)), tmp_path / str(i) / "f.usda"))
    assert paths[0].read_bytes() == paths[1].read_bytes()


def test_meshes_have_normals_and_uvs():
    for kind in ("shrub", "log", "rock"):
        for mesh in understory_meshes(kind).values():
            assert len(mesh.faces) and mesh.visual.uv.shape == (len(mesh.vertices), 2)
            np.testing.assert_allclose(np.linalg.norm(mesh.vertex_normals, axis=1), 1.0, atol=1e-6)


def test_bad_density_is_refused():
    with pytest.raises(InputError, match="rock_density_per_m2"):
        ForestConfig(**BASE, rock_density_per_m2=-0.1)
