"""RGB frames from Blender's Cycles for a uasim camera: the same intrinsics, pose and sun, from the USD file.

Blender's Python module (PyPI ``bpy``, Python 3.11; it pins numpy 1.26, so it usually lives in its own
virtual environment) runs in a subprocess: ``UASIM_BLENDER_PYTHON`` names its Python, else this one is
used when ``bpy`` imports here. The scene is imported with Blender's own USD importer (so Cycles sees
each prototype's selected ``lod`` variant, forestgen's ``leaves``), the camera is placed at the uasim
camera's optical frame with its focal length and principal point (as a sensor shift), the file's sun is
turned to the camera config's sun direction (the sky dome stays the file's), and Cycles renders with
Blender's default view transform. Depth, normals and labels stay with uasim's own renderer
(:func:`uasim.scenes.camera.render_frame`): load the scene with ``near_detail="leaves"`` and a
``lod_distance_m`` beyond the view for the same geometry.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uasim.config import check_range
from uasim.errors import InputError

__all__ = ["CyclesFrame", "blender_python", "render_cycles"]

_SENSOR_WIDTH_MM = 36.0
_BLENDER_FROM_OPTICAL = np.diag([1.0, -1.0, -1.0, 1.0])  # Blender cameras: x right, y up, looking along -z
_SCRIPT = Path(__file__).with_name("_blender_frame.py")


@dataclass(frozen=True)
class CyclesFrame:
    """rgb: uint8 (H, W, 3) sRGB (Blender's view transform); sky: bool (H, W), the pixel centre's ray
    leaves the scene (Cycles' coverage at one sample per pixel centre)."""

    rgb: np.ndarray
    sky: np.ndarray


def blender_python() -> str:
    """The Python that runs Blender's module: ``UASIM_BLENDER_PYTHON``, else this one if ``bpy`` imports;
    InputError saying how to get one otherwise."""
    env = os.environ.get("UASIM_BLENDER_PYTHON")
    if env:
        return env
    if importlib.util.find_spec("bpy") is not None:
        return sys.executable
    raise InputError("the cycles renderer needs Blender's Python module: pip install bpy (Python 3.11) "
                     "and set UASIM_BLENDER_PYTHON to that Python")


def _job(scene_path: Path, config, world_from_body, samples: int, denoise: bool, seed: int, tmp: Path) -> dict:
    w, h = config.width_px, config.height_px
    fx, fy = config.fx_px, config.fy_px
    if abs(fx - fy) > 1e-6 * fx:
        raise InputError(f"the cycles renderer takes square pixels (fx = fy), got fx {fx:g} and fy {fy:g}")
    if config.has_distortion:
        raise InputError(f"camera {config.name!r}: the cycles renderer takes undistorted cameras "
                         "(k1, k2, p1, p2, k3 all 0)")
    side = max(w, h)
    # OpenCV pixel centres are integers: the continuous principal point is (cx + 0.5, cy + 0.5).
    shift = ((w / 2.0 - (config.cx_px + 0.5)) / side, ((config.cy_px + 0.5) - h / 2.0) / side)
    world_from_optical = config.world_from_camera(world_from_body)
    return {
        "scene": str(scene_path.resolve()),
        "lens_mm": fx * _SENSOR_WIDTH_MM / w,
        "shift": shift,
        "clip_m": (max(config.range_min_m, 0.01), config.range_max_m),
        "matrix_world": (world_from_optical @ _BLENDER_FROM_OPTICAL).tolist(),
        "sun_w": [float(v) for v in config.sun_direction_w()],
        "size_px": (w, h),
        "exposure_ev": float(config.exposure_ev),
        "samples": int(samples),
        "denoise": bool(denoise),
        "seed": int(seed),
        "rgb_path": str(tmp / "rgb.png"),
        "mask_path": str(tmp / "mask.png"),
    }


def render_cycles(scene_path: str | os.PathLike, config, world_from_body: np.ndarray, *, samples: int = 16,
                  denoise: bool = False, seed: int = 0, timeout_s: float = 600.0) -> CyclesFrame:
    """Render camera ``config`` (a :class:`uasim.scenes.camera.CameraConfig`) on the vehicle at
    ``world_from_body`` in the USD scene ``scene_path`` with Cycles: ``samples`` per pixel (1..4096),
    Blender's denoiser if ``denoise``, Cycles' seed ``seed``. Needs Blender's module (:func:`blender_python`)."""
    import cv2

    from uasim.forestgen.usd import USD_SUFFIXES, open_stage

    scene_path = Path(scene_path)
    if scene_path.suffix.lower() not in USD_SUFFIXES:
        raise InputError(f"the cycles renderer reads USD scenes ({', '.join(USD_SUFFIXES)}), got {str(scene_path)!r}")
    open_stage(scene_path)  # a missing or unreadable file is an InputError here, not a Blender traceback
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)):
        raise InputError(f"samples must be an integer in 1..4096, got {samples!r}")
    check_range("samples", samples, 1, 4096)
    if config.type != "camera":
        raise InputError(f"camera {config.name!r} is a {config.type}: the cycles renderer makes RGB frames")
    python = blender_python()
    with tempfile.TemporaryDirectory(prefix="uasim-cycles-") as tmp:
        tmp = Path(tmp)
        job = _job(scene_path, config, world_from_body, int(samples), denoise, seed, tmp)
        (tmp / "job.json").write_text(json.dumps(job))
        done = subprocess.run([python, str(_SCRIPT), str(tmp / "job.json")], capture_output=True, text=True,
                              timeout=timeout_s)
        if done.returncode != 0:
            last = (done.stderr.strip().splitlines() or ["(no message)"])[-1]
            raise RuntimeError(f"Blender failed rendering {str(scene_path)!r}: {last}")
        rgb = cv2.imread(job["rgb_path"], cv2.IMREAD_COLOR)
        mask = cv2.imread(job["mask_path"], cv2.IMREAD_UNCHANGED)
    if rgb is None or mask is None or mask.ndim != 3 or mask.shape[2] != 4:
        raise RuntimeError(f"Blender wrote no frame for {str(scene_path)!r}")
    return CyclesFrame(rgb=np.ascontiguousarray(rgb[:, :, ::-1]), sky=mask[:, :, 3] < 128)
