"""Tree species: mesh validity, exact reference dimensions, allometry of the sampled sizes, errors.

References are independent of the module: the published height-diameter curves are written out
here in their forward form (H from D) and inverted by bisection; crown widths are evaluated from
the published coefficients; mesh properties are checked with trimesh's own algorithms.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import trimesh

from uasim.forestgen import species as species_mod
from uasim.forestgen.species import DETAILS, SPECIES, Species, TreePrototype, get_species
from uasim.errors import InputError

CASES = [(name, detail) for name in sorted(SPECIES) for detail in DETAILS]


# ---- independent references ------------------------------------------------------------------------


def _chrimes_spruce_height_m(d_cm):
    """Chrimes & Lundqvist (2004), Picea abies: H = 1.3 + (D / (2.044 + 0.204 D))^2.363."""
    return 1.3 + (d_cm / (2.044 + 0.204 * d_cm)) ** 2.363


def _chave_height_m(d_cm):
    """Chave et al. (2014) Eq. 6a with E = 0: ln H = 0.893 + 0.760 ln D - 0.0340 (ln D)^2."""
    ln_d = np.log(d_cm)
    return np.exp(0.893 + 0.760 * ln_d - 0.0340 * ln_d**2)


def _invert_by_bisection(height_of_dbh_cm, height_m, lo_cm=1.0, hi_cm=400.0, steps=80):
    """DBH (m) whose height is ``height_m`` for an increasing curve H(D), by vectorised bisection."""
    lo = np.full(np.shape(height_m), lo_cm)
    hi = np.full(np.shape(height_m), hi_cm)
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        above = height_of_dbh_cm(mid) > height_m
        hi = np.where(above, mid, hi)
        lo = np.where(above, lo, mid)
    return 0.5 * (lo + hi) / 100.0


def _reference_dbh_m(name, height_m):
    if name == "conifer":
        return _invert_by_bisection(_chrimes_spruce_height_m, height_m)
    if name == "broadleaf":
        return _invert_by_bisection(_chave_height_m, height_m)
    return np.full(np.shape(height_m), 0.30)  # palm: DBH independent of height (no secondary growth)


def _reference_crown_radius_m(name, dbh_m):
    """Hasenauer (1997) open-grown crown diameter exp(b0 + b1 ln D[cm]) / 2; palm: fixed 4 m."""
    coef = {"conifer": (-0.3232, 0.6441), "broadleaf": (0.2662, 0.6072)}
    if name == "palm":
        return 4.0
    b0, b1 = coef[name]
    return 0.5 * math.exp(b0 + b1 * math.log(100.0 * dbh_m))


def _closed(mesh):
    """A copy with coincident vertices merged (UV seams, poles), so topology checks see one surface."""
    return trimesh.Trimesh(np.array(mesh.vertices), np.array(mesh.faces), process=True)


def _parts(proto):
    yield "trunk", proto.trunk, True
    yield "crown", proto.crown, not proto.crown_double_sided


# ---- mesh validity -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name,detail", CASES)
def test_meshes_are_valid(name, detail):
    proto = get_species(name).prototype(detail)
    assert isinstance(proto, TreePrototype)
    assert (proto.species, proto.detail) == (name, detail)
    for part, mesh, closed in _parts(proto):
        v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        assert np.isfinite(v).all(), part
        assert f.min() >= 0 and f.max() < len(v), part
        assert len(np.unique(f)) == len(v), f"{part}: unreferenced vertices"
        # No degenerate faces: three distinct corners and a clearly non-zero area.
        assert np.all((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])), part
        assert mesh.area_faces.min() > 1e-6, part
        # Unit vertex normals that agree with the winding (face normal from the right-hand rule).
        n = np.asarray(mesh.vertex_normals)
        assert n.shape == v.shape and np.isfinite(n).all(), part
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9)
        corner_normals = n[f].mean(axis=1)
        assert np.all(np.einsum("ij,ij->i", corner_normals, mesh.face_normals) > 0), part
        # One UV per vertex, inside [0, 1].
        uv = np.asarray(mesh.visual.uv)
        assert uv.shape == (len(v), 2), part
        assert np.isfinite(uv).all() and uv.min() >= 0.0 and uv.max() <= 1.0, part
        merged = _closed(mesh)
        assert merged.is_winding_consistent, part
        if closed:
            assert merged.is_watertight, part
            assert merged.volume > 0, part
            for component in merged.split(only_watertight=False, engine="scipy"):  # conifer: one per tier
                assert component.is_watertight and component.volume > 0, part


def test_only_the_palm_crown_is_double_sided():
    assert {name: sp.prototype().crown_double_sided for name, sp in SPECIES.items()} == {
        "broadleaf": False,
        "conifer": False,
        "palm": True,
    }
    palm = SPECIES["palm"].prototype("full")
    assert not _closed(palm.crown).is_watertight  # open fronds, so it must be double-sided
    merged = _closed(palm.crown)
    labels = trimesh.graph.connected_component_labels(merged.face_adjacency, node_count=len(merged.faces))
    assert len(np.unique(labels)) == 10  # ten separate fronds


@pytest.mark.parametrize("name,detail", CASES)
def test_uv_u_goes_around_and_v_up_the_trunk(name, detail):
    trunk = get_species(name).prototype(detail).trunk
    v = np.asarray(trunk.vertices)
    uv = np.asarray(trunk.visual.uv)
    np.testing.assert_allclose(uv[:, 1], v[:, 2] / v[:, 2].max(), atol=1e-12)
    off_axis = np.hypot(v[:, 0], v[:, 1]) > 1e-9
    angle = np.arctan2(v[off_axis, 1], v[off_axis, 0])
    np.testing.assert_allclose(np.cos(2 * np.pi * uv[off_axis, 0]), np.cos(angle), atol=1e-9)
    np.testing.assert_allclose(np.sin(2 * np.pi * uv[off_axis, 0]), np.sin(angle), atol=1e-9)


@pytest.mark.parametrize("name", ["conifer", "broadleaf"])
def test_crown_uv_v_follows_the_height(name):
    proto = get_species(name).prototype("full")
    z = np.asarray(proto.crown.vertices)[:, 2]
    expected = (z - proto.ref_crown_base_m) / (proto.ref_height_m - proto.ref_crown_base_m)
    np.testing.assert_allclose(proto.crown.visual.uv[:, 1], expected, atol=1e-9)


# ---- dimensions --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name,detail", CASES)
def test_mesh_dimensions_match_the_reference_fields(name, detail):
    sp = get_species(name)
    proto = sp.prototype(detail)
    trunk_v = np.asarray(proto.trunk.vertices)
    crown_v = np.asarray(proto.crown.vertices)
    # Trunk at breast height: a ring of vertices exactly on the stated radius (circumradius) ...
    ring = trunk_v[np.abs(trunk_v[:, 2] - 1.3) < 1e-9]
    assert len(ring) >= 6
    np.testing.assert_allclose(np.hypot(ring[:, 0], ring[:, 1]), proto.ref_trunk_radius_m, rtol=1e-9)
    # ... and the plane section (trimesh) at 1.3 m lies between the polygon's in- and circumradius.
    sides = len(np.unique(np.round(np.arctan2(ring[:, 1], ring[:, 0]) % (2 * np.pi), 9)))
    lines = trimesh.intersections.mesh_plane(proto.trunk, [0, 0, 1], [0, 0, 1.3])
    r_section = np.hypot(lines[..., 0], lines[..., 1])
    assert r_section.max() == pytest.approx(proto.ref_trunk_radius_m, rel=0.01)
    assert r_section.min() >= proto.ref_trunk_radius_m * math.cos(math.pi / sides) * (1 - 1e-9)
    # Base at the origin, top of the tree at the reference height.
    assert trunk_v[:, 2].min() == 0.0
    assert max(trunk_v[:, 2].max(), crown_v[:, 2].max()) == pytest.approx(proto.ref_height_m, abs=1e-9)
    assert crown_v[:, 2].max() == pytest.approx(proto.ref_height_m, abs=1e-9)
    # Crown: widest point at the crown radius, lowest point at the crown base.
    assert np.hypot(crown_v[:, 0], crown_v[:, 1]).max() == pytest.approx(proto.ref_crown_radius_m, rel=1e-9)
    assert crown_v[:, 2].min() == pytest.approx(proto.ref_crown_base_m, abs=1e-9)
    # The trunk is centred on the z axis and stays inside the tree's height.
    assert np.abs(trunk_v[:, :2].max(axis=0) + trunk_v[:, :2].min(axis=0)).max() < 1e-9
    assert trunk_v[:, 2].max() < proto.ref_height_m


@pytest.mark.parametrize("name", sorted(SPECIES))
def test_reference_size_follows_the_cited_allometry(name):
    sp = get_species(name)
    full, low = sp.prototype("full"), sp.prototype("low")
    fields = ("ref_height_m", "ref_crown_radius_m", "ref_trunk_radius_m", "ref_crown_base_m")
    assert [getattr(full, k) for k in fields] == [getattr(low, k) for k in fields]  # one USD prototype
    assert full.ref_height_m == sp.height_median_m
    dbh_m = float(_reference_dbh_m(name, np.array([full.ref_height_m]))[0])
    assert 2 * full.ref_trunk_radius_m == pytest.approx(dbh_m, rel=1e-6)
    assert full.ref_crown_radius_m == pytest.approx(_reference_crown_radius_m(name, dbh_m), rel=1e-6)
    assert 0 < full.ref_crown_base_m < full.ref_height_m


def test_reference_sizes_are_plausible_trees():
    """Hand values: spruce 22 m / DBH 27.9 cm / crown 6.2 m wide; beech-like 25 m / 38.8 cm / 12.0 m."""
    c, b = SPECIES["conifer"], SPECIES["broadleaf"]
    assert 2 * c.ref_trunk_radius_m == pytest.approx(0.2785, abs=5e-4)
    assert 2 * c.ref_crown_radius_m == pytest.approx(6.17, abs=0.01)
    assert 2 * b.ref_trunk_radius_m == pytest.approx(0.3884, abs=5e-4)
    assert 2 * b.ref_crown_radius_m == pytest.approx(12.04, abs=0.01)


@pytest.mark.parametrize("name", sorted(SPECIES))
def test_triangle_budgets_and_low_detail_is_much_smaller(name):
    full, low = (get_species(name).prototype(d) for d in DETAILS)
    assert 300 <= full.triangle_count <= 3000
    assert 40 <= low.triangle_count <= 400
    assert low.triangle_count <= full.triangle_count / 5
    assert len(low.trunk.faces) < len(full.trunk.faces) and len(low.crown.faces) < len(full.crown.faces)


def test_prototypes_are_cached_and_rebuilt_identically():
    sp = SPECIES["broadleaf"]
    assert sp.prototype("full") is sp.prototype("full")
    fresh = species_mod._build_prototype.__wrapped__(sp, "full")  # noise is fixed per species
    cached = sp.prototype("full")
    for part in ("trunk", "crown"):
        a, b = getattr(fresh, part), getattr(cached, part)
        assert np.asarray(a.vertices).tobytes() == np.asarray(b.vertices).tobytes()
        assert np.asarray(a.vertex_normals).tobytes() == np.asarray(b.vertex_normals).tobytes()


# ---- sizes -------------------------------------------------------------------------------------------


def test_sample_sizes_is_deterministic_per_seed():
    sp = SPECIES["conifer"]
    a = sp.sample_sizes(np.random.default_rng(42), 500)
    b = sp.sample_sizes(np.random.default_rng(42), 500)
    c = sp.sample_sizes(np.random.default_rng(43), 500)
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("name", sorted(SPECIES))
def test_sample_sizes_shapes_and_positivity(name):
    s_xy, s_z = get_species(name).sample_sizes(np.random.default_rng(0), 1000)
    for s in (s_xy, s_z):
        assert s.shape == (1000,) and s.dtype == np.float64
        assert np.isfinite(s).all() and (s > 0).all()
    empty = get_species(name).sample_sizes(np.random.default_rng(0), 0)
    assert [e.shape for e in empty] == [(0,), (0,)] and all(e.dtype == np.float64 for e in empty)


@pytest.mark.parametrize("name", sorted(SPECIES))
def test_sampled_heights_and_dbh_follow_the_stated_distribution_and_allometry(name):
    sp = get_species(name)
    n = 20_000
    s_xy, s_z = sp.sample_sizes(np.random.default_rng(7), n)
    proto = sp.prototype()
    height_m = s_z * proto.ref_height_m
    dbh_m = 2.0 * s_xy * proto.ref_trunk_radius_m
    # Heights: median and coefficient of variation as stated (truncation at 3 sigma costs ~1.5 % of
    # the CV), all inside the stated range.
    assert np.median(height_m) == pytest.approx(sp.height_median_m, rel=0.01)
    assert height_m.std() / height_m.mean() == pytest.approx(sp.height_cv, rel=0.04)
    lo, hi = sp.height_range_m
    assert height_m.min() >= lo and height_m.max() <= hi
    # DBH: the cited height-diameter curve with multiplicative lognormal scatter.
    log_ratio = np.log(dbh_m / _reference_dbh_m(name, height_m))
    assert math.exp(np.median(log_ratio)) == pytest.approx(1.0, abs=0.01)
    assert log_ratio.std() == pytest.approx(sp.dbh_scatter_sigma, rel=0.04)
    # Crown radius follows DBH proportionally (the prototype is scaled by s_xy).
    crown_m = s_xy * proto.ref_crown_radius_m
    np.testing.assert_allclose(crown_m / dbh_m, proto.ref_crown_radius_m / (2 * proto.ref_trunk_radius_m))


def test_taller_trees_are_thicker_except_palms():
    rng = np.random.default_rng(3)
    for name in ("conifer", "broadleaf"):
        s_xy, s_z = SPECIES[name].sample_sizes(rng, 5000)
        assert np.corrcoef(np.log(s_xy), np.log(s_z))[0, 1] > 0.5
    s_xy, s_z = SPECIES["palm"].sample_sizes(rng, 5000)
    assert abs(np.corrcoef(s_xy, s_z)[0, 1]) < 0.05


# ---- errors ------------------------------------------------------------------------------------------


def test_species_registry():
    assert sorted(SPECIES) == ["broadleaf", "conifer", "palm"]
    for name, sp in SPECIES.items():
        assert get_species(name) is sp and sp.name == name
        assert all(0 <= c <= 1 for c in sp.bark_color + sp.foliage_color)
        assert 0 < sp.bark_lidar_reflectance < 1 and 0 < sp.foliage_lidar_reflectance < 1


def test_unknown_species_and_detail_are_named():
    with pytest.raises(InputError, match=r"^unknown species 'oak'; choose one of: broadleaf, conifer, palm$"):
        get_species("oak")
    with pytest.raises(InputError, match=r"^unknown detail 'medium'; choose one of: full, low$"):
        SPECIES["palm"].prototype("medium")


def test_bad_sample_sizes_arguments():
    sp = SPECIES["conifer"]
    with pytest.raises(InputError, match=r"n must be >= 0, got -1"):
        sp.sample_sizes(np.random.default_rng(0), -1)
    with pytest.raises(InputError, match=r"n must be an integer number of trees, got 2.5"):
        sp.sample_sizes(np.random.default_rng(0), 2.5)
    with pytest.raises(TypeError, match=r"rng must be a numpy.random.Generator, got int"):
        sp.sample_sizes(0, 10)


def test_bad_species_definitions_are_rejected():
    base = SPECIES["conifer"]
    allowed = r"foliage_lidar_reflectance must satisfy 0.0 <= foliage_lidar_reflectance <= 1.0, got 1.5"
    with pytest.raises(InputError, match=allowed):
        dataclasses.replace(base, foliage_lidar_reflectance=1.5)
    with pytest.raises(InputError, match=r"bark_color\[1\] must satisfy"):
        dataclasses.replace(base, bark_color=(0.1, -0.2, 0.1))
    with pytest.raises(InputError, match=r"unknown shape 'cactus'; choose one of: conifer, palm, broadleaf"):
        dataclasses.replace(base, shape="cactus")
    # The spruce height curve has an asymptote near 44 m: a 40 m median cannot be inverted.
    with pytest.raises(InputError, match=r"no positive DBH over the height range"):
        dataclasses.replace(base, height_median_m=40.0)
    assert isinstance(dataclasses.replace(base, name="spruce2"), Species)
