"""FlyConfig: every name and field checked when built, overrides, the seed streams, run_record."""

import dataclasses
import math

import numpy as np
import pytest

from uasim.forestgen.forest import ForestConfig
from uasim.errors import InputError
from uasim.pipeline import RECORD_FIELDS, FlyConfig, default_fly_mission, run_flight, run_record, seed_streams

SMALL_FOREST = {"size_m": (300.0, 300.0), "density_per_m2": 0.001, "clearing_radius_m": 25.0}
# One short leg from the origin, so a flight takes a fraction of a second.
SHORT = {"waypoints_m": ((60.0, 0.0, 10.0),), "start_m": (0.0, 0.0, 10.0), "start_heading_deg": 0.0,
         "return_to_origin": False}


def _cfg(**kw):
    kw.setdefault("forest", SMALL_FOREST)
    kw.setdefault("mission_overrides", SHORT)
    kw.setdefault("sensors", ("mems-imu", "generic-2d"))
    return FlyConfig(**kw)


def test_overrides_change_one_field_and_are_validated():
    c = FlyConfig(sensors=("mems-imu", "generic-2d"), sensor_overrides={"generic-2d": {"horizontal_resolution_deg": 5}},
                  aircraft_overrides={"battery_wh": 100}, mission_overrides={"airspeed_mps": 16.0, "altitude_m": 15.0})
    lidar = c.sensor_configs[1]
    assert lidar.horizontal_resolution_deg == 5.0 and isinstance(lidar.horizontal_resolution_deg, float)
    assert lidar.range_max_m == 30.0  # the rest of the preset is kept
    assert c.aircraft_config.battery_wh == 100.0
    assert c.mission_config.airspeed_mps == 16.0
    assert {p[2] for p in c.mission_config.waypoints_m} == {15.0} and c.mission_config.start_m[2] == 15.0
    cases = [
        ({"sensor_overrides": {"generic-2d": {"horizontal_resolution_deg": -1}}}, "horizontal_resolution_deg must be > 0"),
        ({"sensor_overrides": {"generic-2d": {"horizontal_resolutoin_deg": 1}}},
         r"unknown key 'horizontal_resolutoin_deg' in sensor_overrides\['generic-2d'\]; allowed keys: .*range_max_m"),
        ({"sensor_overrides": {"velodyne-vlp16": {"rate_hz": 5}}},
         "sensor_overrides names 'velodyne-vlp16', which is not in the suite; sensors: mems-imu, generic-2d"),
        ({"sensor_overrides": {"generic-2d": {"name": "x"}}}, "cannot change 'name' or 'type'"),
        ({"sensor_overrides": {"generic-2d": {"returns": "middle"}}}, "unknown returns 'middle'; choose one of"),
        ({"aircraft_overrides": {"mass_kg": "heavy"}}, "mass_kg must be float, got 'heavy'"),
        ({"aircraft_overrides": {"wingspan_m": 2}}, "unknown key 'wingspan_m' in aircraft_overrides; allowed keys:"),
        ({"mission_overrides": {"altitude": 5}}, "unknown key 'altitude' in mission_overrides; allowed keys: .*altitude_m"),
        ({"mission_overrides": {"airspeed_mps": 0}}, "airspeed_mps must satisfy 0.0 < airspeed_mps <= 100.0, got 0"),
        ({"mission_overrides": {"airspeed_mps": 8.0}}, "below the stall speed"),
        ({"mission_overrides": {"waypoints_m": ((900.0, 0.0, 10.0),)}}, "outside the scene bounds"),
        ({"aircraft_overrides": []}, "aircraft_overrides must be a mapping of field names to values"),
    ]
    for kw, message in cases:
        with pytest.raises(InputError, match=message):
            FlyConfig(sensors=("mems-imu", "generic-2d"), **kw)


