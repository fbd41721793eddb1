"""Point-mass model (eqs. 2-6) and integrators against closed-form trajectories."""

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from uasim.flightsim.aircraft import load_aircraft
from uasim.flightsim.atmosphere import isa_density_kg_m3
from uasim.flightsim.dynamics import STATE, Controls, PointMassModel
from uasim.flightsim.integrators import INTEGRATORS, euler, get_integrator, rk4
from uasim.flightsim.power import power
from uasim.errors import InputError

G = 9.80665
IX, IY, IZ, IPSI, IE, IPHI, IV = (STATE.index(n) for n in STATE)


@pytest.fixture
def aircraft():
    return load_aircraft()


def model_for(aircraft, **kw):
    kw.setdefault("total_mass_kg", aircraft.mass_kg + 0.4)
    kw.setdefault("sensor_power_w", 8.0)
    return PointMassModel(aircraft, **kw)


def fly(model, state, controls, dt, duration, integrator=rk4, wind=(0.0, 0.0, 0.0)):
    """Integrate with constant controls; return the (steps+1, 7) trajectory and the times."""
    steps = int(round(duration / dt))
    out = np.empty((steps + 1, len(STATE)))
    out[0] = state
    y = state
    f = lambda t, s: model.derivatives(t, s, controls, wind)  # noqa: E731
    for k in range(steps):
        y = integrator(f, k * dt, y, dt)
        model.write_commands(y, controls)
        out[k + 1] = y
    return out, np.arange(steps + 1) * dt


def fit_circle(x, y):
    """Algebraic least-squares circle (Kasa 1976): x^2 + y^2 = 2 a x + 2 b y + c."""
    design = np.column_stack((2 * x, 2 * y, np.ones_like(x)))
    (a, b, c), *_ = np.linalg.lstsq(design, x * x + y * y, rcond=None)
    return a, b, math.sqrt(c + a * a + b * b)


def test_state_layout():
    assert STATE == ("x_m", "y_m", "z_m", "psi_rad", "energy_j", "phi_rad", "v_mps")


def test_initial_state(aircraft):
    m = model_for(aircraft)
    s = m.initial_state(1.0, 2.0, 30.0, 0.5)
    np.testing.assert_array_equal(s, [1.0, 2.0, 30.0, 0.5, aircraft.battery_j, 0.0, aircraft.airspeed_mps])
    assert m.initial_state(0, 0, 0, 0, energy_j=1000.0)[IE] == 1000.0


@pytest.mark.parametrize("bank_deg", [20.0, -45.0])
def test_level_turn_radius_matches_closed_form(aircraft, bank_deg):
    m = model_for(aircraft)
    v, phi = aircraft.airspeed_mps, math.radians(bank_deg)
    omega = G * math.tan(phi) / v
    period = 2 * math.pi / abs(omega)
    traj, t = fly(m, m.initial_state(0, 0, 40, 0.3), Controls(phi, 0.0, v), 0.01, period)
    _, _, radius = fit_circle(traj[:, IX], traj[:, IY])
    expected = v * v / (G * math.tan(abs(phi)))
    assert radius == pytest.approx(expected, rel=1e-3)
    assert radius == pytest.approx(expected, rel=1e-6)  # RK4 at 0.01 s is far better than the 0.1 % asked
    np.testing.assert_allclose(traj[:, IZ], 40.0)
    # phi > 0 turns toward increasing psi (counter-clockwise seen from above).
    assert math.copysign(1.0, traj[-1, IPSI] - traj[0, IPSI]) == math.copysign(1.0, bank_deg)
    assert abs(traj[-1, IPSI] - traj[0, IPSI]) == pytest.approx(abs(omega) * t[-1], rel=1e-12)


def test_climb_rate_is_v_sin_gamma(aircraft):
    m = model_for(aircraft)
    v, gamma = 14.0, math.radians(6.0)
    traj, t = fly(m, m.initial_state(0, 0, 10, 1.0), Controls(0.0, gamma, v), 0.05, 30.0)
    np.testing.assert_allclose(traj[:, IZ] - 10.0, v * math.sin(gamma) * t, rtol=1e-12, atol=1e-9)
    horizontal = np.hypot(traj[:, IX], traj[:, IY])
    np.testing.assert_allclose(horizontal, v * math.cos(gamma) * t, rtol=1e-12, atol=1e-9)


