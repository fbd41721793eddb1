"""Sweep files (TOML): what to fly, which factors to vary, how many replicates, checked in full.

A sweep file::

    name = "lidar-resolution"
    root_seed = 1
    replicates = 30            # forests (and noise draws) per design point
    design = "full-factorial"  # or "latin-hypercube" / "sobol" with samples = N
    hold = "none"              # or "forest" (one forest, the noise varies) / "noise" (the reverse)
    [base]                     # everything FlyConfig takes
    sensors = ["mems-imu", "generic-2d"]
    [base.forest]
    density_per_m2 = 0.001
    [[factors]]
    path = "sensor.generic-2d.horizontal_resolution_deg"
    levels = [1.0, 5.0]

Factor paths: ``forest.<field>``, ``aircraft.<field>``, ``sensor.<name>.<field>``, ``mission.<field>``
(``mission.altitude_m`` sets the altitude of every waypoint), ``sim.<field>`` or
``sim.<guidance|avoidance|planner|wind>.<field>``, ``guidance`` (``pid`` / ``l1``), ``sensors`` (the whole
suite: each level a list of presets or files), and the whole ``aircraft``, ``mission`` or ``scene`` by
name or file. A factor has ``levels = [...]``, or, for the sampled designs, ``range = [lo, hi]`` with
an optional ``scale = "log"``. Relative file paths are relative to the sweep file's folder.

Everything is checked before any flight: unknown keys and paths (the message lists what is allowed),
empty or repeated levels, levels of the wrong type or out of range (each level is built into a
:class:`~uasim.pipeline.FlyConfig`), ranges with ``lo >= hi``, ``replicates < 1``, unknown designs.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uasim.config import check_choice, check_seed, load_toml
from uasim.errors import InputError

__all__ = [
    "BASE_KEYS",
    "DESIGNS",
    "FACTOR_ROOTS",
    "HOLDS",
    "Factor",
    "SweepSpec",
    "apply_levels",
    "check_keys",
    "fly_config",
    "load_sweep",
    "read_flights",
    "read_int",
    "read_name",
    "spec_from_dict",
    "sweep_from_mapping",
]

DESIGNS = ("full-factorial", "latin-hypercube", "sobol")
HOLDS = ("none", "forest", "noise")
SWEEP_KEYS = ("name", "root_seed", "replicates", "design", "samples", "hold", "max_retries", "record", "base",
              "factors")
BASE_KEYS = ("scene", "mission", "aircraft", "sensors", "forest", "sim", "guidance", "sensor_overrides",
             "aircraft_overrides", "mission_overrides", "feasibility")
FACTOR_KEYS = ("path", "levels", "range", "scale")
FACTOR_ROOTS = ("forest.<field>", "aircraft.<field>", "sensor.<name>.<field>", "mission.<field>", "sim.<field>",
                "sim.<guidance|avoidance|planner|wind>.<field>", "guidance", "sensors", "aircraft", "mission", "scene")
_FILE_SUFFIXES = (".toml", ".usd", ".usda", ".usdc", ".usdz", ".obj", ".ply", ".glb", ".gltf", ".png", ".pgm", ".tif")
_MAX_REPLICATES = 1_000_000
_MAX_SAMPLES = 1_000_000


@dataclass(frozen=True)
class Factor:
    """One varied quantity. ``levels`` (a tuple) or ``range`` ((lo, hi), sampled designs only);
    ``scale`` ``"linear"`` or ``"log"`` for a range; ``integer``: the field is an int, so sampled
    values are rounded."""

    path: str
    levels: tuple | None = None
    range: tuple[float, float] | None = None
    scale: str = "linear"
    integer: bool = False

    def value_at(self, u: float):
        """The factor's value at the unit-interval coordinate ``u`` in [0, 1) of a sampled design."""
        if self.levels is not None:
            return self.levels[min(int(u * len(self.levels)), len(self.levels) - 1)]
        lo, hi = self.range
        if self.scale == "log":
            v = math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))
        else:
            v = lo + u * (hi - lo)
        return int(round(v)) if self.integer else float(v)

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "levels": None if self.levels is None else list(self.levels),
                "range": None if self.range is None else list(self.range), "scale": self.scale}


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file. ``base`` holds FlyConfig keyword arguments as plain data."""

    name: str
    root_seed: int
    replicates: int
    design: str
    samples: int | None
    hold: str
    base: dict
    factors: tuple[Factor, ...]
    max_retries: int = 2
    source: str = "sweep"
    record: str = "none"

    def to_dict(self) -> dict[str, Any]:
        """Plain data for sweep.json (the file's meaning, not its formatting)."""
        return {"name": self.name, "root_seed": self.root_seed, "replicates": self.replicates,
                "design": self.design, "samples": self.samples, "hold": self.hold, "max_retries": self.max_retries,
                "record": self.record,
                "base": _jsonable(self.base), "factors": [f.to_dict() for f in self.factors]}


def spec_from_dict(data: Mapping[str, Any], *, source: str = "sweep.json") -> SweepSpec:
    """The SweepSpec that :meth:`SweepSpec.to_dict` wrote (its paths are already absolute)."""
    data = {k: v for k, v in dict(data).items() if v is not None}
    data["factors"] = [{k: v for k, v in f.items() if v is not None and not (k == "scale" and v == "linear")}
                       for f in data.get("factors", [])]
    return sweep_from_mapping(data, source=source)


def _jsonable(value):
    return json.loads(json.dumps(value, default=list))


def load_sweep(path: str | os.PathLike) -> SweepSpec:
    """Read and check a sweep file; any problem raises InputError naming it (see the module doc)."""
    path = Path(path)
    data = load_toml(path)
    default_name = path.stem
    return sweep_from_mapping(data, source=str(path), base_dir=path.resolve().parent, default_name=default_name)


def read_int(source: str, key: str, value: Any, lo: int, hi: int) -> int:
    """``value`` if it is an integer with ``lo <= value <= hi``; InputError naming ``key`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise InputError(f"{key} in {source} must be an integer with {lo} <= {key} <= {hi}, got {value!r}")
    return value


def check_keys(data: Any, allowed: tuple[str, ...], source: str, what: str = "sweep") -> None:
    """InputError unless ``data`` is a table whose keys are all in ``allowed`` (the message lists them)."""
    if not isinstance(data, Mapping):
        raise InputError(f"{source} must be a table of {what} keys")
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} in {source}; allowed keys: {', '.join(allowed)}")


def read_name(data: Mapping[str, Any], source: str, default_name: str) -> str:
    """The file's ``name`` (default ``default_name``), stripped; InputError if it is not a non-empty string."""
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"name in {source} must be a non-empty string, got {name!r}")
    return name.strip()


