"""Guidance: the PID (anti-windup, derivative on measurement), waypoint switching, L1 path tracking."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uasim.flightsim.atmosphere import G0_MPS2
from uasim.flightsim.guidance import PID, GuidanceConfig, WaypointGuidance, wrap_angle_rad
from uasim.errors import InputError

V = 15.0
MAX_BANK = math.radians(45.0)


def fly(guidance: WaypointGuidance, x, y, z, psi, t_end_s, dt=0.02):
    """Integrate the kinematics psi' = g tan(phi) / v, z' = v sin(gamma) (eqs. 2-5) under ``guidance``."""
    rows = []
    for _ in range(int(round(t_end_s / dt))):
        vx, vy = V * math.cos(psi), V * math.sin(psi)
        bank, gamma = guidance.update(x, y, z, psi, vx, vy, dt)
        rows.append((x, y, z, psi, bank, gamma))
        x += V * math.cos(psi) * math.cos(gamma) * dt
        y += V * math.sin(psi) * math.cos(gamma) * dt
        z += V * math.sin(gamma) * dt
        psi += G0_MPS2 * math.tan(bank) / V * dt
    return np.array(rows)


def test_wrap_angle():
    assert wrap_angle_rad(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle_rad(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
    assert wrap_angle_rad(0.25) == pytest.approx(0.25)


def test_pid_anti_windup_keeps_the_integrator_bounded_and_recovers_at_once():
    pid = PID(0.5, 1.0, 0.0, -1.0, 1.0)
    for _ in range(2000):  # a long saturating error
        assert pid.update(10.0, 0.0, 0.1) == 1.0
    assert abs(pid.ki * pid.integral) <= 1.0
    # Without anti-windup the integral would be 2000 s x 10 = 20000 and hold the output at +1 for ages.
    assert pid.update(-0.5, 0.0, 0.1) < 0.0


def test_pid_integral_term_is_clamped_to_the_output_range():
    pid = PID(2.0, 1.0, 0.0, -1.0, 1.0)
    # Proportional term pulls the output down, so conditional integration alone would let I grow.
    for _ in range(5000):
        pid.update(-0.2, 0.0, 0.1)
        pid.kp = -20.0  # an adversarial gain change mid-run
    assert pid.ki * pid.integral >= -1.0 - 1e-12


def test_pid_integral_removes_the_steady_state_error_of_a_disturbed_plant():
    # Plant y' = u - d: a P controller settles with error d / kp; the PI controller removes it.
    def settle(ki):
        pid = PID(2.0, ki, 0.0, -5.0, 5.0)
        y, d, dt = 0.0, 0.3, 0.01
        for _ in range(6000):
            u = pid.update(1.0 - y, y, dt)
            y += (u - d) * dt
        return 1.0 - y

    assert settle(0.0) == pytest.approx(0.3 / 2.0, rel=1e-6)
    assert abs(settle(1.0)) < 1e-4


def test_pid_derivative_acts_on_the_measurement_not_the_error():
    pid = PID(0.0, 0.0, 2.0, -10.0, 10.0)
    pid.update(0.0, 1.0, 0.1)
    assert pid.update(5.0, 1.0, 0.1) == 0.0  # set-point jump, measurement still: no kick
    assert pid.update(5.0, 1.5, 0.1) == pytest.approx(-2.0 * 0.5 / 0.1)


def test_pid_wraps_angle_measurements():
    pid = PID(0.0, 0.0, 1.0, -10.0, 10.0, wrap_measurement=True)
    pid.update(0.0, math.pi - 0.05, 0.1)
    # From pi - 0.05 to -pi + 0.05 is +0.1 rad, not -2 pi + 0.1.
    assert pid.update(0.0, -math.pi + 0.05, 0.1) == pytest.approx(-1.0, abs=1e-9)


def test_pid_bank_is_saturated_and_turns_toward_the_target():
    g = WaypointGuidance([(0.0, 500.0, 10.0)], max_bank_rad=MAX_BANK, acceptance_radius_m=10.0)
    bank, gamma = g.update(0.0, 0.0, 10.0, 0.0, V, 0.0, 0.05)  # target 90 deg to the left
    assert bank == pytest.approx(MAX_BANK)
    assert gamma == 0.0
    g = WaypointGuidance([(0.0, -500.0, 10.0)], max_bank_rad=MAX_BANK, acceptance_radius_m=10.0)
    assert g.update(0.0, 0.0, 10.0, 0.0, V, 0.0, 0.05)[0] == pytest.approx(-MAX_BANK)


def test_target_inside_the_turn_circle_is_approached_wings_level():
    radius = V**2 / (G0_MPS2 * math.tan(MAX_BANK))  # 22.9 m
    inside = WaypointGuidance([(0.0, 0.8 * radius, 10.0)], max_bank_rad=MAX_BANK, acceptance_radius_m=1.0)
    assert inside.update(0.0, 0.0, 10.0, 0.0, V, 0.0, 0.05)[0] == 0.0
    outside = WaypointGuidance([(0.0, 2.5 * radius, 10.0)], max_bank_rad=MAX_BANK, acceptance_radius_m=1.0)
    assert outside.update(0.0, 0.0, 10.0, 0.0, V, 0.0, 0.05)[0] == pytest.approx(MAX_BANK)
    # Flown, the close target is still reached: a go-around, not an endless orbit.
    for fraction in (0.3, 0.8, 1.2):
        g = WaypointGuidance([(0.0, fraction * radius, 10.0)], max_bank_rad=MAX_BANK, acceptance_radius_m=3.0)
        fly(g, 0.0, 0.0, 10.0, 0.0, 40.0)
        assert g.done, fraction


def test_acceptance_radius_switching_and_done():
    route = [(100.0, 0.0, 10.0), (104.0, 0.0, 10.0), (300.0, 0.0, 10.0)]
    g = WaypointGuidance(route, max_bank_rad=MAX_BANK, acceptance_radius_m=10.0)
    g.update(0.0, 0.0, 10.0, 0.0, V, 0.0, 0.05)
    assert g.waypoints_reached == 0
    g.update(95.0, 0.0, 10.0, 0.0, V, 0.0, 0.05)  # within 10 m of the first two targets
    assert g.waypoints_reached == 2 and g.target_m == route[2]
    assert g.leg_start_xy_m == (104.0, 0.0)
    assert g.progress(200.0, 0.0) == pytest.approx((2 + 1 - 100 / 196) / 3)
    bank, _ = g.update(295.0, 0.0, 10.0, 0.0, V, 0.0, 0.05)
    assert g.done and bank == 0.0 and g.progress(0.0, 0.0) == 1.0


@pytest.mark.parametrize("lateral", ["pid", "l1"])
def test_square_is_flown_within_the_bank_limit_and_altitude_is_held(lateral):
    route = [(200.0, 0.0, 20.0), (200.0, 200.0, 20.0), (0.0, 200.0, 20.0), (0.0, 0.0, 20.0)]
    g = WaypointGuidance(route, config=GuidanceConfig(lateral=lateral), max_bank_rad=MAX_BANK, acceptance_radius_m=10.0)
    rows = fly(g, 0.0, 0.0, 10.0, 0.0, 120.0)
    assert g.done
    assert np.abs(rows[:, 4]).max() <= MAX_BANK + 1e-12
    assert np.abs(rows[:, 5]).max() <= math.radians(10.0) + 1e-12  # gamma saturated at gamma_max_deg
    assert np.abs(rows[-1, 2] - 20.0) < 0.2


def test_altitude_loop_climbs_at_the_gamma_limit_then_settles():
    g = WaypointGuidance([(5000.0, 0.0, 60.0)], max_bank_rad=MAX_BANK, acceptance_radius_m=10.0)
    rows = fly(g, 0.0, 0.0, 10.0, 0.0, 60.0)
    gamma_max = math.radians(10.0)
    assert rows[1, 5] == pytest.approx(gamma_max)  # 50 m below: saturated
    # Saturated climb rate is v sin(gamma_max) (eq. 4) until close to the target altitude.
    t_sat = (50.0 - 20.0) / (V * math.sin(gamma_max))
    i = int(t_sat / 0.02)
    assert rows[i, 2] == pytest.approx(10.0 + V * math.sin(gamma_max) * t_sat, abs=0.5)
    assert abs(rows[-1, 2] - 60.0) < 0.05
    assert rows[:, 2].max() < 61.0  # anti-windup: little overshoot after the long saturated climb


def test_l1_converges_to_a_straight_line():
    route = [(3000.0, 0.0, 10.0)]
    cfg = GuidanceConfig(lateral="l1")
    for y0, psi0 in ((-50.0, 0.0), (40.0, -math.pi / 2), (-30.0, math.pi / 3)):
        g = WaypointGuidance(route, config=cfg, max_bank_rad=MAX_BANK, acceptance_radius_m=10.0, start_xy_m=(0.0, 0.0))
        rows = fly(g, 0.0, y0, 10.0, psi0, 90.0)
        assert abs(rows[-1, 1]) < 0.05, (y0, psi0)  # cross-track error gone
        assert abs(wrap_angle_rad(rows[-1, 3])) < 1e-3  # flying along the line
        assert np.abs(rows[:, 4]).max() <= MAX_BANK + 1e-12


def test_l1_lateral_acceleration_closed_form():
    # On the line, heading off it by eta: Nu = -eta, a = 4 zeta^2 V^2 / L1 sin(Nu), L1 = zeta T V / pi.
    cfg = GuidanceConfig(lateral="l1", l1_period_s=12.0, l1_damping=0.75)
    g = WaypointGuidance([(3000.0, 0.0, 10.0)], config=cfg, max_bank_rad=math.radians(80.0), acceptance_radius_m=1.0)
    eta = math.radians(10.0)
    bank, _ = g.update(100.0, 0.0, 10.0, eta, V * math.cos(eta), V * math.sin(eta), 0.05)
    l1 = 0.75 * 12.0 * V / math.pi
    expected = math.atan(4 * 0.75**2 * V**2 / l1 * math.sin(-eta) / G0_MPS2)
    assert bank == pytest.approx(expected, rel=1e-9)
    assert g.crosstrack_m == pytest.approx(0.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"lateral": "pd"}, r"unknown lateral 'pd'; choose one of: pid, l1"),
        ({"heading_kp": 0}, r"heading_kp must be > 0, got 0"),
        ({"altitude_ki": -1}, r"altitude_ki must be >= 0, got -1"),
        ({"gamma_max_deg": 60}, r"gamma_max_deg must satisfy 0.0 < gamma_max_deg <= 45.0, got 60"),
        ({"l1_period_s": -2}, r"l1_period_s must be > 0, got -2"),
    ],
)
def test_guidance_config_rejects_bad_values(kwargs, match):
    with pytest.raises(InputError, match=match):
        GuidanceConfig(**kwargs)


def test_guidance_rejects_bad_arguments():
    with pytest.raises(InputError, match="at least one waypoint"):
        WaypointGuidance(np.zeros((0, 3)), max_bank_rad=MAX_BANK, acceptance_radius_m=10.0)
    with pytest.raises(InputError, match=r"acceptance_radius_m must be > 0, got -1"):
        WaypointGuidance([(1, 1, 1)], max_bank_rad=MAX_BANK, acceptance_radius_m=-1)
    with pytest.raises(InputError, match="out_min < out_max"):
        PID(1, 0, 0, 1.0, -1.0)
