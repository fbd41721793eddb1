"""IMU and GNSS presets, noise statistics and the kinematic IMU truth."""

import math
from dataclasses import replace

import numpy as np
import pytest

from uasim.flightsim.navsensors import (
    Gnss,
    GnssConfig,
    Imu,
    ImuConfig,
    body_rates_and_specific_force,
    list_presets,
    load_nav_sensor,
)
from uasim.errors import InputError
from uasim.frames import rotation_from_ypr

G = 9.80665
UG = 1e-6 * G


def imu_config(**kw):
    base = dict(
        gyro_noise_density_deg_s_sqrt_hz=0.01, gyro_bias_instability_deg_h=10.0, gyro_bias_correlation_time_s=1.0,
        accel_noise_density_ug_sqrt_hz=50.0, accel_bias_instability_ug=20.0, accel_bias_correlation_time_s=1.0,
        rate_hz=100.0, mass_kg=0.01, power_w=0.1,
    )
    base.update(kw)
    return ImuConfig(**base)


def test_presets_load_with_datasheet_values():
    presets = {c.name: c for c in list_presets()}
    assert {"mems-imu", "gnss-m8n"} <= set(presets)
    imu, gnss = presets["mems-imu"], presets["gnss-m8n"]
    assert isinstance(imu, ImuConfig) and isinstance(gnss, GnssConfig)
    assert imu.gyro_noise_density_deg_s_sqrt_hz == 0.008  # ADIS16470 data sheet
    assert imu.gyro_bias_instability_deg_h == 8.0
    assert gnss.horizontal_stddev_m == pytest.approx(2.5 / 1.1774, abs=0.01)  # 2.5 m CEP
    for c in presets.values():
        if c.type == "oracle":  # the oracle baseline weighs and draws nothing by definition
            assert c.mass_kg == 0 and c.power_w == 0 and c.rate_hz > 0
            continue
        assert c.mass_kg > 0 and c.power_w > 0 and c.rate_hz > 0
    assert load_nav_sensor("mems-imu") == imu


def test_unknown_preset_lists_presets():
    with pytest.raises(InputError, match=r"unknown navigation sensor 'vn-100'; choose one of: gnss-m8n, mems-imu"):
        load_nav_sensor("vn-100")


def test_file_errors_are_named(tmp_path):
    good = (tmp_path / "g.toml")
    good.write_text('type = "gnss"\nhorizontal_stddev_m = 1.0\nvertical_stddev_m = 2.0\nvelocity_stddev_mps = 0.1\n'
                    "rate_hz = 10.0\nmass_kg = 0.02\npower_w = 0.1\n")
    assert load_nav_sensor(good).name == "g"
    cases = {
        "unknown key": (good.read_text() + "antenna = 1\n", r"unknown key 'antenna' in .*; allowed keys:"),
        "mistyped": (good.read_text().replace("rate_hz = 10.0", 'rate_hz = "fast"'), r"rate_hz must be float, got 'fast'"),
        "negative": (good.read_text().replace("mass_kg = 0.02", "mass_kg = -0.02"), r"mass_kg must be > 0, got -0.02"),
        "no type": (good.read_text().replace('type = "gnss"\n', ""), r"missing key 'type' in .*; set type to one of: imu, gnss"),
        "bad type": (good.read_text().replace('"gnss"', '"lidar"'), r"unknown type 'lidar' in .*; choose one of: imu, gnss"),
    }
    for name, (text, message) in cases.items():
        path = tmp_path / "bad.toml"
        path.write_text(text)
        with pytest.raises(InputError, match=message):
            load_nav_sensor(path)