def sweep_from_mapping(data: Mapping[str, Any], *, source: str = "sweep", base_dir: Path | None = None,
                       default_name: str = "sweep") -> SweepSpec:
    """A :class:`SweepSpec` from the plain data of a sweep file (relative paths against ``base_dir``)."""
    check_keys(data, SWEEP_KEYS, source)
    name = read_name(data, source, default_name)
    root_seed = check_seed("root_seed", data.get("root_seed", 0), source=source)
    replicates = read_int(source, "replicates", data.get("replicates", 1), 1, _MAX_REPLICATES)
    design = data.get("design", "full-factorial")
    if design not in DESIGNS:
        raise InputError(f"unknown design {design!r} in {source}; choose one of: {', '.join(DESIGNS)}")
    hold = data.get("hold", "none")
    if hold not in HOLDS:
        raise InputError(f"unknown hold {hold!r} in {source}; choose one of: {', '.join(HOLDS)}")
    max_retries = read_int(source, "max_retries", data.get("max_retries", 2), 0, 10)
    from uasim.ros import RECORD_MODES

    record = data.get("record", "none")
    if record not in RECORD_MODES:
        raise InputError(f"unknown record {record!r} in {source}; choose one of: {', '.join(RECORD_MODES)} "
                         "(ROS 2 bags of no run, of the runs that did not complete, of every run)")
    samples = data.get("samples")
    if design == "full-factorial":
        if samples is not None:
            raise InputError(f"samples in {source} applies to the sampled designs (latin-hypercube, sobol), "
                             "not full-factorial")
    else:
        if samples is None:
            raise InputError(f"design {design!r} in {source} needs samples = N (the number of design points)")
        samples = read_int(source, "samples", samples, 1, _MAX_SAMPLES)
        if design == "sobol" and samples & (samples - 1):
            lo = 1 << (samples.bit_length() - 1)
            raise InputError(f"samples in {source} must be a power of 2 for design 'sobol' (its balance properties "
                             f"need one), got {samples}; use {lo} or {2 * lo}")
    base, factors = read_flights(data, source=source, base_dir=base_dir, design=design)
    spec = SweepSpec(name=name, root_seed=root_seed, replicates=replicates, design=design, samples=samples,
                     hold=hold, base=base, factors=tuple(factors), max_retries=max_retries, source=source,
                     record=record)
    if hold == "forest" and base.get("scene") is not None and "scene" not in [f.path for f in factors]:
        raise InputError(f"hold = \"forest\" in {source} needs a generated forest, but [base] flies a scene file")
    return spec


