"""Camera benchmark: frames per second with every output, and the frame's cost against raw Open3D casts.

A 1,000-tree forest (forestgen, 0.01 trees/m^2, conifers and broadleaves, 4 m relief) is written to
USD and loaded with :func:`uasim.scenes.load_scene`; a 640 x 480 RGB camera (sun at 35 deg) flies through
it at 3 m above the ground.

- ``camera_frames_per_s``: frames / wall time of :func:`uasim.scenes.camera_io.write_camera_frames` (render
  plus every output file: RGB, depth PNG and NPY, normals, semantic, instance and their previews, COCO, JSON, TUM).
- ``camera_vs_raw``: median over frames of (time of the raw Open3D calls the frame makes: its
  primary ``cast_rays`` and its shadow-ray ``test_occlusions`` calls, on exactly the arrays and the
  Open3D scene the frame used, recorded while it ran, then timed warm) / (time of
  :func:`uasim.scenes.camera.render_frame`). Frames 0.33 m apart (10 m/s at the camera's 30 Hz); along
  this line the set of full-detail tiles changes about once every 7 m (14 times in 300 frames), so
  most frames reuse the prepared Open3D scene; of these twelve (twelve rather than six: a steadier
  median on a shared machine) one rebuilds it, and its ratio counts like the others'. Target >= 0.75.
- ``camera_vs_raw_7m_steps``: the same ratio for frames 7 m apart, where the set of full-detail
  tiles changes at most frames and each such frame rebuilds the Open3D scene (the rebuild is in
  the frame time, not in the raw time); ``camera_scene_rebuild_s``: the median cost of one rebuild.

Each ratio is taken per frame (raw and frame times of the same frame) and the median reported,
because the machines are shared and noisy.
"""

from __future__ import annotations

import math
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

N_FRAMES = 12
WIDTH, HEIGHT = 640, 480
SPEED_MPS, RATE_HZ = 10.0, 30.0


def _forest(tmp: Path) -> Path:
    from uasim import forestgen

    config = forestgen.ForestConfig(size_m=(316.0, 316.0), density_per_m2=0.01, species=("conifer", "broadleaf"),
                                    seed=1, terrain_relief_m=4.0)
    path = tmp / "forest1k.usdc"
    forestgen.write_usd(forestgen.generate_forest(config), path)
    return path


def _poses(scene, step_m: float, n: int = N_FRAMES) -> np.ndarray:
    """``n`` poses 3 m above the ground along a line heading 30 deg, ``step_m`` apart."""
    from uasim.frames import world_from_body

    heading = math.radians(30.0)
    s = np.arange(n) * step_m
    x, y = -60.0 + s * math.cos(heading), -40.0 + s * math.sin(heading)
    z = np.full(n, 500.0)
    ground = scene.class_names.index("ground")
    for _ in range(20):  # down through the crowns to the ground
        h = scene.cast(np.stack([x, y, z], 1), np.tile([0.0, 0.0, -1.0], (n, 1)))
        below = h.hit & (h.class_id != ground)
        z = np.where(h.hit, z - h.t_m - np.where(below, 0.01, 0.0), z)
        if not below.any():
            break
    return world_from_body(x, y, z + 3.0, np.full(n, heading))


class _Recorder:
    """Records the arrays a frame hands Open3D and the Open3D scene each call used."""

    def __init__(self, scene):
        self.scene, self.calls = scene, []
        cast, occl = scene.cast_unit_rays, scene.cast_any_segments

        def as_cast(rays, raw_frame):  # the array Open3D receives
            if raw_frame or not scene.raw_offset_m.any():
                return np.ascontiguousarray(rays)
            out = np.array(rays)
            out[:, :3] -= scene.raw_offset_m.astype(np.float32)
            return out

        def cast_unit_rays(rays, **kw):
            out = cast(rays, **kw)
            self.calls.append(("cast_rays", scene._active.scene, as_cast(rays, kw.get("raw_frame", False))))
            return out

        def cast_any_segments(segments, **kw):
            out = occl(segments, **kw)
            self.calls.append(("test_occlusions", scene._active.scene, as_cast(segments, kw.get("raw_frame", False))))
            return out

        scene.cast_unit_rays, scene.cast_any_segments = cast_unit_rays, cast_any_segments

    def close(self):
        del self.scene.cast_unit_rays, self.scene.cast_any_segments


