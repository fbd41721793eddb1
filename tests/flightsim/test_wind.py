"""Steady wind and Dryden turbulence (MIL-F-8785C low altitude) statistics."""

import math

import numpy as np
import pytest

from uasim.flightsim.wind import TURBULENCE_LEVELS, Wind, WindConfig, dryden_parameters
from uasim.errors import InputError

FT = 0.3048
KT = 1852.0 / 3600.0


def series(config, *, seed=1, airspeed_mps=15.0, dt_s=0.05, n=80_000, z_m=10.0):
    wind = Wind(config, airspeed_mps=airspeed_mps, rng=np.random.default_rng(seed), dt_s=dt_s)
    return np.array([wind.sample(k * dt_s, z_m) for k in range(n)])


def autocorrelation(x, lag):
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))


def test_steady_wind_only_is_constant_and_draws_nothing():
    rng = np.random.default_rng(3)
    before = rng.bit_generator.state
    wind = Wind(WindConfig(steady_mps=(3.0, -2.0, 0.5)), airspeed_mps=15.0, rng=rng, dt_s=0.1)
    samples = np.array([wind.sample(t, z) for t, z in zip(np.arange(0, 50, 0.37), np.linspace(0, 300, 136))])
    assert np.all(samples == (3.0, -2.0, 0.5))
    assert rng.bit_generator.state == before


def test_dryden_parameters_closed_form():
    # h = 100 ft, moderate (W20 = 30 kt): sigma_w = 3 kt; base = 0.177 + 0.0823 = 0.2593.
    su, sw, lu, lw = dryden_parameters(100 * FT, "moderate")
    assert sw == pytest.approx(3.0 * KT)
    assert su == pytest.approx(3.0 * KT / 0.2593**0.4)
    assert lu == pytest.approx(100.0 / 0.2593**1.2 * FT)
    assert lw == pytest.approx(100 * FT)
    # At 1000 ft the low-altitude model meets the medium-altitude one: L_u = L_w = 1000 ft, sigma_u = sigma_w.
    su, sw, lu, lw = dryden_parameters(1000 * FT, "severe")
    assert (su, lu) == pytest.approx((sw, lw))
    assert sw == pytest.approx(4.5 * KT)
    # Clamped to 10 ft below and 1000 ft above.
    assert dryden_parameters(0.0, "light") == dryden_parameters(10 * FT, "light")
    assert dryden_parameters(2000.0, "light") == dryden_parameters(1000 * FT, "light")
    assert TURBULENCE_LEVELS == {"none": 0.0, "light": 15.0, "moderate": 30.0, "severe": 45.0}


def test_turbulence_std_and_correlation_times_match_the_standard():
    z_m, v = 10.0, 15.0
    dt = 0.05
    x = series(WindConfig(turbulence="severe"), dt_s=dt, z_m=z_m, airspeed_mps=v)
    su, sw, lu, lw = dryden_parameters(z_m, "severe")
    u, lateral, w = x[:, 0], x[:, 1], x[:, 2]  # no steady wind: u along +x (east)
    # Std within sampling error: over D seconds the relative error of sigma is ~ sqrt(T / (2 D)), T = L/V
    # (about 2.4 % for u here); allow ~4 of those.
    assert u.std() == pytest.approx(su, rel=0.1)
    assert lateral.std() == pytest.approx(su, rel=0.1)
    assert w.std() == pytest.approx(sw, rel=0.05)
    assert abs(u.mean()) < 0.15 * su and abs(w.mean()) < 0.1 * sw
    # Longitudinal: R_u(tau) = exp(-V tau / L_u), so the correlation time is L_u / V.
    lag_u = int(round(lu / v / dt))
    assert autocorrelation(u, lag_u) == pytest.approx(math.exp(-1.0), abs=0.07)
    # Vertical: R_w(tau) = (1 - V tau / (2 L_w)) exp(-V tau / L_w): e^-1 / 2 at L/V, zero at 2 L/V.
    lag_w = int(round(lw / v / dt))
    assert autocorrelation(w, lag_w) == pytest.approx(0.5 * math.exp(-1.0), abs=0.04)
    assert autocorrelation(w, 2 * lag_w) == pytest.approx(0.0, abs=0.04)
    assert autocorrelation(w, lag_w // 2) == pytest.approx(0.75 * math.exp(-0.5), abs=0.04)
    # Lateral has the transverse shape too (and the longitudinal scale length).
    assert autocorrelation(lateral, lag_u) == pytest.approx(0.5 * math.exp(-1.0), abs=0.07)


def test_longitudinal_axis_follows_the_steady_wind():
    steady = (0.0, 6.0, 0.0)  # from the south: u along +y (north), v along -x
    x = series(WindConfig(steady_mps=steady, turbulence="moderate"), n=60_000, dt_s=0.05)
    su, _, lu, _ = dryden_parameters(10.0, "moderate")
    north = x[:, 1] - 6.0
    west = -x[:, 0]
    lag = int(round(lu / 15.0 / 0.05))
    assert autocorrelation(north, lag) == pytest.approx(math.exp(-1.0), abs=0.08)
    assert autocorrelation(west, lag) == pytest.approx(0.5 * math.exp(-1.0), abs=0.08)
    assert north.std() == pytest.approx(su, rel=0.12)


def test_same_seed_same_series_and_held_within_a_step():
    cfg = WindConfig(steady_mps=(1.0, 2.0, 0.0), turbulence="light")
    a = series(cfg, seed=7, n=500)
    b = series(cfg, seed=7, n=500)
    c = series(cfg, seed=8, n=500)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    wind = Wind(cfg, airspeed_mps=15.0, rng=np.random.default_rng(7), dt_s=0.05)
    first = wind.sample(0.0, 10.0)
    assert np.array_equal(first, wind.sample(0.025, 10.0))  # RK4 mid-stage: same step
    assert np.array_equal(wind.sample(0.05, 10.0), a[1])


def test_bad_wind_inputs_are_named():
    with pytest.raises(InputError, match=r"steady_mps must be 3 numbers \(east, north, up\) in m/s, got \(1.0, 2.0\)"):
        WindConfig(steady_mps=(1.0, 2.0))
    with pytest.raises(InputError, match=r"steady_mps\[2\] must be finite"):
        WindConfig(steady_mps=(1.0, 2.0, math.inf))
    with pytest.raises(InputError, match=r"unknown turbulence 'strong'; choose one of: none, light, moderate, severe"):
        WindConfig(turbulence="strong")
    with pytest.raises(InputError, match=r"airspeed_mps must be > 0, got 0"):
        Wind(WindConfig(), airspeed_mps=0, rng=np.random.default_rng(0), dt_s=0.1)
    with pytest.raises(InputError, match=r"dt_s must be > 0, got -0.1"):
        Wind(WindConfig(), airspeed_mps=10, rng=np.random.default_rng(0), dt_s=-0.1)
    wind = Wind(WindConfig(turbulence="light"), airspeed_mps=10, rng=np.random.default_rng(0), dt_s=0.1)
    wind.sample(1.0, 5.0)
    with pytest.raises(InputError, match=r"t_s must not decrease"):
        wind.sample(0.5, 5.0)
