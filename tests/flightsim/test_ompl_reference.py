"""The feasibility reference against OMPL's Dubins planners on the same worlds (one-sided: a witness
OMPL finds proves a path exists, so ours must not say ``false`` there)."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from tests.flightsim.test_feasibility import BANK, R_COL, R_TURN, STRAIGHT, V, check, wall
from uasim.errors import InputError
from uasim.flightsim.mission import Mission
from uasim.flightsim.worlds import CylinderWorld

pytest.importorskip("ompl")
from uasim.flightsim.ompl_reference import ompl_witness  # noqa: E402

MARGIN = 1.0


def witness(world, mission=STRAIGHT, **kw):
    return ompl_witness(world, mission, airspeed_mps=V, max_bank_rad=BANK, collision_radius_m=R_COL,
                        margin_m=MARGIN, **kw)


def _check_path(world, r):
    """The witness keeps the clearance everywhere and never turns tighter than the turn radius."""
    assert r.found and r.path_m.shape[1] == 3
    assert np.all(world.clearance_m(r.path_m) >= R_COL + MARGIN - 1e-9)
    p = r.path_m[:, :2]
    step = np.hypot(*np.diff(p, axis=0).T)
    keep = step > 1e-6
    heading = np.unwrap(np.arctan2(*np.diff(p, axis=0)[keep].T[::-1]))
    # A chord of length s on a circle of radius R turns the heading by s / R between chords.
    turn = np.abs(np.diff(heading))
    s = 0.5 * (step[keep][1:] + step[keep][:-1])
    assert np.all(turn <= s / R_TURN * 1.05 + 1e-6)


def test_a_gap_wider_than_the_turn_diameter_both_find_a_path():
    world = wall(gap_centre_m=60.0, gap_m=2 * R_TURN + 4.0)
    ours, other = check(world), witness(world, checks_per_leg=200_000)
    assert ours.feasible == "true"
    _check_path(world, other)
    # Both pass through the gap, so both are longer than the straight line to the disc.
    assert min(ours.path_length_m, other.path_length_m) > 190.0


def test_a_closed_wall_has_no_witness():
    world = wall()  # ours says "false" here (test_feasibility.py)
    other = witness(world, pad_m=60.0, checks_per_leg=5_000, attempts=1)
    assert not other.found and other.legs_solved == 0 and other.path_m.shape == (0, 3)


def _stand(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(40, 400))
    centres = np.column_stack([rng.uniform(20.0, 180.0, n), rng.uniform(-80.0, 80.0, n)])
    return CylinderWorld(centres, rng.uniform(0.2, 0.6, n))


def test_where_ompl_finds_a_witness_ours_never_says_false():
    """Random stands of trunks (0.008 to 0.015 per m^2, denser than the default forest): the one-sided
    cross-check, on stands where OMPL's tree finds a way within the budget."""
    loop = Mission(waypoints_m=((150.0, 40.0, 10.0), (150.0, -40.0, 10.0)), start_m=(0.0, 0.0, 10.0),
                   start_heading_deg=0.0, return_to_origin=False)
    found = 0
    for seed in (1, 3, 6):
        world = _stand(seed)
        other = witness(world, loop, pad_m=40.0, checks_per_leg=40_000, attempts=2, seed=seed)
        if other.found:
            found += 1
            _check_path(world, other)
            assert check(world, loop, pad_m=40.0).feasible != "false"
    assert found >= 1


def test_bad_settings_and_a_missing_ompl_are_one_clear_error(monkeypatch):
    world = CylinderWorld(np.zeros((0, 2)), 1.0)
    with pytest.raises(InputError, match="checks_per_leg must be a positive integer, got 0"):
        witness(world, checks_per_leg=0)
    with pytest.raises(InputError, match="check_m"):
        witness(world, check_m=-1.0)
    monkeypatch.setitem(sys.modules, "ompl", None)
    with pytest.raises(InputError, match=r"needs the 'ompl' package \(pip install 'uasim\[reference\]'\)"):
        witness(world)


def test_an_open_field_witness_runs_straight_to_the_disc():
    world = CylinderWorld(np.zeros((0, 2)), 1.0)
    other = witness(world, checks_per_leg=100_000)
    _check_path(world, other)
    # At least the distance to the acceptance circle; at most a turn at the end toward any heading.
    assert 190.0 - 1e-6 <= other.path_length_m <= 190.0 + math.pi * R_TURN