def test_wind_adds_to_ground_velocity(aircraft):
    m = model_for(aircraft)
    wind = (2.0, -1.0, 0.5)
    d = m.derivatives(0.0, m.initial_state(0, 0, 20, math.pi / 2), Controls(0.0, 0.0, 15.0), wind)
    np.testing.assert_allclose(d[:3], (2.0, 15.0 - 1.0, 0.5), atol=1e-12)
    still = m.derivatives(0.0, m.initial_state(0, 0, 20, math.pi / 2), Controls(0.0, 0.0, 15.0))
    assert d[IE] == still[IE]  # power depends on the air-relative flight only


def test_energy_rate_is_minus_power_closed_form(aircraft):
    m = model_for(aircraft, site_altitude_m=1200.0)
    state = m.initial_state(0, 0, 50, 0)
    c = Controls(math.radians(30.0), math.radians(3.0), 16.0)
    expected = power(aircraft, m.total_mass_kg, isa_density_kg_m3(1250.0), 16.0, c.bank_rad, c.flight_path_rad, 8.0)
    assert m.derivatives(0.0, state, c)[IE] == pytest.approx(-expected.total_w, rel=1e-13)
    p = m.power(state, c)
    assert p.total_w == pytest.approx(expected.total_w, rel=1e-13)
    assert p.cl == pytest.approx(expected.cl, rel=1e-13)
    assert p.sensor_w == 8.0


def test_integrated_energy_equals_integral_of_power(aircraft):
    # A climbing turn with lagged airspeed and bank: power varies through v, phi and rho(z).
    m = model_for(aircraft, bank_lag_s=1.5, airspeed_lag_s=3.0)
    c = Controls(math.radians(35.0), math.radians(8.0), 20.0)
    dt = 0.01
    traj, t = fly(m, m.initial_state(0, 0, 0, 0), c, dt, 20.0)
    p = np.array([m.power(s, c).total_w for s in traj])
    assert p.max() - p.min() > 20.0  # the power really changes
    used = traj[0, IE] - traj[-1, IE]
    trapezoid = float(np.sum(0.5 * (p[1:] + p[:-1]) * dt))
    assert used == pytest.approx(trapezoid, rel=1e-6)
    # Level, constant flight: exactly P t.
    m0 = model_for(aircraft)
    c0 = Controls(0.0, 0.0, 15.0)
    traj0, _ = fly(m0, m0.initial_state(0, 0, 0, 0), c0, 0.1, 60.0)
    assert traj0[0, IE] - traj0[-1, IE] == pytest.approx(m0.power(traj0[0], c0).total_w * 60.0, abs=1e-6)


def test_gliding_drains_only_sensor_power(aircraft):
    m = model_for(aircraft, sensor_power_w=6.0)
    c = Controls(0.0, math.radians(-20.0), 15.0)
    assert m.power(m.initial_state(0, 0, 100, 0), c).thrust_n == 0.0
    traj, _ = fly(m, m.initial_state(0, 0, 100, 0), c, 0.1, 10.0)
    assert traj[0, IE] - traj[-1, IE] == pytest.approx(60.0, abs=1e-6)  # 6 W for 10 s


def test_first_order_lags(aircraft):
    tau_phi, tau_v = 0.8, 2.0
    m = model_for(aircraft, bank_lag_s=tau_phi, airspeed_lag_s=tau_v)
    c = Controls(0.5, 0.0, 19.0)
    traj, t = fly(m, m.initial_state(0, 0, 30, 0), c, 0.01, 5.0)
    np.testing.assert_allclose(traj[:, IPHI], 0.5 * (1 - np.exp(-t / tau_phi)), atol=1e-9)
    np.testing.assert_allclose(traj[:, IV], 19.0 + (15.0 - 19.0) * np.exp(-t / tau_v), atol=1e-8)


def test_without_lag_the_commands_are_used_and_written(aircraft):
    m = model_for(aircraft)
    s = m.initial_state(0, 0, 30, 0)  # phi = 0, v = 15 in the state
    c = Controls(0.4, 0.0, 18.0)
    d = m.derivatives(0.0, s, c)
    assert d[IPHI] == 0.0 and d[IV] == 0.0
    assert d[IPSI] == pytest.approx(G * math.tan(0.4) / 18.0)
    assert d[IX] == pytest.approx(18.0)
    m.write_commands(s, c)
    assert s[IPHI] == 0.4 and s[IV] == 18.0
    assert m.effective_bank_and_airspeed(s, c) == (0.4, 18.0)


