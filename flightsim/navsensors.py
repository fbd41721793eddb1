"""Navigation sensors: a MEMS IMU and a GNSS receiver, with datasheet noise, mass and power.

Presets are TOML files in ``flightsim/data/sensors/`` with ``type = "imu"`` or ``type = "gnss"``; their
mass and power count in the sensor suite's SWaP like any other sensor.

IMU error model, per axis, for the gyroscope and the accelerometer alike (IEEE Std 952-1997 terms)::

    measured = true + b(t) + n_k
    n_k ~ N(0, (N sqrt(f_s))^2)       white noise; N the noise density, f_s = rate_hz the sample rate
    b(t)                               first-order Gauss-Markov bias with correlation time tau:
    b_{k+1} = exp(-dt/tau) b_k + B sqrt(1 - exp(-2 dt/tau)) w_k,  w_k ~ N(0, 1)

started in its stationary distribution, so the bias's standard deviation is B at all times. B is set to
the datasheet's *bias instability* (the flat minimum of the Allan deviation). That is a modelling choice:
a Gauss-Markov process with std B has an Allan-deviation peak of about 0.62 B at averaging times near
1.9 tau, so this model is slightly pessimistic, and it has no turn-on bias (the datasheet's bias
repeatability, which calibration at start-up removes).

GNSS error model: position error per axis a first-order Gauss-Markov process with the preset's
standard deviations (horizontal for x and y, vertical for z) and correlation time
``position_correlation_time_s`` (0 = white), velocity error white with ``velocity_stddev_mps``.

:func:`body_rates_and_specific_force` turns the point-mass kinematic state into the IMU's truth: the
body angular rate and the specific force a - g in the FLU body frame.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np

from uasim.flightsim.atmosphere import G0_MPS2
from uasim.config import check_finite, check_positive, from_mapping, load_toml
from uasim.errors import InputError
from uasim.frames import rotation_from_ypr

__all__ = [
    "Gnss",
    "GnssConfig",
    "Imu",
    "ImuConfig",
    "body_rates_and_specific_force",
    "list_presets",
    "load_nav_sensor",
    "preset_names",
]

MICRO_G_MPS2 = 1e-6 * G0_MPS2
DEG_RAD = math.pi / 180.0
DEG_H_RAD_S = DEG_RAD / 3600.0
NAV_SENSOR_TYPES = ("imu", "gnss")


@dataclass(frozen=True, kw_only=True)
class ImuConfig:
    """A 6-axis IMU (datasheet units in the names).

    Attributes:
        type: always ``"imu"``.
        name: preset name (defaults to the file stem).
        gyro_noise_density_deg_s_sqrt_hz: gyro rate noise density, deg/s/sqrt(Hz).
        gyro_bias_instability_deg_h: gyro in-run bias stability, deg/h (steady std of the bias model).
        gyro_bias_correlation_time_s: correlation time of the gyro bias, s.
        accel_noise_density_ug_sqrt_hz: accelerometer noise density, micro-g/sqrt(Hz).
        accel_bias_instability_ug: accelerometer in-run bias stability, micro-g.
        accel_bias_correlation_time_s: correlation time of the accelerometer bias, s.
        rate_hz: output sample rate, Hz.
        mass_kg: mass, kg.
        power_w: electrical power, W.
    """

    type: Literal["imu"] = "imu"
    name: str = "imu"
    gyro_noise_density_deg_s_sqrt_hz: float
    gyro_bias_instability_deg_h: float
    gyro_bias_correlation_time_s: float
    accel_noise_density_ug_sqrt_hz: float
    accel_bias_instability_ug: float
    accel_bias_correlation_time_s: float
    rate_hz: float
    mass_kg: float
    power_w: float

    def __post_init__(self) -> None:
        if self.type != "imu":
            raise InputError(f"type must be 'imu' for an ImuConfig, got {self.type!r}")
        _check_name(self.name)
        for key in ("gyro_noise_density_deg_s_sqrt_hz", "gyro_bias_instability_deg_h",
                    "accel_noise_density_ug_sqrt_hz", "accel_bias_instability_ug", "power_w"):
            object.__setattr__(self, key, check_positive(key, getattr(self, key), allow_zero=True))
        for key in ("gyro_bias_correlation_time_s", "accel_bias_correlation_time_s", "rate_hz", "mass_kg"):
            object.__setattr__(self, key, check_positive(key, getattr(self, key)))

    @property
    def gyro_white_std_rad_s(self) -> float:
        """Std of one gyro sample's white noise, rad/s: density * sqrt(rate_hz)."""
        return self.gyro_noise_density_deg_s_sqrt_hz * DEG_RAD * math.sqrt(self.rate_hz)

    @property
    def accel_white_std_mps2(self) -> float:
        """Std of one accelerometer sample's white noise, m/s^2: density * sqrt(rate_hz)."""
        return self.accel_noise_density_ug_sqrt_hz * MICRO_G_MPS2 * math.sqrt(self.rate_hz)

    @property
    def gyro_bias_std_rad_s(self) -> float:
        """Steady std of the gyro bias, rad/s (the bias instability)."""
        return self.gyro_bias_instability_deg_h * DEG_H_RAD_S

    @property
    def accel_bias_std_mps2(self) -> float:
        """Steady std of the accelerometer bias, m/s^2 (the bias instability)."""
        return self.accel_bias_instability_ug * MICRO_G_MPS2


