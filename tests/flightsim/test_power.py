"""Power model (eqs. 7-11) against hand-computed closed forms."""

import math

import numpy as np
import pytest

from uasim.flightsim.aircraft import Aircraft
from uasim.flightsim.power import drag_n, lift_coefficient, power, power_scalar, thrust_n
from uasim.errors import InputError

G = 9.80665
# Chosen so that every number below is round: weight 10 N, q S = 1/2 * 1 * 10^2 * 0.2 = 10 N at 10 m/s
# and rho = 1, so C_L = W / (q S) = 1 in level flight; AR = 10/pi and e0 = 1 give k = 0.1.
MASS_KG = 10.0 / G
RHO = 1.0
V = 10.0


def plane(**overrides):
    fields = dict(
        mass_kg=MASS_KG, wing_area_m2=0.2, aspect_ratio=10.0 / math.pi, oswald_efficiency=1.0, cd0=0.02,
        cl_max=2.5, battery_wh=10.0, reserve_fraction=0.0, max_bank_deg=60.0, airspeed_mps=V,
    )
    fields.update(overrides)
    return Aircraft(**fields)


def test_level_flight_by_hand():
    # C_L = 1, C_D = 0.02 + 0.1 * 1 = 0.12, D = q S C_D = 1.2 N, P = v D = 12 W.
    p = power(plane(), MASS_KG, RHO, V, 0.0, 0.0, 0.0)
    assert p.cl == pytest.approx(1.0)
    assert p.drag_n == pytest.approx(1.2)
    assert p.thrust_n == pytest.approx(1.2)
    assert p.propulsion_w == pytest.approx(12.0)
    assert p.total_w == pytest.approx(12.0)
    assert p.sensor_w == 0.0


def test_turning_flight_lift_rises_by_the_load_factor():
    # 60 deg bank: load factor 1/cos = 2, C_L = 2, C_D = 0.02 + 0.1 * 4 = 0.42, D = 4.2 N, P = 42 W.
    p = power(plane(), MASS_KG, RHO, V, math.radians(60.0), 0.0, 5.0)
    assert p.cl == pytest.approx(2.0)
    assert p.drag_n == pytest.approx(4.2)
    assert p.total_w == pytest.approx(47.0)  # + 5 W of sensors
    assert p.sensor_w == 5.0
    # A bank of either sign costs the same.
    assert power(plane(), MASS_KG, RHO, V, -math.radians(60.0), 0.0, 5.0).total_w == pytest.approx(47.0)


def test_climbing_flight_pays_for_potential_energy():
    # sin(gamma) = 0.1: T = D + W sin(gamma) = 1.2 + 1.0 = 2.2 N, P = 22 W; the extra 10 W is the rate
    # of potential energy W v sin(gamma) = 10 N * 1 m/s.
    gamma = math.asin(0.1)
    p = power(plane(), MASS_KG, RHO, V, 0.0, gamma, 0.0)
    assert p.thrust_n == pytest.approx(2.2)
    assert p.total_w == pytest.approx(22.0)
    level = power(plane(), MASS_KG, RHO, V).total_w
    assert p.total_w - level == pytest.approx(MASS_KG * G * V * math.sin(gamma))


def test_propulsive_efficiency_divides_propulsion_only():
    p = power(plane(propulsive_efficiency=0.5), MASS_KG, RHO, V, 0.0, 0.0, 3.0)
    assert p.propulsion_w == pytest.approx(24.0)
    assert p.total_w == pytest.approx(27.0)


def test_gliding_needs_no_thrust_and_only_sensor_power():
    # Gliding steeper than the equilibrium glide angle sin(gamma) = -D/W = -0.12: thrust clamps to 0.
    for sin_gamma in (-0.12, -0.2, -0.5):
        p = power(plane(), MASS_KG, RHO, V, 0.0, math.asin(sin_gamma), 7.5)
        assert p.thrust_n == pytest.approx(0.0, abs=1e-12)
        assert p.propulsion_w == pytest.approx(0.0, abs=1e-12)
        assert p.total_w == pytest.approx(7.5)
    # A shallower descent still needs some thrust: T = 1.2 - 1.0 = 0.2 N.
    assert power(plane(), MASS_KG, RHO, V, 0.0, math.asin(-0.1), 0.0).thrust_n == pytest.approx(0.2)