def read_flights(data: Mapping[str, Any], *, source: str, base_dir: Path | None, design: str) -> tuple[dict, list[Factor]]:
    """The ``[base]`` table and the ``[[factors]]`` of a sweep (or search) file, checked in full: every
    key, path and level (each level is built into a FlyConfig). Relative paths against ``base_dir``."""
    base_in = data.get("base", {})
    if not isinstance(base_in, Mapping):
        raise InputError(f"base in {source} must be a table ([base]), got {base_in!r}")
    unknown = sorted(set(base_in) - set(BASE_KEYS))
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} in [base] of {source}; allowed keys: {', '.join(BASE_KEYS)}")
    base = _rebase_base(copy.deepcopy(dict(base_in)), base_dir)
    if isinstance(base.get("forest"), Mapping) and "seed" in base["forest"]:
        raise InputError(f"[base.forest] in {source} sets seed; forests are drawn from root_seed "
                         "(use hold = \"forest\" to fly one forest throughout)")
    try:
        base_config = fly_config(base)
    except InputError as exc:
        raise InputError(f"[base] of {source}: {exc}") from None

    raw_factors = data.get("factors", [])
    if not isinstance(raw_factors, list) or not all(isinstance(f, Mapping) for f in raw_factors):
        raise InputError(f"factors in {source} must be an array of tables ([[factors]])")
    # The suites a sensors factor would fly, read ahead so sensor.<name> paths can be checked against them.
    suite_levels = next((f.get("levels") for f in raw_factors if f.get("path") == "sensors"), None)
    if not (isinstance(suite_levels, list)
            and all(isinstance(lv, list) and all(isinstance(x, str) for x in lv) for lv in suite_levels)):
        suite_levels = []
    candidates = [[_rebase(x, base_dir) for x in lv] for lv in suite_levels]
    factors = []
    for i, raw in enumerate(raw_factors, start=1):
        factors.append(_factor(raw, i, source, design, base, base_config, base_dir, candidates))
    paths = [f.path for f in factors]
    dupes = sorted({p for p in paths if paths.count(p) > 1})
    if dupes:
        raise InputError(f"factor path {dupes[0]!r} appears twice in {source}")
    suites = _suites(base, factors)
    for f in factors:
        if f.path.startswith("sensor."):
            sensor = f.path.split(".")[1]
            for suite_names in suites:
                if sensor not in suite_names:
                    raise InputError(f"factor {f.path!r} in {source} names sensor {sensor!r}, which is not in the "
                                     f"suite {', '.join(suite_names)}; every suite flown must hold it")
    for f in factors:
        _check_levels(f, factors, base, source)
    return base, factors


# -- paths -----------------------------------------------------------------------------------------
def _is_file_like(value: Any) -> bool:
    return isinstance(value, str) and (value.lower().endswith(_FILE_SUFFIXES) or "/" in value or os.sep in value)


def _rebase(value: Any, base_dir: Path | None) -> Any:
    """A relative file path taken against the sweep file's folder; names and absolute paths unchanged."""
    if base_dir is None or not _is_file_like(value) or Path(value).is_absolute():
        return value
    return str(base_dir / value)


