"""The oracle sensor: the true geometry within range written into the map, from clearance queries only."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uasim.flightsim.mapping import OccupancyGrid
from uasim.flightsim.oracle import OracleConfig, OracleSensor
from uasim.flightsim.worlds import CylinderWorld
from uasim.errors import InputError
from uasim.frames import world_from_body

RNG = np.random.default_rng(3)
CENTERS = RNG.uniform(-90, 90, size=(60, 2))
RADII = RNG.uniform(0.1, 1.5, size=60)


def _observe(config=OracleConfig(), world=None, z=10.0):
    world = world or CylinderWorld(CENTERS, RADII, height_m=30.0)
    grid = OccupancyGrid((-120, -120, 120, 120), 0.5)
    oracle = OracleSensor(world, config)
    oracle.observe(grid, world_from_body(0.0, 0.0, z, 0.3, 0.0, 0.0), 0.0)
    return grid, oracle


def test_every_cell_touching_a_trunk_within_range_is_occupied_and_no_far_cell_is():
    grid, oracle = _observe()
    ix, iy = np.meshgrid(np.arange(grid.nx), np.arange(grid.ny))
    centre = grid.cell_centers_m(ix.ravel(), iy.ravel())
    # Distance from each cell (a 0.5 m square) to the nearest cylinder wall, in plan.
    d_axis = np.min(np.hypot(centre[:, None, 0] - CENTERS[None, :, 0], centre[:, None, 1] - CENTERS[None, :, 1])
                    - RADII[None, :], axis=1)
    occupied = (grid.log_odds > grid.l_occupied).ravel()
    known = (grid.log_odds != 0).ravel()
    dist_v = np.hypot(centre[:, 0], centre[:, 1])
    # Everything within range is resolved, nothing beyond range plus a coarse box's diagonal.
    assert known[dist_v <= 60.0].all()
    assert not known[dist_v > 60.0 + 8.0 * math.sqrt(2.0) + 0.5].any()
    # Never missed: a cell whose centre lies inside a trunk or within 0.25 m of its wall is occupied (the
    # analytic world's clearance is zero inside a cylinder; a mesh scene's unsigned distance can leave
    # a cell deep inside a thick trunk free, ringed by occupied cells that no path crosses)...
    crossed = (d_axis <= 0.25) & (dist_v <= 60.0)
    assert crossed.sum() > 50 and occupied[crossed].all()
    # ...and a marked cell has a wall within the smallest box's half diagonal (0.43 m) of its centre.
    limit = math.sqrt(2 * 0.25**2 + 0.25**2)
    assert np.all(d_axis[occupied] <= limit + 1e-9)
    assert oracle.cells_resolved > 0 and oracle.queries < 40 * oracle.cells_resolved / 64


def test_the_band_limits_what_counts_and_later_scans_only_add_new_cells():
    low = CylinderWorld(CENTERS, RADII, height_m=7.0)  # tops 3 m below the flight level, outside the 2 m band
    grid, oracle = _observe(world=low)
    assert not (grid.log_odds > grid.l_occupied).any()
    grid, oracle = _observe(world=CylinderWorld(CENTERS, RADII, height_m=9.0))  # tops 1 m below: inside
    assert (grid.log_odds > grid.l_occupied).any()
    before = oracle.queries
    oracle.observe(grid, world_from_body(0.0, 0.0, 9.0, 0.0, 0.0, 0.0), 0.2)
    assert oracle.queries == before  # the same place again: nothing new to resolve


def test_oracle_is_free_of_size_weight_and_power_and_validates():
    c = OracleConfig()
    assert (c.mass_kg, c.power_w, c.range_max_m) == (0.0, 0.0, 60.0)
    with pytest.raises(InputError, match="mass_kg of the oracle sensor is zero"):
        OracleConfig(mass_kg=0.1)
    with pytest.raises(InputError, match="range_max_m"):
        OracleConfig(range_max_m=0.0)
    with pytest.raises(InputError, match="ClearanceQuery"):
        OracleSensor(object())


def test_the_oracle_preset_loads_by_name():
    from uasim.pipeline import resolve_sensor

    cfg = resolve_sensor("oracle")
    assert isinstance(cfg, OracleConfig) and cfg.name == "oracle" and cfg.rate_hz == 5.0
