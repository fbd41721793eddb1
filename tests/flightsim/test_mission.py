"""Missions: TOML files, the lawnmower survey, routes, bounds checks and the default loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uasim.flightsim.mission import Mission, default_mission, lawnmower, list_missions, load_mission
from uasim.errors import InputError


def write(tmp_path, text, name="m.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_waypoint_file_and_route(tmp_path):
    path = write(tmp_path, "waypoints = [[0, 0, 10], [100, 0, 12], [100, 100, 12]]\nairspeed_mps = 16\n")
    m = load_mission(path)
    assert m.name == "m" and m.airspeed_mps == 16.0 and m.return_to_origin
    assert m.origin_m == (0.0, 0.0, 10.0)
    np.testing.assert_array_equal(m.route_m(), [[100, 0, 12], [100, 100, 12], [0, 0, 10]])
    assert m.waypoints_total == 3
    assert m.route_length_m() == pytest.approx(math.hypot(100, 2) + 100.0 + math.sqrt(100**2 + 100**2 + 2**2), abs=1e-9)
    assert m.start_heading_rad() == pytest.approx(0.0)


def test_explicit_start_flies_every_waypoint_and_returns_to_it():
    m = Mission(waypoints_m=[(10, 0, 5)], start_m=(0, -10, 5), start_heading_deg=90)
    np.testing.assert_array_equal(m.route_m(), [[10, 0, 5], [0, -10, 5]])
    assert m.start_heading_rad() == pytest.approx(math.pi / 2)
    no_return = Mission(waypoints_m=[(10, 0, 5)], start_m=(0, -10, 5), return_to_origin=False)
    np.testing.assert_array_equal(no_return.route_m(), [[10, 0, 5]])


def test_shipped_missions_load_and_default_is_the_square_flown_from_the_origin():
    assert {"default", "survey"} <= set(list_missions())
    shipped = load_mission("default")
    built = default_mission()
    # The same 200 m square as default_mission(), entered from the origin at its south-east corner.
    assert sorted(shipped.waypoints_m) == sorted(built.waypoints_m)
    assert shipped.start_m == (0.0, 0.0, 10.0) and shipped.start_heading_deg == -45.0
    assert shipped.route_m()[0].tolist() == [100.0, -100.0, 10.0] and shipped.route_m()[-1].tolist() == [0, 0, 10]
    assert shipped.return_to_origin and shipped.acceptance_radius_m == built.acceptance_radius_m
    survey = load_mission("survey")
    assert len(survey.waypoints_m) == 6  # 200 m wide at 80 m spacing: 3 lines of 2 end points


def test_default_mission_fits_inside_small_bounds_and_is_a_closed_square():
    m = default_mission((0, 0, 220, 500), margin_m=30)
    wp = np.array(m.waypoints_m)
    side = 220 - 60
    np.testing.assert_allclose(np.ptp(wp[:, 0]), side)
    np.testing.assert_allclose(np.ptp(wp[:, 1]), side)
    np.testing.assert_allclose(wp[:, :2].mean(axis=0), [110, 250])
    m.check_inside((0, 0, 220, 500))
    np.testing.assert_array_equal(m.route_m()[-1], wp[0])
    with pytest.raises(InputError, match="too small for a default mission"):
        default_mission((0, 0, 50, 50), margin_m=30)


def test_lawnmower_closed_form_heading_zero():
    wp = lawnmower((0, 0, 400, 300), spacing_m=100, altitude_m=12)
    # 300 m across at 100 m spacing: lines at y = 50, 150, 250, alternating direction.
    expected = [[0, 50], [400, 50], [400, 150], [0, 150], [0, 250], [400, 250]]
    np.testing.assert_allclose(wp[:, :2], expected, atol=1e-9)
    np.testing.assert_allclose(wp[:, 2], 12.0)


@pytest.mark.parametrize("heading_deg", [90.0, 30.0, -65.0])
def test_lawnmower_rotated_lines_are_parallel_spaced_and_inside(heading_deg):
    rect = (-100.0, -50.0, 200.0, 150.0)
    spacing = 40.0
    wp = lawnmower(rect, spacing_m=spacing, altitude_m=10, heading_deg=heading_deg)
    h = math.radians(heading_deg)
    u = np.array([math.cos(h), math.sin(h)])
    n = np.array([-math.sin(h), math.cos(h)])
    starts, ends = wp[0::2, :2], wp[1::2, :2]
    seg = ends - starts
    # Each line runs along +-u, and consecutive lines alternate direction.
    cross = seg[:, 0] * u[1] - seg[:, 1] * u[0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-6)
    signs = np.sign(seg @ u)
    assert np.all(signs[::2] > 0) and np.all(signs[1::2] < 0)
    # Lines are spacing apart across, and every end point lies on the rectangle's boundary.
    offsets = starts @ n
    np.testing.assert_allclose(np.diff(offsets), spacing, atol=1e-6)
    x, y = wp[:, 0], wp[:, 1]
    assert np.all((x >= rect[0]) & (x <= rect[2]) & (y >= rect[1]) & (y <= rect[3]))
    on_edge = np.isclose(x, rect[0]) | np.isclose(x, rect[2]) | np.isclose(y, rect[1]) | np.isclose(y, rect[3])
    assert on_edge.all()
    # The lines cover the rectangle: the outer lines are within half a spacing of its extreme corners.
    corners = np.array([[rect[0], rect[1]], [rect[2], rect[1]], [rect[2], rect[3]], [rect[0], rect[3]]]) @ n
    assert offsets.min() - corners.min() <= spacing / 2 + 1e-9
    assert corners.max() - offsets.max() <= spacing / 2 + 1e-9


def test_survey_file(tmp_path):
    path = write(tmp_path, "return_to_origin = false\n[survey]\nrectangle_m = [0, 0, 400, 300]\nspacing_m = 100\naltitude_m = 12\n")
    m = load_mission(path)
    assert not m.return_to_origin
    assert m.origin_m == (0.0, 50.0, 12.0)
    assert m.waypoints_total == 5


@pytest.mark.parametrize(
    "text, match",
    [
        ("waypoints = [[0, 0, 10], [1, 0, 10]]\nairspeed = 3\n", r"unknown key 'airspeed' in .*m\.toml; allowed keys: .*airspeed_mps"),
        ("waypoints = [[0, 0, 10], [1, 0, 10]]\n[survey]\nrectangle_m = [0,0,1,1]\nspacing_m = 1\naltitude_m = 1\n", "either 'waypoints' or a \\[survey\\] table, not both"),
        ("airspeed_mps = 12\n", "either 'waypoints' or a \\[survey\\] table, not neither"),
        ("[survey]\nrectangle_m = [0, 0, 10, 10]\nspacing_m = 5\naltitude_m = 5\nheading = 3\n", r"unknown key 'heading' in .*\[survey\]"),
        ("[survey]\nrectangle_m = [0, 0, 10, 10]\nspacing_m = -5\naltitude_m = 5\n", r"spacing_m must be > 0, got -5"),
        ("[survey]\nrectangle_m = [10, 0, 0, 10]\nspacing_m = 5\naltitude_m = 5\n", "xmin < xmax and ymin < ymax"),
        ("[survey]\nrectangle_m = [0, 0, 10000, 10]\nspacing_m = 0.0001\naltitude_m = 5\n", "at most 10000 are allowed"),
        ("waypoints = [[0, 0], [1, 0]]\n", r"waypoints_m must be a non-empty list of \[x_m, y_m, z_m\] points"),
        ("waypoints = [[0, 0, 10]]\n", "needs at least 2 waypoints"),
        ("waypoints = [[0, 0, 10], [1, 0, 10]]\nacceptance_radius_m = 0\n", r"acceptance_radius_m must be > 0, got 0"),
        ("waypoints = [[0, 0, 10], [1, 0, 10]]\nairspeed_mps = 'fast'\n", r"airspeed_mps must be a number, got 'fast'"),
        ("waypoints = [[0, 0, 10], [1, 0, 10]]\nreturn_to_origin = 1\n", r"return_to_origin must be bool, got 1"),
        ("waypoints = [[0, 0, 10], [1, 0, 10]]\nstart_m = [0, 0]\n", r"start_m must be a finite \[x_m, y_m, z_m\] point"),
        ("waypoints = [[0, 0, 10], [1, 0, 10]]\nmax_duration_s = -3\n", r"max_duration_s must be > 0, got -3"),
        ("waypoints = [[0, 0, 10], [1, 0, 10]\n", "is not valid TOML"),
    ],
)
def test_bad_mission_files_name_the_problem(tmp_path, text, match):
    with pytest.raises(InputError, match=match):
        load_mission(write(tmp_path, text))


def test_missing_and_unknown_missions():
    with pytest.raises(InputError, match=r"unknown mission 'nope'; give a \.toml file or one of: default"):
        load_mission("nope")
    with pytest.raises(InputError, match=r"file '.*missing\.toml' does not exist"):
        load_mission("/no/such/missing.toml")


def test_waypoint_outside_bounds_is_named():
    m = Mission(waypoints_m=[(0, 0, 5), (100, 10, 5), (1200.0, 10.0, 5.0)])
    m.check_inside((-2000, -500, 2000, 500))
    with pytest.raises(
        InputError,
        match=r"waypoint 3 \(1200\.0, 10\.0, 5\.0\) is outside the scene bounds \[-500, -500, 500, 500\]",
    ):
        m.check_inside((-500, -500, 500, 500))


def test_bounds_check_accepts_3d_bounds_and_checks_the_start():
    m = Mission(waypoints_m=[(0, 0, 5)], start_m=(-600.0, 0.0, 5.0))
    with pytest.raises(InputError, match=r"start_m \(-600\.0, 0\.0, 5\.0\) is outside the scene bounds"):
        m.check_inside((-500, -500, -10, 500, 500, 40))
    with pytest.raises(InputError, match="bounds_m must be"):
        m.check_inside((0, 0, 1))


def test_path_points_follow_the_legs_at_most_spacing_apart():
    from uasim.pipeline import default_fly_mission

    mission = default_fly_mission()
    pts = mission.path_points_m(8.0)
    corners = np.vstack([np.asarray(mission.origin_m)[None], mission.route_m()])
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert steps.max() <= 8.0 + 1e-9 and steps.min() > 0
    # every corner is a point, in order, and the path length is the legs' length
    index = [int(np.flatnonzero(np.all(np.isclose(pts, c), axis=1))[0]) for c in corners[:-1]]
    assert index == sorted(index) and np.allclose(pts[-1], corners[-1])
    assert steps.sum() == pytest.approx(mission.route_length_m())
    with pytest.raises(InputError, match=r"spacing_m must be > 0, got 0"):
        mission.path_points_m(0.0)