def test_imu_white_noise_std_is_density_times_sqrt_rate():
    cfg = imu_config(gyro_bias_instability_deg_h=0.0, accel_bias_instability_ug=0.0, rate_hz=200.0)
    imu = Imu(cfg, np.random.default_rng(0))
    f_true, w_true = np.array([0.1, -0.2, G]), np.array([0.01, 0.0, -0.02])
    out = [imu.measure(k / 200.0, f_true, w_true) for k in range(20000)]
    accel = np.array([a for a, _ in out]) - f_true
    gyro = np.array([g for _, g in out]) - w_true
    np.testing.assert_allclose(accel.std(axis=0), 50.0 * UG * math.sqrt(200.0), rtol=0.03)
    np.testing.assert_allclose(gyro.std(axis=0), math.radians(0.01) * math.sqrt(200.0), rtol=0.03)
    np.testing.assert_allclose(accel.mean(axis=0), 0.0, atol=4 * 50.0 * UG)  # ~6 sigma of the mean
    assert abs(autocorrelation(gyro[:, 0], 1)) < 0.03  # white


def autocorrelation(x, lag):
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))


def test_imu_bias_is_gauss_markov_with_std_equal_to_bias_instability():
    tau = 0.5
    cfg = imu_config(gyro_noise_density_deg_s_sqrt_hz=0.0, accel_noise_density_ug_sqrt_hz=0.0,
                     gyro_bias_correlation_time_s=tau, accel_bias_correlation_time_s=tau, rate_hz=4.0)
    imu = Imu(cfg, np.random.default_rng(1))
    out = [imu.measure(k / 4.0, np.zeros(3), np.zeros(3)) for k in range(30000)]
    accel = np.array([a for a, _ in out])
    gyro = np.array([g for _, g in out])
    np.testing.assert_allclose(gyro.std(axis=0), math.radians(10.0) / 3600.0, rtol=0.05)
    np.testing.assert_allclose(accel.std(axis=0), 20.0 * UG, rtol=0.05)
    # Exact discretisation: lag-one correlation exp(-dt / tau) with dt = 0.25 s.
    assert autocorrelation(gyro[:, 1], 1) == pytest.approx(math.exp(-0.25 / tau), abs=0.03)
    assert autocorrelation(accel[:, 2], 2) == pytest.approx(math.exp(-0.5 / tau), abs=0.03)
    # The first sample is already stationary: across seeds its std is the bias instability too.
    first = np.array([Imu(cfg, np.random.default_rng(s)).measure(0.0, np.zeros(3), np.zeros(3))[1] for s in range(3000)])
    np.testing.assert_allclose(first.std(axis=0), math.radians(10.0) / 3600.0, rtol=0.06)


def test_gnss_noise_statistics():
    cfg = GnssConfig(horizontal_stddev_m=2.0, vertical_stddev_m=4.0, velocity_stddev_mps=0.1,
                     position_correlation_time_s=2.0, rate_hz=5.0, mass_kg=0.03, power_w=0.07)
    gnss = Gnss(cfg, np.random.default_rng(2))
    p_true, v_true = np.array([100.0, -50.0, 30.0]), np.array([15.0, 0.0, 1.0])
    out = [gnss.measure(k / 5.0, p_true, v_true) for k in range(40000)]
    pos = np.array([p for p, _ in out]) - p_true
    vel = np.array([v for _, v in out]) - v_true
    np.testing.assert_allclose(pos.std(axis=0), [2.0, 2.0, 4.0], rtol=0.05)
    np.testing.assert_allclose(vel.std(axis=0), 0.1, rtol=0.03)
    assert autocorrelation(pos[:, 0], 1) == pytest.approx(math.exp(-0.2 / 2.0), abs=0.02)
    white = Gnss(replace(cfg, position_correlation_time_s=0.0), np.random.default_rng(2))
    pw = np.array([white.measure(k / 5.0, p_true, v_true)[0] for k in range(5000)]) - p_true
    assert abs(autocorrelation(pw[:, 2], 1)) < 0.05


