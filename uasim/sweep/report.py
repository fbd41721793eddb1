"""Statistics and figures of a Monte Carlo sweep: ``report.md``, ``report.json`` and PNG plots.

A sweep flies many simulated missions at several design points with common random numbers: replicate
``r`` uses the same forest and the same noise at every design point, so two design points differ in a
replicate only by the design. This module reads the sweep's results table (one row per finished run)
and computes, with scipy for every test and interval:

- per design point: the success rate (outcome ``completed``) with a Wilson score interval, the outcome
  counts, the mean energy per km (J/km) and avoidance manoeuvres per km (1/km) with t-intervals over
  the runs that flew, the mean endurance (s), the mean fraction of trees in range that the map
  detected, and the sensor suite's mass (kg) and power (W);
- full factorials: paired differences of each level of a factor against the factor's first level,
  pairing runs with the same replicate and the same values of the other factors (exact McNemar test
  for success; paired t-test and Wilcoxon signed-rank test for the per-km rates), per stratum of the
  other factors and pooled;
- sampled designs (Latin hypercube, Sobol): the success rate per quantile bin (or level) of each factor;
- Pareto fronts of the success rate's Wilson lower bound against sensor mass, sensor power and mean
  endurance.

Every interval is at :data:`CONFIDENCE_LEVEL` (95 %). A result that cannot be computed (no runs, fewer
than two values for an interval, a degenerate sample) is ``None``, never NaN, so the summary is
JSON-ready.

The results table has the columns ``run_id, case_id, point, replicate, seed, forest_seed, noise_seed``,
one column per factor path, the flight record of :func:`uasim.pipeline.run_record` (``outcome``,
``distance_m``, ``energy_per_km_j``, ``maneuvers_per_km``, ``endurance_s``, ``map_detected_fraction``,
``sensor_mass_kg``, ``sensor_power_w``, ``total_mass_kg``, ...) and ``wall_s, error, attempts``. Rows
with outcome ``error`` have NaN flight metrics; the factor columns and the sensor mass and power are
always filled. A sweep still running has rows for some runs only; a design point may have none.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from uasim.config import check_choice
from uasim.errors import InputError
from uasim.fileio import atomic_path

__all__ = ["summarise", "write_report"]

CONFIDENCE_LEVEL = 0.95
OUTCOMES = ("completed", "collision", "altitude_violation", "energy_exhausted", "stall", "timeout", "error")
DESIGNS = ("full-factorial", "latin-hypercube", "sobol")
SAMPLED_DESIGNS = ("latin-hypercube", "sobol")
HOLDS = ("none", "forest", "noise")
SCALES = ("linear", "log")
MAX_BINS = 5  # quantile bins per factor of a sampled design

_S_PER_H = 3600.0
_REQUIRED_COLUMNS = ("point", "replicate", "outcome", "distance_m", "energy_per_km_j", "maneuvers_per_km",
                     "endurance_s", "map_detected_fraction", "sensor_mass_kg", "sensor_power_w", "total_mass_kg")
# Per-km rates reported per point and paired: (column, words, unit, decimals in report.md).
_RATES = (("energy_per_km_j", "energy per km", "J/km", 0), ("maneuvers_per_km", "manoeuvres per km", "1/km", 2))
# Pareto fronts: (key in the summary, point field, goal for the x quantity, words, unit in report.md).
_FRONTS = (("sensor_mass_kg", "sensor_mass_kg", "min", "sensor mass", "kg"),
           ("sensor_power_w", "sensor_power_w", "min", "sensor power", "W"),
           ("endurance_s", "endurance_s_mean", "max", "mean endurance", "h"))
_HOLD_WORDS = {"none": "forest and noise both vary from replicate to replicate",
               "forest": "every replicate flies the same forest, the noise varies",
               "noise": "every replicate has the same noise, the forest varies"}
_FLOAT_RTOL = 1e-9  # a float factor value matches a level within this relative tolerance
_DPI = 100


@dataclass(frozen=True)
class _Factor:
    """One factor of the sweep as ``meta`` gives it, levels as plain values (lists joined by commas)."""

    path: str
    levels: tuple | None
    range: tuple[float, float] | None
    scale: str
    short: str  # the name used in plot labels: the last dotted part of the path when that is unique


@dataclass(frozen=True)
class _Meta:
    name: str
    design: str
    replicates: int | None
    root_seed: int | None
    hold: str
    factors: tuple[_Factor, ...]
    planned_points: int | None
    planned_runs: int | None
    raw_factors: list


# ---------------------------------------------------------------------------------------------------------------------
# Plain values and the numbers


def _number(value: Any) -> float | None:
    """``value`` as a Python float, or None when it is missing or not finite."""
    if value is None:
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def _plain(value: Any) -> Any:
    """A factor value as a plain JSON type: bool, int, float (NaN -> None) or str (a list joined by commas)."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return _number(value)
    if isinstance(value, (list, tuple)):
        return ",".join(str(v) for v in value)
    return str(value)


def _json_ready(obj: Any) -> Any:
    """``obj`` with numpy scalars, tuples and NaN turned into plain JSON types (lists kept as lists)."""
    if isinstance(obj, Mapping):
        return {str(k): _json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_ready(v) for v in obj]
    return _plain(obj)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _fmt_value(value: Any, digits: int = 6) -> str:
    """A factor value as written in labels (floats to ``digits`` significant digits): ``1``, ``0.001``,
    ``true``, ``mems-imu,generic-2d``."""
    value = _plain(value)
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


@contextmanager
def _quiet() -> Iterator[None]:
    """Silence scipy's RuntimeWarning on degenerate samples (all values equal); their NaN becomes None."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with np.errstate(all="ignore"):
            yield


def _interval(low: Any, high: Any) -> list[float] | None:
    lo, hi = _number(low), _number(high)
    return None if lo is None or hi is None else [lo, hi]


def _wilson(successes: int, runs: int) -> tuple[float | None, list[float] | None]:
    """Success rate ``successes / runs`` and its Wilson score interval; (None, None) without runs."""
    from uasim.sweep.sequential import wilson_interval

    if runs <= 0:
        return None, None
    return successes / runs, _interval(*wilson_interval(successes, runs, CONFIDENCE_LEVEL))


def _mean_ci(values: np.ndarray) -> dict[str, Any]:
    """``{"n", "mean", "ci95"}`` of the finite ``values``: the mean and its t-interval (None when n < 2)."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    ci = None
    if len(x) >= 2:
        with _quiet():
            res = stats.ttest_1samp(x, 0.0).confidence_interval(CONFIDENCE_LEVEL)
        ci = _interval(res.low, res.high)
    return {"n": int(len(x)), "mean": _number(np.mean(x)) if len(x) else None, "ci95": ci}


def _paired_success(ok_a: np.ndarray, ok_b: np.ndarray) -> dict[str, Any]:
    """Paired success of level A and level B over pairs where neither run errored.

    ``b`` counts pairs where A succeeded and B did not, ``c`` pairs where B succeeded and A did not;
    ``mcnemar_p`` is the exact two-sided McNemar p-value ``binomtest(c, b + c, 0.5).pvalue`` (1.0 when
    ``b + c == 0``, None without pairs). ``difference`` is ``success_rate_b - success_rate_a``.
    """
    ok_a, ok_b = np.asarray(ok_a, dtype=bool), np.asarray(ok_b, dtype=bool)
    n = int(len(ok_a))
    b = int(np.sum(ok_a & ~ok_b))
    c = int(np.sum(~ok_a & ok_b))
    rate_a = float(np.mean(ok_a)) if n else None
    rate_b = float(np.mean(ok_b)) if n else None
    if n == 0:
        p = None
    elif b + c == 0:
        p = 1.0
    else:
        p = float(stats.binomtest(c, b + c, 0.5).pvalue)
    return {"pairs": n, "successes_a": int(np.sum(ok_a)), "successes_b": int(np.sum(ok_b)),
            "success_rate_a": rate_a, "success_rate_b": rate_b,
            "difference": None if n == 0 else rate_b - rate_a, "b": b, "c": c, "mcnemar_p": p}