def _raw_seconds(calls) -> float:
    """Warm time of the recorded Open3D calls (each run once to warm, then timed)."""
    from uasim.scenes._open3d import o3d

    total = 0.0
    for kind, o3d_scene, rays in calls:
        tensor = o3d.core.Tensor.from_numpy(rays)
        run = (lambda: o3d_scene.cast_rays(tensor)) if kind == "cast_rays" else (
            lambda: o3d_scene.test_occlusions(tensor, tfar=1.0))
        run()
        t0 = time.perf_counter()
        run()
        total += time.perf_counter() - t0
    return total


def _ratio(scene, config, poses) -> dict:
    from uasim.scenes.camera import render_frame

    render_frame(scene, config, poses[0], np.random.default_rng(0))  # warm caches (rays, textures, tiles)
    ratios, frame_s, raw_s, rebuild_s = [], [], [], []
    for pose in poses:
        builds = scene.scene_builds
        t0 = time.perf_counter()
        render_frame(scene, config, pose, np.random.default_rng(0))
        f = time.perf_counter() - t0
        rebuilt = scene.scene_builds > builds
        rec = _Recorder(scene)  # the same frame again, recording what it casts (the scene is now prepared)
        try:
            render_frame(scene, config, pose, np.random.default_rng(0))
        finally:
            rec.close()
        r = _raw_seconds(rec.calls)
        if rebuilt:  # the cost of the rebuild: this frame's time minus the same frame on a prepared scene
            t0 = time.perf_counter()
            render_frame(scene, config, pose, np.random.default_rng(0))
            rebuild_s.append(f - (time.perf_counter() - t0))
        ratios.append(r / f)
        frame_s.append(f)
        raw_s.append(r)
    return {"ratio": statistics.median(ratios), "frame_s": statistics.median(frame_s),
            "raw_s": statistics.median(raw_s), "rebuilds": len(rebuild_s),
            "rebuild_s": statistics.median(rebuild_s) if rebuild_s else 0.0}


def run() -> list[dict]:
    from uasim import scenes
    from uasim.scenes.camera import CameraConfig
    from uasim.scenes.camera_io import write_camera_frames

    config = CameraConfig(name="bench", width_px=WIDTH, height_px=HEIGHT, hfov_deg=75.0, mount_rpy_deg=(0.0, -5.0, 0.0),
                          sun_azimuth_deg=160.0, sun_elevation_deg=35.0, rate_hz=RATE_HZ)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = _forest(tmp)
        scene = scenes.load_scene(path)
        poses = _poses(scene, SPEED_MPS / RATE_HZ)
        write_camera_frames(scene, config, poses[:1], [0.0], tmp / "warm", np.random.default_rng(0))
        t0 = time.perf_counter()
        times = np.arange(N_FRAMES) / RATE_HZ
        write_camera_frames(scene, config, poses, times, tmp / "frames", np.random.default_rng(0))
        fps = N_FRAMES / (time.perf_counter() - t0)
        rows.append({"name": "camera_frames_per_s", "value": fps, "unit": "frames/s",
                     "note": f"{WIDTH}x{HEIGHT} RGB + depth + normals + labels + COCO, 1,000-tree forest"})
        r = _ratio(scene, config, poses)
        rows.append({"name": "camera_vs_raw", "value": r["ratio"], "unit": "ratio", "target": ">= 0.75",
                     "frame_s": r["frame_s"], "raw_cast_s": r["raw_s"], "frames": N_FRAMES,
                     "step_m": SPEED_MPS / RATE_HZ, "frames_rebuilding_the_scene": r["rebuilds"]})
        r = _ratio(scene, config, _poses(scene, 7.0, 4))
        rows.append({"name": "camera_vs_raw_7m_steps", "value": r["ratio"], "unit": "ratio",
                     "frame_s": r["frame_s"], "raw_cast_s": r["raw_s"], "frames": 4, "step_m": 7.0,
                     "frames_rebuilding_the_scene": r["rebuilds"]})
        rows.append({"name": "camera_scene_rebuild_s", "value": r["rebuild_s"], "unit": "s",
                     "note": "extra time of a frame whose full-detail tile set changed (new Open3D scene and BVH)"})
    return rows


if __name__ == "__main__":
    import json

    for row in run():
        print(json.dumps(row))
