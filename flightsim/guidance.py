"""Waypoint guidance: the paper's PID heading and altitude loops, or L1 lateral guidance.

The paper (Sec. III.B) steers with "a PID controller with saturation of the roll angle": here a PID on
the heading error commands the bank angle, saturated at the aircraft's ``max_bank_deg``, and a PID on
the altitude error commands the flight-path angle, saturated at ``gamma_max_deg``. Both PIDs take the
derivative of the measurement (no derivative kick when the target jumps) and use conditional
integration plus an integrator clamp as anti-windup. A waypoint counts as reached within
``acceptance_radius_m`` (horizontal distance), and the next one becomes the target.

As a better-than-paper alternative the lateral loop can be the nonlinear L1 guidance of Park, Deyst and
How, "A New Nonlinear Guidance Logic for Trajectory Tracking", AIAA GNC 2004 (AIAA 2004-4900), in the
form ArduPilot uses (libraries/AP_L1_Control/AP_L1_Control.cpp, ``update_waypoint``): it tracks the leg
from the previous waypoint to the next with a_cmd = K_L1 V^2 / L1 sin(eta), K_L1 = 4 zeta^2 (= 2 for
zeta = 1/sqrt 2, Park's a_cmd = 2 V^2/L1 sin eta), L1 = zeta T V / pi, and bank = atan(a_cmd / g).

Frames: ENU world, heading ``psi`` counter-clockwise from east, positive bank turns toward increasing
``psi`` (``uasim.frames``). Everything is plain Python floats: this runs every integration step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from uasim.flightsim.atmosphere import G0_MPS2
from uasim.config import check_choice, check_positive, check_range
from uasim.errors import InputError

__all__ = ["PID", "GuidanceConfig", "WaypointGuidance", "wrap_angle_rad"]

_TWO_PI = 2.0 * math.pi


def wrap_angle_rad(angle_rad: float) -> float:
    """Wrap an angle (rad) to [-pi, pi)."""
    return (angle_rad + math.pi) % _TWO_PI - math.pi


@dataclass(frozen=True)
class GuidanceConfig:
    """Gains and limits of the waypoint guidance (SI units, angles in radians unless ``_deg``).

    Lateral ``"pid"`` (the paper): bank = kp e + ki int(e) - kd d(psi)/dt with e the heading error to
    the target (rad), gains in rad of bank per rad, per rad s and per rad/s. Lateral ``"l1"``: L1
    guidance with ``l1_period_s`` and ``l1_damping`` (ArduPilot's NAVL1_PERIOD / NAVL1_DAMPING; a
    shorter period tracks more tightly). Vertical: gamma = kp e_z + ki int(e_z) - kd dz/dt with e_z the
    altitude error (m), gains in rad per m, per m s and per m/s, saturated at ``gamma_max_deg``.

    Default gains: with psi' = g tan(phi)/v the proportional heading loop has the time constant
    v / (g kp), 1.5 s at 15 m/s; the altitude loop has 1 / (v kp) = 1.3 s at 15 m/s.
    """

    lateral: Literal["pid", "l1"] = "pid"
    heading_kp: float = 1.0
    heading_ki: float = 0.02
    heading_kd: float = 0.05
    altitude_kp: float = 0.05
    altitude_ki: float = 0.005
    altitude_kd: float = 0.02
    gamma_max_deg: float = 10.0
    l1_period_s: float = 12.0
    l1_damping: float = 0.75

    def __post_init__(self) -> None:
        check_choice("lateral", self.lateral, ("pid", "l1"))
        for name in ("heading_kp", "altitude_kp"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for name in ("heading_ki", "heading_kd", "altitude_ki", "altitude_kd"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name), allow_zero=True))
        object.__setattr__(
            self, "gamma_max_deg", check_range("gamma_max_deg", self.gamma_max_deg, 0.0, 45.0, lo_open=True)
        )
        object.__setattr__(self, "l1_period_s", check_positive("l1_period_s", self.l1_period_s))
        object.__setattr__(
            self, "l1_damping", check_range("l1_damping", self.l1_damping, 0.0, 2.0, lo_open=True)
        )


class PID:
    """A PID controller with output saturation, derivative on measurement and anti-windup.

    ``update(error, measurement, dt_s)`` returns ``kp*error + ki*I - kd*d(measurement)/dt`` clipped to
    [``out_min``, ``out_max``]. Anti-windup: the error is integrated only when that does not push a
    saturated output further into saturation (conditional integration), and ``ki*I`` is clamped to
    the output range. With ``wrap_measurement`` the measurement is an angle (rad) and its change is
    wrapped to [-pi, pi).
    """

    __slots__ = ("kp", "ki", "kd", "out_min", "out_max", "wrap_measurement", "integral", "_prev", "last_output")

    def __init__(
        self, kp: float, ki: float, kd: float, out_min: float, out_max: float, *, wrap_measurement: bool = False
    ) -> None:
        if not out_min < out_max:
            raise InputError(f"PID needs out_min < out_max, got {out_min!r} and {out_max!r}")
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.out_min, self.out_max = float(out_min), float(out_max)
        self.wrap_measurement = wrap_measurement
        self.reset()

    def reset(self) -> None:
        """Zero the integrator and forget the previous measurement."""
        self.integral = 0.0
        self._prev: float | None = None
        self.last_output = 0.0

    def update(self, error: float, measurement: float, dt_s: float) -> float:
        """Advance by ``dt_s`` (s) with the current ``error`` and ``measurement``; return the output."""
        if self._prev is None or dt_s <= 0.0:
            rate = 0.0
        else:
            dm = measurement - self._prev
            if self.wrap_measurement:
                dm = (dm + math.pi) % _TWO_PI - math.pi
            rate = dm / dt_s
        self._prev = measurement
        base = self.kp * error - self.kd * rate
        lo, hi = self.out_min, self.out_max
        if self.ki > 0.0 and dt_s > 0.0:
            trial = self.integral + error * dt_s
            u_trial = base + self.ki * trial
            if not ((u_trial > hi and error > 0.0) or (u_trial < lo and error < 0.0)):
                # Clamp the integral term itself to the output range.
                self.integral = min(max(trial, lo / self.ki), hi / self.ki)
        u = base + self.ki * self.integral
        u = hi if u > hi else lo if u < lo else u
        self.last_output = u
        return u


class WaypointGuidance:
    """Steers through a route of waypoints: bank and flight-path angle commands from the true state.

    Parameters
    ----------
    route_m : (K, 3) targets (world, metres) in order.
    config : :class:`GuidanceConfig`.
    max_bank_rad : bank saturation (rad), the aircraft's ``max_bank_deg``.
    acceptance_radius_m : horizontal distance (m) within which a target counts as reached.
    start_xy_m : where the first leg starts (the L1 guidance tracks start -> first target).
    """

    def __init__(
        self,
        route_m,
        *,
        config: GuidanceConfig = GuidanceConfig(),
        max_bank_rad: float,
        acceptance_radius_m: float,
        start_xy_m=(0.0, 0.0),
    ) -> None:
        route = np.asarray(route_m, dtype=float).reshape(-1, 3)
        if route.shape[0] == 0:
            raise InputError("the route must have at least one waypoint")
        if not isinstance(config, GuidanceConfig):
            raise InputError(f"config must be a GuidanceConfig, got {type(config).__name__}")
        self.config = config
        self.max_bank_rad = check_range("max_bank_rad", max_bank_rad, 0.0, math.pi / 2, lo_open=True, hi_open=True)
        self.acceptance_radius_m = check_positive("acceptance_radius_m", acceptance_radius_m)
        self.gamma_max_rad = math.radians(config.gamma_max_deg)
        self._route = [tuple(float(v) for v in p) for p in route]
        self._prev_xy = (float(start_xy_m[0]), float(start_xy_m[1]))
        self.index = 0
        self.lateral = config.lateral
        self._tan_max_bank = math.tan(self.max_bank_rad)
        self.heading_pid = PID(
            config.heading_kp, config.heading_ki, config.heading_kd,
            -self.max_bank_rad, self.max_bank_rad, wrap_measurement=True,
        )
        self.altitude_pid = PID(
            config.altitude_kp, config.altitude_ki, config.altitude_kd, -self.gamma_max_rad, self.gamma_max_rad
        )
        self._k_l1 = 4.0 * config.l1_damping**2
        self._l1_gain = config.l1_damping * config.l1_period_s / math.pi
        self.crosstrack_m = 0.0
        self._going_around = False

    # -- route bookkeeping --------------------------------------------------------------------------
    @property
    def waypoints_total(self) -> int:
        """Number of targets in the route."""
        return len(self._route)

    @property
    def waypoints_reached(self) -> int:
        """Targets reached so far."""
        return self.index

    @property
    def done(self) -> bool:
        """True once every target has been reached."""
        return self.index >= len(self._route)

    @property
    def target_m(self) -> tuple[float, float, float]:
        """The current target (x, y, z) in metres (the last one once done)."""
        return self._route[min(self.index, len(self._route) - 1)]

    @property
    def next_target_m(self) -> tuple[float, float, float] | None:
        """The target after the current one (x, y, z) in metres, ``None`` on the last leg."""
        return self._route[self.index + 1] if self.index + 1 < len(self._route) else None

    @property
    def leg_start_xy_m(self) -> tuple[float, float]:
        """Start (x, y) of the current leg: the previous target, or the mission start."""
        return self._prev_xy

    def advance(self, x_m: float, y_m: float) -> int:
        """Mark every target within the acceptance radius of (x, y) as reached; return how many."""
        n = 0
        r2 = self.acceptance_radius_m * self.acceptance_radius_m
        while self.index < len(self._route):
            tx, ty, _ = self._route[self.index]
            if (tx - x_m) ** 2 + (ty - y_m) ** 2 > r2:
                break
            self._prev_xy = (tx, ty)
            self.index += 1
            self._going_around = False
            n += 1
        return n

    def progress(self, x_m: float, y_m: float) -> float:
        """Fraction of the route done in [0, 1]: reached targets plus the share of the current leg."""
        total = len(self._route)
        if self.index >= total:
            return 1.0
        tx, ty, _ = self._route[self.index]
        px, py = self._prev_xy
        leg = math.hypot(tx - px, ty - py)
        part = 0.0 if leg <= 0.0 else min(max(1.0 - math.hypot(tx - x_m, ty - y_m) / leg, 0.0), 1.0)
        return (self.index + part) / total

    # -- commands -----------------------------------------------------------------------------------
    def update(
        self, x_m: float, y_m: float, z_m: float, psi_rad: float, vg_x_mps: float, vg_y_mps: float, dt_s: float
    ) -> tuple[float, float]:
        """Return ``(bank_rad, flight_path_rad)`` for the true state; ``vg_*`` is the ground velocity (m/s).

        Advances the target first when it is within the acceptance radius. Once the route is done the
        commands are wings level at the last target's altitude.
        """
        self.advance(x_m, y_m)
        tx, ty, tz = self.target_m
        gamma = self.altitude_pid.update(tz - z_m, z_m, dt_s)
        if self.index >= len(self._route):
            return 0.0, gamma
        if self.lateral == "l1":
            bank = self._l1_bank(x_m, y_m, psi_rad, vg_x_mps, vg_y_mps, tx, ty)
        else:
            bank = self._pid_bank(x_m, y_m, psi_rad, vg_x_mps, vg_y_mps, tx, ty, dt_s)
        return bank, gamma

    def _pid_bank(self, x, y, psi, vgx, vgy, tx, ty, dt_s) -> float:
        error = wrap_angle_rad(math.atan2(ty - y, tx - x) - psi)
        bank = self.heading_pid.update(error, psi, dt_s)
        # A target inside the circle of the tightest turn toward it is never reached by turning (the
        # vehicle orbits it): go around, wings level until the target is two turn radii away.
        radius = (vgx * vgx + vgy * vgy) / (G0_MPS2 * self._tan_max_bank)
        d2 = (tx - x) ** 2 + (ty - y) ** 2
        if self._going_around:
            if d2 < 4.0 * radius * radius:
                return 0.0
            self._going_around = False
            return bank
        side = 1.0 if error >= 0.0 else -1.0
        cx = x - side * radius * math.sin(psi)
        cy = y + side * radius * math.cos(psi)
        if (tx - cx) ** 2 + (ty - cy) ** 2 < radius * radius:
            self._going_around = True
            return 0.0
        return bank

    def _l1_bank(self, x, y, psi, vgx, vgy, tx, ty) -> float:
        speed = math.hypot(vgx, vgy)
        if speed < 0.1:  # ArduPilot: below 0.1 m/s use the heading with a nominal speed
            vgx, vgy, speed = math.cos(psi) * 0.1, math.sin(psi) * 0.1, 0.1
        l1 = max(self._l1_gain * speed, self.acceptance_radius_m)
        ax, ay = self._prev_xy
        abx, aby = tx - ax, ty - ay
        ab_len = math.hypot(abx, aby)
        if ab_len < 1e-6:  # degenerate leg: track from the vehicle to the target
            abx, aby = tx - x, ty - y
            ab_len = max(math.hypot(abx, aby), 1e-6)
        abx, aby = abx / ab_len, aby / ab_len
        rax, ray = x - ax, y - ay  # from A to the vehicle
        wp_a_dist = math.hypot(rax, ray)
        along = rax * abx + ray * aby
        # Cross products are ENU a x b = a_x b_y - a_y b_x: positive = b counter-clockwise of a = turn left.
        if wp_a_dist > l1 and along / max(wp_a_dist, 1.0) < -0.7071:
            ux, uy = -rax / wp_a_dist, -ray / wp_a_dist  # far behind A, heading away: fly to A
            nu = math.atan2(vgx * uy - vgy * ux, vgx * ux + vgy * uy)
            self.crosstrack_m = 0.0
        elif along > ab_len + 3.0 * speed:  # well past B: fly back to B
            rbx, rby = tx - x, ty - y
            d = max(math.hypot(rbx, rby), 1e-6)
            ux, uy = rbx / d, rby / d
            nu = math.atan2(vgx * uy - vgy * ux, vgx * ux + vgy * uy)
            self.crosstrack_m = 0.0
        else:
            xtrack_vel = vgx * aby - vgy * abx
            ltrack_vel = vgx * abx + vgy * aby
            nu2 = math.atan2(xtrack_vel, ltrack_vel)
            self.crosstrack_m = rax * aby - ray * abx  # > 0: vehicle right of the leg
            sine_nu1 = min(max(self.crosstrack_m / max(l1, 0.1), -0.7071), 0.7071)
            nu = math.asin(sine_nu1) + nu2
        nu = min(max(nu, -1.5708), 1.5708)
        lat_acc = self._k_l1 * speed * speed / l1 * math.sin(nu)
        bank = math.atan(lat_acc / G0_MPS2)
        return min(max(bank, -self.max_bank_rad), self.max_bank_rad)