def _paired_rate(x_a: np.ndarray, x_b: np.ndarray) -> dict[str, Any]:
    """Paired difference ``x_b - x_a`` of a per-km rate over pairs where both runs flew.

    ``mean_difference`` with its 95 % t-interval ``ci95`` and ``t_p`` from ``scipy.stats.ttest_rel``;
    ``wilcoxon_p`` from ``scipy.stats.wilcoxon`` (None with fewer than 2 pairs or all differences zero).
    """
    x_a, x_b = np.asarray(x_a, dtype=float), np.asarray(x_b, dtype=float)
    n = int(len(x_a))
    d = x_b - x_a
    out: dict[str, Any] = {"pairs": n, "mean_a": _number(np.mean(x_a)) if n else None,
                           "mean_b": _number(np.mean(x_b)) if n else None,
                           "mean_difference": _number(np.mean(d)) if n else None,
                           "ci95": None, "t_p": None, "wilcoxon_p": None}
    if n >= 2:
        with _quiet():
            res = stats.ttest_rel(x_b, x_a)
            ci = res.confidence_interval(CONFIDENCE_LEVEL)
            out["ci95"] = _interval(ci.low, ci.high)
            out["t_p"] = _number(res.pvalue)
            if np.any(d != 0):
                out["wilcoxon_p"] = _number(stats.wilcoxon(x_b, x_a).pvalue)
    return out


def _pareto_mask(better_y: np.ndarray, better_x: np.ndarray) -> np.ndarray:
    """(N,) bool: which points no other point dominates; both inputs are oriented larger-is-better.

    Point j dominates point i when it is at least as good in both and strictly better in one, so two
    points with equal values do not dominate each other (both stay on the front).
    """
    y = np.asarray(better_y, dtype=float)
    x = np.asarray(better_x, dtype=float)
    at_least = (y[:, None] >= y[None, :]) & (x[:, None] >= x[None, :])  # [j, i]
    strictly = (y[:, None] > y[None, :]) | (x[:, None] > x[None, :])
    return ~np.any(at_least & strictly, axis=0)


# ---------------------------------------------------------------------------------------------------------------------
# Reading meta and results


def _get(obj: Any, key: str, default: Any = None) -> Any:
    if isinstance(obj, Mapping):
        return obj.get(key, default)
    return getattr(obj, key, default)


def _read_meta(meta: Mapping[str, Any]) -> _Meta:
    """Validate ``meta`` (see :func:`summarise`); a bad design, hold or scale raises InputError."""
    if not isinstance(meta, Mapping):
        raise InputError(f"sweep meta must be a mapping, got {type(meta).__name__}")
    design = check_choice("design", meta.get("design", "full-factorial"), DESIGNS)
    hold = check_choice("hold", meta.get("hold", "none"), HOLDS)
    raw = list(meta.get("factors") or [])
    paths = []
    for i, f in enumerate(raw):
        path = _get(f, "path")
        if not isinstance(path, str) or not path:
            raise InputError(f"factors[{i}].path must be a non-empty string, got {path!r}")
        paths.append(path)
    if len(set(paths)) != len(paths):
        raise InputError(f"factor paths must be unique, got {paths}")
    tails = [p.rsplit(".", 1)[-1] for p in paths]
    factors = []
    for f, path, tail in zip(raw, paths, tails):
        levels = _get(f, "levels")
        span = _get(f, "range")
        scale = check_choice(f"scale of factor {path!r}", _get(f, "scale") or "linear", SCALES)
        factors.append(_Factor(
            path=path,
            levels=None if levels is None else tuple(_plain(v) for v in levels),
            range=None if span is None else (float(span[0]), float(span[1])),
            scale=scale,
            short=tail if tails.count(tail) == 1 else path,
        ))
    planned = meta.get("points")
    if planned is not None and (not isinstance(planned, (int, np.integer)) or isinstance(planned, bool) or planned < 0):
        raise InputError(f"meta points must be an int >= 0 (the number of design points), got {planned!r}")
    if planned is None and design == "full-factorial" and all(f.levels is not None for f in factors):
        planned = int(np.prod([len(f.levels) for f in factors], dtype=np.int64)) if factors else 1
    runs = meta.get("runs")
    if runs is not None and (not isinstance(runs, (int, np.integer)) or isinstance(runs, bool) or runs < 0):
        raise InputError(f"meta runs must be an int >= 0 (the number of runs planned), got {runs!r}")
    replicates = meta.get("replicates")
    root_seed = meta.get("root_seed")
    return _Meta(name=str(meta.get("name", "sweep")), design=design,
                 replicates=None if replicates is None else int(replicates),
                 root_seed=None if root_seed is None else int(root_seed), hold=hold, factors=tuple(factors),
                 planned_points=None if planned is None else int(planned),
                 planned_runs=None if runs is None else int(runs), raw_factors=_json_ready(raw))


def _prepare(results: pd.DataFrame, info: _Meta) -> pd.DataFrame:
    """A sorted copy of ``results`` with the flags ``_ok`` (not error), ``_success`` and ``_flew``."""
    if not isinstance(results, pd.DataFrame):
        raise InputError(f"sweep results must be a pandas DataFrame, got {type(results).__name__}")
    needed = list(_REQUIRED_COLUMNS) + [f.path for f in info.factors]
    missing = [c for c in needed if c not in results.columns]
    df = results.copy()
    if missing:
        if len(df):
            raise InputError(f"sweep results lack the column(s) {', '.join(map(repr, missing))}")
        numeric = set(_REQUIRED_COLUMNS) - {"outcome"}
        for c in missing:  # nothing has finished yet: the columns may not exist
            df[c] = pd.Series(dtype=float if c in numeric else object)
    df["point"] = pd.to_numeric(df["point"]).astype(np.int64)
    df["replicate"] = pd.to_numeric(df["replicate"]).astype(np.int64)
    df["outcome"] = df["outcome"].astype(str)
    order = ["point", "replicate"] + (["run_id"] if "run_id" in df.columns else [])
    df = df.sort_values(order, kind="mergesort").reset_index(drop=True)
    for c in _REQUIRED_COLUMNS[3:]:
        df[c] = pd.to_numeric(df[c], errors="coerce").astype(float)
    df["_ok"] = (df["outcome"] != "error").to_numpy(bool)
    df["_success"] = (df["outcome"] == "completed").to_numpy(bool)
    df["_flew"] = df["_ok"].to_numpy(bool) & (df["distance_m"].to_numpy(float) > 0)
    return df


