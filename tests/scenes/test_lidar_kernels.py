"""The numba kernels of scenes.lidar against their numpy references, byte for byte, on random inputs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from uasim.scenes.lidar import (
    Lidar, LidarConfig, LidarRangeSensor, _column_sum_f32, _segment_sum_f32, _sum_rows,
)
from uasim.scenes.materials import Material
from uasim.scenes.raycast import (Hits, Scene, SceneMesh, _Active, _RawCast, homogeneous, moving_unit_rays,
                                  rays_from_pose, unit_rays)
from uasim.frames import rotation_from_ypr, world_from_body
from uasim.errors import InputError


def _spread(rng, shape):
    """float32 values spread over six decades (rounding then depends on the order of additions)."""
    return (rng.random(shape) * 10.0 ** rng.uniform(-3, 3, shape)).astype(np.float32)


@pytest.mark.parametrize("n_sub", [1, 7, 19, 37, 61])
def test_column_sums_in_numpys_order(n_sub):
    rng = np.random.default_rng(n_sub)
    values = _spread(rng, (n_sub, 300))
    ref = _sum_rows(values)
    got = np.array([_column_sum_f32(np.ascontiguousarray(values[:, b]), n_sub) for b in range(300)], np.float32)
    assert got.tobytes() == ref.tobytes()


def test_segment_sums_as_reduceat():
    rng = np.random.default_rng(1)
    flat = _spread(rng, 4000)
    starts = np.unique(np.r_[0, rng.choice(4000, 400, replace=False)])
    ends = np.r_[starts[1:], len(flat)]
    keep = (ends - starts) <= 61  # the kernel's segments: the echoes of one pulse, at most 61 sub-rays
    ref = np.add.reduceat(flat, starts)[keep]
    got = np.array([_segment_sum_f32(flat, s, e - s) for s, e in zip(starts[keep], ends[keep])], np.float32)
    assert keep.sum() > 300 and got.tobytes() == ref.tobytes()


def test_unit_rays_equal_rays_from_pose():
    rng = np.random.default_rng(2)
    d = rng.normal(size=(5000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # axis directions and signed zeros: rays_from_pose's trailing 1 * 0 term turns -0 sums into +0
    d[:5] = [[0.0, 0.0, 1.0], [-0.0, -0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [-1.0, 0.0, -0.0]]
    d.flags.writeable = False  # as the scan pattern holds it: the same compiled signature
    for k in range(6):
        rot = np.eye(3) if k == 0 else rotation_from_ypr(*rng.uniform(-3, 3, 3))
        origin = rng.uniform(-1e3, 1e3, 3)
        assert unit_rays(d, rot, origin).tobytes() == rays_from_pose(homogeneous(d), rot, origin).tobytes()
        d32 = d.astype(np.float32)  # as a scan pattern holds its sub-rays: read as float32, summed in float64
        assert unit_rays(d32, rot, origin).tobytes() == rays_from_pose(homogeneous(d32), rot, origin).tobytes()


def test_unit_rays_in_parallel_blocks_give_the_same_bytes():
    from uasim.scenes.raycast import PARALLEL_RAYS

    rng = np.random.default_rng(3)
    d = rng.normal(size=(PARALLEL_RAYS + 8191 * 3 + 5, 3))  # several blocks and a ragged last one
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rot, origin = rotation_from_ypr(0.3, -0.2, 1.1), np.array([12.5, -3.0, 700.0])
    for dirs in (d, d.astype(np.float32)):
        assert unit_rays(dirs, rot, origin).tobytes() == rays_from_pose(homogeneous(dirs), rot, origin).tobytes()


def _random_hits(rng, n_beams, n_sub, range_max_m, n_tri=50):
    """A Hits as Scene.cast to ``range_max_m`` builds it, from a random Open3D-like answer: clustered
    ranges (echo splits, ties, misses, some beyond the range), random triangles, normals and unit
    directions."""
    n = n_beams * n_sub
    base = rng.uniform(0.5, 40.0, n_beams)
    t = (np.tile(base, n_sub) + rng.choice([0.0, 0.0, 0.1, 0.7, 2.0], n) * rng.random(n)).astype(np.float32)
    t[rng.random(n) < 0.25] = np.inf
    t[rng.random(n) < 0.05] = np.float32(base[0])  # some exact ties
    prim = rng.integers(0, n_tri, n).astype(np.uint32)
    normals = rng.normal(size=(n, 3)).astype(np.float32)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rays = np.zeros((n, 6), np.float32)
    rays[:, 3:] = d
    reflectance = np.r_[rng.uniform(0, 1, n_tri), 0.0].astype(np.float32)
    reflectance[:3] = 0.0  # dark triangles: echoes without energy
    tables = _Active(None, {}, np.r_[rng.integers(0, 9, n_tri), -1].astype(np.int64),
                     np.r_[rng.integers(0, 4, n_tri), -1].astype(np.int32), np.zeros(n_tri + 1, np.int32),
                     reflectance, None, n_tri)
    answer = {"primitive_ids": prim, "primitive_normals": normals, "primitive_uvs": np.zeros((n, 2), np.float32)}
    raw = _RawCast(None, rays, np.zeros(3), t, None, answer, tables, range_max=range_max_m)
    hits = Hits(_reflectance_lut=np.zeros(1, np.float32), _albedo_lut=np.zeros((1, 3), np.float32), _raw=raw)
    assert (t[~hits.hit] > range_max_m).sum() > 0 and (hits.t_m[~hits.hit] == np.inf).all()
    return hits


@pytest.mark.parametrize("case", [
    dict(beam_divergence_mrad=0.0),
    dict(beam_divergence_mrad=3.0, subrays=7),
    dict(beam_divergence_mrad=3.0, subrays=7, returns="all", max_returns=3, min_return_intensity=0.01),
    dict(beam_divergence_mrad=3.0, subrays=7, returns="first", range_min_m=5.0),
    dict(beam_divergence_mrad=3.0, subrays=7, returns="last", pulse_length_ns=0.3),
    dict(beam_divergence_mrad=9.0, subrays=19, returns="strongest", min_return_intensity=0.002),
    dict(beam_divergence_mrad=9.0, subrays=61, returns="all", max_returns=15),
    # 7,200 pulses: several of the kernel's parallel chunks, compacted in pulse order
    dict(beam_divergence_mrad=3.0, subrays=7, returns="all", max_returns=3, horizontal_resolution_deg=0.2),
])
def test_returns_kernel_equals_numpy(case):
    rng = np.random.default_rng(len(str(case)))
    case = {"horizontal_resolution_deg": 2.0, **case}
    cfg = LidarConfig(channels=4, vertical_fov_deg=(-10.0, 10.0), **case)
    lidar = Lidar(cfg)
    pat = lidar._pattern(0.0)
    n_beams, n_sub = len(pat.directions_s), len(pat.energy)
    hits = _random_hits(rng, n_beams, n_sub, cfg.range_max_m)
    valid = hits.hit & (hits.t_m >= cfg.range_min_m) if cfg.range_min_m > 0 else hits.hit
    ref = lidar._returns_numpy(hits, valid, n_beams, pat.ray_energy)
    got = lidar._returns_fused(hits, n_beams, pat.energy)
    assert len(ref[0]) > 100
    if n_sub > 1:
        assert (ref[5] > 1).any() or cfg.returns in ("first", "strongest", "last")
    for a, b in zip(ref, got[:6]):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    labels = hits.take(ref[0])
    assert got[6].tobytes() == labels.instance_id.tobytes() and got[7].tobytes() == labels.class_id.tobytes()


def _room() -> Scene:
    """A closed 10 x 10 x 4 m box around the origin, two instances."""
    v = np.array([[x, y, z] for x in (-5, 5) for y in (-5, 5) for z in (-2, 2)], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    wall = Material("wall", (0.5, 0.5, 0.5), 0.6)
    return Scene.from_meshes([SceneMesh(v, f[:6], 1, "wall", wall), SceneMesh(v, f[6:], 2, "wall", wall)])


def test_exact_sense_path_equals_full_scan():
    scene = _room()
    cfg = LidarConfig(horizontal_resolution_deg=1.0, range_max_m=6.0)
    sensor = LidarRangeSensor(scene, cfg)
    assert sensor._exact
    pose = world_from_body(0.5, -1.0, 0.3, 0.4)
    lean = sensor._sense_exact(pose, 0.0, np.random.default_rng(0))
    res = sensor.lidar._run(scene, pose, t0_s=0.0, rng=np.random.default_rng(0), want_misses=True)
    full = np.concatenate([res.cloud.xyz, res.miss_endpoints_w])
    assert lean[1].tobytes() == full.tobytes()
    assert lean[2].sum() == len(res.cloud) and 0 < len(res.cloud) < 360  # corners beyond 6 m miss
    assert lean[0].tobytes() == res.origin_w.tobytes() and lean[3] == {}
    # Detailed (a recording): the full scan's attributes of each return, from the same cast.
    detailed = LidarRangeSensor(scene, cfg, detailed=True)._sense_exact(pose, 0.0, np.random.default_rng(0))
    assert detailed[1].tobytes() == full.tobytes()
    cloud = res.cloud
    for key, value in (("intensity", cloud.intensity), ("ring", cloud.ring), ("t_s", cloud.t_s),
                       ("return_number", cloud.return_number), ("instance_id", cloud.instance_id)):
        assert detailed[3][key].dtype == value.dtype and detailed[3][key].tobytes() == value.tobytes(), key
    # with realism the sensor takes the full scan
    noisy = LidarRangeSensor(scene, dataclasses.replace(cfg, noise_stddev_m=0.01))
    assert not noisy._exact


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_moving_rays_are_unit_rays_of_each_pulses_pose(dtype):
    rng = np.random.default_rng(5)
    n_pulses, n_sub, n_poses = 1000, 7, 37
    d = rng.normal(size=(n_sub * n_pulses, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(dtype)
    pose_index = np.sort(rng.integers(0, n_poses, n_pulses))
    rot = np.stack([rotation_from_ypr(*rng.uniform(-3, 3, 3)) for _ in range(n_poses)])
    org = rng.uniform(-50, 50, (n_poses, 3))
    got = moving_unit_rays(d, pose_index, rot, org)
    for k in np.unique(pose_index):
        rows = np.flatnonzero(pose_index[np.arange(len(d)) % n_pulses] == k)
        assert got[rows].tobytes() == unit_rays(d[rows], rot[k], org[k]).tobytes()
    with pytest.raises(InputError, match="not a whole number of 1000 pulses"):
        moving_unit_rays(d[:-1], pose_index, rot, org)
