"""Design points and per-run seeds: a sweep file -> the plan, every planned run with its seeds.

Designs:

- ``full-factorial``: every combination of the factors' levels (the first factor varies slowest);
- ``latin-hypercube``: ``samples`` points, each factor's unit interval cut into ``samples`` equal strata
  with exactly one point in each (McKay, Beckman & Conover 1979), scipy.stats.qmc.LatinHypercube;
- ``sobol``: the first ``samples`` (a power of 2) points of a scrambled Sobol' sequence (Owen
  scrambling), scipy.stats.qmc.Sobol; every 1-D projection has one point in each of ``samples`` strata.

A sampled design maps each unit coordinate u to a factor's value: lo + u (hi - lo) for a range (on
log(value) with ``scale = "log"``; int fields rounded), or level floor(u k) of k levels.

Seeds (common random numbers): ``SeedSequence(root_seed)`` spawns the design's stream and the
replicates' stream; replicate r's run seed is drawn from the r-th child of the latter, and its forest
and noise seeds from that (:func:`uasim.pipeline.seed_streams`). Replicate r flies the same forest and
noise at every design point, so the points are compared as pairs, and nothing depends on how many
workers there are or in which order they finish. ``hold = "forest"`` flies replicate 0's forest in
every run (the noise varies); ``hold = "noise"`` the reverse.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from uasim.errors import InputError
from uasim.sweep.spec import SweepSpec, apply_levels, fly_config

__all__ = ["KNOWN_BEFORE_FLIGHT", "PLAN_COLUMNS", "REPLICATE_STREAM", "Plan", "build_plan", "design_points", "level_label",
           "point_configs", "replicate_seeds", "run_table", "seed_rows", "seeded"]

# Columns of plan.parquet before the factor columns, and after them.
PLAN_COLUMNS = ("run_id", "case_id", "point", "replicate", "seed", "forest_seed", "noise_seed")
KNOWN_BEFORE_FLIGHT = ("sensor_mass_kg", "sensor_power_w", "total_mass_kg")
_MAX_RUNS = 10_000_000


@dataclass
class Plan:
    """Every planned run of a sweep.

    ``points``: one dict (factor path -> level) per design point; ``configs``: the FlyConfig of each
    point (its seeds are set per run); ``runs``: the plan table (a pandas DataFrame, the columns of
    ``plan.parquet``); ``seeds``: (replicates, 3) int64 run, forest and noise seeds by replicate;
    ``sweep_id``: a hash of what determines the results (the factor paths and every run's case and
    seeds), so a folder can tell whether it holds this sweep.
    """

    spec: SweepSpec
    points: list[dict[str, Any]]
    configs: list[Any]
    runs: Any
    seeds: np.ndarray
    sweep_id: str

    @property
    def factor_columns(self) -> list[str]:
        return [f.path for f in self.spec.factors]

    def config_for(self, run_id: int):
        """The FlyConfig of one planned run, seeds included."""
        row = self.runs.iloc[int(run_id)]
        return seeded(self.configs[int(row["point"])], row["seed"], row["forest_seed"], row["noise_seed"])


def seeded(config, seed: int, forest_seed: int, noise_seed: int):
    """``config`` with a planned run's seeds (a forest seed of -1: the point flies a scene file)."""
    forest_seed = int(forest_seed)
    return config.with_seeds(int(seed), forest_seed=None if forest_seed < 0 else forest_seed, noise_seed=int(noise_seed))


def design_points(spec: SweepSpec) -> list[dict[str, Any]]:
    """The design points of ``spec``: one dict (factor path -> value) each, in run order."""
    factors = spec.factors
    if not factors:
        return [{}]
    if spec.design == "full-factorial":
        return [dict(zip([f.path for f in factors], combo)) for combo in itertools.product(*(f.levels for f in factors))]
    from scipy.stats import qmc

    design_seq, _ = np.random.SeedSequence(spec.root_seed).spawn(2)
    rng = np.random.default_rng(design_seq)
    d, n = len(factors), int(spec.samples)
    if spec.design == "latin-hypercube":
        u = qmc.LatinHypercube(d=d, rng=rng).random(n)
    else:
        with warnings.catch_warnings():  # n is a power of 2 (checked when the file was read)
            warnings.simplefilter("ignore", UserWarning)
            u = qmc.Sobol(d=d, scramble=True, rng=rng).random(n)
    return [{f.path: f.value_at(float(u[i, j])) for j, f in enumerate(factors)} for i in range(n)]


def replicate_seeds(spec: SweepSpec) -> np.ndarray:
    """(replicates, 3) int64: each replicate's run seed and the forest and noise seeds it flies."""
    return seed_rows(spec.root_seed, np.arange(spec.replicates), hold=spec.hold)


REPLICATE_STREAM = 1  # SeedSequence(root_seed)'s child that the replicates of a sweep (and a search) fly


