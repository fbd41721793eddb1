"""Arc avoidance on the vehicle's own map: arc kinematics, keeping free guidance, choosing, counting."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uasim.flightsim.atmosphere import G0_MPS2
from uasim.flightsim.avoidance import ArcAvoidance, AvoidanceConfig, predict_arcs
from uasim.flightsim.mapping import OccupancyGrid
from uasim.flightsim.protocols import RangeScan
from uasim.errors import InputError

V = 15.0
MAX_BANK = math.radians(45.0)


def grid_with_hits(points_xy, z=10.0):
    grid = OccupancyGrid((-200, -200, 200, 200), 0.5)
    pts = np.asarray(points_xy, float).reshape(-1, 2)
    grid.update(RangeScan(origin_w=(0.0, 0.0, z), endpoints_w=np.column_stack([pts, np.full(len(pts), z)]),
                          hit=np.ones(len(pts), bool)))
    return grid


def make(grid, **cfg):
    return ArcAvoidance(grid, AvoidanceConfig(**cfg), max_bank_rad=MAX_BANK, collision_radius_m=1.0)


def test_arcs_are_circles_of_the_turn_radius_then_straight():
    bank = math.radians(30.0)
    t = np.linspace(0.05, 4.0, 80)
    x0, y0, psi0, arc_s = 5.0, -3.0, 0.7, 2.5
    x, y, psi = predict_arcs(x0, y0, psi0, V, [bank, 0.0, -bank], t, arc_s)
    radius = V**2 / (G0_MPS2 * math.tan(bank))
    on_arc = t <= arc_s
    for row, sign in ((0, 1.0), (2, -1.0)):
        cx, cy = x0 - sign * radius * math.sin(psi0), y0 + sign * radius * math.cos(psi0)
        np.testing.assert_allclose(np.hypot(x[row, on_arc] - cx, y[row, on_arc] - cy), radius, rtol=1e-12)
        w = sign * G0_MPS2 * math.tan(bank) / V
        np.testing.assert_allclose(psi[row], psi0 + w * np.minimum(t, arc_s))
        # After the arc: straight on from the arc's end point at the final heading.
        psi_end = psi0 + w * arc_s
        ex = x0 + radius * sign * (math.sin(psi_end) - math.sin(psi0))
        ey = y0 - radius * sign * (math.cos(psi_end) - math.cos(psi0))
        np.testing.assert_allclose(x[row, ~on_arc], ex + V * (t[~on_arc] - arc_s) * math.cos(psi_end), atol=1e-9)
        np.testing.assert_allclose(y[row, ~on_arc], ey + V * (t[~on_arc] - arc_s) * math.sin(psi_end), atol=1e-9)
    np.testing.assert_allclose(x[1], x0 + V * t * math.cos(psi0), atol=1e-12)  # wings level: a straight line
    np.testing.assert_allclose(y[1], y0 + V * t * math.sin(psi0), atol=1e-12)


def test_fan_never_turns_tighter_than_the_bank_limit():
    av = make(grid_with_hits([(30.0, 0.0)]))
    assert np.abs(av.banks_rad).max() == pytest.approx(MAX_BANK)
    assert av.banks_rad.size == 13 and 0.0 in av.banks_rad


def test_empty_map_keeps_the_guidance():
    grid = OccupancyGrid((-100, -100, 100, 100), 0.5)
    av = make(grid)
    assert av.decide(0.0, 0.0, 0.0, V, 0.2, (500.0, 0.0)) == (0.2, False)
    assert av.maneuvers == 0


def test_blocked_guidance_is_overridden_by_a_free_arc_and_counted_once():
    grid = grid_with_hits([(30.0, y) for y in np.arange(-1.0, 1.01, 0.5)])
    av = make(grid)
    bank, overriding = av.decide(0.0, 0.0, 0.0, V, 0.0, (500.0, 0.0))
    assert overriding and bank != 0.0 and av.maneuvers == 1
    # The chosen arc really clears the obstacle by the inflated radius.
    t = np.arange(1, 61) * (4.0 / 60)
    x, y, _ = predict_arcs(0.0, 0.0, 0.0, V, bank, t, 2.5)
    occ = grid.occupied_centers()
    d = np.hypot(x.reshape(-1, 1) - occ[:, 0], y.reshape(-1, 1) - occ[:, 1]).min()
    assert d >= av.inflated_radius_m
    assert av.inflated_radius_m == pytest.approx(1.0 + 1.0 + 0.5 * math.sqrt(0.5))
    # Still blocked a moment later: the same manoeuvre, not a new one.
    assert av.decide(1.5, 0.0, 0.0, V, 0.0, (500.0, 0.0))[1]
    assert av.maneuvers == 1


def test_manoeuvres_are_counted_per_override_episode():
    av = make(grid_with_hits([(30.0, 0.0)]))
    clear = (0.0, 60.0, 0.0, V, 0.0, (500.0, 60.0))  # 60 m north: the obstacle is far off the path
    blocked = (0.0, 0.0, 0.0, V, 0.0, (500.0, 0.0))
    counts = []
    for pose in (clear, blocked, blocked, clear, blocked, clear, clear, blocked):
        av.decide(*pose)
        counts.append(av.maneuvers)
    assert counts == [0, 1, 1, 1, 2, 2, 2, 3]


def test_free_arc_closest_to_the_target_bearing_is_chosen():
    grid = grid_with_hits([(25.0, 0.0)])
    # Target ahead-right: the avoidance turns right (negative bank), and vice versa.
    right, _ = make(grid).decide(0.0, 0.0, 0.0, V, 0.0, (200.0, -120.0))
    left, _ = make(grid).decide(0.0, 0.0, 0.0, V, 0.0, (200.0, 120.0))
    assert right < 0.0 < left
    # Straight ahead past the obstacle: the gentlest free bank wins, either side.
    ahead, _ = make(grid).decide(0.0, 0.0, 0.0, V, 0.0, (300.0, 0.0))
    assert 0.0 < abs(ahead) < MAX_BANK


def test_hysteresis_keeps_overriding_until_the_guidance_path_is_clear_by_a_margin():
    av = make(grid_with_hits([(30.0, 0.0)]), hysteresis_m=2.0, margin_m=1.0)
    assert av.decide(0.0, 0.0, 0.0, V, 0.0, (500.0, 0.0))[1]
    # A guidance path passing the obstacle at r_inf + 1 m: free, but not by the 2 m hysteresis.
    r = av.inflated_radius_m + 1.0
    assert av.decide(0.0, r, 0.0, V, 0.0, (500.0, r))[1]
    assert not av.decide(0.0, r + 2.0, 0.0, V, 0.0, (500.0, r + 2.0))[1]


def test_no_free_arc_banks_hard_toward_the_side_that_stays_clear_longer():
    # Obstacles all around ahead: 25 m away on the left, 10 m away on the right.
    ang = np.radians(np.arange(-180.0, 180.0, 1.0))
    radius = np.where(ang >= 0.0, 25.0, 10.0)
    ring = np.column_stack([radius * np.cos(ang), radius * np.sin(ang)])
    ring = ring[ring[:, 0] > -5.0]
    av = make(grid_with_hits(ring))
    bank, overriding = av.decide(0.0, 0.0, 0.0, V, 0.0, (500.0, 0.0))
    assert overriding and bank == pytest.approx(MAX_BANK)
    mirrored = make(grid_with_hits(ring * [1.0, -1.0]))
    assert mirrored.decide(0.0, 0.0, 0.0, V, 0.0, (500.0, 0.0))[0] == pytest.approx(-MAX_BANK)


def test_look_ahead_stops_at_the_targets_acceptance_radius():
    av = make(grid_with_hits([(45.0, 0.0)]))
    # The target is 30 m ahead with a 10 m acceptance radius: an obstacle 45 m ahead is beyond it.
    assert av.decide(0.0, 0.0, 0.0, V, 0.0, (30.0, 0.0), 10.0) == (0.0, False)
    assert av.decide(0.0, 0.0, 0.0, V, 0.0, (80.0, 0.0), 10.0)[1]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_arcs": 12}, r"n_arcs must be an odd integer >= 3, got 12"),
        ({"arc_s": 0}, r"arc_s must be > 0, got 0"),
        ({"margin_m": -1}, r"margin_m must be >= 0, got -1"),
        ({"rate_hz": 0}, r"rate_hz must be > 0, got 0"),
        ({"enabled": "yes"}, r"enabled must be true or false, got 'yes'"),
    ],
)
def test_bad_avoidance_config(kwargs, match):
    with pytest.raises(InputError, match=match):
        AvoidanceConfig(**kwargs)


def test_compiled_path_clearance_matches_the_numpy_path_and_distances():
    from uasim.flightsim.avoidance import _min_distance, _min_distance_kernel

    rng = np.random.default_rng(1)
    av = make(grid_with_hits([(30.0, 0.0)]))
    # Few and many obstacle points: the reference switches to a k-d tree above _DENSE_PAIRS pairs.
    for k in (1, 7, 400, 3000):
        for _ in range(25):
            occ = rng.uniform(-80, 80, (k, 2))
            v = float(rng.uniform(8.0, 25.0))
            n_use = int(rng.integers(1, av._time_terms(v)[0].shape[0] + 1))
            x, y, psi = rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-7, 7)
            bank = float(rng.choice([0.0, rng.uniform(-MAX_BANK, MAX_BANK)]))
            px, py = av._path(x, y, psi, v, bank, n_use)
            reference = _min_distance(px, py, occ)
            assert av._path_clearance(x, y, psi, v, bank, n_use, occ) == float(reference.min())
            np.testing.assert_array_equal(_min_distance_kernel(px, py, occ), reference)
