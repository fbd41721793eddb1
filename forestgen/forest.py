"""Forest generation: config -> tree table + terrain, a pure function of the config (seed included)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uasim.config import check_choice, check_positive, check_range, check_seed, from_mapping, load_toml
from uasim.errors import InputError
from uasim.memory import check_fits
from uasim.progress import Phase, no_phase

__all__ = ["DENSITY_RANGE_PER_M2", "Forest", "ForestConfig", "TreeTable", "forest_config_from_file", "generate_forest"]

_PROCESSES = ("cells", "poisson", "thomas", "matern-hardcore")
_UNDERSTORY_FIELDS = {"shrub": "shrub_density_per_m2", "log": "log_density_per_m2", "rock": "rock_density_per_m2"}
# Densities a forest may have, trees/m^2: from a tree per 10 ha to a tree per square metre.
DENSITY_RANGE_PER_M2 = (1e-5, 1.0)
# Memory of generating a forest and writing it, for ForestConfig.check_memory, bytes per tree. Measured
# as the peak RSS growth of generate_forest + write_usd in a fresh process (0.8 and 3.2 million trees of
# the cells process): 315 B/tree more per tree written as .usda text, 200 as .usdc; rounded up.
_FOREST_BYTES_PER_TREE = 350.0


@dataclass(frozen=True)
class ForestConfig:
    """Everything that defines a generated forest. The region is centred on the origin.

    size_m: (width east-west, depth north-south) of the region, metres.
    density_per_m2: mean tree density lambda, trees/m^2, from 1e-5 (a tree per 10 ha) to 1 (a tree per
        square metre); the paper spans 1e-5 to 1e-2, default 1e-3.
    process: point process, one of cells (the paper's), poisson, thomas, matern-hardcore.
    species: tree species, assigned to trees uniformly at random.
    seed: root seed; every random stream of the generator is spawned from it.
    cell_size_m: cell side of the cells process (the paper's 0.5 m).
    children_per_parent, cluster_sigma_m: Thomas process cluster size and spread.
    min_distance_m: Matern hard-core minimum trunk spacing.
    density_map: optional grayscale image path; pixel value / max scales lambda (row 0 = north edge).
    clearing_radius_m: radius of a tree-free disc around the origin (a launch site); 0 for none.
    terrain_relief_m: peak-to-peak ground relief (0 = flat); terrain_feature_m: hill size;
    terrain_resolution_m: ground mesh vertex spacing.
    shrub_density_per_m2, log_density_per_m2, rock_density_per_m2: understory and deadwood, objects/m^2
        (Poisson, :mod:`uasim.forestgen.understory`), 0 to 0.5; 0 (none, the paper's setup) by default.
    """

    size_m: tuple[float, float] = (1000.0, 1000.0)
    density_per_m2: float = 0.001
    process: str = "cells"
    species: tuple[str, ...] = ("conifer",)
    seed: int = 0
    cell_size_m: float = 0.5
    children_per_parent: float = 8.0
    cluster_sigma_m: float = 10.0
    min_distance_m: float = 2.0
    density_map: str | None = None
    clearing_radius_m: float = 0.0
    terrain_relief_m: float = 0.0
    terrain_feature_m: float = 200.0
    terrain_resolution_m: float = 10.0
    shrub_density_per_m2: float = 0.0
    log_density_per_m2: float = 0.0
    rock_density_per_m2: float = 0.0

    def __post_init__(self) -> None:
        from uasim.forestgen.species import get_species

        if len(self.size_m) != 2:
            raise InputError(f"size_m must be two numbers (width, depth), got {self.size_m!r}")
        object.__setattr__(
            self, "size_m", (check_positive("size_m width", self.size_m[0]), check_positive("size_m depth", self.size_m[1]))
        )
        density = check_range("density_per_m2", self.density_per_m2, *DENSITY_RANGE_PER_M2)
        object.__setattr__(self, "density_per_m2", density)
        check_choice("process", self.process, _PROCESSES)
        species = tuple(self.species)
        if not species:
            raise InputError("species must name at least one species")
        for name in species:
            get_species(name)
        object.__setattr__(self, "species", species)
        object.__setattr__(self, "seed", check_seed("seed", self.seed))
        for name in ("cell_size_m", "children_per_parent", "cluster_sigma_m", "min_distance_m",
                     "terrain_feature_m", "terrain_resolution_m"):
            check_positive(name, getattr(self, name))
        check_positive("clearing_radius_m", self.clearing_radius_m, allow_zero=True)
        check_range("terrain_relief_m", self.terrain_relief_m, 0.0, 1000.0)
        for name in _UNDERSTORY_FIELDS.values():
            check_range(name, getattr(self, name), 0.0, 0.5)
        if self.density_map is not None and not Path(self.density_map).is_file():
            raise InputError(f"density_map image {self.density_map!r} does not exist")

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the region, metres."""
        w, d = self.size_m
        return (-w / 2, -d / 2, w / 2, d / 2)

    @property
    def expected_trees(self) -> float:
        """Mean tree count: density_per_m2 x the region's area (before a density map or clearing thins it)."""
        return self.density_per_m2 * self.size_m[0] * self.size_m[1]

    def check_memory(self) -> float:
        """Bytes generating and writing this forest needs (an estimate); InputError if more than available."""
        what = f"a forest of {self.size_m[0]:g} m x {self.size_m[1]:g} m at {self.density_per_m2:g} trees/m^2"
        understory = sum(self.understory_densities_per_m2.values()) * self.size_m[0] * self.size_m[1]
        if understory == 0:
            return check_fits(what, self.expected_trees, "trees", _FOREST_BYTES_PER_TREE, "lower size_m or density_per_m2")
        return check_fits(what, self.expected_trees + understory, "trees and understory objects",
                          _FOREST_BYTES_PER_TREE, "lower size_m, density_per_m2 or the understory densities")

    def process_params(self) -> dict[str, Any]:
        """The parameters of the chosen point process, by the names forestgen.points takes."""
        return {
            "cells": {"cell_size_m": self.cell_size_m},
            "poisson": {},
            "thomas": {"children_per_parent": self.children_per_parent, "cluster_sigma_m": self.cluster_sigma_m},
            "matern-hardcore": {"min_distance_m": self.min_distance_m},
        }[self.process]

    @property
    def understory_densities_per_m2(self) -> dict[str, float]:
        """Understory kind (``uasim.forestgen.understory.KINDS``) -> density, objects/m^2."""
        return {kind: float(getattr(self, name)) for kind, name in _UNDERSTORY_FIELDS.items()}

    def to_dict(self) -> dict[str, Any]:
        """Plain data for the USD customLayerData and JSON (None fields left out, and understory
        densities of 0: a forest without understory has the parameters, and the flight case ids,
        it had before the understory existed)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None or (f.name in _UNDERSTORY_FIELDS.values() and value == 0.0):
                continue
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out


def forest_config_from_file(path: str | Path | None, **overrides: Any) -> ForestConfig:
    """A ForestConfig from an optional TOML file, with ``overrides`` (non-None) winning."""
    data = load_toml(path) if path is not None else {}
    return from_mapping(ForestConfig, data, source=str(path) if path else "forest config", **overrides)


@dataclass(frozen=True)
class TreeTable:
    """One row per tree; all columns are 1-D arrays of equal length. Metres and radians, world frame.

    crown_base_m is the height above the tree base where the crown begins; trunk_radius_m is the trunk
    radius at breast height (1.3 m); crown_radius_m is the crown's largest horizontal radius.
    """

    id: np.ndarray
    species: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    base_z_m: np.ndarray
    height_m: np.ndarray
    crown_radius_m: np.ndarray
    trunk_radius_m: np.ndarray
    crown_base_m: np.ndarray
    yaw_rad: np.ndarray

    COLUMNS = ("id", "species", "x_m", "y_m", "base_z_m", "height_m", "crown_radius_m", "trunk_radius_m",
               "crown_base_m", "yaw_rad")

    def __len__(self) -> int:
        return len(self.id)

    def species_counts(self) -> dict[str, int]:
        names, counts = np.unique(self.species, return_counts=True)
        return {str(n): int(c) for n, c in zip(names, counts)}

    def as_dict(self) -> dict[str, np.ndarray]:
        return {c: getattr(self, c) for c in self.COLUMNS}


@dataclass(frozen=True)
class Forest:
    """A generated forest: its config, the tree table, the terrain and per-tree instancing data."""

    config: ForestConfig
    table: TreeTable
    terrain: Any  # forestgen.terrain.Terrain
    scale_xy: np.ndarray = field(repr=False)  # (N,) prototype scale factors
    scale_z: np.ndarray = field(repr=False)
    understory: Any = None  # forestgen.understory.Understory (empty without understory densities)


def generate_forest(config: ForestConfig, *, phase: Phase | None = None) -> Forest:
    """Generate the forest ``config`` describes; the same config gives the same forest, bit for bit.

    Random streams (positions, species, sizes, yaw, terrain) are spawned from ``SeedSequence(config.seed)``
    so changing, say, the species list does not move the trees. ``phase`` (:mod:`uasim.progress`) is told
    "placing trees" (total 1.0: the fraction of the region walked) and "sizing trees, shaping the terrain".
    """
    from uasim.forestgen.points import generate_positions, thin
    from uasim.forestgen.species import get_species
    from uasim.forestgen.terrain import make_terrain

    config.check_memory()
    # Spawned children depend on their index only: the seventh (understory) leaves the six before it.
    rng_pos, rng_thin, rng_species, rng_size, rng_yaw, rng_terrain, rng_understory = (
        np.random.default_rng(s) for s in np.random.SeedSequence(config.seed).spawn(7)
    )
    phase = phase or no_phase
    bounds = config.bounds_m
    xy = generate_positions(rng_pos, config.process, bounds, config.density_per_m2,
                            progress=phase("placing trees", 1.0), **config.process_params())
    if config.density_map is not None:
        xy = thin(rng_thin, xy, config.density_map, bounds, density_per_m2=config.density_per_m2)
    if config.clearing_radius_m > 0:
        xy = xy[np.hypot(xy[:, 0], xy[:, 1]) >= config.clearing_radius_m]
    n = len(xy)

    phase("sizing trees, shaping the terrain")
    names = np.array(config.species)
    which = rng_species.integers(0, len(names), size=n) if len(names) > 1 else np.zeros(n, np.int64)
    s_xy = np.empty(n)
    s_z = np.empty(n)
    trunk_r = np.empty(n)
    crown_r = np.empty(n)
    crown_base = np.empty(n)
    height = np.empty(n)
    for k, name in enumerate(names):  # one vectorised draw per species, not per tree
        mask = which == k
        sp = get_species(str(name))
        proto = sp.prototype("full")
        a, b = sp.sample_sizes(rng_size, int(mask.sum()))
        s_xy[mask], s_z[mask] = a, b
        trunk_r[mask] = a * proto.ref_trunk_radius_m
        crown_r[mask] = a * proto.ref_crown_radius_m
        height[mask] = b * proto.ref_height_m
        crown_base[mask] = b * proto.ref_crown_base_m
    yaw = rng_yaw.uniform(0.0, 2.0 * np.pi, size=n)
    terrain = make_terrain(
        rng_terrain, bounds, relief_m=config.terrain_relief_m, feature_m=config.terrain_feature_m,
        resolution_m=config.terrain_resolution_m,
    )
    table = TreeTable(
        id=np.arange(n, dtype=np.int64),
        species=names[which] if n else np.array([], dtype=names.dtype),
        x_m=xy[:, 0].copy(),
        y_m=xy[:, 1].copy(),
        base_z_m=terrain.height_at(xy),
        height_m=height,
        crown_radius_m=crown_r,
        trunk_radius_m=trunk_r,
        crown_base_m=crown_base,
        yaw_rad=yaw,
    )
    from uasim.forestgen.understory import place_understory

    understory = place_understory(rng_understory, bounds, config.understory_densities_per_m2, terrain)
    return Forest(config=config, table=table, terrain=terrain, scale_xy=s_xy, scale_z=s_z, understory=understory)