def exact_turn(state0, v, phi, t):
    """Closed-form level turn from state0: a circle of radius v/omega."""
    omega = G * math.tan(phi) / v
    psi = state0[IPSI] + omega * t
    x = state0[IX] + v / omega * (np.sin(psi) - math.sin(state0[IPSI]))
    y = state0[IY] - v / omega * (np.cos(psi) - math.cos(state0[IPSI]))
    return x, y


@pytest.mark.parametrize("name, order", [("rk4", 4), ("euler", 1)])
def test_integrator_convergence_order(aircraft, name, order):
    m = model_for(aircraft)
    v, phi, duration = 15.0, math.radians(40.0), 8.0
    c = Controls(phi, 0.0, v)
    s0 = m.initial_state(0, 0, 30, 0.2)
    errors = []
    for dt in (0.4, 0.2, 0.1):
        traj, _ = fly(m, s0, c, dt, duration, integrator=get_integrator(name))
        x, y = exact_turn(s0, v, phi, duration)
        errors.append(math.hypot(traj[-1, IX] - x, traj[-1, IY] - y))
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    for r in ratios:
        assert r == pytest.approx(2.0**order, rel=0.15)


def test_integrators_registry_and_errors():
    assert INTEGRATORS == {"rk4": rk4, "euler": euler}
    with pytest.raises(InputError, match=r"unknown integrator 'rk5'; choose one of: rk4, euler"):
        get_integrator("rk5")
    with pytest.raises(InputError, match=r"dt must be > 0, got 0.0"):
        rk4(lambda t, y: y, 0.0, np.zeros(1), 0.0)


def test_model_input_errors(aircraft):
    with pytest.raises(InputError, match=r"total_mass_kg must be >= the aircraft's mass_kg 3.364"):
        PointMassModel(aircraft, total_mass_kg=3.0, sensor_power_w=1.0)
    with pytest.raises(InputError, match=r"sensor_power_w must be >= 0, got -1"):
        PointMassModel(aircraft, total_mass_kg=4.0, sensor_power_w=-1)
    with pytest.raises(InputError, match=r"site_altitude_m must satisfy -500.0 <= site_altitude_m <= 20000.0"):
        PointMassModel(aircraft, total_mass_kg=4.0, sensor_power_w=1.0, site_altitude_m=30000.0)
    with pytest.raises(InputError, match=r"bank_lag_s must be >= 0, got -0.1"):
        PointMassModel(aircraft, total_mass_kg=4.0, sensor_power_w=1.0, bank_lag_s=-0.1)
    m = model_for(aircraft)
    with pytest.raises(InputError, match=r"airspeed_mps must be > 0"):
        m.derivatives(0.0, m.initial_state(0, 0, 0, 0), Controls(0.0, 0.0, 0.0))
    with pytest.raises(InputError, match=r"altitude_m must satisfy"):
        m.derivatives(0.0, m.initial_state(0, 0, 25000, 0), Controls(0.0, 0.0, 15.0))


def test_stall_speed_at_the_site_altitude(aircraft):
    # Thinner air at altitude raises the stall speed: 11.5 m/s is fine at sea level, not at 4000 m.
    ok = replace(aircraft, airspeed_mps=11.5)
    ok.check_airspeed(4.0, isa_density_kg_m3(0.0))
    v_stall = math.sqrt(2 * 4.0 * G / (isa_density_kg_m3(4000.0) * aircraft.wing_area_m2 * aircraft.cl_max))
    with pytest.raises(InputError, match=rf"airspeed_mps 11.5 is below the stall speed {v_stall:.4g} m/s for total mass 4 kg"):
        ok.check_airspeed(4.0, isa_density_kg_m3(4000.0))
    # In flight, a stall shows as C_L above cl_max in the model's power breakdown.
    m = model_for(aircraft, total_mass_kg=4.0, site_altitude_m=4000.0)
    assert m.power(m.initial_state(0, 0, 0, 0), Controls(0.0, 0.0, 11.5)).cl > aircraft.cl_max
    assert m.power(m.initial_state(0, 0, 0, 0), Controls(0.0, 0.0, 15.0)).cl < aircraft.cl_max


