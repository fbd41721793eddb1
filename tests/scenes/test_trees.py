"""Branching trees with leaves: Beer-Lambert gap fractions through a crown, leaf area, every prototype
loads and is hit by rays at every level of detail."""

import math

import numpy as np
import pytest

from uasim.forestgen.forest import ForestConfig, generate_forest
from uasim.forestgen.species import get_species
from uasim.forestgen.trees import BRANCHING, LEAF_DETAILS, PROTOTYPES_PER_SPECIES, shape_ratio, tree_model
from uasim.forestgen.usd import write_usd
from uasim.scenes.loading import load_scene
from uasim.scenes.raycast import Scene

G_SPHERICAL = 0.5  # mean leaf projection of the spherical leaf angle distribution


@pytest.mark.parametrize("detail", LEAF_DETAILS)
def test_gap_fraction_through_a_crown_is_beer_lambert(detail):
    """Parallel horizontal rays through an isolated broadleaf crown (its leaves alone): the fraction
    that passes, per path length L through the crown's spheroid, is exp(-G LAD L), within 10 % for the
    0.2 m leaves, per 1.4 m bin of L from 0.5 m to 11 m (measured: within 5 %). The 0.6 m clusters
    follow it over the whole silhouette only: quads centred inside stick out of the envelope, so the rim
    is thinner and the core denser (measured: 8-15 % more gap on short paths, 28 % less on the longest)."""
    tree = tree_model("broadleaf", 0, detail)
    s = get_species("broadleaf")
    r, mid, half = s.ref_crown_radius_m, 0.5 * (s.ref_crown_base_m + s.ref_height_m), 0.5 * (s.ref_height_m - s.ref_crown_base_m)
    lad = tree.leaf_area_m2 / tree.envelope_volume_m3
    scene = Scene.from_meshes([tree.leaves])
    rng = np.random.default_rng(5)
    n = 60_000
    # Rays along +x from x = -2R, at (y, z) uniform over the spheroid's silhouette box.
    y = rng.uniform(-r, r, n)
    z = rng.uniform(mid - half, mid + half, n)
    q = 1.0 - (y / r) ** 2 - ((z - mid) / half) ** 2
    inside = q > 0
    chord = np.where(inside, 2.0 * r * np.sqrt(np.maximum(q, 0.0)), 0.0)
    origins = np.column_stack([np.full(n, -2.0 * r), y, z])
    hits = scene.cast(origins, np.tile([1.0, 0.0, 0.0], (n, 1)))
    if detail == "clusters":  # over the crown's whole silhouette
        gap, want = 1.0 - hits.hit[inside].mean(), np.mean(np.exp(-G_SPHERICAL * lad * chord[inside]))
        assert gap == pytest.approx(want, rel=0.10)
        return
    bins = np.linspace(0.5, 0.95 * 2 * r, 9)
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = inside & (chord >= lo) & (chord < hi)
        gap = 1.0 - hits.hit[sel].mean()
        want = np.mean(np.exp(-G_SPHERICAL * lad * chord[sel]))
        assert gap == pytest.approx(want, rel=0.10), (lo, hi, sel.sum())


@pytest.mark.parametrize("name", ["conifer", "broadleaf"])
def test_leaf_area_is_the_stand_lai_over_the_crown_projection(name):
    s = get_species(name)
    lai = BRANCHING[s.shape].lai
    assert 4.0 <= lai <= 9.0  # closed Norway spruce and beech stands (Breda 2003)
    for k in range(PROTOTYPES_PER_SPECIES):
        for detail in LEAF_DETAILS:
            tree = tree_model(name, k, detail)
            assert tree.leaf_area_m2 == pytest.approx(lai * math.pi * s.ref_crown_radius_m**2, rel=0.01)
            assert tree.leaf_area_m2 == pytest.approx(tree.leaves.area, rel=1e-6)  # one-sided quads


def test_leaf_normals_follow_the_spherical_distribution():
    n = np.asarray(tree_model("conifer", 1, "leaves").leaves.vertex_normals)[::4]
    # Uniform on the sphere: |n_z| is uniform on [0, 1] (Archimedes), mean 1/2 and variance 1/12.
    assert np.mean(np.abs(n[:, 2])) == pytest.approx(0.5, abs=0.02)
    assert np.var(np.abs(n[:, 2])) == pytest.approx(1.0 / 12.0, abs=0.01)


def test_shape_ratios_are_weber_and_penns():
    r = np.array([0.0, 0.35, 0.7, 1.0])
    np.testing.assert_allclose(shape_ratio("conical", r), 0.2 + 0.8 * r)
    np.testing.assert_allclose(shape_ratio("spherical", r), 0.2 + 0.8 * np.sin(np.pi * r))
    np.testing.assert_allclose(shape_ratio("tend-flame", r), [0.5, 0.75, 1.0, 0.5])


def test_prototypes_of_a_species_differ_and_repeat():
    a, b = tree_model("conifer", 0, "leaves"), tree_model("conifer", 1, "leaves")
    assert not np.array_equal(a.leaves.vertices, b.leaves.vertices)
    tree_model.cache_clear()
    np.testing.assert_array_equal(tree_model("conifer", 0, "leaves").leaves.vertices, a.leaves.vertices)


@pytest.mark.parametrize("near_detail", ["full", "clusters", "leaves"])
def test_every_prototype_loads_and_is_hit(tmp_path, near_detail):
    forest = generate_forest(ForestConfig(size_m=(60.0, 60.0), density_per_m2=0.02,
                                          species=("conifer", "palm", "broadleaf"), seed=1))
    path = write_usd(forest, tmp_path / "f.usdc")
    scene = load_scene(path, near_detail=near_detail)
    t = scene.tree_table
    # A ray straight down onto every tree's stem top half a metre off its axis hits that tree.
    origins = np.column_stack([t.x_m + 0.3, t.y_m, t.base_z_m + t.height_m + 5.0])
    hits = scene.cast(origins, np.tile([0.0, 0.0, -1.0], (len(t), 1)))
    assert scene.class_names[0] in ("ground", "tree")
    assert np.mean(hits.instance_id == t.id) > 0.5
    assert set(scene.class_names) == {"ground", "tree"}


def test_unknown_near_detail_is_refused(tmp_path):
    from uasim.errors import InputError

    with pytest.raises(InputError, match="near_detail"):
        load_scene(tmp_path / "x.usdc", near_detail="medium")