@dataclass(frozen=True, kw_only=True)
class GnssConfig:
    """A GNSS receiver.

    Attributes:
        type: always ``"gnss"``.
        name: preset name (defaults to the file stem).
        horizontal_stddev_m: std of the position error along each horizontal axis (x, y), m.
        vertical_stddev_m: std of the position error along z, m.
        velocity_stddev_mps: std of the velocity error along each axis, m/s.
        position_correlation_time_s: correlation time of the position error, s (0 = white noise).
        rate_hz: navigation update rate, Hz.
        mass_kg: mass of receiver and antenna, kg.
        power_w: electrical power, W.
    """

    type: Literal["gnss"] = "gnss"
    name: str = "gnss"
    horizontal_stddev_m: float
    vertical_stddev_m: float
    velocity_stddev_mps: float
    position_correlation_time_s: float = 0.0
    rate_hz: float
    mass_kg: float
    power_w: float

    def __post_init__(self) -> None:
        if self.type != "gnss":
            raise InputError(f"type must be 'gnss' for a GnssConfig, got {self.type!r}")
        _check_name(self.name)
        for key in ("horizontal_stddev_m", "vertical_stddev_m", "velocity_stddev_mps",
                    "position_correlation_time_s", "power_w"):
            object.__setattr__(self, key, check_positive(key, getattr(self, key), allow_zero=True))
        for key in ("rate_hz", "mass_kg"):
            object.__setattr__(self, key, check_positive(key, getattr(self, key)))


NavSensorConfig = ImuConfig | GnssConfig
_CLASSES: dict[str, type] = {"imu": ImuConfig, "gnss": GnssConfig}


def _check_name(name: object) -> None:
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"name must be a non-empty string, got {name!r}")


# -- presets ----------------------------------------------------------------------------------------
def _preset_dir():
    return resources.files("uasim.flightsim") / "data" / "sensors"


def preset_names() -> list[str]:
    """Names of the IMU, GNSS and oracle presets (``flightsim/data/sensors/*.toml``), sorted."""
    return sorted(p.name[: -len(".toml")] for p in _preset_dir().iterdir() if p.name.endswith(".toml"))


def _from_file(path: Path, source: str) -> NavSensorConfig:
    data = load_toml(path)
    kind = data.get("type")
    if kind is None:
        raise InputError(f"missing key 'type' in {source}; set type to one of: {', '.join(NAV_SENSOR_TYPES)}")
    if kind == "oracle":
        from uasim.flightsim.oracle import OracleConfig

        data.setdefault("name", path.stem)
        return from_mapping(OracleConfig, data, source=source)
    if kind not in _CLASSES:
        raise InputError(f"unknown type {kind!r} in {source}; choose one of: {', '.join(NAV_SENSOR_TYPES + ('oracle',))}")
    data.setdefault("name", path.stem)
    return from_mapping(_CLASSES[kind], data, source=source)


def load_nav_sensor(name_or_path: str | os.PathLike) -> NavSensorConfig:
    """An :class:`ImuConfig` or :class:`GnssConfig` from a preset name or a TOML file path.

    Unknown names (the message lists the presets), unknown keys and bad values raise InputError.
    """
    text = os.fspath(name_or_path)
    if isinstance(name_or_path, os.PathLike) or text.endswith(".toml") or "/" in text or os.sep in text:
        path = Path(text)
        return _from_file(path, str(path))
    names = preset_names()
    if text not in names:
        raise InputError(
            f"unknown navigation sensor {text!r}; choose one of: {', '.join(names)} "
            "(or give a path to a .toml file)"
        )
    with resources.as_file(_preset_dir() / f"{text}.toml") as path:
        return _from_file(Path(path), f"sensor preset {text}.toml")