def _level_codes(values: pd.Series, levels: Sequence | None) -> tuple[np.ndarray, list]:
    """(N,) int level index of each value and the level list (given levels first, then unmatched values).

    Numbers match a numeric level within a relative tolerance of 1e-9; other values match by their
    label text (so a bool ``True`` matches ``true`` and a sensors string matches a list of names). A
    missing numeric value (NaN) has code -1.
    """
    levels = [] if levels is None else list(levels)
    codes = np.full(len(values), -1, dtype=np.int64)
    numeric = (pd.api.types.is_numeric_dtype(values) and not pd.api.types.is_bool_dtype(values)
               and all(_is_number(v) for v in levels))
    if numeric:
        x = values.to_numpy(dtype=float)
        for j, level in enumerate(levels):
            hit = (codes < 0) & np.isclose(x, float(level), rtol=_FLOAT_RTOL, atol=0.0)
            codes[hit] = j
        extra = np.unique(x[(codes < 0) & np.isfinite(x)])  # a missing value (NaN) keeps code -1
        for v in extra:
            codes[(codes < 0) & (x == v)] = len(levels)
            levels.append(_plain(v))
        return codes, levels
    keys = values.astype(object).map(_fmt_value).to_numpy(dtype=object)
    level_keys = [_fmt_value(v) for v in levels]
    for j, key in enumerate(level_keys):
        codes[(codes < 0) & (keys == key)] = j
    if np.any(codes < 0):
        rest = values[codes < 0]
        firsts = {}
        for key, v in zip(keys[codes < 0], rest):
            firsts.setdefault(key, _plain(v))
        for key in sorted(firsts):
            codes[(codes < 0) & (keys == key)] = len(levels)
            levels.append(firsts[key])
    return codes, levels


# ---------------------------------------------------------------------------------------------------------------------
# The summary


def _point_label(values: Mapping[str, Any], factors: Sequence[_Factor], *, short: bool = False) -> str:
    """``path=value, ...`` (``short``: the short factor names and 3 significant digits, for plots)."""
    if not factors:
        return "baseline"
    return ", ".join(f"{f.short if short else f.path}={_fmt_value(values.get(f.path), 3 if short else 6)}"
                     for f in factors)


def _empty_point(point: int) -> dict[str, Any]:
    return {"point": point, "case_id": None, "label": f"point {point}", "factors": {}, "status": "no-runs",
            "rows": 0, "runs": 0, "errors": 0, "successes": 0, "success_rate": None, "success_ci95": None,
            "outcomes": {o: 0 for o in OUTCOMES},
            "energy_per_km_j": _mean_ci(np.empty(0)), "maneuvers_per_km": _mean_ci(np.empty(0)),
            "endurance_s_mean": None, "map_detected_fraction_mean": None, "sensor_mass_kg": None,
            "sensor_power_w": None, "total_mass_kg": None, "wall_s_total": 0.0, "common_error": None,
            "collisions": None}


def _outcome_counts(outcome: pd.Series) -> dict[str, int]:
    """Runs per outcome: every name of :data:`OUTCOMES` (zero when absent), then any other name seen."""
    counts = outcome.value_counts()
    out = {o: int(counts.get(o, 0)) for o in OUTCOMES}
    out.update({str(o): int(counts[o]) for o in sorted(set(counts.index) - set(OUTCOMES))})
    return out


COLLISION_KINDS = ("trunk", "crown", "ground", "other")
SEEN_FOR_S = 1.0  # about the time to turn away from an obstacle at 15 m/s


def _collisions(g: pd.DataFrame) -> dict[str, Any] | None:
    """What the collisions of a point struck, and how many struck an obstacle already in the map (for
    any time, and for more than :data:`SEEN_FOR_S`), with Wilson intervals; None for results without
    the collision columns."""
    if not {"collision_what", "collision_seen", "collision_in_map_s"} <= set(g.columns):
        return None
    hit = (g["outcome"] == "collision").to_numpy(bool)
    n = int(hit.sum())
    what = g.loc[hit, "collision_what"].astype(str)
    seen = pd.to_numeric(g.loc[hit, "collision_seen"], errors="coerce").to_numpy(float) == 1
    in_map = pd.to_numeric(g.loc[hit, "collision_in_map_s"], errors="coerce").to_numpy(float)
    long_seen = seen & (in_map > SEEN_FOR_S)
    share, ci = _wilson(int(seen.sum()), n)
    long_share, long_ci = _wilson(int(long_seen.sum()), n)
    return {"collisions": n, "what": {k: int((what == k).sum()) for k in COLLISION_KINDS},
            "seen": int(seen.sum()), "seen_share": share, "seen_ci95": ci,
            "seen_over_1s": int(long_seen.sum()), "seen_over_1s_share": long_share, "seen_over_1s_ci95": long_ci}


def _feasibility(g: pd.DataFrame) -> dict[str, Any] | None:
    """The feasibility reference's answers over a point's runs and the success rate over the forests it
    called feasible, with a Wilson interval; None where the sweep did not ask it."""
    if "feasible" not in g.columns:
        return None
    answer = g["feasible"].astype(str)
    asked = answer.isin(["true", "false", "unknown"]).to_numpy(bool)
    if not asked.any():
        return None
    ok = g["_ok"].to_numpy(bool)
    feasible = (answer == "true").to_numpy(bool) & ok
    n = int(feasible.sum())
    k = int((g["_success"].to_numpy(bool) & feasible).sum())
    rate, ci = _wilson(k, n)
    return {"asked": int(asked.sum()), **{a: int(((answer == a).to_numpy(bool) & ok).sum())
                                          for a in ("true", "false", "unknown")},
            "successes": k, "success_rate": rate, "success_ci95": ci}


def _point_entry(point: int, g: pd.DataFrame, factors: Sequence[_Factor]) -> dict[str, Any]:
    """The statistics of one design point from its rows ``g`` (see :func:`summarise`)."""
    first = g.iloc[0]
    values = {f.path: _plain(first[f.path]) for f in factors}
    ok = g["_ok"].to_numpy(bool)
    flew = g["_flew"].to_numpy(bool)
    runs, successes = int(ok.sum()), int(g["_success"].sum())
    rate, ci = _wilson(successes, runs)
    outcomes = _outcome_counts(g["outcome"])
    endurance = g["endurance_s"].to_numpy(float)[flew]
    endurance = endurance[np.isfinite(endurance)]
    detected = g["map_detected_fraction"].to_numpy(float)[ok]
    detected = detected[np.isfinite(detected)]
    common_error = None
    if "error" in g.columns and not ok.all():
        texts = g.loc[~ok, "error"].astype(str)
        texts = texts[texts != ""]
        if len(texts):
            tally = texts.value_counts()
            common_error = sorted(tally.items(), key=lambda kv: (-kv[1], kv[0]))[0][0]
    wall = pd.to_numeric(g["wall_s"], errors="coerce").to_numpy(float) if "wall_s" in g.columns else np.empty(0)
    return {
        "collisions": _collisions(g),
        "feasibility": _feasibility(g),
        "point": point,
        "case_id": str(first["case_id"]) if "case_id" in g.columns else None,
        "label": _point_label(values, factors),
        "factors": values,
        "status": "ok" if runs else "all-errored",
        "rows": int(len(g)),
        "runs": runs,
        "errors": int(len(g) - runs),
        "successes": successes,
        "success_rate": rate,
        "success_ci95": ci,
        "outcomes": outcomes,
        **{col: _mean_ci(g[col].to_numpy(float)[flew]) for col, *_ in _RATES},
        "endurance_s_mean": _number(np.mean(endurance)) if len(endurance) else None,
        "map_detected_fraction_mean": _number(np.mean(detected)) if len(detected) else None,
        "sensor_mass_kg": _number(first["sensor_mass_kg"]),
        "sensor_power_w": _number(first["sensor_power_w"]),
        "total_mass_kg": _number(first["total_mass_kg"]),
        "wall_s_total": float(np.nansum(wall)) if len(wall) else 0.0,
        "common_error": common_error,
    }


