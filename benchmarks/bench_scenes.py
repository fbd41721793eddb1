"""Ray-casting layer benchmarks: Scene.cast against raw Open3D cast_rays, and scan cost vs forest size.

- ``scene_cast_vs_raw``: rays per second of ``Scene.cast`` (validation, normalisation, range cut,
  labels left lazy) divided by raw ``cast_rays`` on the same prepared Open3D scene and rays; also
  ``cast_unit_rays`` and ``cast_unit_rays`` plus the fields a LIDAR reads (point, instance, class,
  reflectance, incidence). VLP-16-like pattern (16 channels x 0.2 deg) in a 1,000-tree forest.
- ``scan_cost_1M_vs_1k_trees``: median scan time in a 1,000,000-tree forest over that in a
  1,000-tree forest at the same density (sensor in the middle, range 100 m), with the 1M case's load
  time. Target <= 1.5.
- ``scan_1M_trees_peak_rss``: peak resident memory (MB) of the 1M case: load, first scan and the
  repeated scans, in a fresh subprocess (``ru_maxrss`` is then its own). Target < 2 GB.

Machines here are shared and noisy: each number is the best (or median) of interleaved repeats.
"""

from __future__ import annotations

import json
import math
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DENSITY_PER_M2 = 0.01  # as bench_forest: 1M trees cover 10 km x 10 km
RANGE_M = 100.0  # VLP-16 datasheet range (Velodyne VLP-16 User Manual, 63-9243 Rev. E)
REPEATS = 40


def _pattern():
    import numpy as np

    az = np.deg2rad(np.arange(0.0, 360.0, 0.2))
    el = np.deg2rad(np.linspace(-15.0, 15.0, 16))  # VLP-16: 16 channels over +-15 deg
    a, e = np.meshgrid(az, el)
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)


def _forest(n: int, folder: Path) -> Path:
    from uasim.forestgen.forest import ForestConfig, generate_forest
    from uasim.forestgen.usd import write_usd

    side = math.sqrt(n / DENSITY_PER_M2)
    config = ForestConfig(size_m=(side, side), density_per_m2=DENSITY_PER_M2, process="poisson", seed=1)
    return write_usd(generate_forest(config), folder / f"forest_{n}.usdc")


def _scan_job(path: str) -> dict:
    """In a subprocess: load, scan repeatedly from the middle, report times and peak memory."""
    import numpy as np

    from uasim.scenes.loading import load_scene

    t0 = time.perf_counter()
    scene = load_scene(path)
    load_s = time.perf_counter() - t0
    d = _pattern()
    origin = np.array([0.0, 0.0, 2.0])
    t0 = time.perf_counter()
    scene.cast(origin, d, range_max_m=RANGE_M)
    first_s = time.perf_counter() - t0
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        hits = scene.cast(origin, d, range_max_m=RANGE_M)
        hits.point_w, hits.instance_id
        times.append(time.perf_counter() - t0)
    return {
        "trees": scene.instance_count,
        "load_s": load_s,
        "first_scan_s": first_s,
        "median_scan_s": float(np.median(times)),
        "active_triangles": scene.triangle_count(),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def _cast_vs_raw(path: Path) -> list[dict]:
    import numpy as np

    from uasim.scenes._open3d import o3d
    from uasim.scenes.loading import load_scene

    scene = load_scene(path)
    d = _pattern()
    origin = np.array([0.0, 0.0, 2.0])
    rays32 = scene.raw_rays(origin, d)  # world == raw frame for a forest this small (raw_offset_m = 0)
    raw_scene = scene.raw_scene_for(origin, RANGE_M)
    raw_rays = o3d.core.Tensor.from_numpy(rays32)

    def lidar_fields():
        h = scene.cast_unit_rays(rays32, range_max_m=RANGE_M)
        return h.point_w, h.instance_id, h.class_id, h.reflectance, h.cos_incidence

    runs = {
        "raw": lambda: raw_scene.cast_rays(raw_rays),
        "cast": lambda: scene.cast(origin, d, range_max_m=RANGE_M),
        "cast_unit_rays": lambda: scene.cast_unit_rays(rays32, range_max_m=RANGE_M),
        "cast_unit_rays_lidar_fields": lidar_fields,
    }
    best = {k: math.inf for k in runs}
    for _ in range(REPEATS):  # interleaved, best of: the machine is shared
        for name, fn in runs.items():
            t0 = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - t0)
    n = len(d)
    rows = [{"name": "scene_raw_rays_per_s", "value": n / best["raw"], "unit": "rays/s", "rays": n}]
    for name in ("cast", "cast_unit_rays", "cast_unit_rays_lidar_fields"):
        rows.append({"name": f"scene_{name}_vs_raw", "value": best["raw"] / best[name], "unit": "ratio",
                     "rays": n, "triangles": scene.triangle_count()})
    return rows


def run() -> list[dict]:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        small, big = _forest(1_000, folder), _forest(1_000_000, folder)
        rows = _cast_vs_raw(small)
        results = {}
        for n, path in ((1_000, small), (1_000_000, big)):
            out = subprocess.run(
                [sys.executable, __file__, "--scan", str(path)], capture_output=True, text=True, check=True
            )
            results[n] = json.loads(out.stdout.strip().splitlines()[-1])
    a, b = results[1_000], results[1_000_000]
    rows.append({
        "name": "scan_cost_1M_vs_1k_trees", "value": b["median_scan_s"] / a["median_scan_s"], "unit": "ratio",
        "target": "<= 1.5", "scan_1k_s": a["median_scan_s"], "scan_1M_s": b["median_scan_s"],
        "load_1M_s": b["load_s"], "active_triangles_1k": a["active_triangles"],
        "active_triangles_1M": b["active_triangles"],
    })
    rows.append({
        "name": "scan_1M_trees_peak_rss", "value": b["peak_rss_mb"], "unit": "MB", "target": "< 2048",
        "peak_rss_1k_mb": a["peak_rss_mb"], "trees": b["trees"],
        "note": "ru_maxrss of a fresh subprocess that loads the 1M-tree USD file and scans it",
    })
    return rows


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--scan":
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        print(json.dumps(_scan_job(sys.argv[2])))
    else:
        for row in run():
            print(json.dumps(row))