def list_presets() -> list[NavSensorConfig]:
    """Every shipped IMU and GNSS preset, sorted by name."""
    return [load_nav_sensor(name) for name in preset_names()]


# -- models -----------------------------------------------------------------------------------------
def _vector3(name: str, value) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != (3,) or not (math.isfinite(a[0]) and math.isfinite(a[1]) and math.isfinite(a[2])):
        raise InputError(f"{name} must be 3 finite numbers, got {value!r}")
    return a


class _GaussMarkov:
    """Vector first-order Gauss-Markov process with steady std ``std`` (array) and correlation time ``tau_s``."""

    def __init__(self, std: np.ndarray, tau_s: float, rng: np.random.Generator) -> None:
        self.std = np.asarray(std, dtype=float)
        self.tau_s = tau_s
        self.value = self.std * rng.standard_normal(self.std.shape)
        self._step_dt_s: float | None = None  # the step of the cached coefficients below
        self._step_coeffs: tuple | None = None

    def advance(self, dt_s: float, noise: np.ndarray) -> np.ndarray:
        if dt_s > 0.0:
            if self.tau_s > 0.0:
                if dt_s != self._step_dt_s:  # a fixed sample rate reuses them
                    a = math.exp(-dt_s / self.tau_s)
                    self._step_coeffs = (a, self.std * math.sqrt(-math.expm1(-2.0 * dt_s / self.tau_s)))
                    self._step_dt_s = dt_s
                a, scale = self._step_coeffs
                self.value = a * self.value + scale * noise
            else:  # white
                self.value = self.std * noise
        return self.value


