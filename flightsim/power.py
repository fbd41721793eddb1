"""The paper's low-order power model, eqs. 7-11, in closed form.

    P   = v T / eta + P_sensor                      (7; the paper has eta = 1)
    T   = max(D + m g sin(gamma), 0)                (8; clamped: a glide needs no thrust, no regeneration)
    D   = 1/2 rho v^2 S C_D                         (9)
    C_D = C_D0 + k C_L^2                            (10)
    C_L = 2 m g / (rho v^2 S cos(phi)),  k = 1 / (pi AR e0)   (11)

As in the paper, the lift coefficient uses the full weight m g divided by cos(phi) (the load factor of a
level turn) also when climbing; with |gamma| of a few degrees the cos(gamma) it omits is within 1 %.

The public functions are vectorised (scalars or arrays that broadcast, SI units, angles in radians) and
are what tests and plots use. :func:`power_scalar` is the same model on Python floats for the dynamics'
inner loop, where numpy's per-call overhead would dominate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uasim.flightsim.atmosphere import G0_MPS2
from uasim._numba import NUMBA_CACHE, numba
from uasim.config import check_finite
from uasim.errors import InputError

__all__ = ["PowerBreakdown", "drag_n", "lift_coefficient", "power", "power_scalar", "thrust_n"]


@dataclass(frozen=True)
class PowerBreakdown:
    """Power and forces at one flight condition (floats, or arrays for array inputs).

    Attributes:
        total_w: on-board power drawn from the battery, W (propulsion + sensors).
        propulsion_w: v T / eta, W.
        sensor_w: power of the sensor suite, W.
        thrust_n: required thrust T >= 0, N.
        drag_n: aerodynamic drag D, N.
        cl: lift coefficient C_L (compare with ``cl_max`` for stall).
    """

    total_w: float | np.ndarray
    propulsion_w: float | np.ndarray
    sensor_w: float | np.ndarray
    thrust_n: float | np.ndarray
    drag_n: float | np.ndarray
    cl: float | np.ndarray


def _positive(name: str, value) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    bad = ~(a > 0) | ~np.isfinite(a)
    if bad.any():
        raise InputError(f"{name} must be > 0, got {float(a[bad].flat[0])!r}")
    return a


def _bank(value) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    bad = ~(np.abs(a) < math.pi / 2)
    if bad.any():
        raise InputError(f"bank_rad must satisfy |bank_rad| < pi/2, got {float(a[bad].flat[0])!r}")
    return a


def _finite(name: str, value) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    bad = ~np.isfinite(a)
    if bad.any():
        check_finite(name, float(a[bad].flat[0]))
    return a


def _out(a: np.ndarray):
    return float(a) if np.ndim(a) == 0 else a


def lift_coefficient(total_mass_kg, rho_kg_m3, v_mps, wing_area_m2, bank_rad=0.0):
    """C_L = 2 m g / (rho v^2 S cos(phi)) (eq. 11): mass kg, density kg/m^3, airspeed m/s, area m^2, bank rad."""
    m = _positive("total_mass_kg", total_mass_kg)
    rho = _positive("rho_kg_m3", rho_kg_m3)
    v = _positive("v_mps", v_mps)
    s = _positive("wing_area_m2", wing_area_m2)
    phi = _bank(bank_rad)
    return _out(2.0 * m * G0_MPS2 / (rho * v * v * s * np.cos(phi)))


def drag_n(total_mass_kg, rho_kg_m3, v_mps, wing_area_m2, bank_rad, cd0, induced_drag_factor):
    """D = 1/2 rho v^2 S (C_D0 + k C_L^2) in newtons (eqs. 9-11); k is ``induced_drag_factor``."""
    cl = np.asarray(lift_coefficient(total_mass_kg, rho_kg_m3, v_mps, wing_area_m2, bank_rad))
    cd = _finite("cd0", cd0) + _finite("induced_drag_factor", induced_drag_factor) * cl * cl
    v = np.asarray(v_mps, dtype=float)
    return _out(0.5 * np.asarray(rho_kg_m3, dtype=float) * v * v * np.asarray(wing_area_m2, dtype=float) * cd)


def thrust_n(drag_force_n, total_mass_kg, gamma_rad):
    """T = max(D + m g sin(gamma), 0) in newtons (eq. 8, clamped at zero: no regeneration)."""
    d = _finite("drag_n", drag_force_n)
    m = _positive("total_mass_kg", total_mass_kg)
    gamma = _finite("gamma_rad", gamma_rad)
    return _out(np.maximum(d + m * G0_MPS2 * np.sin(gamma), 0.0))


def power(aircraft, total_mass_kg, rho_kg_m3, v_mps, bank_rad=0.0, gamma_rad=0.0, sensor_power_w=0.0):
    """Power breakdown (eqs. 7-11) for ``aircraft`` at the given condition; scalars or broadcasting arrays.

    ``total_mass_kg`` includes the sensors, ``rho_kg_m3`` is the air density, ``v_mps`` the true
    airspeed, ``bank_rad`` / ``gamma_rad`` the bank and flight-path angles, ``sensor_power_w`` the
    sensor suite's power in watts.
    """
    cl = np.asarray(lift_coefficient(total_mass_kg, rho_kg_m3, v_mps, aircraft.wing_area_m2, bank_rad))
    v = np.asarray(v_mps, dtype=float)
    rho = np.asarray(rho_kg_m3, dtype=float)
    d = 0.5 * rho * v * v * aircraft.wing_area_m2 * (aircraft.cd0 + aircraft.induced_drag_factor * cl * cl)
    t = np.asarray(thrust_n(d, total_mass_kg, gamma_rad))
    p_sensor = _finite("sensor_power_w", sensor_power_w)
    if (p_sensor < 0).any():
        raise InputError(f"sensor_power_w must be >= 0, got {float(p_sensor[p_sensor < 0].flat[0])!r}")
    p_prop = v * t / aircraft.propulsive_efficiency
    total = p_prop + p_sensor
    shape = total.shape

    def full(a):
        return _out(np.broadcast_to(a, shape).copy())

    return PowerBreakdown(
        total_w=_out(total),
        propulsion_w=full(p_prop),
        sensor_w=full(p_sensor),
        thrust_n=full(t),
        drag_n=full(d),
        cl=full(cl),
    )


def power_scalar(
    total_mass_kg: float,
    rho_kg_m3: float,
    v_mps: float,
    bank_rad: float,
    gamma_rad: float,
    wing_area_m2: float,
    cd0: float,
    induced_drag_factor: float,
    propulsive_efficiency: float,
    sensor_power_w: float,
) -> tuple[float, float, float, float, float]:
    """Eqs. 7-11 on Python floats: ``(total_w, propulsion_w, thrust_n, drag_n, cl)``.

    No checks (the caller validated its inputs once); ``v_mps`` must be > 0 and |bank| < pi/2.
    """
    weight_n = total_mass_kg * G0_MPS2
    qs = 0.5 * rho_kg_m3 * v_mps * v_mps * wing_area_m2
    cl = weight_n / (qs * math.cos(bank_rad))
    d = qs * (cd0 + induced_drag_factor * cl * cl)
    t = d + weight_n * math.sin(gamma_rad)
    if t < 0.0:
        t = 0.0
    p_prop = v_mps * t / propulsive_efficiency
    return p_prop + sensor_power_w, p_prop, t, d, cl


# The same function compiled (numba, no fastmath: the same operations in the same order, so the same
# numbers), for the compiled integrator step of flightsim.dynamics.
power_scalar_kernel = numba.njit(cache=NUMBA_CACHE, nogil=True, error_model="numpy")(power_scalar)
