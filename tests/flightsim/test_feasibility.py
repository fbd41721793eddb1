"""The feasibility reference against cases whose answer is known: walls, gaps, open fields, Dubins bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uasim.flightsim.atmosphere import G0_MPS2
from uasim.flightsim.feasibility import FeasibilityConfig, check_feasibility
from uasim.flightsim.mission import Mission
from uasim.flightsim.worlds import CylinderWorld
from uasim.errors import InputError

V = 15.0
BANK = math.radians(45.0)
R_TURN = V**2 / (G0_MPS2 * math.tan(BANK))  # 22.9 m
R_COL = 1.05
STRAIGHT = Mission(waypoints_m=((200.0, 0.0, 10.0),), start_m=(0.0, 0.0, 10.0), start_heading_deg=0.0,
                   return_to_origin=False)


def wall(gap_centre_m=None, gap_m=0.0, x_m=100.0, spacing_m=1.5, radius_m=0.5):
    """A row of trunks across the route at x = x_m, from y = -200 to 200, with an optional gap."""
    y = np.arange(-200.0, 200.0 + 1e-9, spacing_m)
    if gap_centre_m is not None:
        # Exactly gap_m between the trunk surfaces either side.
        edge = 0.5 * gap_m + radius_m
        y = y[np.abs(y - gap_centre_m) >= edge + spacing_m]
        y = np.concatenate([y, [gap_centre_m - edge, gap_centre_m + edge]])
    return CylinderWorld(np.column_stack([np.full(y.size, x_m), y]), radius_m)


def check(world, mission=STRAIGHT, **cfg):
    return check_feasibility(world, mission, airspeed_mps=V, max_bank_rad=BANK, collision_radius_m=R_COL,
                             config=FeasibilityConfig(**cfg))


def test_a_closed_wall_is_infeasible():
    r = check(wall(), pad_m=60.0)  # a smaller search region: every state in it is expanded
    assert r.feasible == "false" and r.path_m.shape == (0, 3) and math.isnan(r.path_length_m)


def test_a_gap_narrower_than_the_clearance_is_infeasible_and_a_wide_one_feasible():
    need = 2 * (R_COL + 1.0)  # the collision radius plus the margin, on both sides
    assert check(wall(gap_centre_m=0.0, gap_m=need - 0.5), pad_m=60.0).feasible == "false"
    r = check(wall(gap_centre_m=60.0, gap_m=2 * R_TURN + 4.0))
    assert r.feasible == "true"
    # The path goes through the gap: where it crosses the wall it is inside the gap.
    k = int(np.argmin(np.abs(r.path_m[:, 0] - 100.0)))
    assert abs(r.path_m[k, 1] - 60.0) < R_TURN + 2.0
    assert np.all(r.path_m[:, 2] == 10.0)


def test_open_field_path_is_the_straight_line_to_the_acceptance_circle():
    r = check(CylinderWorld(np.zeros((0, 2)), 1.0))
    assert r.feasible == "true"
    assert 190.0 <= r.path_length_m <= 190.0 + 3.0  # 200 m less the 10 m acceptance radius, in 3 m steps
    assert r.path_time_s == pytest.approx(r.path_length_m / V)


def test_path_never_turns_tighter_than_the_bank_limit_and_respects_the_dubins_bound():
    behind = Mission(waypoints_m=((-200.0, 0.0, 10.0),), start_m=(0.0, 0.0, 10.0), start_heading_deg=0.0,
                     return_to_origin=False)
    r = check(CylinderWorld(np.zeros((0, 2)), 1.0), behind)
    assert r.feasible == "true"
    p = r.path_m[:, :2]
    heading = np.unwrap(np.arctan2(np.diff(p[:, 1]), np.diff(p[:, 0])))
    # Successive chords of arcs of curvature <= 1/R, 3 m of arc each, turn by at most 3 m / R.
    turn = np.abs(np.diff(heading))
    assert turn.max() > 0.9 * 3.0 / R_TURN and np.all(turn <= 3.0 / R_TURN * (1 + 1e-9))
    # Lower bound: the straight distance to the circle; upper bound: a half turn, then straight.
    assert 190.0 <= r.path_length_m <= math.pi * R_TURN + math.hypot(200.0, 2 * R_TURN) - 10.0 + 3.0


def test_search_budget_runs_out_as_unknown_and_configs_are_checked():
    assert check(wall(gap_centre_m=60.0, gap_m=60.0), max_expansions=10).feasible == "unknown"
    with pytest.raises(InputError, match="curvatures"):
        FeasibilityConfig(curvatures=(2.0,))
    with pytest.raises(InputError, match="heading_bins"):
        FeasibilityConfig(heading_bins=2)
    with pytest.raises(InputError, match="ClearanceQuery"):
        check_feasibility(object(), STRAIGHT, airspeed_mps=V, max_bank_rad=BANK, collision_radius_m=R_COL)


def test_the_same_world_gives_the_same_answer():
    a, b = check(wall(gap_centre_m=60.0, gap_m=60.0)), check(wall(gap_centre_m=60.0, gap_m=60.0))
    assert a.feasible == b.feasible == "true" and np.array_equal(a.path_m, b.path_m)