class _Timed:
    """Keeps the time of the last measurement; time must not run backwards.

    Also holds what every navigation sensor model shares: its config (checked to be of the model's
    ``config_type``), name, mass, power, rate and random generator.
    """

    _t_s: float | None = None
    config_type: type = object

    def __init__(self, config, rng: np.random.Generator) -> None:
        if not isinstance(config, self.config_type):
            name = self.config_type.__name__
            article = "an" if name[0] in "AEIOU" else "a"
            raise InputError(f"config must be {article} {name}, got {type(config).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.config = config
        self.name, self.mass_kg, self.power_w = config.name, config.mass_kg, config.power_w
        self.rate_hz = config.rate_hz
        self._rng = rng

    def _dt(self, t_s: float) -> float:
        t = check_finite("t_s", t_s)
        if self._t_s is None:
            self._t_s = t
            return 0.0
        if t < self._t_s:
            raise InputError(f"t_s must not decrease between measurements; got {t_s!r} after {self._t_s!r}")
        dt, self._t_s = t - self._t_s, t
        return dt


class Imu(_Timed):
    """Simulated IMU: ``measure`` adds white noise and a Gauss-Markov bias to the true values.

    Call :meth:`measure` at the preset's ``rate_hz`` (the white-noise std assumes that sample rate).
    """

    config_type = ImuConfig

    def __init__(self, config: ImuConfig, rng: np.random.Generator) -> None:
        super().__init__(config, rng)
        c = config
        self._accel_bias = _GaussMarkov(np.full(3, c.accel_bias_std_mps2), c.accel_bias_correlation_time_s, rng)
        self._gyro_bias = _GaussMarkov(np.full(3, c.gyro_bias_std_rad_s), c.gyro_bias_correlation_time_s, rng)
        self._white = np.array([config.accel_white_std_mps2] * 3 + [config.gyro_white_std_rad_s] * 3)

    def measure(self, t_s: float, specific_force_b, angular_rate_b) -> tuple[np.ndarray, np.ndarray]:
        """Measured ``(accel_b m/s^2, gyro_b rad/s)`` at time ``t_s`` from the true body-frame values (3,)."""
        f_b = _vector3("specific_force_b", specific_force_b)
        w_b = _vector3("angular_rate_b", angular_rate_b)
        dt = self._dt(t_s)
        n = self._rng.standard_normal(12)
        accel_bias = self._accel_bias.advance(dt, n[6:9])
        gyro_bias = self._gyro_bias.advance(dt, n[9:12])
        white = self._white * n[:6]
        return f_b + accel_bias + white[:3], w_b + gyro_bias + white[3:]

    @property
    def bias(self) -> tuple[np.ndarray, np.ndarray]:
        """Current ``(accel_bias m/s^2, gyro_bias rad/s)`` (the simulation's truth, for logs and tests)."""
        return self._accel_bias.value.copy(), self._gyro_bias.value.copy()


class Gnss(_Timed):
    """Simulated GNSS receiver: ``measure`` returns noisy world position and velocity.

    Call :meth:`measure` at the preset's ``rate_hz``.
    """

    config_type = GnssConfig

    def __init__(self, config: GnssConfig, rng: np.random.Generator) -> None:
        super().__init__(config, rng)
        std = np.array([config.horizontal_stddev_m, config.horizontal_stddev_m, config.vertical_stddev_m])
        self._position_error = _GaussMarkov(std, config.position_correlation_time_s, rng)
        self._velocity_std = config.velocity_stddev_mps

    def measure(self, t_s: float, position_w, velocity_w) -> tuple[np.ndarray, np.ndarray]:
        """Measured ``(position_w m, velocity_w m/s)`` at time ``t_s`` from the true ENU values (3,)."""
        p = _vector3("position_w", position_w)
        v = _vector3("velocity_w", velocity_w)
        dt = self._dt(t_s)
        n = self._rng.standard_normal(6)
        error = self._position_error.advance(dt, n[:3])
        return p + error, v + self._velocity_std * n[3:]


# -- IMU truth from the point-mass state -------------------------------------------------------------
def body_rates_and_specific_force(
    psi_rad: float,
    phi_rad: float,
    gamma_rad: float,
    v_mps: float,
    *,
    psi_dot_rad_s: float,
    phi_dot_rad_s: float = 0.0,
    gamma_dot_rad_s: float = 0.0,
    v_dot_mps2: float = 0.0,
    accel_w=None,
) -> tuple[np.ndarray, np.ndarray]:
    """True IMU inputs ``(specific_force_b m/s^2, angular_rate_b rad/s)`` in the FLU body frame.

    The body attitude is the point-mass model's: yaw ``psi``, pitch = flight-path angle ``gamma``
    (zero angle of attack and sideslip) and roll ``phi``, i.e. ``world_from_body = Rz(psi) Ry(-gamma)
    Rx(-phi)`` (:mod:`uasim.frames`). With those Euler angles and their rates (``psi_dot`` is eq. 5,
    g tan(phi) / v; ``phi_dot`` and ``v_dot`` are the lag states' derivatives, 0 without lags):

    - angular velocity, world: psi' e_z - gamma' Rz(psi) e_y - phi' Rz(psi) Ry(-gamma) e_x; body: R^T of it;
    - acceleration ``accel_w`` (ENU, m/s^2): if not given, the derivative of the air-relative velocity
      v (cos(gamma) cos(psi), cos(gamma) sin(psi), sin(gamma)) (exact in steady wind; pass the ground
      acceleration to include gusts);
    - specific force: f_b = R^T (a_w - g_w) with g_w = (0, 0, -g): (0, 0, g) at rest, (0, 0, g/cos(phi))
      in a coordinated level turn.
    """
    psi, phi, gamma, v = float(psi_rad), float(phi_rad), float(gamma_rad), float(v_mps)
    rot = rotation_from_ypr(psi, gamma, phi)  # world_from_body, (3, 3)
    cp, sp, cg, sg = math.cos(psi), math.sin(psi), math.cos(gamma), math.sin(gamma)
    if accel_w is None:
        # a_w - g_w with g_w = (0, 0, -g), per component (+ 0.0 as in numpy's a_w + (0, 0, g)).
        a_w = np.array(
            (
                (v_dot_mps2 * cg * cp - v * sg * cp * gamma_dot_rad_s - v * cg * sp * psi_dot_rad_s) + 0.0,
                (v_dot_mps2 * cg * sp - v * sg * sp * gamma_dot_rad_s + v * cg * cp * psi_dot_rad_s) + 0.0,
                (v_dot_mps2 * sg + v * cg * gamma_dot_rad_s) + G0_MPS2,
            )
        )
    else:
        a_w = _vector3("accel_w", accel_w) + (0.0, 0.0, G0_MPS2)
    # Rz(psi) e_y = (-sin psi, cos psi, 0); Rz(psi) Ry(-gamma) e_x = (cos g cos psi, cos g sin psi, sin g).
    omega_w = np.array(
        (
            gamma_dot_rad_s * sp - phi_dot_rad_s * cg * cp,
            -gamma_dot_rad_s * cp - phi_dot_rad_s * cg * sp,
            psi_dot_rad_s - phi_dot_rad_s * sg,
        )
    )
    return rot.T @ a_w, rot.T @ omega_w
