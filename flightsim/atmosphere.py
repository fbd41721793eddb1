"""International Standard Atmosphere (ISA): temperature, pressure and density up to 20 km.

The model is the ISA / U.S. Standard Atmosphere 1976 (NOAA-S/T 76-1562, Table 4 and eqs. 23, 33a-33b):
a troposphere with a constant lapse rate of 6.5 K/km from 288.15 K and 101 325 Pa at sea level up to
the tropopause at 11 km, then an isothermal layer at 216.65 K up to 20 km. Altitudes are geopotential
metres above mean sea level; below 20 km the geometric altitude differs by under 0.07 %, which this
conceptual-design tool ignores. Valid input: -500 m to 20 000 m; anything else raises
:class:`~uasim.errors.InputError`.

All functions accept scalars or arrays (any shape) and return a float for a scalar input, else an array.
"""

from __future__ import annotations

import math

import numpy as np

from uasim.config import check_range

__all__ = [
    "ALTITUDE_MAX_M",
    "ALTITUDE_MIN_M",
    "G0_MPS2",
    "isa_density_kg_m3",
    "isa_pressure_pa",
    "isa_temperature_k",
]

# Standard gravity (CGPM 1901; U.S. Standard Atmosphere 1976, Table 2).
G0_MPS2 = 9.80665
# Specific gas constant of dry air R*/M0 = 8.31432 / 0.0289644 J/(kg K) (U.S. Std. Atm. 1976, Table 2).
R_AIR_J_KG_K = 8.31432 / 0.0289644
# Sea-level temperature and pressure, troposphere lapse rate, tropopause (U.S. Std. Atm. 1976, Table 4).
T0_K = 288.15
P0_PA = 101325.0
LAPSE_K_M = 0.0065
TROPOPAUSE_M = 11000.0
T11_K = T0_K - LAPSE_K_M * TROPOPAUSE_M  # 216.65 K
_EXPONENT = G0_MPS2 / (LAPSE_K_M * R_AIR_J_KG_K)  # 5.25588
P11_PA = P0_PA * (T11_K / T0_K) ** _EXPONENT  # 22 632 Pa

ALTITUDE_MIN_M = -500.0
ALTITUDE_MAX_M = 20000.0


def _altitudes(altitude_m) -> np.ndarray:
    """Altitudes as a float array, checked against the model's range (InputError names the first bad one)."""
    h = np.asarray(altitude_m, dtype=float)
    bad = ~((h >= ALTITUDE_MIN_M) & (h <= ALTITUDE_MAX_M))  # also catches NaN
    if bad.any():
        check_range("altitude_m", float(h[bad].flat[0]), ALTITUDE_MIN_M, ALTITUDE_MAX_M)
    return h


def _out(values: np.ndarray):
    return float(values) if values.ndim == 0 else values


def _temperature(h: np.ndarray) -> np.ndarray:
    return np.where(h <= TROPOPAUSE_M, T0_K - LAPSE_K_M * h, T11_K)


def _pressure(h: np.ndarray) -> np.ndarray:
    tropo = P0_PA * ((T0_K - LAPSE_K_M * np.minimum(h, TROPOPAUSE_M)) / T0_K) ** _EXPONENT
    strato = P11_PA * np.exp(-G0_MPS2 * (np.maximum(h, TROPOPAUSE_M) - TROPOPAUSE_M) / (R_AIR_J_KG_K * T11_K))
    return np.where(h <= TROPOPAUSE_M, tropo, strato)


def isa_temperature_k(altitude_m):
    """Air temperature in kelvin at ``altitude_m`` (metres above mean sea level)."""
    return _out(_temperature(_altitudes(altitude_m)))


def isa_pressure_pa(altitude_m):
    """Static pressure in pascal at ``altitude_m`` (metres above mean sea level)."""
    return _out(_pressure(_altitudes(altitude_m)))


def isa_density_kg_m3(altitude_m):
    """Air density in kg/m^3 at ``altitude_m`` (metres above mean sea level): rho = p / (R T)."""
    h = _altitudes(altitude_m)
    return _out(_pressure(h) / (R_AIR_J_KG_K * _temperature(h)))


def density_scalar_kg_m3(altitude_m: float) -> float:
    """Fast scalar path of :func:`isa_density_kg_m3` using ``math`` only (used inside the dynamics).

    Same model and range check; a Python float in, a Python float out.
    """
    h = altitude_m
    if not (ALTITUDE_MIN_M <= h <= ALTITUDE_MAX_M):
        check_range("altitude_m", h, ALTITUDE_MIN_M, ALTITUDE_MAX_M)
    return density_formula_kg_m3(h)


def density_formula_kg_m3(h: float) -> float:
    """The ISA density (kg/m^3) at altitude ``h`` (m) in ``math`` only, without the range check: the one
    formula :func:`density_scalar_kg_m3` and the compiled step of :mod:`uasim.flightsim.dynamics` share."""
    if h <= TROPOPAUSE_M:
        t = T0_K - LAPSE_K_M * h
        return P0_PA * (t / T0_K) ** _EXPONENT / (R_AIR_J_KG_K * t)
    return P11_PA * math.exp(-G0_MPS2 * (h - TROPOPAUSE_M) / (R_AIR_J_KG_K * T11_K)) / (R_AIR_J_KG_K * T11_K)