def test_rk4_step_is_fast(aircraft):
    m = model_for(aircraft)
    c = Controls(0.3, 0.02, 15.0)
    wind = (1.0, 0.5, 0.0)
    f = lambda t, s: m.derivatives(t, s, c, wind)  # noqa: E731
    y = m.initial_state(0, 0, 50, 0)
    n = 3000
    start = time.perf_counter()
    for k in range(n):
        y = rk4(f, k * 0.01, y, 0.01)
    per_step_us = (time.perf_counter() - start) / n * 1e6
    print(f"RK4 step of the point-mass model: {per_step_us:.1f} us")
    assert per_step_us < 150.0  # typically ~17 us; generous for a loaded shared machine


def test_vehicle_modules_import_no_open3d_pxr_or_scenes():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import uasim.flightsim.atmosphere, uasim.flightsim.aircraft, uasim.flightsim.power, uasim.flightsim.dynamics\n"
        "import uasim.flightsim.integrators, uasim.flightsim.wind, uasim.flightsim.navsensors\n"
        "bad = [m for m in ('open3d', 'pxr', 'uasim.scenes') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("lags", [(0.0, 0.0), (0.4, 0.0), (0.0, 0.9), (0.5, 1.2)])
def test_compiled_step_matches_the_python_integrators_bit_for_bit(aircraft, lags):
    from uasim.flightsim.integrators import get_scalar_integrator

    rng = np.random.default_rng(7)
    model = model_for(aircraft, site_altitude_m=1500.0, bank_lag_s=lags[0], airspeed_lag_s=lags[1])
    for name in ("rk4", "euler"):
        step = get_scalar_integrator(name)
        for _ in range(300):
            # Altitudes on both sides of the tropopause (two branches of the ISA density).
            state = [rng.uniform(-500, 500), rng.uniform(-500, 500), rng.uniform(-1500, 15000), rng.uniform(-7, 7),
                     rng.uniform(0.0, 5e5), rng.uniform(-1.2, 1.2), rng.uniform(8.0, 30.0)]
            bank, gamma, v = rng.uniform(-1.2, 1.2), rng.uniform(-0.3, 0.3), rng.uniform(8.0, 30.0)
            wind = tuple(rng.normal(0.0, 3.0, 3))
            dt = float(rng.choice([0.01, 0.05, 0.2]))
            expected = step(lambda t, s: model.derivatives_scalar(s, bank, gamma, v, wind), 0.0, state, dt)
            assert model.step_scalar(state, bank, gamma, v, wind, dt, name) == expected


def test_compiled_step_raises_what_the_python_step_raises(aircraft):
    model = model_for(aircraft)
    state = [0.0, 0.0, 100.0, 0.3, 3e5, 0.0, 15.0]
    with pytest.raises(InputError, match=r"airspeed_mps must be > 0 and \|bank_rad\| < pi/2, got -1.0 and 0.2"):
        model.step_scalar(state, 0.2, 0.0, -1.0, (0.0, 0.0, 0.0), 0.05)
    with pytest.raises(InputError, match=r"got 15.0 and 1.6"):
        model.step_scalar(state, 1.6, 0.0, 15.0, (0.0, 0.0, 0.0), 0.05)
    with pytest.raises(InputError, match=r"altitude_m must satisfy -500.0 <= altitude_m <= 20000.0, got 25000.0"):
        model.step_scalar([0.0, 0.0, 25000.0, 0.0, 1.0, 0.0, 15.0], 0.2, 0.0, 15.0, (0.0, 0.0, 0.0), 0.05)
    # Leaving the valid range inside a step (a late Runge-Kutta stage) raises too.
    with pytest.raises(InputError, match=r"altitude_m must satisfy"):
        model.step_scalar([0.0, 0.0, 19999.9, 0.0, 1.0, 0.0, 15.0], 0.2, 0.5, 15.0, (0.0, 0.0, 0.0), 0.05)
    with pytest.raises(InputError, match=r"dt must be > 0, got -1.0"):
        model.step_scalar(state, 0.2, 0.0, 15.0, (0.0, 0.0, 0.0), -1.0)
    with pytest.raises(InputError, match=r"unknown integrator 'rk5'; choose one of: rk4, euler"):
        model.step_scalar(state, 0.2, 0.0, 15.0, (0.0, 0.0, 0.0), 0.05, "rk5")
