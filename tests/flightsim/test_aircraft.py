"""Aircraft files, validation and the stall / turn closed forms."""

import math
from dataclasses import replace

import pytest

from uasim.flightsim.aircraft import Aircraft, aircraft_fields, list_aircraft, load_aircraft
from uasim.errors import InputError

G = 9.80665

GOOD = """
mass_kg = 2.5
wing_area_m2 = 0.5
aspect_ratio = 8
oswald_efficiency = 0.8
cd0 = 0.03
cl_max = 1.1
battery_wh = 100.0
reserve_fraction = 0.2
max_bank_deg = 40.0
airspeed_mps = 14.0
"""


def write(tmp_path, text, name="plane.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_default_is_shipped_and_listed():
    assert "default" in list_aircraft()
    a = load_aircraft()
    assert a == load_aircraft("default")
    assert a.name == "default"
    assert a.propulsive_efficiency == 1.0  # the paper's lossless eq. 7


def test_default_is_a_small_fixed_wing_that_can_weave_through_a_forest():
    a = load_aircraft()
    assert 2.0 <= a.mass_kg <= 3.5
    assert 1.5 <= a.span_m <= 2.5
    assert 15.0 <= a.turn_radius_m() <= 30.0
    # Well above stall with a sensor suite of 0.5 kg, also at the bank limit (CL up by 1/cos(phi)).
    m, rho = a.mass_kg + 0.5, 1.225
    assert a.airspeed_mps > 1.3 * a.stall_speed_mps(m, rho)
    assert a.airspeed_mps > 1.1 * a.stall_speed_mps(m, rho, bank_rad=a.max_bank_rad)
    a.check_airspeed(m, rho)


def test_derived_properties_closed_forms(tmp_path):
    a = load_aircraft(write(tmp_path, GOOD))
    assert a.name == "plane"  # file stem
    assert a.span_m == pytest.approx(2.0)  # sqrt(8 * 0.5)
    assert a.induced_drag_factor == pytest.approx(1.0 / (math.pi * 8 * 0.8))
    assert a.battery_j == pytest.approx(360000.0)
    assert a.reserve_j == pytest.approx(72000.0)
    assert a.max_bank_rad == pytest.approx(math.radians(40.0))
    assert a.turn_radius_m() == pytest.approx(14.0**2 / (G * math.tan(math.radians(40.0))))
    assert a.turn_radius_m(10.0, math.radians(60.0)) == pytest.approx(100.0 / (G * math.sqrt(3.0)))


def test_stall_speed_closed_form(tmp_path):
    a = load_aircraft(write(tmp_path, GOOD))
    # Lift = weight at cl_max: 1/2 rho v^2 S cl_max = m g  ->  v = sqrt(2 m g / (rho S cl_max)).
    m, rho = 3.0, 1.0
    v_level = math.sqrt(2 * m * G / (rho * 0.5 * 1.1))
    assert a.stall_speed_mps(m, rho) == pytest.approx(v_level)
    # In a 60 deg bank the load factor is 2, so the stall speed rises by sqrt(2).
    assert a.stall_speed_mps(m, rho, bank_rad=math.radians(60.0)) == pytest.approx(v_level * math.sqrt(2.0))


def test_airspeed_below_stall_is_named(tmp_path):
    a = load_aircraft(write(tmp_path, GOOD.replace("airspeed_mps = 14.0", "airspeed_mps = 5.0")))
    v_stall = math.sqrt(2 * 2.9 * G / (1.225 * 0.5 * 1.1))  # 9.2 m/s
    with pytest.raises(InputError, match=rf"airspeed_mps 5.0 is below the stall speed {v_stall:.4g} m/s for total mass 2.9 kg"):
        a.check_airspeed(2.9, 1.225)
    a.check_airspeed(0.8, 1.225)  # light enough: stall speed 4.8 m/s


def test_explicit_name_is_kept(tmp_path):
    assert load_aircraft(write(tmp_path, 'name = "talon"\n' + GOOD)).name == "talon"


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("mass_kg = 2.5", "mass_kg = 0", r"mass_kg must be > 0, got 0"),
        ("mass_kg = 2.5", "mass_kg = -1.0", r"mass_kg must be > 0, got -1.0"),
        ("wing_area_m2 = 0.5", "wing_area_m2 = 0.0", r"wing_area_m2 must be > 0, got 0.0"),
        ("oswald_efficiency = 0.8", "oswald_efficiency = 1.2", r"oswald_efficiency must satisfy 0.0 < oswald_efficiency <= 1.0, got 1.2"),
        ("reserve_fraction = 0.2", "reserve_fraction = 1.0", r"reserve_fraction must satisfy 0.0 <= reserve_fraction < 1.0"),
        ("max_bank_deg = 40.0", "max_bank_deg = 90", r"max_bank_deg must satisfy 0.0 < max_bank_deg < 90.0, got 90"),
        ("airspeed_mps = 14.0", "airspeed_mps = -3", r"airspeed_mps must satisfy 0.0 < airspeed_mps <= 100.0, got -3"),
        ("cd0 = 0.03", "cd0 = 0.03\npropulsive_efficiency = 0", r"propulsive_efficiency must satisfy 0.0 < propulsive_efficiency"),
    ],
)
def test_bad_values_are_named(tmp_path, old, new, message):
    with pytest.raises(InputError, match=message):
        load_aircraft(write(tmp_path, GOOD.replace(old, new)))