def _rebase_base(base: dict, base_dir: Path | None) -> dict:
    for key in ("scene", "mission", "aircraft"):
        if key in base:
            base[key] = _rebase(base[key], base_dir)
    if isinstance(base.get("sensors"), list):
        base["sensors"] = [_rebase(s, base_dir) for s in base["sensors"]]
    if isinstance(base.get("forest"), Mapping) and "density_map" in base["forest"]:
        base["forest"]["density_map"] = _rebase(base["forest"]["density_map"], base_dir)
    return base


def _suites(base: dict, factors) -> list[list[str]]:
    """Sensor names of every suite the sweep flies (the base suite, or each level of ``sensors``)."""
    from uasim.pipeline import DEFAULT_SENSORS, resolve_sensor

    levels = next((f.levels for f in factors if f.path == "sensors"), None)
    suites = levels if levels is not None else [base.get("sensors", DEFAULT_SENSORS)]
    return [[resolve_sensor(s).name for s in suite] for suite in suites]


def _hints(cls) -> dict[str, Any]:
    """A config class's field types, with ``X | None`` read as ``X``."""
    out = {}
    for name, hint in typing.get_type_hints(cls).items():
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if typing.get_origin(hint) in (typing.Union, types.UnionType) and len(args) == 1:
            hint = args[0]
        out[name] = hint
    return out


def _field_target(path: str, base: dict, base_config, source: str, candidates: list[list[str]]):
    """(config class, field name) a dotted factor path names, for type checks; raises for bad paths."""
    from uasim.flightsim.aircraft import Aircraft
    from uasim.flightsim.mission import Mission
    from uasim.flightsim.simulate import _SIM_PARTS, SimConfig
    from uasim.forestgen.forest import ForestConfig
    from uasim.pipeline import resolve_sensor

    parts = path.split(".")
    root = parts[0]
    roots_text = ", ".join(FACTOR_ROOTS)

    def fields_of(cls, skip=("name",)):
        return sorted(f.name for f in dataclasses.fields(cls) if f.init and f.name not in skip)

    def need(n: int, what: str):
        if len(parts) != n:
            raise InputError(f"factor path {path!r} in {source} must be {what}")

    def check_field(cls, field_name, label, extra=(), skip=("name",)):
        allowed = fields_of(cls, skip) + list(extra)
        if field_name not in allowed:
            raise InputError(f"unknown field {field_name!r} in factor path {path!r} in {source}; "
                             f"fields of {label}: {', '.join(sorted(allowed))}")

    if root == "forest":
        need(2, "forest.<field>")
        check_field(ForestConfig, parts[1], "forest", skip=("seed",))
        if base.get("scene") is not None:
            raise InputError(f"factor {path!r} in {source} varies the generated forest, but [base] flies a scene file")
        return ForestConfig, parts[1]
    if root == "aircraft":
        if len(parts) == 1:
            return None, None
        need(2, "aircraft.<field> (or aircraft, the whole aircraft by name or file)")
        check_field(type(base_config.aircraft_config), parts[1], "aircraft")
        return type(base_config.aircraft_config), parts[1]
    if root == "mission":
        if len(parts) == 1:
            return None, None
        need(2, "mission.<field> (or mission, the whole mission by name or file)")
        check_field(Mission, parts[1], "mission", extra=("altitude_m",))
        return (None, None) if parts[1] == "altitude_m" else (Mission, parts[1])
    if root == "sensor":
        if len(parts) != 3:
            raise InputError(f"factor path {path!r} in {source} must be sensor.<name>.<field>")
        name, field_name = parts[1], parts[2]
        configs = list(base_config.sensor_configs)
        for suite in candidates:
            configs += [resolve_sensor(x) for x in suite]
        found = next((c for c in configs if c.name == name), None)
        if found is None:
            names = list(dict.fromkeys(c.name for c in configs))
            raise InputError(f"factor path {path!r} in {source} names sensor {name!r}, which no suite holds; "
                             f"sensors: {', '.join(names)}")
        check_field(type(found), field_name, f"sensor {name!r}", skip=("name", "type"))
        return type(found), field_name
    if root == "sim":
        if len(parts) == 2 and parts[1] not in _SIM_PARTS:
            check_field(SimConfig, parts[1], "sim", skip=())
            return SimConfig, parts[1]
        if len(parts) == 3 and parts[1] in _SIM_PARTS:
            check_field(_SIM_PARTS[parts[1]], parts[2], f"sim.{parts[1]}", skip=())
            return _SIM_PARTS[parts[1]], parts[2]
        if len(parts) == 2:
            part = _SIM_PARTS[parts[1]]
            raise InputError(f"factor path {path!r} in {source} names a table; give one of its fields: "
                             f"{', '.join(fields_of(part, ()))}")
        raise InputError(f"factor path {path!r} in {source} must be sim.<field> or sim.<guidance|avoidance|planner|wind>.<field>")
    if root in ("guidance", "sensors", "scene"):
        need(1, root)
        return None, None
    raise InputError(f"unknown factor path {path!r} in {source}; paths are: {roots_text}")


