"""The log-odds occupancy grid: free along beams, occupied at hits, clamping, clipping, statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uasim.flightsim.mapping import OccupancyGrid, tree_detection_stats
from uasim.flightsim.protocols import RangeScan
from uasim.flightsim.worlds import AnalyticLidar2D, CylinderWorld
from uasim.errors import InputError
from uasim.frames import world_from_body

L_OCC = math.log(0.7 / 0.3)
L_FREE = math.log(0.4 / 0.6)


def scan(origin, endpoints, hit):
    return RangeScan(origin_w=np.asarray(origin, float), endpoints_w=np.asarray(endpoints, float), hit=np.asarray(hit))


def test_single_beam_marks_cells_free_up_to_the_hit_cell_which_is_occupied():
    grid = OccupancyGrid((0, 0, 20, 10), 0.5)
    grid.update(scan((1.1, 2.3, 5.0), [(8.7, 2.3, 5.0)], [True]))
    lo = grid.log_odds
    expected = np.zeros_like(lo)
    expected[4, 2:17] = L_FREE  # cells x = 1.0 .. 8.5 on row y = 2.0 .. 2.5
    expected[4, 17] = L_OCC  # the cell holding x = 8.7
    np.testing.assert_allclose(lo, expected, atol=1e-6)
    assert grid.occupied([(8.7, 2.3), (8.9, 2.4), (5.0, 2.3), (50.0, 2.3), (8.7, -1.0)]).tolist() == [
        True, True, False, False, False,
    ]


def test_a_miss_is_free_all_the_way_and_nothing_is_occupied():
    grid = OccupancyGrid((0, 0, 20, 10), 0.5)
    grid.update(scan((1.1, 2.3, 5.0), [(1.1, 9.2, 5.0)], [False]))
    lo = grid.log_odds
    np.testing.assert_allclose(lo[4:19, 2], L_FREE, atol=1e-6)  # y = 2.0 .. 9.5, the end cell included
    assert np.count_nonzero(lo) == 15
    assert grid.statistics()["cells_occupied"] == 0


def exact_cells(origin_xy, end_xy, res):
    """Every cell a segment passes through, exactly: the cells around the midpoints between its
    successive crossings of grid lines (a reference independent of the grid's sampler)."""
    o, e = np.asarray(origin_xy, float), np.asarray(end_xy, float)
    d = e - o
    ts = [0.0, 1.0]
    for axis in range(2):
        if d[axis] != 0.0:
            lines = np.arange(math.floor(min(o[axis], e[axis]) / res), math.ceil(max(o[axis], e[axis]) / res) + 1) * res
            t = (lines - o[axis]) / d[axis]
            ts.extend(t[(t > 0.0) & (t < 1.0)].tolist())
    ts = np.unique(ts)
    mids = 0.5 * (ts[:-1] + ts[1:])
    cells = np.floor((o + mids[:, None] * d) / res).astype(int)
    return set(map(tuple, cells.tolist()))


@pytest.mark.parametrize("fraction", [1.0, 0.5])
def test_diagonal_beam_cells_lie_on_the_exact_traversal_without_gaps(fraction):
    res = 0.5
    grid = OccupancyGrid((0, 0, 40, 40), res, free_step_fraction=fraction)
    o, e = (3.3, 4.1), (31.7, 19.45)
    grid.update(scan((*o, 1.0), [(*e, 1.0)], [False]))
    iy, ix = np.nonzero(grid.log_odds)
    marked = set(zip(ix.tolist(), iy.tolist()))
    reference = exact_cells(o, e, res)
    assert marked <= reference
    # One marked cell in every column between the end points: the 8-connected line of Bresenham.
    columns = set(range(int(o[0] / res), int(e[0] / res) + 1))
    assert set(ix.tolist()) == columns
    # ... and, stepping half a column, also some of the cells the line clips between rows.
    assert len(marked) >= (len(columns) if fraction == 1.0 else len(columns) + 10)


def test_log_odds_are_clamped():
    grid = OccupancyGrid((0, 0, 20, 10), 0.5, l_min=-2.0, l_max=3.5)
    s = scan((1.1, 2.3, 5.0), [(8.7, 2.3, 5.0)], [True])
    for _ in range(40):
        grid.update(s)
    lo = grid.log_odds
    assert lo[4, 17] == pytest.approx(3.5)
    np.testing.assert_allclose(lo[4, 2:17], -2.0)
    p = grid.probability()
    assert p[4, 17] == pytest.approx(1 / (1 + math.exp(-3.5)), rel=1e-6)
    assert p[0, 0] == pytest.approx(0.5)


def test_each_cell_changes_once_per_scan_and_hits_survive_other_beams():
    grid = OccupancyGrid((0, 0, 20, 10), 0.5)
    # Two beams through the same cells; a third beam crosses the first beam's hit cell and goes on.
    s = scan(
        (1.1, 2.3, 5.0),
        [(8.7, 2.3, 5.0), (8.7, 2.31, 5.0), (12.0, 2.3, 5.0)],
        [True, True, False],
    )
    grid.update(s)
    lo = grid.log_odds
    assert lo[4, 5] == pytest.approx(L_FREE)  # once, not twice
    assert lo[4, 17] == pytest.approx(L_OCC)  # the hit outranks the beam passing through it
    assert lo[4, 20] == pytest.approx(L_FREE)


def test_beams_leaving_the_grid_are_clipped_without_wrapping_rows():
    grid = OccupancyGrid((0, 0, 10, 10), 0.5)
    grid.update(scan((8.0, 5.2, 1.0), [(40.0, 5.2, 1.0), (8.0, -30.0, 1.0), (-20.0, 5.2, 1.0)], [False] * 3))
    lo = grid.log_odds
    np.testing.assert_allclose(lo[10, :], L_FREE, atol=1e-6)  # the whole row y = 5.0 .. 5.5, both ways
    np.testing.assert_allclose(lo[:11, 16], L_FREE, atol=1e-6)  # x = 8.0 .. 8.5 down to the edge
    assert np.count_nonzero(lo) == 20 + 10  # nothing wrapped onto other rows
    # A scan from outside the grid enters it; one that never crosses it changes nothing.
    outside = OccupancyGrid((0, 0, 10, 10), 0.5)
    outside.update(scan((-5.0, 5.2, 1.0), [(2.2, 5.2, 1.0), (-5.0, 40.0, 1.0)], [True, False]))
    np.testing.assert_allclose(outside.log_odds[10, :4], L_FREE, atol=1e-6)
    assert outside.log_odds[10, 4] == pytest.approx(L_OCC)
    assert np.count_nonzero(outside.log_odds) == 5


def test_hits_outside_the_flight_band_are_not_obstacles():
    grid = OccupancyGrid((0, 0, 40, 10), 0.5, obstacle_band_m=5.0)
    # From 10 m up, a beam tilted down to the ground 14 m away: it leaves the band 7 m out.
    grid.update(scan((1.1, 2.3, 10.0), [(15.1, 2.3, 0.0)], [True]))
    lo = grid.log_odds
    assert grid.statistics()["cells_occupied"] == 0
    free_x = (np.nonzero(lo[4])[0] + 0.5) * 0.5
    assert free_x.min() == pytest.approx(1.25) and free_x.max() == pytest.approx(8.25)  # 1.1 .. 8.1 m


def test_occupied_centers_near_matches_a_full_scan_of_the_grid():
    rng = np.random.default_rng(5)
    grid = OccupancyGrid((-50, -50, 50, 50), 0.5)
    hits = rng.uniform(-45, 45, (300, 2))
    grid.update(scan((0.0, 0.0, 5.0), np.column_stack([hits, np.full(300, 5.0)]), np.ones(300, bool)))
    near = grid.occupied_centers_near(10.0, -5.0, 20.0)
    all_occ = grid.occupied_centers()
    inside = (np.abs(all_occ[:, 0] - 10.0) <= 20.0 + 0.25) & (np.abs(all_occ[:, 1] + 5.0) <= 20.0 + 0.25)
    assert sorted(map(tuple, near.round(6))) == sorted(map(tuple, all_occ[inside].round(6)))
    assert near.shape[0] > 10
    assert grid.occupied(near).all()


def test_lidar_scan_map_against_a_per_beam_reference():
    world = CylinderWorld([[12.0, 3.0], [-8.0, -9.0], [5.0, -15.0]], [1.0, 2.0, 0.5])
    lidar = AnalyticLidar2D(world, horizontal_resolution_deg=4.0, range_max_m=25.0)
    grid = OccupancyGrid((-40, -40, 40, 40), 0.5)
    s = lidar.sense(world_from_body(0.3, 0.7, 5.0, 0.4), 0.0, np.random.default_rng(0))
    grid.update(s)
    hit_cells = set(map(tuple, np.floor((s.hits_w[:, :2] + 40.0) / 0.5).astype(int).tolist()))
    free_ref = set()
    for end in s.endpoints_w:
        free_ref |= exact_cells(s.origin_w[:2] + 40.0, end[:2] + 40.0, 0.5)
    iy, ix = np.nonzero(grid.log_odds > 0)
    assert set(zip(ix.tolist(), iy.tolist())) == hit_cells
    iy, ix = np.nonzero(grid.log_odds < 0)
    free = set(zip(ix.tolist(), iy.tolist()))
    assert free <= free_ref - hit_cells
    assert len(free) >= 0.75 * len(free_ref - hit_cells)


def test_statistics_and_lazy_allocation():
    grid = OccupancyGrid((0, 0, 1000, 1000), 0.5)
    assert grid.shape == (2000, 2000)
    assert grid.statistics()["cells_observed"] == 0 and grid._log is None
    assert not grid.occupied([(1.0, 1.0)])[0]
    grid.update(scan((1.1, 2.3, 5.0), [(8.7, 2.3, 5.0)], [True]))
    stats = grid.statistics()
    assert (stats["cells_free"], stats["cells_occupied"], stats["scans"], stats["beams"]) == (15, 1, 1, 1)
    assert stats["observed_area_m2"] == pytest.approx(16 * 0.25)


def test_tree_detection_statistic():
    grid = OccupancyGrid((0, 0, 100, 100), 0.5)
    grid.update(scan((10.0, 10.0, 5.0), [(29.2, 10.1, 5.0)], [True]))  # a hit on the first tree's wall
    trees = [(30.0, 10.0), (10.0, 40.0), (90.0, 90.0)]
    stats = tree_detection_stats(grid, trees, [0.8, 0.5, 0.5], [(10.0, 10.0), (12.0, 10.0)], range_m=35.0)
    assert stats == {"trees_in_range": 2, "trees_detected": 1, "detected_fraction": 0.5}
    none = tree_detection_stats(grid, np.zeros((0, 2)), [], [(0.0, 0.0)], range_m=10.0)
    assert none["trees_in_range"] == 0 and math.isnan(none["detected_fraction"])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"bounds_m": (0, 0, -1, 1)}, r"bounds_m must be \(xmin, ymin, xmax, ymax\) with min < max"),
        ({"resolution_m": 0}, r"resolution_m must be > 0, got 0"),
        ({"bounds_m": (0, 0, 1e5, 1e5)}, r"at most 25000000 are allowed \(use a coarser resolution_m\)"),
        ({"l_free": 0.3}, r"l_free must be < 0, got 0.3"),
        ({"l_min": 1.0}, r"need l_min < 0 < l_max"),
        ({"free_step_fraction": 2.0}, r"free_step_fraction must satisfy 0 < free_step_fraction <= 1, got 2.0"),
        ({"obstacle_band_m": -1}, r"obstacle_band_m must be > 0, got -1"),
    ],
)
def test_bad_grid_settings(kwargs, match):
    args = {"bounds_m": (0, 0, 10, 10), **kwargs}
    with pytest.raises(InputError, match=match):
        OccupancyGrid(**args)