def _pair_stats(pairs: pd.DataFrame) -> dict[str, Any]:
    both_ok = pairs["_ok_a"].to_numpy(bool) & pairs["_ok_b"].to_numpy(bool)
    out: dict[str, Any] = {"success": _paired_success(pairs["_success_a"].to_numpy(bool)[both_ok],
                                                      pairs["_success_b"].to_numpy(bool)[both_ok])}
    both_flew = pairs["_flew_a"].to_numpy(bool) & pairs["_flew_b"].to_numpy(bool)
    for col, *_ in _RATES:
        x_a, x_b = pairs[f"{col}_a"].to_numpy(float), pairs[f"{col}_b"].to_numpy(float)
        use = both_flew & np.isfinite(x_a) & np.isfinite(x_b)
        out[col] = _paired_rate(x_a[use], x_b[use])
    return out


def _paired(df: pd.DataFrame, factors: Sequence[_Factor], codes: Mapping[str, np.ndarray],
            levels: Mapping[str, list]) -> list[dict[str, Any]]:
    """Each level of each factor against the factor's first level, per stratum and pooled (full factorial)."""
    out = []
    frame = pd.DataFrame({"replicate": df["replicate"].to_numpy(np.int64), "_ok": df["_ok"].to_numpy(bool),
                          "_success": df["_success"].to_numpy(bool), "_flew": df["_flew"].to_numpy(bool),
                          **{col: df[col].to_numpy(float) for col, *_ in _RATES},
                          **{f"_code{i}": codes[f.path] for i, f in enumerate(factors)}})
    if factors:  # a run whose factor value is missing has no level to pair on
        frame = frame[np.all(np.column_stack([codes[f.path] for f in factors]) >= 0, axis=1)]
    for i, f in enumerate(factors):
        if len(levels[f.path]) < 2:
            continue
        others = [(k, g) for k, g in enumerate(factors) if k != i]
        other_cols = [f"_code{k}" for k, _ in others]
        keys = ["replicate"] + other_cols
        mine = frame[f"_code{i}"].to_numpy()
        # One run per key: a duplicated row (a rerun) counts once, the last by run_id.
        at_a = frame[mine == 0].drop_duplicates(keys, keep="last")
        for j in range(1, len(levels[f.path])):
            at_b = frame[mine == j].drop_duplicates(keys, keep="last")
            pairs = at_a.merge(at_b, on=keys, suffixes=("_a", "_b"), how="inner", sort=True)
            seen = pd.concat([at_a[other_cols], at_b[other_cols]]) if other_cols else pd.DataFrame()
            strata = sorted({tuple(int(v) for v in row) for row in seen.to_numpy()}) if other_cols else [()]
            pair_codes = pairs[other_cols].to_numpy(np.int64) if other_cols else np.empty((len(pairs), 0), np.int64)
            rows = []
            for stratum in strata:
                sel = np.all(pair_codes == np.asarray(stratum, dtype=np.int64), axis=1)
                values = {g.path: levels[g.path][c] for (_, g), c in zip(others, stratum)}
                label = ", ".join(f"{path}={_fmt_value(v)}" for path, v in values.items()) or "all"
                rows.append({"stratum": values, "label": label, **_pair_stats(pairs[sel])})
            # One stratum holds every pair: its numbers are the pooled ones (spares a second Wilcoxon test).
            pooled = ({k: v for k, v in rows[0].items() if k not in ("stratum", "label")} if len(rows) == 1
                      else _pair_stats(pairs))
            out.append({"factor": f.path, "baseline": levels[f.path][0], "level": levels[f.path][j],
                        "strata": rows, "pooled": pooled})
    return out


def _binned(points: Sequence[dict[str, Any]], factors: Sequence[_Factor]) -> list[dict[str, Any]]:
    """Success rate per quantile bin (numeric factors) or per level (others) of each factor (sampled designs).

    Bin edges are quantiles of the design points' values (in log space for log-scale factors), at most
    :data:`MAX_BINS` bins; a bin holds the points with ``lo <= value < hi`` (the last bin includes hi).
    Runs and successes are summed over the bin's points; errored runs are not counted.
    """
    have = [p for p in points if p["rows"] > 0]
    runs = np.array([p["runs"] for p in have], dtype=np.int64)
    wins = np.array([p["successes"] for p in have], dtype=np.int64)
    out = []
    for f in factors:
        raw = [p["factors"].get(f.path) for p in have]
        numeric = f.levels is None and len(raw) > 0 and all(_is_number(v) for v in raw)
        bins = []
        if numeric:
            x = np.asarray(raw, dtype=float)
            logged = f.scale == "log" and bool(np.all(x > 0))
            t = np.log(x) if logged else x
            q = min(MAX_BINS, len(np.unique(t)))
            edges_t = np.unique(np.quantile(t, np.linspace(0.0, 1.0, q + 1)))
            if len(edges_t) < 2:
                edges_t = np.array([edges_t[0], edges_t[0]])
            edges = np.exp(edges_t) if logged else edges_t.copy()
            edges[0], edges[-1] = x.min(), x.max()  # exact ends, not exp(log(x))
            idx = np.clip(np.searchsorted(edges_t, t, side="right") - 1, 0, len(edges_t) - 2)
            for b in range(len(edges_t) - 1):
                sel = idx == b
                lo, hi = float(edges[b]), float(edges[b + 1])
                close = "]" if b == len(edges_t) - 2 else ")"
                k, n = int(wins[sel].sum()), int(runs[sel].sum())
                rate, ci = _wilson(k, n)
                bins.append({"label": f"[{lo:.4g}, {hi:.4g}{close}", "lo": lo, "hi": hi, "level": None,
                             "points": int(sel.sum()), "runs": n, "successes": k,
                             "success_rate": rate, "success_ci95": ci})
        else:
            codes, levels = _level_codes(pd.Series(raw, dtype=object), f.levels)
            for j, level in enumerate(levels):
                sel = codes == j
                k, n = int(wins[sel].sum()), int(runs[sel].sum())
                rate, ci = _wilson(k, n)
                bins.append({"label": _fmt_value(level), "lo": None, "hi": None, "level": level,
                             "points": int(sel.sum()), "runs": n, "successes": k,
                             "success_rate": rate, "success_ci95": ci})
        out.append({"factor": f.path, "kind": "quantile" if numeric else "level", "bins": bins})
    return out