def _factor(raw: Mapping, index: int, source: str, design: str, base: dict, base_config, base_dir,
            candidates: list[list[str]]) -> Factor:
    where = f"factor {index} of {source}"
    unknown = sorted(set(raw) - set(FACTOR_KEYS))
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} in {where}; allowed keys: {', '.join(FACTOR_KEYS)}")
    path = raw.get("path")
    if not isinstance(path, str) or not path:
        raise InputError(f"{where} needs path = \"<root>.<field>\"; paths are: {', '.join(FACTOR_ROOTS)}")
    cls, field_name = _field_target(path, base, base_config, source, candidates)
    hint = _hints(cls).get(field_name) if cls is not None else (float if path == "mission.altitude_m" else None)
    has_levels, has_range = "levels" in raw, "range" in raw
    if has_levels == has_range:
        raise InputError(f"factor {path!r} in {source} needs either levels = [...] or range = [lo, hi], "
                         f"not {'both' if has_levels else 'neither'}")
    scale = raw.get("scale", "linear")
    if scale not in ("linear", "log"):
        raise InputError(f"unknown scale {scale!r} of factor {path!r} in {source}; choose one of: linear, log")
    if has_levels:
        levels = raw["levels"]
        if not isinstance(levels, list) or not levels:
            raise InputError(f"levels of factor {path!r} in {source} must be a non-empty list, got {levels!r}")
        if "scale" in raw:
            raise InputError(f"scale of factor {path!r} in {source} applies to a range, not to levels")
        if path in ("sensors",):
            if not all(isinstance(lv, list) and lv and all(isinstance(s, str) for s in lv) for lv in levels):
                raise InputError(f"each level of factor 'sensors' in {source} must be a non-empty list of sensor "
                                 f"presets or files, got {levels!r}")
            levels = [[_rebase(s, base_dir) for s in lv] for lv in levels]
        elif path in ("scene", "mission", "aircraft"):
            if not all(isinstance(lv, str) and lv for lv in levels):
                raise InputError(f"each level of factor {path!r} in {source} must be a name or file (a string), "
                                 f"got {levels!r}")
            levels = [_rebase(lv, base_dir) for lv in levels]
        keys = [json.dumps(lv, sort_keys=True) for lv in levels]
        repeated = next((lv for lv, k in zip(levels, keys) if keys.count(k) > 1), None)
        if repeated is not None:
            raise InputError(f"level {repeated!r} of factor {path!r} in {source} is given twice")
        return Factor(path=path, levels=tuple(tuple(lv) if isinstance(lv, list) else lv for lv in levels))
    if design == "full-factorial":
        raise InputError(f"factor {path!r} in {source} gives a range, which needs a sampled design "
                         "(latin-hypercube or sobol); give levels for full-factorial")
    rng_value = raw["range"]
    if hint not in (float, int) or isinstance(rng_value, bool):
        raise InputError(f"factor {path!r} in {source} is not a number, so it cannot have a range; give levels")
    ok = (isinstance(rng_value, list) and len(rng_value) == 2
          and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in rng_value))
    if not ok:
        raise InputError(f"range of factor {path!r} in {source} must be [lo, hi] (two finite numbers), got {rng_value!r}")
    lo, hi = float(rng_value[0]), float(rng_value[1])
    if lo >= hi:
        raise InputError(f"range of factor {path!r} in {source} must have lo < hi, got [{rng_value[0]}, {rng_value[1]}]")
    if scale == "log" and lo <= 0:
        raise InputError(f"range of factor {path!r} in {source} must have lo > 0 for scale = \"log\", got {rng_value[0]}")
    return Factor(path=path, range=(lo, hi), scale=scale, integer=hint is int)


