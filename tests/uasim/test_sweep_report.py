"""The sweep report: statistics against scipy on synthetic results tables, Pareto fronts, the files.

No flight is simulated: every results table is built here from fixed-seed numpy Generators.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from uasim.errors import InputError
from uasim.sweep.report import summarise, write_report

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FLIGHT_COLUMNS = (
    "waypoints_reached", "waypoints_total", "energy_used_j", "sensor_energy_j", "energy_per_km_j", "distance_m",
    "duration_s", "mean_power_w", "endurance_s", "range_km", "avoidance_maneuvers", "maneuvers_per_km",
    "min_clearance_m", "map_detected_fraction", "trees_in_range", "trees_detected", "lidar_hits",
)


def _meta(factors, *, design="full-factorial", replicates=10, **kw):
    return {"name": "test sweep", "design": design, "replicates": replicates, "root_seed": 7, "hold": "none",
            "factors": factors, **kw}


def _levels(path, levels):
    return {"path": path, "levels": list(levels), "range": None, "scale": "linear"}


def _table(points, outcomes, rng, *, mass_kg=None, power_w=None, endurance_s=None, energy=None,
           distance_m=None):
    """A results table: ``points[i]`` maps factor path -> value, ``outcomes[i][r]`` is replicate r's outcome.

    ``energy[i][r]`` (J/km), ``distance_m[i][r]``, and the per-point ``mass_kg``, ``power_w`` and
    ``endurance_s`` override the random defaults. Errored rows get NaN flight metrics.
    """
    rows = []
    run_id = 0
    for i, (values, outs) in enumerate(zip(points, outcomes)):
        for r, outcome in enumerate(outs):
            row = {"run_id": run_id, "case_id": f"case{i:03d}", "point": i, "replicate": r,
                   "seed": 1000 + r, "forest_seed": 2000 + r, "noise_seed": 3000 + r, **values, "outcome": outcome}
            if outcome == "error":
                row.update({c: math.nan for c in FLIGHT_COLUMNS})
            else:
                dist = 1500.0 + 500.0 * rng.random() if distance_m is None else distance_m[i][r]
                epk = 30000.0 + 3000.0 * rng.standard_normal() if energy is None else energy[i][r]
                km = dist / 1000.0
                man = int(rng.integers(1, 6))  # no zero differences: scipy's Wilcoxon stays exact and fast
                row.update({
                    "waypoints_reached": 5 if outcome == "completed" else 2, "waypoints_total": 5,
                    "energy_used_j": epk * km, "sensor_energy_j": 0.1 * epk * km,
                    "energy_per_km_j": epk if km > 0 else math.nan, "distance_m": dist, "duration_s": dist / 15.0,
                    "mean_power_w": 60.0 + rng.random(),
                    "endurance_s": 3600.0 + 100.0 * rng.random() if endurance_s is None else endurance_s[i],
                    "range_km": 50.0, "avoidance_maneuvers": man,
                    "maneuvers_per_km": man / km if km > 0 else math.nan, "min_clearance_m": 2.0 + rng.random(),
                    "map_detected_fraction": math.nan if r == 0 else rng.random(), "trees_in_range": 0 if r == 0 else 9,
                    "trees_detected": 0 if r == 0 else 5, "lidar_hits": 1000,
                })
            row.update({"total_mass_kg": 2.0 + (0.1 if mass_kg is None else mass_kg[i]),
                        "sensor_mass_kg": 0.1 + 0.01 * i if mass_kg is None else mass_kg[i],
                        "sensor_power_w": 5.0 + 0.5 * i if power_w is None else power_w[i],
                        "wall_s": 1.0, "error": "RuntimeError: boom" if outcome == "error" else "",
                        "attempts": 1})
            rows.append(row)
            run_id += 1
    return pd.DataFrame(rows)


def _factorial(factors, replicates, rng, p_success):
    """A full factorial with common random numbers: replicate r completes where u_r < p(point)."""
    paths = [f["path"] for f in factors]
    combos = list(itertools.product(*[f["levels"] for f in factors]))
    points = [dict(zip(paths, c)) for c in combos]
    u = rng.random(replicates)
    outcomes = [["completed" if u[r] < p_success(i) else "collision" for r in range(replicates)]
                for i in range(len(points))]
    return _table(points, outcomes, rng)


def _shuffled(df, seed):
    return df.iloc[np.random.default_rng(seed).permutation(len(df))].reset_index(drop=True)


# -- statistics against scipy ------------------------------------------------------------------------


def test_wilson_intervals_equal_scipy_including_zero_and_all():
    rng = np.random.default_rng(1)
    factor = _levels("sensors", ["a", "b", "c", "d"])
    outcomes = [["collision"] * 10, ["completed"] * 10,
                ["completed"] * 3 + ["timeout"] * 4 + ["error"] * 3, ["completed"]]
    df = _table([{"sensors": v} for v in factor["levels"]], outcomes, rng)
    s = summarise(df, _meta([factor]))
    for point, (k, n) in zip(s["points"], [(0, 10), (10, 10), (3, 7), (1, 1)]):
        ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert (point["successes"], point["runs"]) == (k, n)
        assert point["success_rate"] == k / n
        assert point["success_ci95"] == [float(ci.low), float(ci.high)]
    assert s["points"][2]["errors"] == 3 and s["points"][2]["outcomes"]["timeout"] == 4
    assert s["totals"]["rows"] == 31 and s["totals"]["errors"] == 3


def test_point_means_use_t_intervals_over_runs_that_flew():
    rng = np.random.default_rng(2)
    energy = [[31000.0, 29000.0, 30500.0, 99999.0, 28000.0]]
    dist = [[1000.0, 2000.0, 1500.0, 0.0, 1200.0]]  # the fourth run never flew
    df = _table([{}], [["completed", "collision", "completed", "stall", "error"]], rng, energy=energy,
                distance_m=dist)
    p = summarise(df, _meta([], replicates=5))["points"][0]
    x = np.array([31000.0, 29000.0, 30500.0])
    ci = stats.ttest_1samp(x, 0).confidence_interval(0.95)
    assert p["energy_per_km_j"]["n"] == 3
    assert p["energy_per_km_j"]["mean"] == pytest.approx(x.mean(), rel=1e-12)
    assert p["energy_per_km_j"]["ci95"] == pytest.approx([ci.low, ci.high], rel=1e-12)
    assert p["label"] == "baseline" and p["runs"] == 4 and p["errors"] == 1


def _discordant(b, c, both, neither):
    """Outcome lists (A, B) with b pairs A-only, c pairs B-only successes, then both, then neither."""
    a = ["completed"] * b + ["collision"] * c + ["completed"] * both + ["timeout"] * neither
    bb = ["collision"] * b + ["completed"] * c + ["completed"] * both + ["stall"] * neither
    return a, bb


def test_mcnemar_p_per_stratum_and_pooled_counts_are_the_sum():
    rng = np.random.default_rng(3)
    guidance = _levels("guidance", ["reactive", "planned"])
    density = _levels("forest.density_per_m2", [0.001, 0.002])
    a1, b1 = _discordant(3, 7, 6, 4)
    a2, b2 = _discordant(1, 4, 10, 5)
    b2[-1] = "error"  # one pair in the second stratum has no outcome at B: it is not a pair
    # Points in product order: (reactive, 0.001), (reactive, 0.002), (planned, 0.001), (planned, 0.002).
    points = [{"guidance": g, "forest.density_per_m2": d} for g in guidance["levels"] for d in density["levels"]]
    df = _shuffled(_table(points, [a1, a2, b1, b2], rng), seed=30)
    s = summarise(df, _meta([guidance, density], replicates=20))
    comp = next(c for c in s["paired"] if c["factor"] == "guidance")
    assert (comp["baseline"], comp["level"]) == ("reactive", "planned")
    first, second = comp["strata"]
    assert first["stratum"] == {"forest.density_per_m2": 0.001}
    assert (first["success"]["b"], first["success"]["c"], first["success"]["pairs"]) == (3, 7, 20)
    assert (second["success"]["b"], second["success"]["c"], second["success"]["pairs"]) == (1, 4, 19)
    assert first["success"]["mcnemar_p"] == stats.binomtest(7, 10, 0.5).pvalue
    assert second["success"]["mcnemar_p"] == stats.binomtest(4, 5, 0.5).pvalue
    assert first["success"]["success_rate_a"] == 9 / 20 and first["success"]["success_rate_b"] == 13 / 20
    assert first["success"]["difference"] == pytest.approx(4 / 20)
    pooled = comp["pooled"]["success"]
    for key in ("pairs", "b", "c", "successes_a", "successes_b"):
        assert pooled[key] == first["success"][key] + second["success"][key]
    assert pooled["mcnemar_p"] == stats.binomtest(11, 15, 0.5).pvalue
    # The density comparison pairs within each guidance: there, b and c are zero when outcomes agree.
    other = next(c for c in s["paired"] if c["factor"] == "forest.density_per_m2")
    assert [st["stratum"] for st in other["strata"]] == [{"guidance": "reactive"}, {"guidance": "planned"}]


def test_mcnemar_p_is_one_without_discordant_pairs():
    rng = np.random.default_rng(4)
    f = _levels("guidance", ["x", "y"])
    a, b = _discordant(0, 0, 5, 5)
    s = summarise(_table([{"guidance": "x"}, {"guidance": "y"}], [a, b], rng), _meta([f]))
    assert s["paired"][0]["pooled"]["success"]["mcnemar_p"] == 1.0
    assert s["paired"][0]["pooled"]["success"]["difference"] == 0.0


def test_paired_energy_difference_equals_ttest_rel_on_pairs_matched_by_replicate():
    rng = np.random.default_rng(5)
    path = "sensor.generic-2d.horizontal_resolution_deg"
    f = _levels(path, [1.0, 2.0, 4.0])
    reps = 12
    crn = 30000.0 + 4000.0 * rng.standard_normal(reps)  # the replicate's forest: shared by every point
    energy = [list(crn + shift + 300.0 * rng.standard_normal(reps)) for shift in (0.0, -500.0, 800.0)]
    dist = [[1500.0 + 10.0 * i + r for r in range(reps)] for i in range(3)]
    dist[0][2] = 0.0  # replicate 2 at the first level never flew
    outcomes = [["completed"] * reps for _ in range(3)]
    outcomes[1][5] = "error"  # replicate 5 at the second level errored
    df = _table([{path: v} for v in f["levels"]], outcomes, rng, energy=energy, distance_m=dist)
    s = summarise(_shuffled(df, seed=50), _meta([f], replicates=reps))
    comps = s["paired"]
    assert [(c["baseline"], c["level"]) for c in comps] == [(1.0, 2.0), (1.0, 4.0)]
    for comp, j, dropped in ((comps[0], 1, {2, 5}), (comps[1], 2, {2})):
        keep = [r for r in range(reps) if r not in dropped]
        x_a = np.array([energy[0][r] for r in keep])
        x_b = np.array([energy[j][r] for r in keep])
        ref = stats.ttest_rel(x_b, x_a)
        ci = ref.confidence_interval(0.95)
        got = comp["pooled"]["energy_per_km_j"]
        assert got["pairs"] == len(keep)
        assert got["mean_difference"] == pytest.approx(np.mean(x_b - x_a), rel=1e-12)
        assert got["ci95"] == pytest.approx([ci.low, ci.high], rel=1e-12)
        assert got["t_p"] == pytest.approx(ref.pvalue, rel=1e-12)
        assert got["wilcoxon_p"] == pytest.approx(stats.wilcoxon(x_b, x_a).pvalue, rel=1e-12)
        assert comp["strata"][0]["energy_per_km_j"] == got  # one factor: one stratum, the pooled one
    # Pairing by row position of the shuffled table would not reproduce these numbers.
    assert comps[0]["pooled"]["energy_per_km_j"]["ci95"][1] < 0 < comps[1]["pooled"]["energy_per_km_j"]["ci95"][0]


def test_paired_rates_without_enough_pairs_are_none():
    rng = np.random.default_rng(6)
    f = _levels("guidance", ["x", "y"])
    s = summarise(_table([{"guidance": "x"}, {"guidance": "y"}], [["completed"], ["completed"]], rng),
                  _meta([f], replicates=1))
    r = s["paired"][0]["pooled"]["maneuvers_per_km"]
    assert r["pairs"] == 1 and r["ci95"] is None and r["t_p"] is None and r["wilcoxon_p"] is None
    # Equal rates in every pair: no Wilcoxon test, and the t-test's NaN is reported as None.
    same = [[30000.0, 31000.0, 32000.0]] * 2
    s = summarise(_table([{"guidance": "x"}, {"guidance": "y"}], [["completed"] * 3] * 2, rng, energy=same),
                  _meta([f], replicates=3))
    r = s["paired"][0]["pooled"]["energy_per_km_j"]
    assert r["pairs"] == 3 and r["mean_difference"] == 0.0 and r["wilcoxon_p"] is None and r["t_p"] is None


def test_pareto_fronts_on_known_points_with_a_tie_and_dominated_points():
    rng = np.random.default_rng(7)
    f = _levels("sensors", [f"s{i}" for i in range(7)])
    wins = [10, 15, 12, 15, 19, 19]
    outcomes = [["completed"] * k + ["collision"] * (20 - k) for k in wins] + [["error"] * 20]
    mass = [0.1, 0.2, 0.3, 0.2, 0.5, 0.6, 0.05]  # point 6 is the lightest but never flew
    endurance = [3600.0, 3000.0, 4000.0, 3000.0, 2000.0, 2500.0, 9999.0]
    df = _table([{"sensors": v} for v in f["levels"]], outcomes, rng, mass_kg=mass,
                power_w=[10.0 * m for m in mass], endurance_s=endurance)
    s = summarise(df, _meta([f], replicates=20))
    front = {key: [p["point"] for p in s["pareto"][key]["front"]] for key in s["pareto"]}
    # 2 is beaten by 1 (higher lower bound, lighter); 5 by 4 (same success, heavier); 1 and 3 tie.
    assert front["sensor_mass_kg"] == [0, 1, 3, 4]
    assert front["sensor_power_w"] == [0, 1, 3, 4]
    # Endurance is maximised: 5 beats 4, 2 beats 0.
    assert front["endurance_s"] == [5, 1, 3, 2]
    assert s["pareto"]["sensor_mass_kg"]["eligible"] == [0, 1, 2, 3, 4, 5]
    lower = s["pareto"]["sensor_mass_kg"]["front"][0]["success_lower"]
    assert lower == s["points"][0]["success_ci95"][0]


def test_bad_meta_and_missing_columns_raise_named_errors():
    rng = np.random.default_rng(8)
    f = _levels("guidance", ["x"])
    df = _table([{"guidance": "x"}], [["completed"]], rng)
    with pytest.raises(InputError, match="unknown design 'grid'; choose one of: full-factorial, latin-hypercube"):
        summarise(df, _meta([f], design="grid"))
    with pytest.raises(InputError, match="lack the column\\(s\\) 'forest.density_per_m2'"):
        summarise(df, _meta([f, _levels("forest.density_per_m2", [0.001])]))


# -- the files ---------------------------------------------------------------------------------------


def _assert_files(paths, out_dir, names):
    assert sorted(p.name for p in paths) == sorted(names)
    for p in paths:
        assert p.parent == out_dir and p.is_file()
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == PNG_SIGNATURE
    assert not [p for p in out_dir.iterdir() if p.name.startswith(".")]  # no temporaries left


def _no_nan(text):
    def refuse(name):
        raise AssertionError(f"{name} in report.json")

    return json.loads(text, parse_constant=refuse)


BASE_FILES = ["report.md", "report.json", "success.png", "rates.png", "pareto.png"]


def test_write_report_two_factor_factorial_is_complete_and_deterministic(tmp_path):
    rng = np.random.default_rng(9)
    factors = [_levels("sensor.generic-2d.horizontal_resolution_deg", [1.0, 2.0]),
               _levels("forest.density_per_m2", [0.001, 0.002, 0.004])]
    df = _factorial(factors, 8, rng, lambda i: 0.9 - 0.1 * i)
    # A partial sweep: every run at point 4 errored, point 5 has no rows yet.
    df.loc[df.point == 4, "outcome"] = "error"
    df.loc[df.point == 4, "error"] = "RuntimeError: boom"
    df = df[df.point != 5].reset_index(drop=True)
    meta = _meta(factors, replicates=8, points=6)
    paths = write_report(df, meta, tmp_path / "a")
    _assert_files(paths, tmp_path / "a", BASE_FILES)
    again = write_report(_shuffled(df, seed=90), meta, tmp_path / "b")
    for name in ("report.md", "report.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert [p.name for p in again] == [p.name for p in paths]
    md = (tmp_path / "a" / "report.md").read_text()
    assert md.startswith("# Sweep report: test sweep")
    assert "| # | design point | runs | errors | completed | success |" in md
    assert "sensor.generic-2d.horizontal_resolution_deg=1, forest.density_per_m2=0.001" in md
    for image in ("![success](success.png)", "![rates](rates.png)", "![pareto](pareto.png)"):
        assert image in md
    assert "## Paired differences" in md and "**pooled**" in md and "McNemar" in md and "## Methods" in md
    assert "factors.png" not in md
    assert "all runs errored" in md and "no finished runs" in md
    assert "point 5 has no finished runs yet" in md and "RuntimeError: boom" in md
    s = _no_nan((tmp_path / "a" / "report.json").read_text())
    assert s == json.loads(json.dumps(summarise(df, meta)))
    assert len(s["points"]) == 6 and len(s["paired"]) == 1 + 2  # one comparison for resolution, two for density
    assert [p["status"] for p in s["points"]] == ["ok"] * 4 + ["all-errored", "no-runs"]


def test_write_report_with_zero_factors(tmp_path):
    rng = np.random.default_rng(10)
    df = _table([{}], [["completed", "collision", "completed", "timeout"]], rng)
    paths = write_report(df, _meta([], replicates=4), tmp_path)
    _assert_files(paths, tmp_path, BASE_FILES)
    md = (tmp_path / "report.md").read_text()
    assert "| 0 | baseline | 4 | 0 | 2/4 | 50.0% [" in md
    assert "nothing to compare" in md
    assert _no_nan((tmp_path / "report.json").read_text())["paired"] == []


def test_summarise_an_errored_point_and_a_point_without_rows():
    rng = np.random.default_rng(11)
    f = _levels("forest.density_per_m2", [0.001, 0.002, 0.004])
    df = _table([{f["path"]: 0.001}, {f["path"]: 0.002}], [["completed", "collision", "completed"], ["error"] * 3],
                rng)
    meta = _meta([f], replicates=3)  # three planned points from the levels; point 2 has no rows yet
    s = _no_nan(json.dumps(summarise(df, meta), allow_nan=False))
    assert [p["status"] for p in s["points"]] == ["ok", "all-errored", "no-runs"]
    assert s["points"][1]["success_rate"] is None and s["points"][1]["sensor_mass_kg"] is not None
    assert s["totals"] == {**s["totals"], "design_points": 3, "planned_runs": 9, "rows": 6, "errors": 3}
    assert s["pareto"]["sensor_mass_kg"]["eligible"] == [0]
    assert s["paired"][0]["pooled"]["success"]["pairs"] == 0  # every run at 0.002 errored
    assert s["paired"][0]["pooled"]["success"]["mcnemar_p"] is None
    assert s["notes"] == ["partial sweep: 6 of 9 planned runs have finished",
                          "all 3 runs at point 1 (forest.density_per_m2=0.002) errored "
                          "(most common error: RuntimeError: boom)",
                          "point 2 has no finished runs yet"]


def test_summarise_with_nothing_finished():
    f = _levels("guidance", ["x", "y"])
    s = _no_nan(json.dumps(summarise(pd.DataFrame(), _meta([f], replicates=2)), allow_nan=False))
    assert s["totals"]["rows"] == 0 and [p["status"] for p in s["points"]] == ["no-runs", "no-runs"]
    assert s["notes"] == ["no runs have finished yet"]
    assert s["paired"][0]["pooled"]["success"]["pairs"] == 0 and s["pareto"]["sensor_mass_kg"]["front"] == []


def test_write_report_sampled_design_bins_factors(tmp_path):
    rng = np.random.default_rng(12)
    n_points, reps = 8, 3
    res = rng.uniform(0.5, 4.0, n_points)
    dens = np.exp(rng.uniform(np.log(1e-4), np.log(1e-2), n_points))
    guid = np.array(["reactive", "planned"])[rng.integers(0, 2, n_points)]
    points = [{"sensor.generic-2d.horizontal_resolution_deg": float(a), "forest.density_per_m2": float(b),
               "guidance": str(c)} for a, b, c in zip(res, dens, guid)]
    outcomes = [list(rng.choice(["completed", "collision", "error"], reps, p=[0.6, 0.3, 0.1])) for _ in points]
    df = _table(points, outcomes, rng)
    factors = [{"path": "sensor.generic-2d.horizontal_resolution_deg", "levels": None, "range": [0.5, 4.0],
                "scale": "linear"},
               {"path": "forest.density_per_m2", "levels": None, "range": [1e-4, 1e-2], "scale": "log"},
               _levels("guidance", ["reactive", "planned"])]
    meta = _meta(factors, design="latin-hypercube", replicates=reps, points=n_points)
    paths = write_report(df, meta, tmp_path)
    _assert_files(paths, tmp_path, BASE_FILES + ["factors.png"])
    s = _no_nan((tmp_path / "report.json").read_text())
    assert s["paired"] is None
    runs = sum(p["runs"] for p in s["points"])
    for fb in s["binned"]:
        assert 1 <= len(fb["bins"]) <= 5
        assert sum(b["runs"] for b in fb["bins"]) == runs
        assert sum(b["points"] for b in fb["bins"]) == n_points
        for b in fb["bins"]:
            if b["runs"]:
                ci = stats.binomtest(b["successes"], b["runs"]).proportion_ci(confidence_level=0.95, method="wilson")
                assert b["success_ci95"] == [float(ci.low), float(ci.high)]
    assert [fb["kind"] for fb in s["binned"]] == ["quantile", "quantile", "level"]
    assert [b["level"] for b in s["binned"][2]["bins"]] == ["reactive", "planned"]
    md = (tmp_path / "report.md").read_text()
    assert "## Paired differences" not in md and "## Success by factor" in md and "![factors](factors.png)" in md


def test_collision_table_counts_what_was_struck_and_what_the_map_held(tmp_path):
    rng = np.random.default_rng(12)
    outcomes = [["collision"] * 6 + ["completed"] * 3 + ["error"]]
    table = _table([{}], outcomes, rng)
    table["collision_what"] = ["trunk", "crown", "crown", "ground", "other", "crown", "", "", "", ""]
    table["collision_seen"] = [1, 1, 0, 1, 1, 0, 0, 0, 0, -1]
    table["collision_in_map_s"] = [2.5, 0.4, math.nan, 1.2, 3.0, math.nan, math.nan, math.nan, math.nan, math.nan]
    c = summarise(table, _meta([]))["points"][0]["collisions"]
    assert c["collisions"] == 6 and c["what"] == {"trunk": 1, "crown": 3, "ground": 1, "other": 1}
    assert c["seen"] == 4 and c["seen_over_1s"] == 3  # 0.4 s is too short to turn away
    ci = stats.binomtest(3, 6).proportion_ci(confidence_level=0.95, method="wilson")
    assert c["seen_over_1s_share"] == 0.5 and c["seen_over_1s_ci95"] == pytest.approx([ci.low, ci.high])
    write_report(table, _meta([]), tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "### Collisions" in md and "| 0 | 6 | 1 | 3 | 1 | 1 | 4 (66.7% [30.0, 90.3]) | 3 (50.0%" in md


def test_success_over_feasible_forests_counts_only_runs_the_reference_called_feasible(tmp_path):
    rng = np.random.default_rng(13)
    outcomes = [["completed"] * 5 + ["collision"] * 4 + ["error"]]
    table = _table([{}], outcomes, rng)
    table["feasible"] = ["true", "true", "true", "false", "unknown", "true", "false", "true", "true", "true"]
    f = summarise(table, _meta([]))["points"][0]["feasibility"]
    # Feasible and finished: rows 0, 1, 2, 5, 7, 8 (row 9 errored); of those 0, 1, 2 completed.
    assert (f["true"], f["false"], f["unknown"], f["successes"]) == (6, 2, 1, 3)
    ci = stats.binomtest(3, 6).proportion_ci(confidence_level=0.95, method="wilson")
    assert f["success_rate"] == 0.5 and f["success_ci95"] == pytest.approx([ci.low, ci.high])
    write_report(table, _meta([]), tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "### Feasible forests" in md and "| 0 | 6 | 2 | 1 | 3/6 | 50.0% [18.8, 81.2] |" in md
    # Without the column, or never asked, there is no feasibility entry.
    table["feasible"] = ""
    assert summarise(table, _meta([]))["points"][0]["feasibility"] is None
