"""Sensor registry: presets, sensor files with presets and overrides, named errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uasim.scenes.lidar import LidarConfig
from uasim.scenes.sensors import (
    PRESET_DIR,
    check_sensor_name,
    list_presets,
    load_sensor,
    preset_names,
    sensor_from_mapping,
    sensor_summary,
)
from uasim.errors import InputError

LIDAR_PRESETS = ("generic-2d", "generic-2d-5deg", "hokuyo-utm-30lx", "livox-mid40", "ouster-os1-64", "velodyne-vlp16")


def write(tmp_path, name: str, text: str):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_every_lidar_preset_loads_with_the_common_fields():
    assert set(LIDAR_PRESETS) <= set(preset_names())
    for name in LIDAR_PRESETS:
        cfg = load_sensor(name)
        assert isinstance(cfg, LidarConfig) and cfg.name == name and cfg.type == "lidar"
        assert cfg.mass_kg > 0 and cfg.power_w > 0 and cfg.rate_hz > 0
        assert len(cfg.mount_xyz_m) == 3 and len(cfg.mount_rpy_deg) == 3
        np.testing.assert_array_equal(cfg.body_from_sensor(), np.eye(4))
        text = (PRESET_DIR / f"{name}.toml").read_text()
        assert text.lstrip().startswith("#")  # every preset cites its source in a comment


@pytest.mark.parametrize(
    ("name", "pulses_per_s"),
    [
        ("velodyne-vlp16", 288_000),  # ~300,000 points/s single return (VLP-16 data sheet)
        ("ouster-os1-64", 655_360),  # 64 x 1024 x 10 Hz (OS1 data sheet)
        ("livox-mid40", 100_000),  # 100,000 points/s (Mid-40 specifications)
        ("hokuyo-utm-30lx", 43_240),  # 1081 steps every 25 ms (UTM-30LX specification)
        ("generic-2d", 3_600),
        ("generic-2d-5deg", 720),
    ],
)
def test_preset_point_rates_match_their_datasheets(name, pulses_per_s):
    cfg = load_sensor(name)
    assert cfg.beams_per_scan * cfg.rate_hz == pytest.approx(pulses_per_s)


def test_the_paper_pair_differs_only_in_resolution():
    a, b = load_sensor("generic-2d"), load_sensor("generic-2d-5deg")
    assert (a.horizontal_resolution_deg, b.horizontal_resolution_deg) == (1.0, 5.0)
    assert (a.beams_per_scan, b.beams_per_scan) == (360, 72)
    assert (a.mass_kg, a.power_w, a.range_max_m) == (b.mass_kg, b.power_w, b.range_max_m)


def test_sensor_file_overrides_its_preset_and_takes_the_stem_as_name(tmp_path):
    path = write(tmp_path, "my-puck.toml", 'preset = "velodyne-vlp16"\nrate_hz = 20\nhorizontal_resolution_deg = 0.4\n')
    cfg = load_sensor(path)
    assert cfg.name == "my-puck" and cfg.rate_hz == 20.0 and cfg.horizontal_resolution_deg == 0.4
    assert cfg.channels == 16 and cfg.mass_kg == 0.83  # the rest from the preset
    named = load_sensor(write(tmp_path, "x.toml", 'type = "lidar"\nname = "front"\n'))
    assert named.name == "front"
    assert load_sensor(str(path)) == cfg  # a str path works too


def test_unknown_sensor_lists_the_presets():
    with pytest.raises(InputError, match=r"unknown sensor 'foo'; presets: .*generic-2d.*velodyne-vlp16"):
        load_sensor("foo")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('type = "lidar"\nhorizontal_resolution_deg = 0\n', "horizontal_resolution_deg must be > 0, got 0"),
        ('type = "lidar"\nhorizontal_res_deg = 1\n', "unknown key 'horizontal_res_deg' in .*bad.toml.*allowed keys: "),
        ('preset = "velodyne-vlp16"\nrange_max_m = -5\n', "range_max_m must be > 0, got -5"),
        ('preset = "velodyne-vlp17"\n', "unknown preset 'velodyne-vlp17' in .*bad.toml.*; presets: "),
        ('type = "sonar"\n', "unknown sensor type 'sonar'; choose one of: lidar, camera, depth_camera"),
        ('rate_hz = 5\n', "has no 'type'; choose one of: lidar, camera, depth_camera, imu, gnss"),
        ('type = "lidar"\nchannels = 2.5\n', "channels must be int, got 2.5"),
        ('type = "lidar"\nreturns = "second"\n', "unknown returns 'second'"),
        ('type = "camera"\npreset = "velodyne-vlp16"\n', "type 'camera' .* does not match preset 'velodyne-vlp16' of type 'lidar'"),
        ('type = "lidar"\nrate_hz = \n', "is not valid TOML"),
        ('preset = 3\n', "preset in .* must be a preset name"),
    ],
)
def test_bad_sensor_files_are_named(tmp_path, text, message):
    with pytest.raises(InputError, match=message):
        load_sensor(write(tmp_path, "bad.toml", text))


def test_missing_sensor_file():
    with pytest.raises(InputError, match="file '/nonexistent/x.toml' does not exist"):
        load_sensor("/nonexistent/x.toml")


def test_sensor_from_mapping_and_names():
    cfg = sensor_from_mapping({"type": "lidar", "channels": 4, "vertical_fov_deg": [-3, 3]}, name="m")
    assert cfg.name == "m" and cfg.elevations_deg.tolist() == [-3.0, -1.0, 1.0, 3.0]
    with pytest.raises(InputError, match="sensor name must be letters"):
        check_sensor_name("../etc")


def test_list_presets_and_summary():
    configs = list_presets()
    names = [c.name for c in configs]
    assert names == sorted(names) and set(LIDAR_PRESETS) <= set(names)
    row = sensor_summary(load_sensor("velodyne-vlp16"))
    assert row["type"] == "lidar" and row["mass_kg"] == 0.83 and row["power_w"] == 8.0
    assert row["parameters"]["channels"] == 16 and row["parameters"]["beams_per_scan"] == 28800


def test_navigation_sensors_come_from_flightsim(tmp_path):
    nav = pytest.importorskip("uasim.flightsim.navsensors")
    for cfg in nav.list_presets():
        assert load_sensor(cfg.name) == cfg
        assert sensor_summary(cfg)["type"] in ("imu", "gnss", "oracle")
    from uasim import flightsim

    first = nav.list_presets()[0]
    preset_file = next((p for p in (Path(flightsim.__file__).parent / "data" / "sensors").glob("*.toml")
                        if p.stem == first.name))
    path = write(tmp_path, "nav.toml", preset_file.read_text())
    loaded = load_sensor(path)
    assert loaded.type == first.type and loaded.mass_kg == first.mass_kg
