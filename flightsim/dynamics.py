"""The paper's point-mass vehicle model, eqs. 2-6, with optional first-order bank and airspeed lags.

State (a float array of shape (7,), order :data:`STATE`), ENU world frame, metres, radians, joules:

    x_m, y_m, z_m   position of the aircraft (z up; the ISA density is taken at site_altitude_m + z_m)
    psi_rad         heading of the air-relative velocity, counter-clockwise from +x (east)
    energy_j        on-board battery energy E
    phi_rad         bank angle (positive banks toward increasing psi, see :mod:`uasim.frames`)
    v_mps           true airspeed

Controls (:class:`Controls`): commanded bank phi_c, flight-path angle gamma and commanded airspeed v_c.

Equations, with ground velocity = air velocity + wind w (ENU, m/s):

    x'   = v cos(psi) cos(gamma) + w_x        (2)
    y'   = v sin(psi) cos(gamma) + w_y        (3)
    z'   = v sin(gamma)          + w_z        (4)
    psi' = g tan(phi) / v                     (5)
    E'   = -P(m, rho(z), v, phi, gamma)       (6), P from eqs. 7-11 (:mod:`uasim.flightsim.power`)

Lags. With ``bank_lag_s = 0`` (the paper) the bank follows the command instantly: the model uses
``controls.bank_rad`` wherever phi appears, and phi' = 0, so the phi entry of the state is only a record
that the loop keeps equal to the command by calling :meth:`PointMassModel.write_commands` after each
step. With ``bank_lag_s = tau > 0`` the bank is a real state, phi' = (phi_c - phi) / tau, and the
kinematics and power use the state's phi. Airspeed works the same way with ``airspeed_lag_s``. The
flight-path angle is always the commanded one.

Speed: :meth:`PointMassModel.derivatives` runs on Python floats (``math``) and allocates only the array
it returns. :meth:`PointMassModel.derivatives_scalar` is the same arithmetic on a sequence of floats and
the three commands, returning a tuple, for the tuple integrators of :mod:`uasim.flightsim.integrators`. The
simulation loop steps with :meth:`PointMassModel.step_scalar`: one compiled call (numba) per step that
repeats exactly what those integrators do with ``derivatives_scalar`` (same operations, same order, the
C library's sin, cos, tan, exp and pow as Python's ``math`` uses), so the same numbers bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uasim.flightsim.aircraft import Aircraft
from uasim.flightsim.atmosphere import (
    ALTITUDE_MAX_M,
    ALTITUDE_MIN_M,
    G0_MPS2,
    density_formula_kg_m3,
    density_scalar_kg_m3,
)
from uasim.flightsim.integrators import get_scalar_integrator
from uasim.flightsim.power import PowerBreakdown, power_scalar, power_scalar_kernel
from uasim._numba import NUMBA_CACHE, numba
from uasim.config import check_finite, check_positive, check_range
from uasim.errors import InputError

__all__ = ["STATE", "Controls", "PointMassModel"]

STATE = ("x_m", "y_m", "z_m", "psi_rad", "energy_j", "phi_rad", "v_mps")
IX, IY, IZ, IPSI, IENERGY, IPHI, IV = range(len(STATE))
# Integrator names of step_scalar, as the kernel's codes.
_STEP_CODES = {"rk4": 0, "euler": 1}

_HALF_PI = 0.5 * math.pi


@dataclass(frozen=True)
class Controls:
    """Commanded inputs: bank angle (rad), flight-path angle (rad, + climbs), true airspeed (m/s).

    Not validated on construction (the guidance builds one per step); the model checks that the
    airspeed is positive and the bank below 90 degrees when it uses them.
    """

    bank_rad: float
    flight_path_rad: float
    airspeed_mps: float


class PointMassModel:
    """Eqs. 2-6 for one aircraft carrying a sensor suite of known mass and power.

    Args:
        aircraft: the airframe (its ``mass_kg`` excludes sensors).
        total_mass_kg: aircraft plus sensors, kg (>= ``aircraft.mass_kg``).
        sensor_power_w: constant power of the sensor suite, W (>= 0).
        site_altitude_m: altitude of the world origin above mean sea level, m (ISA range).
        bank_lag_s: time constant of the bank response, s; 0 = instantaneous (the paper).
        airspeed_lag_s: time constant of the airspeed response, s; 0 = instantaneous (the paper).

    Raises InputError for bad values. The model does not judge the airspeed that will be flown (a
    mission may override the aircraft's cruise speed): check it with :meth:`Aircraft.check_airspeed`
    or :meth:`Aircraft.stall_speed_mps`; in flight, ``power(...).cl > cl_max`` is a stall.
    """

    def __init__(
        self,
        aircraft: Aircraft,
        *,
        total_mass_kg: float,
        sensor_power_w: float,
        site_altitude_m: float = 0.0,
        bank_lag_s: float = 0.0,
        airspeed_lag_s: float = 0.0,
    ) -> None:
        if not isinstance(aircraft, Aircraft):
            raise InputError(f"aircraft must be an Aircraft, got {type(aircraft).__name__}")
        self.aircraft = aircraft
        self.total_mass_kg = check_positive("total_mass_kg", total_mass_kg)
        if self.total_mass_kg < aircraft.mass_kg:
            raise InputError(
                f"total_mass_kg must be >= the aircraft's mass_kg {aircraft.mass_kg!r} (it adds the sensors), "
                f"got {total_mass_kg!r}"
            )
        self.sensor_power_w = check_positive("sensor_power_w", sensor_power_w, allow_zero=True)
        self.site_altitude_m = check_range("site_altitude_m", site_altitude_m, -500.0, 20000.0)
        self.bank_lag_s = check_positive("bank_lag_s", bank_lag_s, allow_zero=True)
        self.airspeed_lag_s = check_positive("airspeed_lag_s", airspeed_lag_s, allow_zero=True)
        # Constants of the inner loop as plain floats.
        self._coeffs = (
            aircraft.wing_area_m2,
            aircraft.cd0,
            aircraft.induced_drag_factor,
            aircraft.propulsive_efficiency,
            self.sensor_power_w,
        )
        # ... and as the compiled step's parameter array (order read by _deriv_kernel).
        self._kernel_params = np.array(
            (self.total_mass_kg, self.site_altitude_m, self.bank_lag_s, self.airspeed_lag_s, *self._coeffs), dtype=float
        )

    # -- state helpers ------------------------------------------------------------------------------
    def initial_state(
        self, x_m: float, y_m: float, z_m: float, psi_rad: float, *, energy_j: float | None = None
    ) -> np.ndarray:
        """State (7,) at rest in level flight: wings level, cruise airspeed, battery full by default."""
        values = [check_finite(n, v) for n, v in (("x_m", x_m), ("y_m", y_m), ("z_m", z_m), ("psi_rad", psi_rad))]
        if energy_j is None:
            energy = self.aircraft.battery_j
        else:
            energy = check_positive("energy_j", energy_j, allow_zero=True)
        x, y, z, psi = values
        return np.array([x, y, z, psi, energy, 0.0, self.aircraft.airspeed_mps], dtype=float)

    def effective_bank_and_airspeed(self, state, controls: Controls) -> tuple[float, float]:
        """The (phi, v) the physics uses: the commands where the lag is 0, else the state's values."""
        phi = controls.bank_rad if self.bank_lag_s == 0.0 else float(state[IPHI])
        v = controls.airspeed_mps if self.airspeed_lag_s == 0.0 else float(state[IV])
        return float(phi), float(v)

    def write_commands(self, state: np.ndarray, controls: Controls) -> np.ndarray:
        """Copy the commands into the lag-free entries of ``state`` (in place) and return it.

        Call it after each step so that a logged state shows the bank and airspeed actually flown.
        """
        if self.bank_lag_s == 0.0:
            state[IPHI] = controls.bank_rad
        if self.airspeed_lag_s == 0.0:
            state[IV] = controls.airspeed_mps
        return state

    # -- model --------------------------------------------------------------------------------------
    def derivatives(self, t_s: float, state, controls: Controls, wind_w=(0.0, 0.0, 0.0)) -> np.ndarray:
        """d(state)/dt (7,) at time ``t_s`` (s; the model is time-invariant) in wind ``wind_w`` (ENU, m/s)."""
        values = state.tolist() if isinstance(state, np.ndarray) else state
        return np.array(
            self.derivatives_scalar(values, controls.bank_rad, controls.flight_path_rad, controls.airspeed_mps, wind_w)
        )

    def derivatives_scalar(
        self, state, bank_rad: float, flight_path_rad: float, airspeed_mps: float, wind_w=(0.0, 0.0, 0.0)
    ) -> tuple[float, ...]:
        """:meth:`derivatives` on Python floats: ``state`` a sequence of 7 floats, the commanded bank
        (rad), flight-path angle (rad) and airspeed (m/s) given directly; returns a tuple of 7 floats."""
        x, y, z, psi, energy, phi_s, v_s = state
        gamma = flight_path_rad
        tau_phi = self.bank_lag_s
        if tau_phi == 0.0:
            phi = bank_rad
            dphi = 0.0
        else:
            phi = phi_s
            dphi = (bank_rad - phi_s) / tau_phi
        tau_v = self.airspeed_lag_s
        if tau_v == 0.0:
            v = airspeed_mps
            dv = 0.0
        else:
            v = v_s
            dv = (airspeed_mps - v_s) / tau_v
        if not (v > 0.0 and -_HALF_PI < phi < _HALF_PI):
            raise InputError(f"airspeed_mps must be > 0 and |bank_rad| < pi/2, got {v!r} and {phi!r}")
        wx, wy, wz = wind_w
        v_horizontal = v * math.cos(gamma)
        s, cd0, k, eta, p_sensor = self._coeffs
        rho = density_scalar_kg_m3(self.site_altitude_m + z)
        total_w = power_scalar(self.total_mass_kg, rho, v, phi, gamma, s, cd0, k, eta, p_sensor)[0]
        return (
            v_horizontal * math.cos(psi) + wx,
            v_horizontal * math.sin(psi) + wy,
            v * math.sin(gamma) + wz,
            G0_MPS2 * math.tan(phi) / v,
            -total_w,
            dphi,
            dv,
        )

    def step_scalar(
        self,
        state,
        bank_rad: float,
        flight_path_rad: float,
        airspeed_mps: float,
        wind_w,
        dt_s: float,
        integrator: str = "rk4",
    ) -> list[float]:
        """The state (a list of 7 floats) ``dt_s`` seconds on under constant commands and wind.

        One compiled call (:func:`_step_kernel`) that gives bit for bit what
        ``get_scalar_integrator(integrator)`` gives with :meth:`derivatives_scalar`; where that would
        raise (airspeed, bank or altitude out of range at some stage) it is run to raise the same error.
        """
        code = _STEP_CODES.get(integrator)
        if code is not None and dt_s > 0:
            x, y, z, psi, energy, phi, v = state
            wx, wy, wz = wind_w
            out = _step_kernel(float(x), float(y), float(z), float(psi), float(energy), float(phi), float(v),
                               float(bank_rad), float(flight_path_rad), float(airspeed_mps), float(wx), float(wy),
                               float(wz), float(dt_s), code, self._kernel_params)
            if out[7]:
                return list(out[:7])
        # An unknown integrator, a bad step or a state the model refuses: the Python step raises the error.
        integrate = get_scalar_integrator(integrator)
        return integrate(
            lambda t, s: self.derivatives_scalar(s, bank_rad, flight_path_rad, airspeed_mps, wind_w),
            0.0, list(state), dt_s,
        )

    def power_scalar(self, state, bank_rad: float, flight_path_rad: float, airspeed_mps: float) -> tuple[float, float]:
        """``(total_w, cl)`` of :meth:`power` on Python floats: ``state`` a sequence of 7 floats and the
        three commands (rad, rad, m/s) given directly (the lags decide, as there, which values are flown)."""
        phi = bank_rad if self.bank_lag_s == 0.0 else state[IPHI]
        v = airspeed_mps if self.airspeed_lag_s == 0.0 else state[IV]
        if not (v > 0.0 and -_HALF_PI < phi < _HALF_PI):
            raise InputError(f"airspeed_mps must be > 0 and |bank_rad| < pi/2, got {v!r} and {phi!r}")
        rho = density_scalar_kg_m3(self.site_altitude_m + state[IZ])
        s, cd0, k, eta, p_sensor = self._coeffs
        total, _, _, _, cl = power_scalar(self.total_mass_kg, rho, v, phi, flight_path_rad, s, cd0, k, eta, p_sensor)
        return total, cl

    def power(self, state, controls: Controls) -> PowerBreakdown:
        """Power breakdown (floats) at the state's altitude for the bank and airspeed actually flown."""
        phi, v = self.effective_bank_and_airspeed(state, controls)
        if not (v > 0.0 and -_HALF_PI < phi < _HALF_PI):
            raise InputError(f"airspeed_mps must be > 0 and |bank_rad| < pi/2, got {v!r} and {phi!r}")
        rho = density_scalar_kg_m3(self.site_altitude_m + float(state[IZ]))
        s, cd0, k, eta, p_sensor = self._coeffs
        total, prop, thrust, drag, cl = power_scalar(
            self.total_mass_kg, rho, v, phi, float(controls.flight_path_rad), s, cd0, k, eta, p_sensor
        )
        return PowerBreakdown(
            total_w=total, propulsion_w=prop, sensor_w=p_sensor, thrust_n=thrust, drag_n=drag, cl=cl
        )


# ---- the compiled step (numba) --------------------------------------------------------------------
# The atmosphere's density formula compiled (the same expressions, so the same numbers).
_density_formula_kernel = numba.njit(cache=NUMBA_CACHE, nogil=True, error_model="numpy")(density_formula_kg_m3)


@numba.njit(cache=NUMBA_CACHE, nogil=True, error_model="numpy")
def _density_kernel(h):  # pragma: no cover - compiled
    """uasim.flightsim.atmosphere.density_scalar_kg_m3, NaN outside its valid range (where it raises)."""
    if not (ALTITUDE_MIN_M <= h <= ALTITUDE_MAX_M):
        return np.nan
    return _density_formula_kernel(h)


@numba.njit(cache=NUMBA_CACHE, nogil=True, error_model="numpy")
def _deriv_kernel(x, y, z, psi, energy, phi_s, v_s, bank, gamma, airspeed, wx, wy, wz, p):  # pragma: no cover
    """PointMassModel.derivatives_scalar: ``(ok, dx, dy, dz, dpsi, denergy, dphi, dv)``; ok False where
    that method raises (then the derivatives are meaningless)."""
    m, site, tau_phi, tau_v = p[0], p[1], p[2], p[3]
    if tau_phi == 0.0:
        phi = bank
        dphi = 0.0
    else:
        phi = phi_s
        dphi = (bank - phi_s) / tau_phi
    if tau_v == 0.0:
        v = airspeed
        dv = 0.0
    else:
        v = v_s
        dv = (airspeed - v_s) / tau_v
    ok = v > 0.0 and -_HALF_PI < phi < _HALF_PI
    rho = _density_kernel(site + z)
    ok = ok and rho == rho
    if not ok:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    v_horizontal = v * math.cos(gamma)
    total_w = power_scalar_kernel(m, rho, v, phi, gamma, p[4], p[5], p[6], p[7], p[8])[0]
    return (
        True,
        v_horizontal * math.cos(psi) + wx,
        v_horizontal * math.sin(psi) + wy,
        v * math.sin(gamma) + wz,
        G0_MPS2 * math.tan(phi) / v,
        -total_w,
        dphi,
        dv,
    )


@numba.njit(cache=NUMBA_CACHE, nogil=True, error_model="numpy")
def _step_kernel(x, y, z, psi, energy, phi, v, bank, gamma, airspeed, wx, wy, wz, dt, code,
                 p):  # pragma: no cover - compiled
    """One integrator step (code 0: flightsim.integrators.rk4_scalar, 1: euler_scalar) of
    _deriv_kernel: the 7 new state values and ok (False where the Python step would raise)."""
    k1 = _deriv_kernel(x, y, z, psi, energy, phi, v, bank, gamma, airspeed, wx, wy, wz, p)
    if not k1[0]:
        return x, y, z, psi, energy, phi, v, False
    if code == 1:
        return (x + dt * k1[1], y + dt * k1[2], z + dt * k1[3], psi + dt * k1[4], energy + dt * k1[5],
                phi + dt * k1[6], v + dt * k1[7], True)
    h = 0.5 * dt
    k2 = _deriv_kernel(x + h * k1[1], y + h * k1[2], z + h * k1[3], psi + h * k1[4], energy + h * k1[5],
                       phi + h * k1[6], v + h * k1[7], bank, gamma, airspeed, wx, wy, wz, p)
    k3 = _deriv_kernel(x + h * k2[1], y + h * k2[2], z + h * k2[3], psi + h * k2[4], energy + h * k2[5],
                       phi + h * k2[6], v + h * k2[7], bank, gamma, airspeed, wx, wy, wz, p)
    k4 = _deriv_kernel(x + dt * k3[1], y + dt * k3[2], z + dt * k3[3], psi + dt * k3[4], energy + dt * k3[5],
                       phi + dt * k3[6], v + dt * k3[7], bank, gamma, airspeed, wx, wy, wz, p)
    if not (k2[0] and k3[0] and k4[0]):
        return x, y, z, psi, energy, phi, v, False
    c = dt / 6.0
    # (k1 + k4 + 2 (k2 + k3)) left to right, as rk4_scalar.
    return (
        x + c * (k1[1] + k4[1] + 2.0 * (k2[1] + k3[1])),
        y + c * (k1[2] + k4[2] + 2.0 * (k2[2] + k3[2])),
        z + c * (k1[3] + k4[3] + 2.0 * (k2[3] + k3[3])),
        psi + c * (k1[4] + k4[4] + 2.0 * (k2[4] + k3[4])),
        energy + c * (k1[5] + k4[5] + 2.0 * (k2[5] + k3[5])),
        phi + c * (k1[6] + k4[6] + 2.0 * (k2[6] + k3[6])),
        v + c * (k1[7] + k4[7] + 2.0 * (k2[7] + k3[7])),
        True,
    )