def _fronts(points: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Pareto fronts: maximise the success Wilson lower bound against sensor mass, power and endurance."""
    out = {}
    for key, field, goal, *_ in _FRONTS:
        eligible = [p for p in points if p["runs"] > 0 and p["success_ci95"] is not None and p[field] is not None]
        lower = np.array([p["success_ci95"][0] for p in eligible], dtype=float)
        x = np.array([p[field] for p in eligible], dtype=float)
        mask = _pareto_mask(lower, -x if goal == "min" else x)
        front = sorted((i for i in range(len(eligible)) if mask[i]), key=lambda i: (x[i], eligible[i]["point"]))
        out[key] = {
            "objective": f"maximise the success rate's Wilson lower bound, {goal}imise {field}",
            "x": field,
            "x_goal": goal,
            "eligible": [p["point"] for p in eligible],
            "front": [{"point": eligible[i]["point"], "label": eligible[i]["label"],
                       "success_lower": float(lower[i]), "success_rate": eligible[i]["success_rate"],
                       "x": float(x[i])} for i in front],
        }
    return out


def _analyse(results: pd.DataFrame, meta: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The summary and, for the plots, the level list of each factor and each point's level codes."""
    info = _read_meta(meta)
    df = _prepare(results, info)
    codes, levels = {}, {}
    for f in info.factors:
        codes[f.path], levels[f.path] = _level_codes(df[f.path], f.levels)
    groups = {int(p): g for p, g in df.groupby("point", sort=True)}
    n_points = max([info.planned_points or 0] + [p + 1 for p in groups])
    points = [_point_entry(p, groups[p], info.factors) if p in groups else _empty_point(p) for p in range(n_points)]
    first_rows = df.drop_duplicates("point", keep="first")
    point_codes = {int(p): tuple(int(codes[f.path][i]) for f in info.factors)
                   for i, p in zip(first_rows.index, first_rows["point"])}

    sampled = info.design in SAMPLED_DESIGNS
    paired = None if sampled else _paired(df, info.factors, codes, levels)
    binned = _binned(points, info.factors) if sampled else None

    rows, runs = int(len(df)), int(df["_ok"].sum())
    outcomes = _outcome_counts(df["outcome"])
    planned_runs = info.planned_runs
    if planned_runs is None and info.replicates is not None:
        planned_runs = n_points * info.replicates

    notes = []
    if rows == 0:
        notes.append("no runs have finished yet")
    elif planned_runs is not None and rows < planned_runs:
        notes.append(f"partial sweep: {rows} of {planned_runs} planned runs have finished")
    for p in points:
        if p["status"] == "no-runs" and rows:
            notes.append(f"point {p['point']} has no finished runs yet")
        elif p["status"] == "all-errored":
            why = f" (most common error: {p['common_error'][:160]})" if p["common_error"] else ""
            notes.append(f"all {p['rows']} runs at point {p['point']} ({p['label']}) errored{why}")
    if not sampled:
        for f in info.factors:
            if len(levels[f.path]) < 2:
                notes.append(f"factor {f.path} has one level: no paired comparison")

    summary = {
        "name": info.name,
        "design": info.design,
        "replicates": info.replicates,
        "root_seed": info.root_seed,
        "hold": info.hold,
        "factors": info.raw_factors,
        "confidence_level": CONFIDENCE_LEVEL,
        "totals": {"design_points": n_points, "points_with_rows": len(groups),
                   "points_with_runs": sum(1 for p in points if p["runs"] > 0), "planned_runs": planned_runs,
                   "rows": rows, "runs": runs, "errors": rows - runs, "successes": int(df["_success"].sum()),
                   "outcomes": outcomes},
        "points": points,
        "paired": paired,
        "binned": binned,
        "pareto": _fronts(points),
        "notes": notes,
    }
    return summary, {"info": info, "levels": levels, "point_codes": point_codes}


def summarise(results: pd.DataFrame, meta: Mapping[str, Any]) -> dict[str, Any]:
    """All the numbers of a sweep report as plain JSON types (None where a number cannot be computed).

    ``meta``: ``name`` (str), ``design`` ("full-factorial" | "latin-hypercube" | "sobol"), ``replicates``
    (int), ``root_seed`` (int), ``hold`` ("none" | "forest" | "noise"), ``factors`` (list of
    ``{"path", "levels" (list or None), "range" ([lo, hi] or None), "scale" ("linear" | "log")}``) and,
    optionally, ``points`` (int, the number of design points planned; a full factorial's is the product
    of its level counts) and ``runs`` (int, the runs planned; else points x replicates). Other keys are
    ignored. ``results``: one row per finished run (see the module docstring).

    Keys of the returned dict:

    - ``name, design, replicates, root_seed, hold, factors`` (as in ``meta``), ``confidence_level`` (0.95);
    - ``totals``: ``design_points, points_with_rows, points_with_runs, planned_runs, rows`` (finished
      runs, errors included), ``runs`` (not errored), ``errors, successes, outcomes`` (count per outcome);
    - ``points``: one dict per design point 0..P-1 with ``point, case_id, label`` ("path=value, ..."),
      ``factors`` ({path: value}), ``status`` ("ok" | "all-errored" | "no-runs"), ``rows, runs, errors,
      successes, success_rate, success_ci95`` (Wilson [lo, hi]), ``outcomes``, ``energy_per_km_j`` and
      ``maneuvers_per_km`` (``{"n", "mean", "ci95"}``: mean and t-interval over runs that flew, i.e. did
      not error and have ``distance_m > 0``), ``endurance_s_mean`` (over runs that flew),
      ``map_detected_fraction_mean`` (over non-error runs with trees in range), ``sensor_mass_kg``,
      ``sensor_power_w``, ``total_mass_kg``, ``wall_s_total`` and ``common_error`` (the most frequent
      error text, or None);
    - ``paired`` (full factorial, else None): per factor with >= 2 levels and per level B other than the
      first level A, ``{"factor", "baseline", "level", "strata": [...], "pooled": {...}}``; a stratum
      (one combination of the other factors' levels) has ``stratum`` ({path: value}) and ``label``; both
      have ``success`` (``pairs, successes_a, successes_b, success_rate_a, success_rate_b, difference, b,
      c, mcnemar_p``) and ``energy_per_km_j`` / ``maneuvers_per_km`` (``pairs, mean_a, mean_b,
      mean_difference, ci95, t_p, wilcoxon_p``). Runs pair by ``replicate`` and the other factors' levels;
    - ``binned`` (sampled designs, else None): per factor ``{"factor", "kind": "quantile" | "level",
      "bins": [{"label", "lo", "hi", "level", "points", "runs", "successes", "success_rate",
      "success_ci95"}]}``;
    - ``pareto``: ``sensor_mass_kg``, ``sensor_power_w``, ``endurance_s`` fronts, each ``{"objective", "x"
      (the point field), "x_goal" ("min" | "max"), "eligible" (point indices with >= 1 run), "front":
      [{"point", "label", "success_lower", "success_rate", "x"}] sorted by x}``;
    - ``notes``: sentences about missing or failed points and skipped comparisons.
    """
    return _analyse(results, meta)[0]


# ---------------------------------------------------------------------------------------------------------------------
# report.md


def _pct(rate: float | None) -> str:
    return "n/a" if rate is None else f"{100.0 * rate:.1f}%"


def _pct_ci(rate: float | None, ci: Sequence[float] | None) -> str:
    if rate is None:
        return "n/a"
    if ci is None:
        return _pct(rate)
    return f"{100.0 * rate:.1f}% [{100.0 * ci[0]:.1f}, {100.0 * ci[1]:.1f}]"


def _fixed_signed(value: float, decimals: int, signed: bool) -> str:
    """``value`` to ``decimals`` places (with a sign when ``signed``); a rounded zero never reads "-0"."""
    text = f"{value:{'+' if signed else ''}.{decimals}f}"
    return f"{0.0:{'+' if signed else ''}.{decimals}f}" if float(text) == 0 else text


def _num_ci(mean: float | None, ci: Sequence[float] | None, decimals: int, *, signed: bool = False) -> str:
    """``mean [lo, hi]`` to ``decimals`` places; ``n/a`` without a mean, no brackets without an interval."""
    if mean is None:
        return "n/a"
    text = _fixed_signed(mean, decimals, signed)
    if ci is not None:
        text += f" [{_fixed_signed(ci[0], decimals, signed)}, {_fixed_signed(ci[1], decimals, signed)}]"
    return text


def _fixed(value: float | None, decimals: int) -> str:
    return "n/a" if value is None else f"{value:.{decimals}f}"


def _p(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3g}"


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]], align: str) -> list[str]:
    """A markdown table; ``align`` has one character per column: ``l`` or ``r``."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---:" if a == "r" else "---" for a in align) + "|"]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return lines


def _markdown(s: dict[str, Any], images: Sequence[str]) -> str:
    t = s["totals"]
    factors = s["factors"]
    planned = f" of {t['planned_runs']} planned" if t["planned_runs"] is not None else ""
    lines = [f"# Sweep report: {s['name']}", ""]
    lines += [
        f"- Design: {s['design']}, {len(factors)} factor{'s' if len(factors) != 1 else ''}, "
        f"{t['design_points']} design point{'s' if t['design_points'] != 1 else ''}",
        f"- Replicates: {s['replicates'] if s['replicates'] is not None else 'n/a'} per design point "
        f"(common random numbers; hold: {s['hold']})",
        f"- Runs finished: {t['rows']}{planned}, {t['errors']} errored, {t['successes']} completed",
        f"- Root seed: {s['root_seed'] if s['root_seed'] is not None else 'n/a'}",
    ]
    if factors:
        lines.append("- Factors: " + "; ".join(
            f"`{f.get('path')}`" + (f" levels {', '.join(f'`{_fmt_value(v)}`' for v in f['levels'])}" if f.get("levels")
                                    else f" range [{_fmt_value(f['range'][0])}, {_fmt_value(f['range'][1])}]"
                                    if f.get("range") else "")
            + (f" ({f['scale']} scale)" if f.get("scale") == "log" else "") for f in factors))
    if s["notes"]:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in s["notes"]]

    lines += ["", "## Design points", "",
              "Success is the fraction of runs (errors excluded) with outcome `completed`, with its Wilson 95% "
              "interval. Energy and manoeuvres per km are means with 95% t-intervals over the runs that flew; "
              "endurance is the mean over the runs that flew; map detected is the mean fraction of trees in "
              "range that the map detected.", ""]
    rows = []
    for p in s["points"]:
        e, m = p["energy_per_km_j"], p["maneuvers_per_km"]
        success = (_pct_ci(p["success_rate"], p["success_ci95"]) if p["runs"]
                   else "no finished runs" if p["status"] == "no-runs" else "all runs errored")
        endurance_h = None if p["endurance_s_mean"] is None else p["endurance_s_mean"] / _S_PER_H
        rows.append([p["point"], p["label"], p["runs"], p["errors"], f"{p['successes']}/{p['runs']}", success,
                     _num_ci(e["mean"], e["ci95"], 0), _num_ci(m["mean"], m["ci95"], 2), _fixed(endurance_h, 2),
                     _pct(p["map_detected_fraction_mean"]), _fixed(p["sensor_mass_kg"], 3),
                     _fixed(p["sensor_power_w"], 2)])
    lines += _table(["#", "design point", "runs", "errors", "completed", "success", "energy per km [J/km]",
                     "manoeuvres per km [1/km]", "endurance [h]", "map detected", "sensor mass [kg]",
                     "sensor power [W]"], rows, "rlrrrrrrrrrr")
    names = list(OUTCOMES) + sorted({o for p in s["points"] for o in p["outcomes"]} - set(OUTCOMES))
    lines += ["", "### Outcomes", ""]
    lines += _table(["#"] + names, [[p["point"]] + [p["outcomes"].get(o, 0) for o in names] for p in s["points"]],
                    "r" * (len(names) + 1))
    if any(p.get("feasibility") for p in s["points"]):
        lines += ["", "### Feasible forests", "",
                  "The feasibility reference's answer for each run's forest (a hybrid A* over the aircraft's "
                  "turn radius through the mission, in the true geometry), and the success rate over the "
                  "forests it called feasible, with its Wilson 95% interval.", ""]
        rows = []
        for p in s["points"]:
            f = p.get("feasibility")
            if not f:
                continue
            rows.append([p["point"], f["true"], f["false"], f["unknown"], f"{f['successes']}/{f['true']}",
                         _pct_ci(f["success_rate"], f["success_ci95"])])
        lines += _table(["#", "feasible", "infeasible", "unknown", "completed (feasible)", "success (feasible)"],
                        rows, "rrrrrr")
    if any(p.get("collisions") for p in s["points"]):
        lines += ["", "### Collisions", "",
                  "What each collision struck (the nearest surface's class and material), and how many struck a "
                  "point the vehicle's map already held (a range return within the avoidance margin of it, in "
                  f"plan, before the collision), at all and for more than {SEEN_FOR_S:g} s (about the time to "
                  "turn away), with Wilson 95% intervals. A collision with a point the map never held is the "
                  "sensor's; one the map held for longer than the turn takes is the planner's.", ""]
        rows = []
        for p in s["points"]:
            c = p.get("collisions")
            if not c:
                continue
            rows.append([p["point"], c["collisions"]] + [c["what"][k] for k in COLLISION_KINDS]
                        + [f"{c['seen']} ({_pct_ci(c['seen_share'], c['seen_ci95'])})",
                           f"{c['seen_over_1s']} ({_pct_ci(c['seen_over_1s_share'], c['seen_over_1s_ci95'])})"])
        lines += _table(["#", "collisions"] + list(COLLISION_KINDS) + ["in the map before",
                                                                        f"for more than {SEEN_FOR_S:g} s"],
                        rows, "rrrrrrrr")
    lines += [""] + [f"![{Path(name).stem}]({name})" for name in images if name in ("success.png", "rates.png")]

    if s["paired"] is not None:
        lines += ["", "## Paired differences", "",
                  "Each level B of a factor against its first level A. Runs pair when they share the replicate "
                  "(the same forest and noise) and the values of the other factors; a stratum is one combination "
                  "of the other factors, and the pooled row takes every pair of all strata. Success pairs exclude "
                  "errored runs; b counts pairs where A completed and B did not, c pairs where B completed and A "
                  "did not. Rate differences are B - A over pairs where both runs flew."]
        if not s["paired"]:
            why = "The sweep has no factors" if not factors else "No factor has two or more levels"
            lines += ["", f"{why}: nothing to compare."]
        for comp in s["paired"]:
            a, b = _fmt_value(comp["baseline"]), _fmt_value(comp["level"])
            entries = [(st["label"], st) for st in comp["strata"]] + [("**pooled**", comp["pooled"])]
            lines += ["", f"### `{comp['factor']}`: {b} (B) vs {a} (A)", "", "Success:", ""]
            rows = []
            for label, e in entries:
                ps = e["success"]
                diff_pp = "n/a" if ps["difference"] is None else f"{100.0 * ps['difference']:+.1f}"
                rows.append([label, ps["pairs"], _pct(ps["success_rate_a"]), _pct(ps["success_rate_b"]), diff_pp,
                             ps["b"], ps["c"], _p(ps["mcnemar_p"])])
            lines += _table(["stratum", "pairs", "success A", "success B", "B - A [pp]", "b", "c", "McNemar p"], rows,
                            "lrrrrrrr")
            header, align = ["stratum"], "l"
            for _, words, unit, _ in _RATES:
                header += ["pairs", f"{words} B - A [{unit}]", "t-test p", "Wilcoxon p"]
                align += "rrrr"
            rows = []
            for label, e in entries:
                row = [label]
                for col, _, _, decimals in _RATES:
                    r = e[col]
                    row += [r["pairs"], _num_ci(r["mean_difference"], r["ci95"], decimals, signed=True),
                            _p(r["t_p"]), _p(r["wilcoxon_p"])]
                rows.append(row)
            lines += ["", "Energy and manoeuvres per km (pairs where both runs flew; mean difference with 95% "
                      "t-interval):", ""]
            lines += _table(header, rows, align)

    if s["binned"] is not None:
        lines += ["", "## Success by factor", "",
                  f"Sampled design: paired differences are not computed. Each numeric factor's values at the "
                  f"design points are cut into up to {MAX_BINS} quantile bins (other factors: one bin per level); "
                  "success is pooled over the bin's runs with its Wilson 95% interval."]
        if not s["binned"]:
            lines += ["", "No factors."]
        for fb in s["binned"]:
            lines += ["", f"### `{fb['factor']}`", ""]
            lines += _table(["bin" if fb["kind"] == "quantile" else "level", "points", "runs", "completed", "success"],
                            [[b["label"], b["points"], b["runs"], b["successes"],
                              _pct_ci(b["success_rate"], b["success_ci95"])] for b in fb["bins"]], "lrrrr")
        if "factors.png" in images:
            lines += ["", "![factors](factors.png)"]

    lines += ["", "## Pareto fronts", "",
              "Design points with at least one run that did not error. A point is on a front when no other point "
              "has at least as high a success lower bound (Wilson 95%) and at least as good a second quantity, "
              "and is better in one of them."]
    by_point = {p["point"]: p for p in s["points"]}
    for key, field, goal, words, unit in _FRONTS:
        front = s["pareto"][key]
        lines += ["", f"### Success lower bound vs {words} ({goal}imise {words})", ""]
        if not front["front"]:
            lines.append("No design point has a finished run.")
            continue
        scale, decimals = (1.0 / _S_PER_H, 2) if unit == "h" else (1.0, 3 if unit == "kg" else 2)
        lines += _table(["#", "design point", "success lower bound", "success", f"{words} [{unit}]"],
                        [[f["point"], f["label"], _pct(f["success_lower"]),
                          _pct_ci(f["success_rate"], by_point[f["point"]]["success_ci95"]),
                          _fixed(f["x"] * scale, decimals)] for f in front["front"]], "rlrrr")
    if "pareto.png" in images:
        lines += ["", "![pareto](pareto.png)"]

    lines += ["", "## Methods", "",
              "- Success rates: Wilson score intervals (95%), `scipy.stats.binomtest(k, n).proportion_ci(method="
              "\"wilson\")`; errored runs are excluded from n.",
              "- Means of energy per km and manoeuvres per km: 95% t-intervals (`scipy.stats.ttest_1samp`), over "
              "the runs that flew (not errored, distance > 0); no interval with fewer than two runs.",
              "- Common random numbers: replicate r shares its forest and its noise across all design points, "
              f"so design points are compared on paired runs (hold: {s['hold']}; {_HOLD_WORDS[s['hold']]}).",
              "- Paired success: exact McNemar test on the discordant pairs, two-sided p = "
              "`scipy.stats.binomtest(c, b + c, 0.5).pvalue` (1 when b + c = 0).",
              "- Paired energy and manoeuvres per km: paired t-test (`scipy.stats.ttest_rel`, with its 95% "
              "interval of the mean difference) and Wilcoxon signed-rank test (`scipy.stats.wilcoxon`) over the "
              "pairs where both runs flew.",
              "- p-values are not adjusted for multiple comparisons.", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------------------------
# Figures


def _save(fig, path: Path) -> None:
    from uasim.plots import _pyplot

    try:
        fig.tight_layout()
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        _pyplot().close(fig)


def _no_data(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")
    ax.set_xticks([])
    ax.set_yticks([])


def _short_label(p: dict[str, Any], info: _Meta) -> str:
    if p["status"] == "no-runs":
        return f"#{p['point']} (no runs yet)"
    return f"#{p['point']} " + _point_label(p["factors"], info.factors, short=True)


def _yerr(rates: Sequence[float], cis: Sequence[Sequence[float] | None]) -> np.ndarray:
    """(2, N) asymmetric error bar lengths; zero where there is no interval."""
    r = np.asarray(rates, dtype=float)
    lo = np.array([r[i] if ci is None else ci[0] for i, ci in enumerate(cis)], dtype=float)
    hi = np.array([r[i] if ci is None else ci[1] for i, ci in enumerate(cis)], dtype=float)
    return np.vstack([r - lo, hi - r])


def _fig_height_in(n_rows: int) -> float:
    """Figure height (inches) for ``n_rows`` labelled rows."""
    return float(np.clip(1.5 + 0.32 * n_rows, 3.0, 40.0))


def _label_width_in(labels: Sequence[str]) -> float:
    """Room (inches) that the longest of ``labels`` takes as an 8-point tick label."""
    return 0.065 * max([len(t) for t in labels] + [0])


def _plot_success(path: Path, s: dict[str, Any], extra: dict[str, Any]) -> None:
    """Success rate per design point with Wilson 95 % error bars (grouped lines for a 2-factor factorial)."""
    from matplotlib.ticker import PercentFormatter

    from uasim.plots import _pyplot

    plt = _pyplot()
    info: _Meta = extra["info"]
    points = s["points"]
    have = [p for p in points if p["runs"] > 0]
    if s["design"] == "full-factorial" and len(info.factors) == 2:
        f1, f2 = info.factors
        l1, l2 = extra["levels"][f1.path], extra["levels"][f2.path]
        fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(l2) + 3.0), 4.8), dpi=_DPI)
        width = 0.3 / max(1, len(l1) - 1)
        for i, level in enumerate(l1):
            series = [p for p in have if extra["point_codes"][p["point"]][0] == i
                      and extra["point_codes"][p["point"]][1] >= 0]
            if not series:
                continue
            x = np.array([extra["point_codes"][p["point"]][1] for p in series], dtype=float)
            order = np.argsort(x, kind="stable")
            series = [series[k] for k in order]
            x = x[order] + (i - (len(l1) - 1) / 2.0) * width
            rates = [p["success_rate"] for p in series]
            ax.errorbar(x, rates, yerr=_yerr(rates, [p["success_ci95"] for p in series]), marker="o", capsize=3,
                        lw=1.2, label=f"{f1.short}={_fmt_value(level)}")
        ax.set_xticks(np.arange(len(l2)), [_fmt_value(v) for v in l2])
        ax.set_xlabel(f2.path)
        ax.set_ylabel("success rate (Wilson 95%)")
        ax.set_ylim(-0.02, 1.02)
        ax.yaxis.set_major_formatter(PercentFormatter(1.0))
        ax.grid(alpha=0.3)
        if have:
            ax.legend(fontsize=8, title=f1.path, title_fontsize=8)
        else:
            _no_data(ax, "no finished runs")
        ax.set_title(f"{s['name']}: success rate per design point")
        _save(fig, path)
        return
    labels = [_short_label(p, info) for p in points]
    fig, ax = plt.subplots(figsize=(6.0 + _label_width_in(labels), _fig_height_in(len(points))), dpi=_DPI)
    y = np.arange(len(points))[::-1].astype(float)
    ys = [y[k] for k, p in enumerate(points) if p["runs"] > 0]
    rates = [p["success_rate"] for p in have]
    if have:
        ax.errorbar(rates, ys, xerr=_yerr(rates, [p["success_ci95"] for p in have]), fmt="o", capsize=3, color="C0")
    for k, p in enumerate(points):
        if p["runs"] == 0:
            ax.text(0.01, y[k], "no finished runs" if p["status"] == "no-runs" else "all runs errored",
                    va="center", fontsize=8, color="0.4")
    ax.set_yticks(y, labels, fontsize=8 if len(points) < 40 else 6)
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.7, len(points) - 0.3)
    ax.xaxis.set_major_formatter(PercentFormatter(1.0))
    ax.set_xlabel("success rate (Wilson 95%)")
    ax.grid(axis="x", alpha=0.3)
    ax.set_title(f"{s['name']}: success rate per design point")
    _save(fig, path)


def _plot_rates(path: Path, s: dict[str, Any], extra: dict[str, Any]) -> None:
    """Energy per km and manoeuvres per km per design point, means with 95 % t-intervals."""
    from uasim.plots import _pyplot

    plt = _pyplot()
    points = s["points"]
    labels = [_short_label(p, extra["info"]) for p in points]
    fig, axes = plt.subplots(1, 2, figsize=(9.0 + _label_width_in(labels), _fig_height_in(len(points))), dpi=_DPI,
                             sharey=True)
    y = np.arange(len(points))[::-1].astype(float)
    for ax, (col, words, unit, _) in zip(axes, _RATES):
        idx = [k for k, p in enumerate(points) if p[col]["mean"] is not None]
        if idx:
            means = [points[k][col]["mean"] for k in idx]
            ax.errorbar(means, y[idx], xerr=_yerr(means, [points[k][col]["ci95"] for k in idx]), fmt="o",
                        capsize=3, color="C1" if col.startswith("energy") else "C2")
        else:
            ax.text(0.5, 0.5, "no run flew", ha="center", va="center", transform=ax.transAxes, color="0.4")
        for k, p in enumerate(points):
            if p[col]["mean"] is None and idx:
                ax.text(0.01, y[k], "no run flew", va="center", fontsize=8, color="0.4",
                        transform=ax.get_yaxis_transform())
        ax.set_xlabel(f"{words} [{unit}] (mean, 95% t-interval)")
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(y, labels, fontsize=8 if len(points) < 40 else 6)
    axes[0].set_ylim(-0.7, len(points) - 0.3)
    fig.suptitle(f"{s['name']}: per-km rates over runs that flew")
    _save(fig, path)


def _plot_pareto(path: Path, s: dict[str, Any]) -> None:
    """Three panels: success rate (Wilson 95 %) against sensor mass, sensor power and mean endurance."""
    from matplotlib.ticker import PercentFormatter

    from uasim.plots import _pyplot

    plt = _pyplot()
    by_point = {p["point"]: p for p in s["points"]}
    fig, axes = plt.subplots(1, 3, figsize=(15.0, 4.8), dpi=_DPI, sharey=True)
    for ax, (key, field, goal, words, unit) in zip(axes, _FRONTS):
        front = s["pareto"][key]
        scale = 1.0 / _S_PER_H if unit == "h" else 1.0
        pts = [by_point[i] for i in front["eligible"]]
        if not pts:
            ax.text(0.5, 0.5, "no design point has a finished run", ha="center", va="center",
                    transform=ax.transAxes, color="0.4")
        else:
            x = np.array([p[field] for p in pts], dtype=float) * scale
            rates = [p["success_rate"] for p in pts]
            ax.errorbar(x, rates, yerr=_yerr(rates, [p["success_ci95"] for p in pts]), fmt="o", capsize=3,
                        color="0.55", ms=4, lw=0.8, label="design points (Wilson 95%)")
            fx = np.array([f["x"] for f in front["front"]], dtype=float) * scale
            ax.plot(fx, [f["success_lower"] for f in front["front"]], "v--", color="C3", ms=6, lw=1.2,
                    label="front (Wilson lower bound)")
            ax.plot(fx, [f["success_rate"] for f in front["front"]], "o", color="C3", ms=7, mfc="none", mew=1.5)
            for f, xv in zip(front["front"], fx):
                ax.annotate(f"#{f['point']}", (xv, f["success_rate"]), textcoords="offset points", xytext=(4, 5),
                            fontsize=7, color="C3")
            ax.legend(fontsize=7, loc="lower right" if goal == "max" else "lower left")
        ax.set_xlabel(f"{words} [{unit}] ({goal}imise)")
        ax.set_ylim(-0.02, 1.02)
        ax.yaxis.set_major_formatter(PercentFormatter(1.0))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate")
    fig.suptitle(f"{s['name']}: Pareto fronts (maximise the success rate's Wilson lower bound)")
    _save(fig, path)


def _plot_factors(path: Path, s: dict[str, Any]) -> None:
    """Success rate with Wilson 95 % error bars per quantile bin or level of each factor (sampled designs)."""
    from matplotlib.ticker import PercentFormatter

    from uasim.plots import _pyplot

    plt = _pyplot()
    binned = s["binned"] or []
    ncols = max(1, min(3, len(binned)))
    nrows = max(1, math.ceil(len(binned) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.0 * ncols, 4.0 * nrows), dpi=_DPI, squeeze=False)
    if not binned:
        _no_data(axes[0, 0], "no factors")
    for k, ax in enumerate(axes.ravel()):
        if k >= len(binned):
            if binned:
                ax.set_visible(False)
            continue
        fb = binned[k]
        idx = [i for i, b in enumerate(fb["bins"]) if b["success_rate"] is not None]
        if idx:
            rates = [fb["bins"][i]["success_rate"] for i in idx]
            ax.errorbar(idx, rates, yerr=_yerr(rates, [fb["bins"][i]["success_ci95"] for i in idx]), marker="o",
                        capsize=3, color="C0")
        else:
            ax.text(0.5, 0.5, "no finished runs", ha="center", va="center", transform=ax.transAxes, color="0.4")
        ax.set_xticks(np.arange(len(fb["bins"])), [b["label"] for b in fb["bins"]], rotation=25, ha="right",
                      fontsize=7)
        ax.set_xlim(-0.5, len(fb["bins"]) - 0.5)
        ax.set_ylim(-0.02, 1.02)
        ax.yaxis.set_major_formatter(PercentFormatter(1.0))
        ax.set_title(fb["factor"], fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("success rate (Wilson 95%)")
    fig.suptitle(f"{s['name']}: success rate by factor")
    _save(fig, path)


# ---------------------------------------------------------------------------------------------------------------------
# Writing


def write_report(results: pd.DataFrame, meta: Mapping[str, Any], out_dir: str | Path) -> list[Path]:
    """Write the sweep report into ``out_dir`` (created if missing); return the paths written.

    Files: ``success.png`` (success rate per design point, Wilson 95 % error bars), ``rates.png`` (energy
    per km and manoeuvres per km per point, 95 % t-intervals), ``pareto.png`` (success against sensor
    mass, sensor power and mean endurance, fronts highlighted), ``factors.png`` for sampled designs
    (success per factor bin), ``report.json`` (:func:`summarise`) and ``report.md`` (tables, the images
    by relative link, methods). Each file is written through :func:`uasim.fileio.atomic_path`, so an
    interrupted report never leaves half a file. ``report.md`` and ``report.json`` depend only on the
    rows of ``results`` (not their order) and on ``meta``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary, extra = _analyse(results, meta)
    written = []
    plots = [("success.png", lambda p: _plot_success(p, summary, extra)),
             ("rates.png", lambda p: _plot_rates(p, summary, extra)),
             ("pareto.png", lambda p: _plot_pareto(p, summary))]
    if summary["binned"] is not None:
        plots.append(("factors.png", lambda p: _plot_factors(p, summary)))
    for name, plot in plots:
        plot(out / name)
        written.append(out / name)
    text = json.dumps(summary, indent=2, allow_nan=False) + "\n"
    with atomic_path(out / "report.json") as tmp:
        tmp.write_text(text, encoding="utf-8")
    written.append(out / "report.json")
    md = _markdown(summary, [name for name, _ in plots])
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text(md, encoding="utf-8")
    written.append(out / "report.md")
    return written
