"""LIDAR benchmarks in a 1,000-tree forest (forestgen, 0.01 trees/m^2, sensor at 3 m near the centre).

- ``lidar_pipeline_vs_raw``: whole-pipeline rate (pattern, pose, casting, echoes, intensity, noise,
  packing into a PointCloud) divided by raw Open3D ``cast_rays`` rays/s on the same rays (the very
  float32 array and Open3D scene the scan's cast used, recorded during a scan, same nthreads), i.e.
  the median over repeats of ``raw cast time / scan time``, each pair run back to back. The VLP-16
  preset as shipped (3 mrad divergence, 7 sub-rays: the target, >= 0.85), and for information the
  same LIDAR with divergence off (one ray per pulse: a cast 7 times smaller against the same
  per-point work of noise and packing, so a lower ratio).
- ``lidar_trajectory_vs_fixed``: a VLP-16 scan along a trajectory (18 m/s and turning at 20 deg/s,
  the pose interpolated at each firing time by ``PoseTrack``, as ``uasim render --trajectory`` does)
  over the same scan held at a fixed pose: the median over repeats of the paired time ratio
  (target <= 1.2).
- ``render_trajectory_vs_raw``: the whole ``uasim render --trajectory`` command (a fresh process:
  start-up, imports, loading a 300-tree forest, writing PLY) for 101 VLP-16 scans with divergence off
  (10 s at 10 Hz, a static trajectory, as the reference comparison with HELIOS++'s single-ray survey
  was run), against 101 raw ``cast_rays`` of the same rays on the same Open3D scene: raw total /
  whole command, with the per-scan wall time. HELIOS++ is not on this machine; the issue's own
  measurement had it at 17.5 s for the same survey where uasim took 5.1 s.
- ``lidar_points_per_s``: returned points per second of scan time for the VLP-16 and the paper's
  2-D scanner at 1 and 5 degrees.

Raw and pipeline runs are interleaved and the medians of repeats reported, because the machines
are shared and noisy.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TREES = 1_000
DENSITY_PER_M2 = 0.01
REPEATS = 15
HEIGHT_M = 3.0


def _forest_scene(tmp: Path):
    from uasim.forestgen import ForestConfig, generate_forest, write_usd
    from uasim.scenes.loading import load_scene

    side = math.sqrt(TREES / DENSITY_PER_M2)
    forest = generate_forest(ForestConfig(size_m=(side, side), density_per_m2=DENSITY_PER_M2, seed=1))
    path = write_usd(forest, tmp / "forest.usdc")
    return load_scene(path)


def _pose_in_the_open(scene):
    """A pose near the centre at HEIGHT_M, at least 1.5 m from any surface."""
    from uasim.frames import world_from_body

    rng = np.random.default_rng(0)
    xy = rng.uniform(-10.0, 10.0, (64, 2))
    pts = np.column_stack([xy, np.full(len(xy), HEIGHT_M)])
    clear = scene.clearance_m(pts)
    best = int(np.argmax(clear >= 1.5)) if (clear >= 1.5).any() else int(np.argmax(clear))
    return world_from_body(*pts[best], 0.3)


def _recorded_cast(scene, lidar, pose):
    """The float32 rays one scan hands Open3D and the Open3D scene it casts them on (recorded)."""
    calls = []
    cast = scene.cast_unit_rays

    def recording(rays, **kw):
        out = cast(rays, **kw)
        assert kw.get("raw_frame") or not scene.raw_offset_m.any()
        calls.append((scene._active.scene, np.ascontiguousarray(rays)))
        return out

    scene.cast_unit_rays = recording
    try:
        lidar.scan(scene, pose, rng=np.random.default_rng(0))
    finally:
        del scene.cast_unit_rays
    (o3d_scene, rays), = calls  # one cast per scan
    return o3d_scene, rays


def _time_lidar(scene, config, pose, repeats=REPEATS) -> dict:
    from uasim.scenes._open3d import o3d
    from uasim.scenes.lidar import Lidar

    lidar = Lidar(config)
    lidar.scan(scene, pose, rng=np.random.default_rng(0))  # warm: pattern cache, tiles, Open3D scene
    raw_scene, rays = _recorded_cast(scene, lidar, pose)
    raw_rays = o3d.core.Tensor.from_numpy(rays)
    raw_scene.cast_rays(raw_rays, nthreads=scene.nthreads)
    t_raw, t_pipe, points = [], [], 0
    for k in range(repeats):
        t0 = time.perf_counter()
        raw_scene.cast_rays(raw_rays, nthreads=scene.nthreads)
        t1 = time.perf_counter()
        cloud = lidar.scan(scene, pose, rng=np.random.default_rng(k))
        t2 = time.perf_counter()
        t_raw.append(t1 - t0)
        t_pipe.append(t2 - t1)
        points = len(cloud)
    ratios = np.array(t_raw) / np.array(t_pipe)  # paired: each repeat's raw cast and scan run back to back
    return {"rays": len(rays), "points": points, "raw_s": float(np.median(t_raw)), "pipe_s": float(np.median(t_pipe)),
            "ratio": float(np.median(ratios))}


def _time_moving(scene, config, pose, repeats=REPEATS) -> dict:
    from uasim.frames import world_from_body
    from uasim.scenes.lidar import Lidar
    from uasim.scenes.render import PoseTrack

    scan_s = 1.0 / config.rate_hz
    end = pose @ world_from_body(18.0 * scan_s, 0.0, 0.0, np.radians(20.0) * scan_s)
    track = PoseTrack(np.array([0.0, scan_s]), np.stack([pose, end]))
    lidar = Lidar(config)
    for _ in range(2):  # warm both paths
        lidar.scan(scene, pose, rng=np.random.default_rng(0))
        lidar.scan(scene, track, rng=np.random.default_rng(0))
    t_fixed, t_moving = [], []
    for k in range(repeats):
        t0 = time.perf_counter()
        lidar.scan(scene, pose, rng=np.random.default_rng(k))
        t1 = time.perf_counter()
        lidar.scan(scene, track, rng=np.random.default_rng(k))
        t2 = time.perf_counter()
        t_fixed.append(t1 - t0)
        t_moving.append(t2 - t1)
    ratios = np.array(t_moving) / np.array(t_fixed)
    return {"ratio": float(np.median(ratios)), "fixed_s": float(np.median(t_fixed)),
            "moving_s": float(np.median(t_moving))}


def _time_render_command(tmp: Path) -> dict:
    """The whole ``uasim render --trajectory`` of 101 VLP-16 scans (divergence off) in a 300-tree forest."""
    from uasim.forestgen import ForestConfig, generate_forest, write_usd
    from uasim.scenes._open3d import o3d
    from uasim.scenes.lidar import Lidar
    from uasim.scenes.loading import load_scene
    from uasim.scenes.sensors import load_sensor

    side = math.sqrt(300 / DENSITY_PER_M2)
    forest = write_usd(generate_forest(ForestConfig(size_m=(side, side), density_per_m2=DENSITY_PER_M2, seed=2)),
                       tmp / "forest300.usdc")
    scene = load_scene(forest)
    pose = _pose_in_the_open(scene)
    x, y, z = pose[:3, 3]
    yaw = math.atan2(pose[1, 0], pose[0, 0])
    t = np.linspace(0.0, 10.0, 11)
    rows = np.column_stack([t, np.full_like(t, x), np.full_like(t, y), np.full_like(t, z), np.full_like(t, yaw)])
    np.savetxt(tmp / "static.csv", rows, delimiter=",", header="t_s,x_m,y_m,z_m,psi_rad", comments="")
    (tmp / "vlp16-single-ray.toml").write_text('preset = "velodyne-vlp16"\nbeam_divergence_mrad = 0.0\n')
    cmd = [sys.executable, "-m", "uasim.cli.main", "render", str(forest), "--trajectory", str(tmp / "static.csv"),
           "--rate", "10", "--sensor", str(tmp / "vlp16-single-ray.toml"), "--quiet", "-o", str(tmp / "scans")]
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        walls.append(time.perf_counter() - t0)
    cfg = dataclasses.replace(load_sensor("velodyne-vlp16"), beam_divergence_mrad=0.0)
    raw_scene, rays = _recorded_cast(scene, Lidar(cfg), pose)
    raw_rays = o3d.core.Tensor.from_numpy(rays)
    raw_scene.cast_rays(raw_rays, nthreads=scene.nthreads)
    t0 = time.perf_counter()
    for _ in range(101):
        raw_scene.cast_rays(raw_rays, nthreads=scene.nthreads)
    raw_s = time.perf_counter() - t0
    whole = float(np.median(walls))
    return {"whole_s": whole, "raw_s": raw_s, "scans": len(list((tmp / "scans" / "vlp16-single-ray").iterdir()))}


def run() -> list[dict]:
    from uasim.scenes.sensors import load_sensor

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        scene = _forest_scene(Path(tmp))
        pose = _pose_in_the_open(scene)
        vlp = load_sensor("velodyne-vlp16")
        cases = {
            "velodyne-vlp16": vlp,
            "velodyne-vlp16 (divergence off)": dataclasses.replace(vlp, beam_divergence_mrad=0.0),
            "generic-2d": load_sensor("generic-2d"),
            "generic-2d-5deg": load_sensor("generic-2d-5deg"),
        }
        results = {name: _time_lidar(scene, cfg, pose) for name, cfg in cases.items()}
        moving = _time_moving(scene, vlp, pose)
        command = _time_render_command(Path(tmp))
    rows.append({"name": "render_trajectory_vs_raw", "sensor": "velodyne-vlp16 (divergence off)",
                 "value": command["raw_s"] / command["whole_s"], "unit": "ratio", "scans": command["scans"],
                 "whole_command_s": command["whole_s"], "per_scan_s": command["whole_s"] / command["scans"],
                 "raw_casts_s": command["raw_s"], "trees": 300})
    rows.append({"name": "lidar_trajectory_vs_fixed", "sensor": "velodyne-vlp16", "value": moving["ratio"],
                 "unit": "ratio", "target": "<= 1.2", "fixed_scan_s": moving["fixed_s"],
                 "trajectory_scan_s": moving["moving_s"], "trees": TREES})
    for name, target in (("velodyne-vlp16", ">= 0.85"), ("velodyne-vlp16 (divergence off)", None)):
        r = results[name]
        rows.append({
            "name": "lidar_pipeline_vs_raw", "sensor": name, "value": r["ratio"], "unit": "ratio",
            "target": target, "rays": r["rays"], "raw_cast_s": r["raw_s"], "pipeline_s": r["pipe_s"],
            "trees": TREES,
        })
    for name in ("velodyne-vlp16", "generic-2d", "generic-2d-5deg"):
        r = results[name]
        rows.append({
            "name": "lidar_points_per_s", "sensor": name, "value": r["points"] / r["pipe_s"], "unit": "points/s",
            "points_per_scan": r["points"], "rays_per_scan": r["rays"], "scan_s": r["pipe_s"], "trees": TREES,
        })
    return rows


if __name__ == "__main__":
    import json

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    for row in run():
        print(json.dumps(row))