def seed_rows(root_seed: int, replicates, *, stream: int = REPLICATE_STREAM, hold: str = "none") -> np.ndarray:
    """(len(replicates), 3) int64: run, forest and noise seeds of the given replicate indices.

    Replicate r's run seed is drawn from child r of child ``stream`` of ``SeedSequence(root_seed)``
    (``SeedSequence(root_seed, spawn_key=(stream, r))``, what ``.spawn`` gives, for any r without
    spawning the ones before), and its forest and noise seeds from that run seed. ``hold`` ``"forest"``
    (``"noise"``) gives every row the forest (noise) seed of replicate 0 of the stream.
    """
    from uasim.pipeline import derive_seed, seed_streams

    indices = [int(r) for r in np.asarray(replicates).ravel()]
    run_seeds = [derive_seed(np.random.SeedSequence(root_seed, spawn_key=(stream, r))) for r in indices]
    streams = [seed_streams(s) for s in run_seeds]
    forest = [f for f, _ in streams]
    noise = [n for _, n in streams]
    if hold != "none" and indices:
        first = seed_streams(derive_seed(np.random.SeedSequence(root_seed, spawn_key=(stream, 0))))
        if hold == "forest":
            forest = [first[0]] * len(forest)
        elif hold == "noise":
            noise = [first[1]] * len(noise)
    return np.array([run_seeds, forest, noise], dtype=np.int64).T.reshape(-1, 3)


def level_label(value: Any) -> Any:
    """A level as a table cell: numbers, strings and booleans as they are; a suite as "a,b"; other
    lists as JSON."""
    if isinstance(value, (tuple, list)):
        if all(isinstance(v, str) for v in value):
            return ",".join(value)
        return json.dumps(list(value))
    return value


def point_configs(spec: SweepSpec, points: list[dict[str, Any]]) -> list[Any]:
    """The FlyConfig (seed 0) of each design point; a point that does not build raises InputError naming it."""
    configs = []
    for point in points:
        try:
            configs.append(fly_config(apply_levels(spec.base, point)))
        except InputError as exc:
            shown = ", ".join(f"{k}={level_label(v)}" for k, v in point.items())
            raise InputError(f"design point ({shown}) of {spec.source}: {exc}") from None
    return configs


def run_table(spec: SweepSpec, points: list[dict[str, Any]], configs: list[Any], point_idx, replicate,
              seeds: np.ndarray) -> dict[str, Any]:
    """The plan table's columns (:data:`PLAN_COLUMNS`, the factors, the suite's mass and power) for runs
    at ``point_idx`` and ``replicate`` (equal-length int arrays); ``seeds[i]`` is run i's run, forest and
    noise seeds (the forest seed is -1 at points that fly a scene file). ``run_id`` is left to the caller."""
    point_idx = np.asarray(point_idx, dtype=np.int64)
    seeds = np.asarray(seeds, dtype=np.int64).reshape(-1, 3)
    scene_points = np.array([c.forest_config is None for c in configs], dtype=bool)
    table = {
        "case_id": np.array([c.case_id() for c in configs], dtype=object)[point_idx],
        "point": point_idx,
        "replicate": np.asarray(replicate, dtype=np.int64),
        "seed": seeds[:, 0],
        "forest_seed": np.where(scene_points[point_idx], -1, seeds[:, 1]).astype(np.int64),
        "noise_seed": seeds[:, 2],
    }
    for f in spec.factors:
        column = [level_label(p[f.path]) for p in points]
        table[f.path] = [column[i] for i in point_idx]
    for name in KNOWN_BEFORE_FLIGHT:
        per_point = np.array([float(getattr(c, name)) for c in configs])
        table[name] = per_point[point_idx]
    return table


def build_plan(spec: SweepSpec) -> Plan:
    """Every run of ``spec``, with each design point built (and so checked) as a FlyConfig."""
    import pandas as pd

    points = design_points(spec)
    n_runs = len(points) * spec.replicates
    if n_runs > _MAX_RUNS:
        raise InputError(f"{spec.source} plans {n_runs} runs ({len(points)} design points x {spec.replicates} "
                         f"replicates); at most {_MAX_RUNS} are allowed")
    configs = point_configs(spec, points)
    seeds = replicate_seeds(spec)
    n_points = len(points)
    point_idx = np.tile(np.arange(n_points), spec.replicates)
    replicate = np.repeat(np.arange(spec.replicates), n_points)
    table = {"run_id": np.arange(n_runs, dtype=np.int64),
             **run_table(spec, points, configs, point_idx, replicate, seeds[replicate])}
    runs = pd.DataFrame(table)
    digest = hashlib.sha256()
    digest.update(json.dumps({"name": spec.name, "factors": [f.path for f in spec.factors]}).encode())
    digest.update(runs[list(PLAN_COLUMNS)].to_csv(index=False).encode())
    return Plan(spec=spec, points=points, configs=configs, runs=runs, seeds=seeds, sweep_id=digest.hexdigest()[:16])