def test_many_beam_scans_merge_rings_sharing_an_azimuth(monkeypatch):
    import uasim.flightsim.mapping as mapping

    # A VLP-16-like scan: 16 rings from -15 to +15 deg, 0.4 deg apart in azimuth, random returns.
    rng = np.random.default_rng(0)
    az, el = np.meshgrid(np.radians(np.arange(0.0, 360.0, 0.4)), np.radians(np.linspace(-15, 15, 16)))
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    r = rng.uniform(3.0, 30.0, d.shape[0])
    o = np.array([0.3, 0.7, 10.0])
    s = scan(o, o + d * r[:, None], r < 28.0)
    merged = OccupancyGrid((-40, -40, 40, 40), 0.5)
    merged.update(s)
    monkeypatch.setattr(mapping, "_MERGE_BEAMS_ABOVE", 10**9)
    per_beam = OccupancyGrid((-40, -40, 40, 40), 0.5)
    per_beam.update(s)
    np.testing.assert_array_equal(merged.log_odds > 0, per_beam.log_odds > 0)  # hits never merge
    differ = np.count_nonzero(merged.log_odds != per_beam.log_odds)
    assert differ <= 0.01 * np.count_nonzero(per_beam.log_odds)
    assert np.count_nonzero(per_beam.log_odds < 0) > 500


