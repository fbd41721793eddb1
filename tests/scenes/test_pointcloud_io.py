"""Point-cloud files: PLY read back by Open3D, trimesh and plyfile; KITTI .bin; LAS 1.4 by laspy."""

from __future__ import annotations

import numpy as np
import pytest

from uasim.scenes.pointcloud_io import (
    PointCloud,
    asprs_class,
    read_ply,
    write_kitti_bin,
    write_las,
    write_ply,
    write_point_cloud,
)
from uasim.errors import InputError


def make_cloud(n: int = 50, seed: int = 0, offset=(500_000.0, 4_000_000.0, 200.0)) -> PointCloud:
    rng = np.random.default_rng(seed)
    return PointCloud(
        xyz=rng.normal(size=(n, 3)) * 30.0 + np.asarray(offset),  # UTM-sized coordinates: float64 matters
        intensity=rng.random(n).astype(np.float32),
        ring=rng.integers(0, 64, n),
        t_s=np.sort(rng.random(n)) * 0.1,
        return_number=np.ones(n),
        num_returns=rng.integers(1, 3, n),
        instance_id=rng.integers(-1, 100_000, n),
        class_id=rng.integers(0, 3, n),
        class_names=("ground", "tree", "rock"),
        t0_s=12.5,
    )


def test_ply_read_by_open3d(tmp_path):
    from uasim.scenes._open3d import o3d

    cloud = make_cloud()
    write_ply(tmp_path / "a.ply", cloud)
    pcd = o3d.t.io.read_point_cloud(str(tmp_path / "a.ply"))
    np.testing.assert_array_equal(pcd.point["positions"].numpy(), cloud.xyz)
    np.testing.assert_array_equal(pcd.point["intensity"].numpy()[:, 0], cloud.intensity)
    np.testing.assert_array_equal(pcd.point["ring"].numpy()[:, 0], cloud.ring)
    np.testing.assert_array_equal(pcd.point["t"].numpy()[:, 0], cloud.t_s)
    np.testing.assert_array_equal(pcd.point["return_number"].numpy()[:, 0], cloud.return_number)
    np.testing.assert_array_equal(pcd.point["num_returns"].numpy()[:, 0], cloud.num_returns)
    np.testing.assert_array_equal(pcd.point["instance_id"].numpy()[:, 0], cloud.instance_id)
    np.testing.assert_array_equal(pcd.point["class_id"].numpy()[:, 0], cloud.class_id)


def test_ply_read_by_plyfile_and_trimesh(tmp_path):
    plyfile = pytest.importorskip("plyfile")
    import trimesh

    cloud = make_cloud()
    write_ply(tmp_path / "a.ply", cloud)
    data = plyfile.PlyData.read(str(tmp_path / "a.ply"))
    v = data["vertex"].data
    assert [p.name for p in data["vertex"].properties] == [
        "x", "y", "z", "intensity", "ring", "t", "return_number", "num_returns", "instance_id", "class_id"]
    np.testing.assert_array_equal(np.stack([v["x"], v["y"], v["z"]], 1), cloud.xyz)
    for name, column in (("intensity", cloud.intensity), ("ring", cloud.ring), ("t", cloud.t_s),
                         ("num_returns", cloud.num_returns), ("instance_id", cloud.instance_id)):
        np.testing.assert_array_equal(v[name], column)
    assert 'comment class_names ["ground", "tree", "rock"]' in "\n".join(f"comment {c}" for c in data.comments)
    mesh = trimesh.load(str(tmp_path / "a.ply"))
    np.testing.assert_array_equal(mesh.vertices, cloud.xyz)
    raw = mesh.metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_array_equal(raw["class_id"], cloud.class_id)


def test_ply_round_trip_keeps_metadata(tmp_path):
    cloud = make_cloud()
    back = read_ply(write_ply(tmp_path / "a.ply", cloud))
    assert back.to_records().tobytes() == cloud.to_records().tobytes()
    assert back.class_names == cloud.class_names and back.t0_s == 12.5 and back.frame == "world"


