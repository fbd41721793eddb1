"""ISA against the U.S. Standard Atmosphere 1976 tables and the layer closed forms."""

import math

import numpy as np
import pytest

from uasim.flightsim.atmosphere import (
    G0_MPS2,
    density_scalar_kg_m3,
    isa_density_kg_m3,
    isa_pressure_pa,
    isa_temperature_k,
)
from uasim.errors import InputError

# U.S. Standard Atmosphere 1976 (NOAA-S/T 76-1562), tabulated values at geopotential altitudes.
TABLE = [
    # altitude_m, temperature_k, pressure_pa, density_kg_m3
    (0.0, 288.15, 101325.0, 1.2250),
    (11000.0, 216.65, 22632.1, 0.36392),
    (20000.0, 216.65, 5474.89, 0.088035),
]


@pytest.mark.parametrize("h, t, p, rho", TABLE)
def test_matches_standard_atmosphere_table(h, t, p, rho):
    assert isa_temperature_k(h) == pytest.approx(t, abs=1e-9)
    assert isa_pressure_pa(h) == pytest.approx(p, rel=2e-5)
    assert isa_density_kg_m3(h) == pytest.approx(rho, rel=5e-5)


def test_sea_level_and_tropopause_density():
    assert isa_density_kg_m3(0.0) == pytest.approx(1.225, abs=5e-5)
    assert isa_density_kg_m3(11000.0) == pytest.approx(0.3639, abs=5e-5)


def test_troposphere_density_power_law():
    # Independent closed form: rho / rho0 = (T / T0)^(g0 / (L R) - 1) with R = p0 / (rho0 T0).
    rho0, t0, p0, lapse = 1.225, 288.15, 101325.0, 0.0065
    r_air = p0 / (rho0 * t0)
    h = np.linspace(-500.0, 11000.0, 7)
    expected = rho0 * ((t0 - lapse * h) / t0) ** (G0_MPS2 / (lapse * r_air) - 1.0)
    np.testing.assert_allclose(isa_density_kg_m3(h), expected, rtol=2e-6)


def test_isothermal_layer_is_exponential_with_the_scale_height():
    t11 = 216.65
    r_air = 101325.0 / (1.225 * 288.15)
    scale_height_m = r_air * t11 / G0_MPS2  # ~6.34 km
    h = np.array([11000.0, 14000.0, 17000.0, 20000.0])
    ratio = isa_density_kg_m3(h) / isa_density_kg_m3(11000.0)
    np.testing.assert_allclose(ratio, np.exp(-(h - 11000.0) / scale_height_m), rtol=1e-5)
    np.testing.assert_allclose(isa_temperature_k(h), t11, rtol=1e-12)


def test_vectorised_keeps_shape_and_matches_scalars():
    h = np.array([[0.0, 1500.0], [9000.0, 16000.0]])
    rho = isa_density_kg_m3(h)
    assert rho.shape == (2, 2)
    for value, alt in zip(rho.ravel(), h.ravel()):
        assert value == isa_density_kg_m3(float(alt))
        assert density_scalar_kg_m3(float(alt)) == pytest.approx(value, rel=1e-14)
    assert isinstance(isa_density_kg_m3(100.0), float)


def test_pressure_and_density_decrease_monotonically():
    h = np.linspace(-500.0, 20000.0, 400)
    assert np.all(np.diff(isa_pressure_pa(h)) < 0)
    assert np.all(np.diff(isa_density_kg_m3(h)) < 0)


@pytest.mark.parametrize("bad", [-501.0, 20000.5, 1e6])
def test_out_of_range_altitude_is_an_input_error(bad):
    with pytest.raises(InputError, match=rf"altitude_m must satisfy -500.0 <= altitude_m <= 20000.0, got {bad}"):
        isa_density_kg_m3(bad)
    with pytest.raises(InputError, match="altitude_m must satisfy"):
        density_scalar_kg_m3(bad)
    with pytest.raises(InputError, match="altitude_m must satisfy"):
        isa_pressure_pa([0.0, bad])


def test_nan_altitude_is_an_input_error():
    with pytest.raises(InputError, match="altitude_m must be finite, got nan"):
        isa_temperature_k(math.nan)
