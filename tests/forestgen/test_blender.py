"""The forest opens in Blender (its USD importer) with every tree present.

Blender's Python module (PyPI ``bpy``, about 370 MB, Python 3.11) is not a project dependency. The test
runs where ``UASIM_BLENDER_PYTHON`` names a Python that has it, or where ``bpy`` imports here.
"""

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from uasim.forestgen.forest import ForestConfig, generate_forest
from uasim.forestgen.usd import write_usd


def _blender_python():
    env = os.environ.get("UASIM_BLENDER_PYTHON")
    if env:
        return env
    if importlib.util.find_spec("bpy") is not None:
        return sys.executable
    return None


needs_blender = pytest.mark.skipif(
    _blender_python() is None, reason="Blender's bpy module is not installed "
    "(set UASIM_BLENDER_PYTHON to a Python with `pip install bpy` to run this check)")


@needs_blender
@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_blender_imports_every_tree(tmp_path, suffix):
    forest = generate_forest(ForestConfig(size_m=(200.0, 200.0), density_per_m2=0.003,
                                          species=("conifer", "palm", "broadleaf"), seed=1))
    path = write_usd(forest, tmp_path / f"forest{suffix}")
    script = Path(__file__).with_name("blender_import.py")
    out = subprocess.run([_blender_python(), str(script), str(path)], capture_output=True, text=True,
                         timeout=300, check=True).stdout
    report = json.loads(out.strip().splitlines()[-1])
    assert report["result"] == ["FINISHED"]
    assert {"Terrain", "Forest", "Sun"} <= set(report["objects"])
    # Every tree arrives as an instance of its prototype's meshes in the selected variant (leaves):
    # trunk, branches and leaves; a palm has no branches.
    palms = int(np.sum(forest.table.species == "palm"))
    assert report["mesh_instances"] == 3 * len(forest.table) - palms


@needs_blender
def test_cycles_renders_a_daylight_frame_with_blenders_defaults(tmp_path):
    """Import, a camera, 16 Cycles samples and nothing else: the sun and the sky light the forest, the
    textures arrive, and the frame is exposed (the reported bug: an almost black frame)."""
    import cv2

    forest = generate_forest(ForestConfig(size_m=(300.0, 300.0), density_per_m2=0.003, clearing_radius_m=60.0,
                                          species=("conifer", "broadleaf"), seed=4))
    path = write_usd(forest, tmp_path / "forest.usdc")
    image = tmp_path / "cycles.png"
    # 1.7 m above the flat ground at the clearing's centre, looking east-north-east 5 deg up, 75 deg wide.
    args = [str(path), str(image), "0", "0", "1.7", "30", "5", "75", "160", "120", "16"]
    out = subprocess.run([_blender_python(), str(Path(__file__).with_name("blender_render.py")), *args],
                         capture_output=True, text=True, timeout=300, check=True).stdout
    report = json.loads(out.strip().splitlines()[-1])
    assert report["result"] == ["FINISHED"]
    # A normalised sun: its strength is the irradiance it gives (unnormalised, Blender spreads it over
    # the 0.53 deg disc's solid angle and the sun lights nothing).
    assert report["lights"]["Sun"]["type"] == "SUN" and report["lights"]["Sun"]["normalize"]
    assert "ShaderNodeTexEnvironment" in report["world_nodes"]  # the sky dome became the world
    assert any(p.endswith("ground_albedo.png") for p in report["images"])
    rgb = cv2.imread(str(image))[:, :, ::-1].astype(float)
    assert 60 <= rgb.mean() <= 190
    # Top rows: sky above the clearing's trees (they rise < 20 deg, the top row is 34 deg up);
    # bottom rows: the clearing's floor.
    sky, ground = rgb[:15].reshape(-1, 3).mean(axis=0), rgb[-15:].reshape(-1, 3).mean(axis=0)
    assert sky[2] - sky[0] > ground[2] - ground[0] + 20
    assert ground[0] > ground[2] + 10  # sunlit soil is warm; lit by the blue sky alone it would be grey-blue