def random_scans(rng, n_scans, half_m=45.0, max_beams=300, tilt=True):
    """Scans from random poses in and around a grid of half side ~40 m: level and tilted beams, hits and
    misses, some beams leaving the grid, some origins outside it."""
    out = []
    for _ in range(n_scans):
        o = np.array([rng.uniform(-half_m, half_m), rng.uniform(-half_m, half_m), rng.uniform(0.0, 12.0)])
        n = int(rng.integers(1, max_beams))
        az = rng.uniform(-np.pi, np.pi, n)
        el = rng.normal(0.0, 0.3, n) if tilt and rng.random() < 0.5 else np.zeros(n)
        d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
        r = rng.uniform(0.1, 30.0, n)
        out.append(scan(o, o + d * r[:, None], rng.random(n) < 0.6))
    return out


def assert_same_maps(a, b):
    assert np.array_equal(a._log, b._log)  # float32 log odds, bit for bit
    assert np.array_equal(a._blocks, b._blocks)
    assert a.statistics() == b.statistics()


@pytest.mark.parametrize("fraction", [1.0, 0.5, 0.37])
def test_compiled_update_matches_the_numpy_reference_bit_for_bit(fraction):
    rng = np.random.default_rng(11)
    kernel = OccupancyGrid((-40, -40, 40, 40), 0.5, free_step_fraction=fraction)
    reference = OccupancyGrid((-40, -40, 40, 40), 0.5, free_step_fraction=fraction)
    # 300 scans: more than the 255 marks of the per-scan stamps, so their reset is exercised too.
    for s in random_scans(rng, 300):
        kernel.update(s)
        reference._update_reference(s)
    assert_same_maps(kernel, reference)
    stats = kernel.statistics()  # not a trivial map: hits landed, most of the grid was cleared
    assert stats["obstacle_hits"] > 10_000 and stats["cells_occupied"] > 5 and stats["cells_free"] > 10_000