def test_unknown_key_is_named(tmp_path):
    with pytest.raises(InputError, match=r"unknown key 'wingspan_m' in .*plane.toml; allowed keys: airspeed_mps, "):
        load_aircraft(write(tmp_path, GOOD + "wingspan_m = 2.0\n"))


def test_mistyped_value_is_named(tmp_path):
    with pytest.raises(InputError, match=r"mass_kg must be float, got '2.5 kg'"):
        load_aircraft(write(tmp_path, GOOD.replace("mass_kg = 2.5", 'mass_kg = "2.5 kg"')))
    with pytest.raises(InputError, match=r"battery_wh must be float, got True"):
        load_aircraft(write(tmp_path, GOOD.replace("battery_wh = 100.0", "battery_wh = true")))


def test_missing_key_is_named(tmp_path):
    with pytest.raises(InputError, match=r"is missing required key\(s\): cl_max"):
        load_aircraft(write(tmp_path, GOOD.replace("cl_max = 1.1\n", "")))


def test_unknown_name_lists_shipped_aircraft():
    with pytest.raises(InputError, match=r"unknown aircraft 'cessna'; choose one of: default"):
        load_aircraft("cessna")


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(InputError, match=r"does not exist"):
        load_aircraft(tmp_path / "nope.toml")
    with pytest.raises(InputError, match=r"is not valid TOML"):
        load_aircraft(write(tmp_path, "mass_kg = = 3"))


def test_python_construction_validates_and_fields_roundtrip(tmp_path):
    a = load_aircraft(write(tmp_path, GOOD))
    fields = aircraft_fields(a)
    assert Aircraft(**fields) == a
    assert replace(a, airspeed_mps=20.0).airspeed_mps == 20.0
    with pytest.raises(InputError, match=r"name must be a non-empty string, got ''"):
        replace(a, name="")
    with pytest.raises(InputError, match=r"cl_max must be > 0, got -1"):
        replace(a, cl_max=-1)
    with pytest.raises(InputError, match=r"bank_rad must satisfy \|bank_rad\| < pi/2"):
        a.stall_speed_mps(3.0, 1.2, bank_rad=math.pi / 2)


def test_airspeed_is_bounded_and_absurd_masses_read_as_numbers(tmp_path):
    from uasim.flightsim.aircraft import MAX_AIRSPEED_MPS
    from uasim.flightsim.mission import Mission

    assert MAX_AIRSPEED_MPS == 100.0
    for make in (lambda v: load_aircraft(write(tmp_path, GOOD.replace("airspeed_mps = 14.0", f"airspeed_mps = {v}"))),
                 lambda v: Mission(waypoints_m=((0, 0, 10), (100, 0, 10)), airspeed_mps=v)):
        assert make(100.0).airspeed_mps == 100.0
        with pytest.raises(InputError, match=r"^airspeed_mps must satisfy 0\.0 < airspeed_mps <= 100\.0, got 1000000\.0$"):
            make(1e6)
    heavy = load_aircraft(write(tmp_path, GOOD.replace("mass_kg = 2.5", "mass_kg = 1e308")))
    with pytest.raises(InputError, match=r"below the stall speed [\d.]+e\+154 m/s for total mass 1e\+308 kg") as err:
        heavy.check_airspeed(1e308, 1.225)
    assert len(str(err.value)) < 200