def test_every_name_is_checked_when_the_config_is_built(tmp_path):
    with pytest.raises(InputError, match="unknown sensor 'no-such-sensor'; presets: .*generic-2d"):
        FlyConfig(sensors=("no-such-sensor",))
    with pytest.raises(InputError, match="unknown aircraft 'glider'"):
        FlyConfig(aircraft="glider")
    with pytest.raises(InputError, match="unknown mission 'loop'"):
        FlyConfig(mission="loop")
    with pytest.raises(InputError, match="scene file .* does not exist"):
        FlyConfig(scene=str(tmp_path / "none.usda"))
    with pytest.raises(InputError, match="unknown key 'densty_per_m2' in forest"):
        FlyConfig(forest={"densty_per_m2": 0.001})
    with pytest.raises(InputError, match="unknown key 'dtt_s' in sim"):
        FlyConfig(sim={"dtt_s": 0.1})
    with pytest.raises(InputError, match="unknown lateral 'lqr'; choose one of: pid, l1"):
        FlyConfig(sim={"guidance": {"lateral": "lqr"}})
    with pytest.raises(InputError, match="sensor name 'generic-2d' is used twice"):
        FlyConfig(sensors=("generic-2d", "generic-2d"))


def test_the_name_default_is_the_embedded_default_mission():
    assert FlyConfig(mission="default").mission_config == FlyConfig().mission_config == default_fly_mission()
    m = FlyConfig().mission_config
    assert m.origin_m == (0.0, 0.0, 10.0) and m.waypoints_total == 5


def test_run_seed_drives_the_forest_and_the_noise_through_their_own_streams():
    a, b = FlyConfig(seed=1), FlyConfig(seed=2)
    assert a.forest_config.seed != b.forest_config.seed
    assert a.noise_seed_used != b.noise_seed_used
    assert a.forest_seed_used == a.forest_config.seed < 2**63
    # A ForestConfig's own seed is never silently flown instead of the run's.
    with pytest.raises(InputError, match="give forest_seed=5 to fly that forest"):
        FlyConfig(forest=ForestConfig(seed=5))
    with pytest.raises(InputError, match="give forest_seed instead of forest.seed"):
        FlyConfig(forest={"seed": 5})
    held = FlyConfig(seed=7, forest_seed=a.forest_seed_used)
    assert held.forest_config == a.forest_config and held.noise_seed_used != a.noise_seed_used
    # replace() re-derives the streams from the new seed (the resolved seeds are not init fields), and
    # with_seeds() gives the same without resolving names and files again.
    assert dataclasses.replace(a, seed=2).forest_config == b.forest_config
    for kw in ({}, {"forest_seed": 5}, {"noise_seed": 6}, {"forest_seed": 5, "noise_seed": 6}):
        fresh, copied = FlyConfig(seed=9, **kw), a.with_seeds(9, **kw)
        assert (copied.forest_config, copied.forest_seed_used, copied.noise_seed_used) == (
            fresh.forest_config, fresh.forest_seed_used, fresh.noise_seed_used)
    assert seed_streams(7) == (FlyConfig(seed=7).forest_seed_used, FlyConfig(seed=7).noise_seed_used)


def test_forest_and_noise_can_each_be_held_fixed_while_the_other_changes():
    base = run_flight(_cfg(seed=11))
    # Same run, written out seed by seed: identical results.
    same = run_flight(_cfg(seed=99, forest_seed=base.summary["forest_seed"], noise_seed=base.summary["noise_seed"]))
    a, b = run_record(same) | {"seed": 11}, run_record(base)
    assert a.keys() == b.keys() and all(a[k] == b[k] or (a[k] != a[k] and b[k] != b[k]) for k in a)  # NaN == NaN
    np.testing.assert_array_equal(same.nav_log["mems-imu"]["gyro_b_rad_s"], base.nav_log["mems-imu"]["gyro_b_rad_s"])
    # Forest held, noise changed: the same trees, other IMU noise.
    new_noise = run_flight(_cfg(seed=12, forest_seed=base.summary["forest_seed"]))
    np.testing.assert_array_equal(new_noise.tree_table.x_m, base.tree_table.x_m)
    assert not np.array_equal(new_noise.nav_log["mems-imu"]["gyro_b_rad_s"][:5], base.nav_log["mems-imu"]["gyro_b_rad_s"][:5])
    # Noise held, forest changed: other trees, and the IMU's first sample (same start state) is the same draw.
    new_forest = run_flight(_cfg(seed=12, noise_seed=base.summary["noise_seed"]))
    assert len(new_forest.tree_table) != len(base.tree_table) or not np.array_equal(new_forest.tree_table.x_m, base.tree_table.x_m)
    np.testing.assert_array_equal(new_forest.nav_log["mems-imu"]["gyro_b_rad_s"][0], base.nav_log["mems-imu"]["gyro_b_rad_s"][0])