def _check_levels(factor: Factor, factors, base: dict, source: str) -> None:
    """Build a FlyConfig at each level (or each end of the range) of ``factor``, the others at the base;
    a sensor.<name> factor is flown with the first suite level that holds the sensor."""
    from uasim.pipeline import resolve_sensor

    companion = {}
    if factor.path.startswith("sensor."):
        name = factor.path.split(".")[1]
        suite_factor = next((f for f in factors if f.path == "sensors"), None)
        if suite_factor is not None:
            companion = {"sensors": next(lv for lv in suite_factor.levels
                                         if name in [resolve_sensor(x).name for x in lv])}
    if factor.levels is not None:
        values, label = factor.levels, "level"
    else:
        values, label = (factor.value_at(0.0), factor.value_at(1.0)), "range end"
    for value in values:
        try:
            fly_config(apply_levels(base, {**companion, factor.path: value}))
        except InputError as exc:
            raise InputError(f"factor {factor.path!r} {label} {_show(value)} in {source}: {exc}") from None


def _show(value) -> str:
    if isinstance(value, tuple):
        value = list(value)
    return json.dumps(value) if not isinstance(value, str) else repr(value)


# -- building flights --------------------------------------------------------------------------------
def apply_levels(base: Mapping[str, Any], assignment: Mapping[str, Any]) -> dict[str, Any]:
    """FlyConfig keyword arguments: ``base`` with each factor path set to its level."""
    kw = copy.deepcopy(dict(base))
    for path, value in assignment.items():
        parts = path.split(".")
        value = list(value) if isinstance(value, tuple) else value
        root = parts[0]
        if len(parts) == 1:
            if root == "guidance":
                kw.setdefault("sim", {}).setdefault("guidance", {})["lateral"] = value
            else:  # sensors, scene, aircraft, mission: the whole thing
                kw[root] = value
        elif root == "forest":
            kw["forest"] = {**kw.get("forest", {}), parts[1]: value}
        elif root == "aircraft":
            kw.setdefault("aircraft_overrides", {})[parts[1]] = value
        elif root == "mission":
            kw.setdefault("mission_overrides", {})[parts[1]] = value
        elif root == "sensor":
            kw.setdefault("sensor_overrides", {}).setdefault(parts[1], {})[parts[2]] = value
        elif root == "sim":
            node = kw.setdefault("sim", {})
            for key in parts[1:-1]:
                node = node.setdefault(key, {})
            node[parts[-1]] = value
        else:  # pragma: no cover - paths are checked when the sweep is read
            raise InputError(f"unknown factor path {path!r}")
    return kw


def fly_config(kw: Mapping[str, Any]):
    """A FlyConfig from sweep keyword arguments (``guidance`` folded into ``sim``), seed 0."""
    from uasim.pipeline import FlyConfig

    kw = copy.deepcopy(dict(kw))
    guidance = kw.pop("guidance", None)
    if guidance is not None:
        check_choice("guidance", guidance, ("pid", "l1"))
        sim = kw.setdefault("sim", {})
        if not isinstance(sim, Mapping):
            raise InputError(f"sim must be a table of SimConfig fields, got {sim!r}")
        sim.setdefault("guidance", {}).setdefault("lateral", guidance)
    if "sensors" in kw:
        sensors = kw["sensors"]
        if not isinstance(sensors, list | tuple) or not all(isinstance(s, str) for s in sensors):
            raise InputError(f"sensors must be a list of sensor presets or files, got {sensors!r}")
        kw["sensors"] = tuple(sensors)
    return FlyConfig(**kw)