def test_same_seed_same_measurements():
    cfg = load_nav_sensor("mems-imu")
    runs = []
    for seed in (5, 5, 6):
        imu = Imu(cfg, np.random.default_rng(seed))
        runs.append(np.array([np.concatenate(imu.measure(k * 0.01, (0, 0, G), (0, 0, 0.1))) for k in range(200)]))
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_measurement_errors_are_named():
    imu = Imu(imu_config(), np.random.default_rng(0))
    with pytest.raises(InputError, match=r"specific_force_b must be 3 finite numbers"):
        imu.measure(0.0, (0.0, 0.0), (0.0, 0.0, 0.0))
    imu.measure(1.0, (0.0, 0.0, G), (0.0, 0.0, 0.0))
    with pytest.raises(InputError, match=r"t_s must not decrease between measurements"):
        imu.measure(0.5, (0.0, 0.0, G), (0.0, 0.0, 0.0))
    with pytest.raises(InputError, match=r"rate_hz must be > 0, got 0"):
        imu_config(rate_hz=0)
    with pytest.raises(InputError, match=r"config must be a GnssConfig, got ImuConfig"):
        Gnss(imu_config(), np.random.default_rng(0))


# -- IMU truth ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("psi", [0.0, 1.0, -2.5])
def test_coordinated_level_turn_truth(psi):
    v, phi = 15.0, math.radians(35.0)
    psi_dot = G * math.tan(phi) / v
    f_b, w_b = body_rates_and_specific_force(psi, phi, 0.0, v, psi_dot_rad_s=psi_dot)
    # Coordinated: no side force, the wings carry the load factor 1/cos(phi).
    np.testing.assert_allclose(f_b, (0.0, 0.0, G / math.cos(phi)), atol=1e-12)
    # Yaw rate about world z seen in FLU axes banked left-wing-down by phi.
    np.testing.assert_allclose(w_b, psi_dot * np.array([0.0, -math.sin(phi), math.cos(phi)]), atol=1e-12)


def test_straight_flight_truth():
    f_b, w_b = body_rates_and_specific_force(0.7, 0.0, 0.0, 15.0, psi_dot_rad_s=0.0)
    np.testing.assert_allclose(f_b, (0.0, 0.0, G), atol=1e-12)
    np.testing.assert_allclose(w_b, 0.0, atol=1e-15)
    gamma = math.radians(10.0)  # steady climb: nose-up attitude tilts gravity onto the forward axis
    f_b, _ = body_rates_and_specific_force(0.7, 0.0, gamma, 15.0, psi_dot_rad_s=0.0)
    np.testing.assert_allclose(f_b, (G * math.sin(gamma), 0.0, G * math.cos(gamma)), atol=1e-12)
    f_b, _ = body_rates_and_specific_force(0.0, 0.0, 0.0, 15.0, psi_dot_rad_s=0.0, v_dot_mps2=1.5)
    np.testing.assert_allclose(f_b, (1.5, 0.0, G), atol=1e-12)


def test_body_rates_match_numerical_derivative_of_the_attitude():
    # R(t + h) = R(t) expm([w_b]x h): recover w_b from rotation_from_ypr by central differences.
    psi, gamma, phi = 0.4, 0.1, -0.3
    rates = (0.2, -0.05, 0.3)  # psi', gamma', phi'
    h = 1e-6
    r_plus = rotation_from_ypr(psi + rates[0] * h, gamma + rates[1] * h, phi + rates[2] * h)
    r_minus = rotation_from_ypr(psi - rates[0] * h, gamma - rates[1] * h, phi - rates[2] * h)
    r0 = rotation_from_ypr(psi, gamma, phi)
    skew = r0.T @ (r_plus - r_minus) / (2 * h)
    expected = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
    _, w_b = body_rates_and_specific_force(psi, phi, gamma, 15.0, psi_dot_rad_s=rates[0],
                                           gamma_dot_rad_s=rates[1], phi_dot_rad_s=rates[2])
    np.testing.assert_allclose(w_b, expected, atol=1e-8)


def test_explicit_acceleration_is_used():
    f_b, _ = body_rates_and_specific_force(0.0, 0.0, 0.0, 15.0, psi_dot_rad_s=0.0, accel_w=(0.0, 0.0, -G))
    np.testing.assert_allclose(f_b, 0.0, atol=1e-12)  # free fall reads zero