def test_run_record_is_one_flat_row_of_scalars():
    run = run_flight(_cfg(seed=3))
    rec = run_record(run)
    assert list(rec) == list(RECORD_FIELDS)
    assert all(type(v) in (int, float, str) for v in rec.values())
    assert rec["energy_per_km_j"] == pytest.approx(rec["energy_used_j"] / (rec["distance_m"] / 1000))
    assert rec["sensor_mass_kg"] == pytest.approx(0.015 + 0.19)
    assert rec["total_mass_kg"] == pytest.approx(run.summary["aircraft"]["mass_kg"] + rec["sensor_mass_kg"])
    usable_j = run.summary["aircraft"]["battery_wh"] * 3600 * (1 - run.summary["aircraft"]["reserve_fraction"])
    assert rec["endurance_s"] == pytest.approx(usable_j / (rec["energy_used_j"] / rec["duration_s"]))
    # No tree within range of the path: the detected share is NaN, not None.
    empty = run_record(run_flight(_cfg(seed=3, forest={**SMALL_FOREST, "clearing_radius_m": 140.0})))
    assert empty["trees_in_range"] == 0 and math.isnan(empty["map_detected_fraction"])


def test_case_id_names_the_resolved_flight_not_how_it_was_written(tmp_path):
    lidar = tmp_path / "fine.toml"
    lidar.write_text('type = "lidar"\npreset = "generic-2d"\nname = "generic-2d"\n')
    by_name, by_file = FlyConfig(sensors=("generic-2d",)), FlyConfig(sensors=(str(lidar),))
    assert by_name.case_id() == by_file.case_id()
    assert FlyConfig(sensors=("generic-2d",), seed=4).case_id() == by_name.case_id()  # seeds are not part of it
    coarse = FlyConfig(sensors=("generic-2d",), sensor_overrides={"generic-2d": {"horizontal_resolution_deg": 5.0}})
    assert coarse.case_id() != by_name.case_id()
    assert FlyConfig(sensors=("generic-2d-5deg",)).case_id() != coarse.case_id()  # another sensor name


def test_what_cannot_fit_in_memory_is_refused_when_the_config_is_built(monkeypatch):
    from uasim import memory

    monkeypatch.setattr(memory, "available_bytes", lambda: 2**30)
    with pytest.raises(InputError, match=r"^lidar 'generic-2d': a scan needs about 1006 GiB \(3\.6e9 rays\), more than the "
                                         r"1 GiB this machine has available; raise horizontal_resolution_deg"):
        FlyConfig(sensors=("mems-imu", "generic-2d"), sensor_overrides={"generic-2d": {"horizontal_resolution_deg": 1e-7}})
    with pytest.raises(InputError, match=r"^a forest of 10000 m x 10000 m at 0\.05 trees/m\^2 needs about 1\.6 GiB"):
        FlyConfig(sensors=("mems-imu", "generic-2d"), forest={"size_m": (10000.0, 10000.0), "density_per_m2": 0.05})
    camera = FlyConfig(sensors=("mems-imu", "generic-2d", "mv-global-shutter"),
                       sensor_overrides={"mv-global-shutter": {"width_px": 16384, "height_px": 16384}})
    assert camera.sensor_configs[2].width_px == 16384  # a camera only counts for its SWaP in a flight
