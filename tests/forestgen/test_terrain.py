import numpy as np
import trimesh

from uasim.forestgen.terrain import make_terrain

BOUNDS = (-100.0, -50.0, 100.0, 50.0)


def test_flat_terrain_is_zero_and_faces_up():
    t = make_terrain(np.random.default_rng(0), BOUNDS)
    assert t.is_flat
    assert np.all(t.vertices[:, 2] == 0)
    mesh = trimesh.Trimesh(t.vertices, t.faces, process=False)
    assert np.all(mesh.face_normals[:, 2] > 0.999)
    assert np.isclose(mesh.area, 200 * 100)
    np.testing.assert_array_equal(t.height_at(np.array([[3.0, 4.0], [-99.0, 49.0]])), 0.0)


def _brute_force_heights(vertices, faces, xy):
    """Independent reference: find each point's triangle by 2-D barycentrics over all faces."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    out = np.full(len(xy), np.nan)
    for i, p in enumerate(xy):
        v0, v1, v2 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2], p - a[:, :2]
        den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
        s = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
        t = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
        inside = np.flatnonzero((s >= -1e-12) & (t >= -1e-12) & (s + t <= 1 + 1e-12))
        k = inside[0]
        out[i] = a[k, 2] + s[k] * (b[k, 2] - a[k, 2]) + t[k] * (c[k, 2] - a[k, 2])
    return out


def test_relief_range_and_height_at_matches_the_mesh():
    t = make_terrain(np.random.default_rng(3), BOUNDS, relief_m=8.0, feature_m=60.0, resolution_m=20.0)
    assert np.isclose(np.ptp(t.vertices[:, 2]), 8.0)
    mesh = trimesh.Trimesh(t.vertices, t.faces, process=False)
    assert np.all(mesh.face_normals[:, 2] > 0)  # counter-clockwise from above
    xy = np.random.default_rng(1).uniform([-99, -49], [99, 49], size=(200, 2))
    np.testing.assert_allclose(t.height_at(xy), _brute_force_heights(t.vertices, t.faces, xy), atol=1e-9)
    # Vertex normals are unit and point up.
    np.testing.assert_allclose(np.linalg.norm(t.normals, axis=1), 1.0)
    assert np.all(t.normals[:, 2] > 0)


def test_terrain_deterministic_per_seed():
    a = make_terrain(np.random.default_rng(5), BOUNDS, relief_m=4.0)
    b = make_terrain(np.random.default_rng(5), BOUNDS, relief_m=4.0)
    c = make_terrain(np.random.default_rng(6), BOUNDS, relief_m=4.0)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert not np.array_equal(a.vertices, c.vertices)


def test_mesh_size_bounded_for_huge_regions():
    t = make_terrain(np.random.default_rng(0), (-20000.0, -20000.0, 20000.0, 20000.0), relief_m=10.0)
    assert t.nx <= 512 and t.ny <= 512