def test_component_functions_agree_with_power():
    a = plane()
    cl = lift_coefficient(MASS_KG, RHO, V, a.wing_area_m2, math.radians(60.0))
    d = drag_n(MASS_KG, RHO, V, a.wing_area_m2, math.radians(60.0), a.cd0, a.induced_drag_factor)
    assert cl == pytest.approx(2.0)
    assert d == pytest.approx(4.2)
    assert thrust_n(d, MASS_KG, math.asin(0.1)) == pytest.approx(5.2)
    assert thrust_n(1.0, MASS_KG, math.asin(-0.5)) == 0.0


def test_induced_drag_dominates_at_low_speed_and_parasitic_at_high_speed():
    # Minimum-drag speed: C_D0 = k C_L^2 -> C_L = sqrt(C_D0 / k) (classical result, e.g. Anderson,
    # Aircraft Performance and Design, Sec. 5.4); at that speed the drag is 2 C_D0 q S.
    a = plane()
    cl_md = math.sqrt(a.cd0 / a.induced_drag_factor)
    v_md = math.sqrt(2 * MASS_KG * G / (RHO * a.wing_area_m2 * cl_md))
    v = np.linspace(0.6 * v_md, 2.0 * v_md, 2001)
    d = drag_n(MASS_KG, RHO, v, a.wing_area_m2, 0.0, a.cd0, a.induced_drag_factor)
    assert v[np.argmin(d)] == pytest.approx(v_md, rel=1e-3)
    assert d.min() == pytest.approx(2 * a.cd0 * 0.5 * RHO * v_md**2 * a.wing_area_m2, rel=1e-6)


def test_vectorised_broadcasts_and_matches_scalar_paths():
    a = plane(propulsive_efficiency=0.7)
    v = np.array([8.0, 10.0, 14.0])[:, None]
    phi = np.array([0.0, 0.3, -0.6, 1.0])[None, :]
    gamma = np.array([0.05])
    p = power(a, MASS_KG * 1.1, 1.1, v, phi, gamma, 4.0)
    assert p.total_w.shape == (3, 4)
    assert p.sensor_w.shape == (3, 4)
    for i in range(3):
        for j in range(4):
            args = (MASS_KG * 1.1, 1.1, float(v[i, 0]), float(phi[0, j]), 0.05)
            one = power(a, *args, 4.0)
            assert one.total_w == p.total_w[i, j]
            fast = power_scalar(*args, a.wing_area_m2, a.cd0, a.induced_drag_factor, a.propulsive_efficiency, 4.0)
            np.testing.assert_allclose(fast, (one.total_w, one.propulsion_w, one.thrust_n, one.drag_n, one.cl), rtol=1e-14)


def test_bad_inputs_are_named():
    a = plane()
    with pytest.raises(InputError, match=r"v_mps must be > 0, got 0.0"):
        power(a, MASS_KG, RHO, [10.0, 0.0])
    with pytest.raises(InputError, match=r"bank_rad must satisfy \|bank_rad\| < pi/2"):
        power(a, MASS_KG, RHO, V, math.pi / 2)
    with pytest.raises(InputError, match=r"rho_kg_m3 must be > 0, got -1.0"):
        lift_coefficient(MASS_KG, -1.0, V, 0.2)
    with pytest.raises(InputError, match=r"total_mass_kg must be > 0"):
        power(a, 0.0, RHO, V)
    with pytest.raises(InputError, match=r"sensor_power_w must be >= 0, got -2.0"):
        power(a, MASS_KG, RHO, V, 0.0, 0.0, -2.0)
