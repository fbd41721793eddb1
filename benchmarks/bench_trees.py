"""Level-of-detail benchmarks: what each tree detail costs the ray caster.

A 1,000-tree forest (0.01 trees/m^2, conifers and broadleaves, seed 1), a VLP-16-like scan (16
channels x 0.2 deg, 100 m) from 2 m above the centre, the scene loaded with each ``near_detail``
(``full``: the crown shells, the flight default; ``clusters``; ``leaves``), trees beyond 80 m at ``low``:

- ``tree_triangles``: triangles per reference tree of each lod variant and species;
- ``lod_scene_build_s``: the first scan of a freshly loaded scene minus the median of the repeated
  scans, i.e. activating the tiles and building Embree's BVH (best of 3 fresh loads), with the
  active triangle count;
- ``lod_scan_s``: median scan time once built;
- ``lod_camera_frames_per_s``: a 640 x 480 camera frame (hfov 75 deg, shaded) from the same point,
  frames per second (median of repeats; target >= 2 with the flight default).
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

TREES = 1_000
DENSITY_PER_M2 = 0.01
RANGE_M = 100.0
REPEATS = 9


def _pattern():
    az = np.deg2rad(np.arange(0.0, 360.0, 0.2))
    el = np.deg2rad(np.linspace(-15.0, 15.0, 16))
    a, e = np.meshgrid(az, el)
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)


def _triangles() -> list[dict]:
    from uasim.forestgen.species import get_species
    from uasim.forestgen.trees import tree_model

    rows = []
    for name in ("conifer", "broadleaf", "palm"):
        s = get_species(name)
        counts = {d: tree_model(name, 0, d).triangle_count for d in ("leaves", "clusters")}
        counts.update({d: s.prototype(d).triangle_count for d in ("full", "low")})
        for detail, n in counts.items():
            rows.append({"name": "tree_triangles", "species": name, "detail": detail, "value": n, "unit": "triangles"})
    return rows


def run() -> list[dict]:
    from uasim.forestgen import ForestConfig, generate_forest, write_usd
    from uasim.frames import world_from_body
    from uasim.scenes.camera import CameraConfig, render_frame
    from uasim.scenes.loading import load_scene

    rows = _triangles()
    d = _pattern()
    origin = np.array([0.0, 0.0, 2.0])
    camera = CameraConfig(name="bench", width_px=640, height_px=480, hfov_deg=75.0)
    pose = world_from_body(0.0, 0.0, 2.0, 0.3, 0.05)
    with tempfile.TemporaryDirectory() as tmp:
        side = math.sqrt(TREES / DENSITY_PER_M2)
        config = ForestConfig(size_m=(side, side), density_per_m2=DENSITY_PER_M2, species=("conifer", "broadleaf"),
                              seed=1)
        path = write_usd(generate_forest(config), Path(tmp) / "forest.usdc")
        for detail in ("full", "clusters", "leaves"):
            firsts, scans = [], []
            for _ in range(3):
                scene = load_scene(path, near_detail=detail)
                t0 = time.perf_counter()
                scene.cast(origin, d, range_max_m=RANGE_M)
                firsts.append(time.perf_counter() - t0)
            for _ in range(REPEATS):
                t0 = time.perf_counter()
                scene.cast(origin, d, range_max_m=RANGE_M).point_w
                scans.append(time.perf_counter() - t0)
            scan_s = float(np.median(scans))
            triangles = scene.triangle_count()
            frames = []
            render_frame(scene, camera, pose, np.random.default_rng(0))  # builds the camera's geometry
            for k in range(REPEATS):
                t0 = time.perf_counter()
                render_frame(scene, camera, pose, np.random.default_rng(k))
                frames.append(time.perf_counter() - t0)
            rows.append({"name": "lod_scene_build_s", "detail": detail, "value": min(firsts) - scan_s, "unit": "s",
                         "active_triangles": triangles, "trees": TREES})
            rows.append({"name": "lod_scan_s", "detail": detail, "value": scan_s, "unit": "s", "rays": len(d),
                         "active_triangles": triangles, "trees": TREES})
            rows.append({"name": "lod_camera_frames_per_s", "detail": detail, "value": 1.0 / float(np.median(frames)),
                         "unit": "frames/s", "target": ">= 2" if detail == "full" else None, "width_px": 640,
                         "height_px": 480})
    return rows


if __name__ == "__main__":
    import json

    for row in run():
        print(json.dumps(row))
