"""Regenerate the README's Blender images: the forest of tests/forestgen/test_blender.py (300 m x 300 m,
0.003 trees/m^2, conifers and broadleaves, a 60 m clearing, seed 4) seen from the clearing's centre,
1.7 m up, yaw 30 deg, pitch 5 deg, 75 deg wide, rendered by uasim's camera (docs/images/blender_uasim.png)
and by Blender's Cycles after Blender's own USD import (docs/images/blender_cycles.png, 640 x 480,
32 samples, Blender's defaults and a world, as a new Blender file has).

    UASIM_BLENDER_PYTHON=.venv-blender/bin/python .venv/bin/python benchmarks/make_blender_images.py [OUT_DIR]

``UASIM_BLENDER_PYTHON`` names a Python with Blender's module (``pip install bpy``; it pins numpy 1.26,
so it lives in its own virtual environment). The sun is the file's (azimuth 135 deg, elevation 45 deg).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
WIDTH_PX, HEIGHT_PX, HFOV_DEG, SAMPLES = 640, 480, 75.0, 32
X_M, Y_M, Z_M, YAW_DEG, PITCH_DEG = 0.0, 0.0, 1.7, 30.0, 5.0


def main(out_dir: Path) -> None:
    import cv2

    from uasim import forestgen, scenes
    from uasim.frames import world_from_body
    from uasim.scenes.camera import CameraConfig, render_frame

    blender = os.environ.get("UASIM_BLENDER_PYTHON")
    if not blender:
        raise SystemExit("set UASIM_BLENDER_PYTHON to a Python that has Blender's bpy module")
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        config = forestgen.ForestConfig(size_m=(300.0, 300.0), density_per_m2=0.003, clearing_radius_m=60.0,
                                        species=("conifer", "broadleaf"), seed=4)
        path = Path(tmp) / "forest.usdc"
        forestgen.write_usd(forestgen.generate_forest(config), path)
        scene = scenes.load_scene(path, near_detail="leaves")  # the variant Blender shows (selected)
        z_m = Z_M  # flat ground at z = 0
        config = CameraConfig(name="readme", width_px=WIDTH_PX, height_px=HEIGHT_PX, hfov_deg=HFOV_DEG,
                              sun_azimuth_deg=135.0, sun_elevation_deg=45.0)
        pose = world_from_body(X_M, Y_M, z_m, math.radians(YAW_DEG), math.radians(PITCH_DEG))
        rgb = render_frame(scene, config, pose, np.random.default_rng(0)).rgb
        cv2.imwrite(str(out_dir / "blender_uasim.png"), np.ascontiguousarray(rgb[:, :, ::-1]))
        args = [str(path), str(out_dir / "blender_cycles.png"), str(X_M), str(Y_M),
                str(z_m), str(YAW_DEG), str(PITCH_DEG), str(HFOV_DEG), str(WIDTH_PX), str(HEIGHT_PX), str(SAMPLES)]
        subprocess.run([blender, str(ROOT / "tests" / "forestgen" / "blender_render.py"), *args], check=True,
                       capture_output=True)
    for name in ("blender_uasim.png", "blender_cycles.png"):
        print(out_dir / name)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "images")