def test_kitti_bin_layout(tmp_path):
    cloud = make_cloud(offset=(0.0, 0.0, 0.0))
    write_kitti_bin(tmp_path / "a.bin", cloud)
    rows = np.fromfile(tmp_path / "a.bin", dtype="<f4").reshape(-1, 4)
    np.testing.assert_array_equal(rows[:, :3], cloud.xyz.astype(np.float32))
    np.testing.assert_array_equal(rows[:, 3], cloud.intensity)
    assert (tmp_path / "a.bin").stat().st_size == 16 * len(cloud)


def test_las_read_by_laspy(tmp_path):
    laspy = pytest.importorskip("laspy")
    cloud = make_cloud()
    write_las(tmp_path / "a.las", cloud)
    las = laspy.read(str(tmp_path / "a.las"))
    assert str(las.header.version) == "1.4" and las.header.point_format.id == 6
    np.testing.assert_allclose(np.stack([las.x, las.y, las.z], 1), cloud.xyz, atol=0.5e-4 + 1e-9)
    np.testing.assert_array_equal(las.intensity, np.round(cloud.intensity.astype(float) * 65535).astype(np.uint16))
    np.testing.assert_array_equal(las.return_number, cloud.return_number)
    np.testing.assert_array_equal(las.number_of_returns, cloud.num_returns)
    # ASPRS LAS 1.4 R15 Table 17: ground 2, high vegetation 5, unclassified 1
    np.testing.assert_array_equal(las.classification, np.array([2, 5, 1])[cloud.class_id])
    np.testing.assert_allclose(las.gps_time, 12.5 + cloud.t_s, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(las.ring, cloud.ring)
    np.testing.assert_array_equal(las.instance_id, cloud.instance_id)
    np.testing.assert_array_equal(las.class_id, cloud.class_id)


def test_asprs_codes():
    assert (asprs_class("Ground"), asprs_class("tree"), asprs_class("foliage"), asprs_class("sign")) == (2, 5, 5, 1)


@pytest.mark.parametrize("ext", [".ply", ".bin", ".las"])
def test_empty_cloud_writes_a_valid_file(tmp_path, ext):
    empty = PointCloud(np.zeros((0, 3)), [], [], [], [], [], [], [], class_names=("ground",))
    path = write_point_cloud(tmp_path / f"e{ext}", empty)
    assert path.exists()
    if ext == ".ply":
        assert len(read_ply(path)) == 0


def test_failed_write_leaves_nothing(tmp_path):
    bad = make_cloud()
    bad = PointCloud(bad.xyz, bad.intensity, bad.ring, bad.t_s, bad.return_number, bad.num_returns,
                     np.full(len(bad), 2**40), bad.class_id, bad.class_names)
    with pytest.raises(InputError, match="instance ids outside the int32 range"):
        write_ply(tmp_path / "a.ply", bad)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match="output folder .* does not exist"):
        write_ply(tmp_path / "missing" / "a.ply", make_cloud())
    with pytest.raises(InputError, match="unknown point-cloud extension '.xyz'"):
        write_point_cloud(tmp_path / "a.xyz", make_cloud())
    with pytest.raises(InputError, match="unknown point-cloud format 'pcd'"):
        write_point_cloud(tmp_path / "a.ply", make_cloud(), "pcd")


def test_column_lengths_are_checked():
    with pytest.raises(InputError, match="PointCloud column intensity has 2 rows, xyz has 3"):
        PointCloud(np.zeros((3, 3)), [0, 0], [0] * 3, [0] * 3, [1] * 3, [1] * 3, [0] * 3, [0] * 3)


def test_read_ply_rejects_other_files(tmp_path):
    (tmp_path / "x.ply").write_bytes(b"not a ply")
    with pytest.raises(InputError, match="is not a PLY file"):
        read_ply(tmp_path / "x.ply")
    with pytest.raises(InputError, match="cannot read point cloud"):
        read_ply(tmp_path / "none.ply")
