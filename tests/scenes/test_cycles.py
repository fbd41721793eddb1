"""Cycles frames of a uasim camera: the same silhouettes as uasim's own renderer at the same pose.

Runs where ``UASIM_BLENDER_PYTHON`` names a Python with Blender's ``bpy`` module, or ``bpy`` imports here.
"""

import dataclasses
import math

import numpy as np
import pytest

from uasim.errors import InputError
from uasim.forestgen.forest import ForestConfig, generate_forest
from uasim.forestgen.usd import write_usd
from uasim.frames import world_from_body
from uasim.scenes.camera import CameraConfig, render_frame
from uasim.scenes.cycles import blender_python, render_cycles
from uasim.scenes.loading import load_scene


def _has_blender():
    try:
        blender_python()
    except InputError:
        return False
    return True


@pytest.mark.skipif(not _has_blender(), reason="Blender's bpy module is not installed "
                    "(set UASIM_BLENDER_PYTHON to a Python with `pip install bpy` to run this check)")
def test_cycles_sky_mask_agrees_with_the_depth_sky_mask(tmp_path):
    forest = generate_forest(ForestConfig(size_m=(160.0, 160.0), density_per_m2=0.004, clearing_radius_m=25.0,
                                          species=("conifer", "broadleaf"), seed=2))
    path = write_usd(forest, tmp_path / "forest.usdc")
    # The leafy trees everywhere in view, as Blender shows the file (its selected lod variant).
    scene = load_scene(path, near_detail="leaves", lod_distance_m=1000.0)
    config = CameraConfig(name="cam", width_px=160, height_px=120, hfov_deg=75.0, cx=70.0, cy=64.0,
                          sun_azimuth_deg=135.0, sun_elevation_deg=45.0)
    pose = world_from_body(0.0, 0.0, 1.7, math.radians(30.0), math.radians(12.0))
    ours = render_frame(scene, config, pose, np.random.default_rng(0))
    theirs = render_cycles(path, config, pose, samples=16)
    sky_ours, sky_theirs = ~ours.hit, theirs.sky
    iou = np.sum(sky_ours & sky_theirs) / np.sum(sky_ours | sky_theirs)
    assert 0.2 < sky_ours.mean() < 0.8  # the frame has both sky and forest
    assert iou >= 0.97, iou
    assert 60 <= theirs.rgb.mean() <= 190


def test_missing_blender_or_bad_input_is_one_clear_error(tmp_path, monkeypatch):
    config = CameraConfig(name="cam", width_px=16, height_px=12, k1=0.1)
    with pytest.raises(InputError, match="does not exist"):
        render_cycles(tmp_path / "none.usdc", config, np.eye(4))
    with pytest.raises(InputError, match="reads USD scenes"):
        render_cycles(tmp_path / "scene.obj", config, np.eye(4))
    monkeypatch.delenv("UASIM_BLENDER_PYTHON", raising=False)
    monkeypatch.setattr("importlib.util.find_spec", lambda name: None)
    with pytest.raises(InputError, match="pip install bpy"):
        blender_python()


@pytest.mark.skipif(not _has_blender(), reason="Blender's bpy module is not installed "
                    "(set UASIM_BLENDER_PYTHON to a Python with `pip install bpy` to run this check)")
def test_render_with_a_cycles_camera_keeps_the_labels_aligned(tmp_path):
    import cv2

    from uasim.scenes.render import render

    forest = generate_forest(ForestConfig(size_m=(120.0, 120.0), density_per_m2=0.004, clearing_radius_m=20.0,
                                          species=("broadleaf",), seed=3))
    path = write_usd(forest, tmp_path / "forest.usdc")
    config = CameraConfig(name="cam", width_px=96, height_px=72, hfov_deg=80.0, renderer="cycles",
                          cycles_samples=8, label_previews=False, range_max_m=400.0)
    pose = world_from_body(0.0, 0.0, 1.7, 0.5, math.radians(10.0))
    render(path, poses=pose, times_s=[0.0], sensors=[config], out_dir=tmp_path / "out")
    rgb = cv2.imread(str(tmp_path / "out" / "cam" / "rgb" / "000000.png"))
    depth = np.load(tmp_path / "out" / "cam" / "depth" / "000000.npy")
    assert rgb.shape == (72, 96, 3)
    sky = depth == 0
    # Cycles' sky (bright, blue) where uasim's depth has no surface; the forest where it has one.
    blue = rgb[:, :, 0].astype(int) - rgb[:, :, 2].astype(int)  # BGR: B - R
    assert 0.1 < sky.mean() < 0.9
    assert blue[sky].mean() > blue[~sky].mean() + 20


def test_a_cycles_camera_without_blender_is_refused_before_any_work(tmp_path, monkeypatch):
    from uasim.scenes.render import render

    forest = generate_forest(ForestConfig(size_m=(60.0, 60.0), density_per_m2=0.001, seed=3))
    path = write_usd(forest, tmp_path / "forest.usdc")
    monkeypatch.delenv("UASIM_BLENDER_PYTHON", raising=False)
    monkeypatch.setattr("importlib.util.find_spec", lambda name: None)
    config = CameraConfig(name="cam", width_px=16, height_px=12, renderer="cycles")
    with pytest.raises(InputError, match="cycles renderer needs Blender's Python module"):
        render(path, poses=world_from_body(0.0, 0.0, 2.0, 0.0), times_s=[0.0], sensors=[config],
               out_dir=tmp_path / "out")
    assert not (tmp_path / "out").exists()
    with pytest.raises(InputError, match="renderer"):
        CameraConfig(renderer="blender")
    with pytest.raises(InputError, match="cycles_samples"):
        CameraConfig(cycles_samples=0)


def test_the_renderer_flag_sets_every_rgb_camera_and_is_refused_without_one(tmp_path, monkeypatch, run_cli):
    from uasim.scenes.render import with_renderer
    from uasim.scenes.sensors import load_sensor

    configs = with_renderer(["mv-global-shutter", "generic-2d"], "cycles")
    assert [getattr(c, "renderer", None) for c in configs] == ["cycles", None]
    assert configs[0] == dataclasses.replace(load_sensor("mv-global-shutter"), renderer="cycles")
    forest = write_usd(generate_forest(ForestConfig(size_m=(60.0, 60.0), density_per_m2=0.001, seed=3)),
                       tmp_path / "forest.usdc")
    res = run_cli("render", forest, "--pose", "0,0,2,0", "--sensor", "generic-2d", "--renderer", "cycles",
                  "-o", tmp_path / "a")
    assert res.code == 2 and res.err.strip() == ("uasim: error: --renderer applies to camera sensors, and none of "
                                                 "generic-2d is one")
    monkeypatch.delenv("UASIM_BLENDER_PYTHON", raising=False)
    monkeypatch.setattr("importlib.util.find_spec", lambda name: None)
    res = run_cli("render", forest, "--pose", "0,0,2,0", "--sensor", "mv-global-shutter", "--renderer", "cycles",
                  "-o", tmp_path / "b")
    assert res.code == 2 and "cycles renderer needs Blender's Python module" in res.err
    assert len(res.err.strip().splitlines()) == 1 and not (tmp_path / "b").exists()