def test_compiled_update_matches_the_reference_for_edge_beams_and_merged_3d_scans():
    # Axis-aligned beams from outside the grid, a zero-length beam and one that never meets the grid.
    o = np.array([-50.0, 3.3, 5.0])
    ends = [(10.0, 3.3, 5.0), (-50.0, 40.0, 5.0), (-50.0, 3.3, 5.0), (30.0, -60.0, 5.0)]
    edge = scan(o, ends, [True, False, True, False])
    # VLP-16-like scans (over 1024 beams: the merged-azimuth path), some reaching past the grid.
    rng = np.random.default_rng(2)
    az, el = np.meshgrid(np.radians(np.arange(0.0, 360.0, 0.4)), np.radians(np.linspace(-15, 15, 16)))
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    many = []
    for _ in range(4):
        r = rng.uniform(3.0, 60.0, d.shape[0])
        origin = np.array([rng.uniform(-30, 30), rng.uniform(-30, 30), 10.0])
        many.append(scan(origin, origin + d * r[:, None], r < 50.0))
    for bounds in ((-40, -40, 40, 40), (-100, -100, 100, 100)):
        kernel, reference = OccupancyGrid(bounds, 0.5), OccupancyGrid(bounds, 0.5)
        for s in [edge, *many]:
            kernel.update(s)
            reference._update_reference(s)
        assert_same_maps(kernel, reference)


@pytest.mark.parametrize("l_occupied", [0.0, 0.1, -1.0])
def test_compiled_occupied_centers_near_matches_the_reference(l_occupied):
    rng = np.random.default_rng(4)
    grid = OccupancyGrid((-40, -40, 40, 40), 0.5, l_occupied=l_occupied)
    for s in random_scans(rng, 40):
        grid.update(s)
        for _ in range(3):
            x, y, r = rng.uniform(-60, 60), rng.uniform(-60, 60), rng.uniform(0.0, 50.0)
            a = grid.occupied_centers_near(x, y, r)
            b = grid._occupied_centers_near_reference(x, y, r)
            assert a.shape == b.shape and np.array_equal(a, b)  # same rows, same order
    assert grid.occupied_centers_near(0.0, 0.0, 60.0).shape[0] > 50
