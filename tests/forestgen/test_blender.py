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


@pytest.mark.skipif(_blender_python() is None, reason="Blender's bpy module is not installed "
                    "(set UASIM_BLENDER_PYTHON to a Python with `pip install bpy` to run this check)")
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
    # Every tree arrives as an instance of its prototype's two meshes (trunk and crown).
    assert report["mesh_instances"] == 2 * len(forest.table)
