"""Regenerate the README's camera images: docs/images/camera_flat.png and docs/images/camera_shaded.png.

The scene: a forestgen forest (316 m x 316 m, 0.01 trees/m^2, conifers and broadleaves, seed 3, 4 m
relief) loaded with the default level of detail; a 640 x 480 camera (hfov 75 deg) at (-60, -40),
1.7 m above the ground, yaw 30 deg, pitch +2 deg; the sun at azimuth 160 deg, elevation 30 deg. The
flat image is ``shading_mode = "flat"`` (material albedo, the "before"), the shaded one ``"full"``.

    .venv/bin/python benchmarks/make_readme_images.py [OUT_DIR]   (default docs/images)
"""

from __future__ import annotations

import math
import sys
import tempfile
from pathlib import Path

import numpy as np

X_M, Y_M, HEIGHT_M = -60.0, -40.0, 1.7
YAW_DEG, PITCH_DEG = 30.0, 2.0


def load_scene(tmp: Path):
    """The README forest, written to USD in ``tmp`` and loaded."""
    from uasim import forestgen
    from uasim import scenes

    config = forestgen.ForestConfig(size_m=(316.0, 316.0), density_per_m2=0.01, species=("conifer", "broadleaf"),
                                    seed=3, terrain_relief_m=4.0)
    path = tmp / "readme_forest.usdc"
    forestgen.write_usd(forestgen.generate_forest(config), path)
    return scenes.load_scene(path)


def ground_z_m(scene, x_m: float, y_m: float) -> float:
    """Height of the ground under (x, y): straight down from 500 m, through any crowns and trunks."""
    ground = scene.class_names.index("ground")
    z = 500.0
    for _ in range(50):
        h = scene.cast(np.array([[x_m, y_m, z]]), np.array([[0.0, 0.0, -1.0]]))
        if not h.hit[0]:
            raise RuntimeError(f"no ground under ({x_m}, {y_m})")
        if h.class_id[0] == ground:
            return z - float(h.t_m[0])
        z -= float(h.t_m[0]) + 0.01
    raise RuntimeError(f"no ground found under ({x_m}, {y_m})")


def render(scene, shading_mode: str):
    """The README frame in this shading mode (a :class:`uasim.scenes.camera.Frame`)."""
    from uasim.scenes.camera import CameraConfig, render_frame
    from uasim.frames import world_from_body

    config = CameraConfig(name="readme", width_px=640, height_px=480, hfov_deg=75.0, sun_azimuth_deg=160.0,
                          sun_elevation_deg=30.0, shading_mode=shading_mode)
    pose = world_from_body(X_M, Y_M, ground_z_m(scene, X_M, Y_M) + HEIGHT_M, math.radians(YAW_DEG),
                           math.radians(PITCH_DEG))
    return render_frame(scene, config, pose, np.random.default_rng(0))


def main(out_dir: Path) -> None:
    import cv2

    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        scene = load_scene(Path(tmp))
        for mode, name in (("flat", "camera_flat.png"), ("full", "camera_shaded.png")):
            rgb = render(scene, mode).rgb
            if not cv2.imwrite(str(out_dir / name), np.ascontiguousarray(rgb[:, :, ::-1])):
                raise RuntimeError(f"could not write {out_dir / name}")
            print(out_dir / name)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "docs" / "images")
