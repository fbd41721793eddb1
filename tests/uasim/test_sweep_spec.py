"""Sweep files, designs and seeds: counts, stratification, common random numbers, and every bad file."""

import math
import textwrap

import numpy as np
import pytest

from uasim.errors import InputError
from uasim.pipeline import derive_seed, seed_streams
from uasim.sweep.design import build_plan, design_points, replicate_seeds
from uasim.sweep.spec import apply_levels, fly_config, load_sweep, sweep_from_mapping

BASE = {"sensors": ["mems-imu", "generic-2d"], "forest": {"size_m": [400.0, 400.0]}}


def _spec(factors=(), **kw):
    data = {"name": "t", "root_seed": 3, "replicates": 2, "base": BASE, "factors": list(factors), **kw}
    return sweep_from_mapping(data, source="t.toml")


def test_the_issue_example_reads_as_written(tmp_path):
    f = tmp_path / "lidar-resolution.toml"
    f.write_text(textwrap.dedent('''\
        name = "lidar-resolution"
        root_seed = 1
        replicates = 30            # forests (and noise draws) per design point
        design = "full-factorial"  # or "latin-hypercube" / "sobol" with samples = N
        [base]                     # everything FlyConfig takes
        sensors = ["mems-imu", "generic-2d"]
        [base.forest]
        density_per_m2 = 0.001
        size_m = [600.0, 600.0]
        [[factors]]
        path = "sensor.generic-2d.horizontal_resolution_deg"
        levels = [1.0, 5.0]
        [[factors]]
        path = "forest.density_per_m2"
        levels = [0.0003, 0.001]
        '''))
    plan = build_plan(load_sweep(f))
    assert len(plan.points) == 4 and len(plan.runs) == 120
    c = plan.config_for(3)
    assert c.sensor_configs[1].horizontal_resolution_deg == 5.0 and c.forest_config.density_per_m2 == 0.001
    assert c.forest_config.size_m == (600.0, 600.0) and c.forest_config.clearing_radius_m == 25.0  # the default's


def test_full_factorial_counts_and_order():
    spec = _spec([{"path": "sensor.generic-2d.horizontal_resolution_deg", "levels": [1.0, 2.0, 5.0]},
                  {"path": "guidance", "levels": ["pid", "l1"]}], replicates=4)
    points = design_points(spec)
    assert len(points) == 6 and len({tuple(p.items()) for p in points}) == 6
    assert [p["guidance"] for p in points[:2]] == ["pid", "l1"]  # the last factor varies fastest
    plan = build_plan(spec)
    runs = plan.runs
    assert len(runs) == 24 and runs["run_id"].tolist() == list(range(24))
    assert runs.groupby("point").size().tolist() == [4] * 6
    assert runs.groupby("point")["case_id"].nunique().tolist() == [1] * 6
    assert runs["case_id"].nunique() == 6
    # Replicate-major order: the first 6 runs are replicate 0 at every point.
    assert runs["replicate"].tolist()[:6] == [0] * 6 and runs["point"].tolist()[:6] == list(range(6))
    assert plan.config_for(7).sim_config.guidance.lateral == "l1"


@pytest.mark.parametrize("design, n", [("latin-hypercube", 20), ("sobol", 16)])
def test_sampled_designs_put_one_point_in_each_stratum(design, n):
    factors = [{"path": "mission.airspeed_mps", "range": [16.0, 24.0]},
               {"path": "sensor.generic-2d.range_max_m", "range": [5.0, 80.0], "scale": "log"},
               {"path": "sim.avoidance.rate_hz", "range": [2.0, 10.0]}]
    spec = _spec(factors, design=design, samples=n, replicates=1)
    points = design_points(spec)
    assert len(points) == n
    speed = np.array([p["mission.airspeed_mps"] for p in points])
    reach = np.array([p["sensor.generic-2d.range_max_m"] for p in points])
    for u in ((speed - 16.0) / 8.0, (np.log(reach) - np.log(5.0)) / (np.log(80.0) - np.log(5.0))):
        strata = np.floor(u * n).astype(int)
        assert sorted(strata.tolist()) == list(range(n))  # exactly one point in each 1/n stratum
    # The same root seed gives the same design; another gives another.
    assert design_points(spec) == points
    other = _spec(factors, design=design, samples=n, replicates=1, root_seed=4)
    assert design_points(other) != points


def test_sampled_levels_and_integer_fields():
    spec = _spec([{"path": "guidance", "levels": ["pid", "l1", "pid-x"][:2]},
                  {"path": "sim.avoidance.n_arcs", "levels": [5, 9, 13]},
                  {"path": "sensor.generic-2d.rate_hz", "range": [5.0, 20.0]}],
                 design="latin-hypercube", samples=6, replicates=1)
    points = design_points(spec)
    assert sorted(p["guidance"] for p in points) == ["l1"] * 3 + ["pid"] * 3  # LHS balances categories
    assert sorted(p["sim.avoidance.n_arcs"] for p in points) == [5, 5, 9, 9, 13, 13]
    ints = _spec([{"path": "sim.avoidance.rate_hz", "range": [2.0, 9.0]},
                  {"path": "forest.terrain_resolution_m", "range": [5.0, 20.0]}],
                 design="latin-hypercube", samples=5, replicates=1)
    assert all(isinstance(p["sim.avoidance.rate_hz"], float) for p in design_points(ints))
    lidar_channels = sweep_from_mapping(
        {"name": "c", "design": "latin-hypercube", "samples": 4,
         "base": {"sensors": ["velodyne-vlp16"], "forest": {"size_m": [400.0, 400.0]}},
         "factors": [{"path": "sensor.velodyne-vlp16.channels", "range": [2, 32]}]}, source="c.toml")
    values = [p["sensor.velodyne-vlp16.channels"] for p in design_points(lidar_channels)]
    assert all(isinstance(v, int) for v in values) and len(set(values)) == 4


def test_replicate_seeds_come_from_the_root_seed_sequence_and_are_common_across_points():
    spec = _spec([{"path": "guidance", "levels": ["pid", "l1"]}], replicates=5)
    seeds = replicate_seeds(spec)
    _, rep = np.random.SeedSequence(3).spawn(2)
    expected = [derive_seed(c) for c in rep.spawn(5)]
    assert seeds[:, 0].tolist() == expected
    assert [tuple(s[1:]) for s in seeds.tolist()] == [seed_streams(s) for s in expected]
    assert all(0 <= s < 2**63 for s in seeds.ravel().tolist())
    runs = build_plan(spec).runs
    per_rep = runs.groupby("replicate")[["seed", "forest_seed", "noise_seed"]].nunique()
    assert (per_rep == 1).all().all()  # every point of a replicate flies the same forest and noise
    assert runs.groupby("point")["seed"].nunique().tolist() == [5, 5]
    forest_held = replicate_seeds(_spec([], replicates=5, hold="forest"))
    assert len(set(forest_held[:, 1].tolist())) == 1 and len(set(forest_held[:, 2].tolist())) == 5
    noise_held = replicate_seeds(_spec([], replicates=5, hold="noise"))
    assert len(set(noise_held[:, 1].tolist())) == 5 and len(set(noise_held[:, 2].tolist())) == 1


def test_factor_paths_reach_every_part_of_the_flight(tmp_path):
    kw = apply_levels({"sensors": ["mems-imu", "generic-2d"]}, {
        "forest.density_per_m2": 0.0005, "aircraft.battery_wh": 100.0, "mission.altitude_m": 14.0,
        "sensor.generic-2d.range_max_m": 40.0, "sim.wind.turbulence": "light", "sim.dt_s": 0.02,
        "guidance": "l1"})
    c = fly_config(kw)
    assert c.forest_config.density_per_m2 == 0.0005 and c.aircraft_config.battery_wh == 100.0
    assert {p[2] for p in c.mission_config.waypoints_m} == {14.0}
    assert c.sensor_configs[1].range_max_m == 40.0 and c.sim_config.wind.turbulence == "light"
    assert c.sim_config.dt_s == 0.02 and c.sim_config.guidance.lateral == "l1"
    suites = fly_config(apply_levels({}, {"sensors": ("mems-imu", "hokuyo-utm-30lx")}))
    assert [s.name for s in suites.sensor_configs] == ["mems-imu", "hokuyo-utm-30lx"]
    # Relative files are found beside the sweep file.
    (tmp_path / "slow.toml").write_text("waypoints = [[0, 0, 10], [60, 0, 10]]\nairspeed_mps = 17.0\n")
    f = tmp_path / "s.toml"
    f.write_text('[base]\nmission = "slow.toml"\nsensors = ["generic-2d"]\n[[factors]]\npath = "aircraft.battery_wh"\n'
                 'levels = [60.0, 100.0]\n')
    assert build_plan(load_sweep(f)).config_for(1).mission_config.airspeed_mps == 17.0


BAD = [
    ({"factors": [{"path": "sensr.generic-2d.rate_hz", "levels": [1.0]}]},
     "unknown factor path 'sensr.generic-2d.rate_hz' in t.toml; paths are: forest.<field>, aircraft.<field>, "
     "sensor.<name>.<field>"),
    ({"factors": [{"path": "sensor.generic-2d.resolution_deg", "levels": [1.0]}]},
     "unknown field 'resolution_deg' in factor path 'sensor.generic-2d.resolution_deg' in t.toml; fields of sensor "
     "'generic-2d': .*horizontal_resolution_deg"),
    ({"factors": [{"path": "forest.densty", "levels": [1.0]}]}, "unknown field 'densty' .* fields of forest: .*density_per_m2"),
    ({"factors": [{"path": "forest.seed", "levels": [1, 2]}]}, "unknown field 'seed'"),
    ({"factors": [{"path": "sensor.velodyne-vlp16.rate_hz", "levels": [5.0]}]},
     "names sensor 'velodyne-vlp16', which no suite holds; sensors: mems-imu, generic-2d"),
    ({"factors": [{"path": "sim.wind", "levels": [1]}]}, "names a table; give one of its fields: steady_mps, turbulence"),
    ({"factors": [{"path": "guidance", "levels": []}]}, "levels of factor 'guidance' in t.toml must be a non-empty list"),
    ({"factors": [{"path": "guidance", "levels": ["pid", "pid"]}]}, "level 'pid' of factor 'guidance' in t.toml is given twice"),
    ({"factors": [{"path": "guidance", "levels": ["lqr"]}]}, "factor 'guidance' level 'lqr' in t.toml: unknown lateral 'lqr'"),
    ({"factors": [{"path": "sensor.generic-2d.horizontal_resolution_deg", "levels": ["fine"]}]},
     "factor 'sensor.generic-2d.horizontal_resolution_deg' level 'fine' in t.toml: horizontal_resolution_deg must be "
     "float, got 'fine'"),
    ({"factors": [{"path": "sensor.generic-2d.horizontal_resolution_deg", "levels": [-1.0]}]},
     "level -1.0 in t.toml: horizontal_resolution_deg must be > 0"),
    ({"factors": [{"path": "sensors", "levels": ["generic-2d"]}]}, "each level of factor 'sensors' in t.toml must be a non-empty list"),
    ({"factors": [{"path": "sensors", "levels": [["no-such-lidar"]]}]}, "unknown sensor 'no-such-lidar'"),
    ({"factors": [{"path": "mission.airspeed_mps", "levels": [6.0]}]}, "level 6.0 in t.toml: .*below the stall speed"),
    ({"design": "latin-hypercube", "samples": 8, "factors": [{"path": "mission.airspeed_mps", "range": [20.0, 16.0]}]},
     r"range of factor 'mission.airspeed_mps' in t.toml must have lo < hi, got \[20.0, 16.0\]"),
    ({"design": "latin-hypercube", "samples": 8, "factors": [{"path": "mission.airspeed_mps", "range": [5.0, 20.0]}]},
     "range end 5.0 in t.toml: .*below the stall speed"),
    ({"design": "sobol", "samples": 8, "factors": [{"path": "guidance", "range": [0.0, 1.0]}]},
     "factor 'guidance' in t.toml is not a number, so it cannot have a range"),
    ({"design": "latin-hypercube", "samples": 8, "factors": [{"path": "sim.dt_s", "range": [0.0, 0.1], "scale": "log"}]},
     "must have lo > 0 for scale = \"log\""),
    ({"factors": [{"path": "sim.dt_s", "range": [0.01, 0.1]}]}, "gives a range, which needs a sampled design"),
    ({"factors": [{"path": "sim.dt_s", "levels": [0.1], "range": [0.01, 0.1]}]}, "needs either levels = \\[...\\] or range"),
    ({"factors": [{"path": "sim.dt_s", "levels": [0.1], "step": 1}]}, "unknown key 'step' in factor 1 of t.toml"),
    ({"factors": [{"path": "sim.dt_s", "levels": [0.1]}, {"path": "sim.dt_s", "levels": [0.2]}]}, "appears twice"),
    ({"replicates": 0}, "replicates in t.toml must be an integer with 1 <= replicates"),
    ({"replicates": 2.5}, "replicates in t.toml must be an integer"),
    ({"design": "grid"}, "unknown design 'grid' in t.toml; choose one of: full-factorial, latin-hypercube, sobol"),
    ({"design": "sobol"}, "design 'sobol' in t.toml needs samples = N"),
    ({"design": "sobol", "samples": 100}, "must be a power of 2 for design 'sobol' .* got 100; use 64 or 128"),
    ({"samples": 10}, "samples in t.toml applies to the sampled designs"),
    ({"hold": "trees"}, "unknown hold 'trees' in t.toml; choose one of: none, forest, noise"),
    ({"root_seed": -1}, "root_seed in t.toml must be an integer with 0 <= root_seed"),
    ({"root_seed": 2**63}, r"root_seed in t.toml must be an integer with 0 <= root_seed < 2\*\*63, got 9223372036854775808"),
    ({"replicate": 3}, "unknown key 'replicate' in t.toml; allowed keys: name, root_seed, replicates"),
    ({"base": {"sensor": ["generic-2d"]}}, "unknown key 'sensor' in \\[base\\] of t.toml; allowed keys:"),
    ({"base": {"forest": {"seed": 4}}}, "sets seed; forests are drawn from root_seed"),
    ({"base": {"sensors": ["generic-2d"], "aircraft": "glider"}}, "\\[base\\] of t.toml: unknown aircraft 'glider'"),
]


@pytest.mark.parametrize("change, message", BAD, ids=[str(i) for i in range(len(BAD))])
def test_bad_sweep_files_name_the_problem(change, message):
    data = {"name": "t", "replicates": 2, "base": BASE, "factors": [], **change}
    with pytest.raises(InputError, match=message):
        sweep_from_mapping(data, source="t.toml")


@pytest.mark.parametrize("text, message", [
    ("replicates = 0\n", "replicates in .* must be an integer with 1 <= replicates"),
    ('[[factors]]\npath = "nowhere.x"\nlevels = [1]\n', "unknown factor path 'nowhere.x'"),
    ("replicates = [\n", "is not valid TOML"),
    (None, "does not exist"),
])
@pytest.mark.parametrize("command", ["plan", "run"])
def test_bad_sweep_file_one_line_exit_2_nothing_written(run_cli, tmp_path, text, message, command):
    f = tmp_path / "bad.toml"
    if text is not None:
        f.write_text(text)
    out = tmp_path / "out"
    args = ["sweep", command, f] + (["-o", out, "--quiet"] if command == "run" else [])
    r = run_cli(*args)
    assert r.code == 2, r.err
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("uasim: error: ") and "Traceback" not in r.err
    assert __import__("re").search(message, lines[0]), lines[0]
    assert not out.exists()


def test_plan_command_prints_the_design(run_cli, tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('replicates = 3\n[base]\nsensors = ["generic-2d"]\n[[factors]]\npath = "guidance"\n'
                 'levels = ["pid", "l1"]\n')
    r = run_cli("sweep", "plan", f)
    assert r.code == 0, r.err
    assert "design points  2" in r.out and "runs           6" in r.out and "guidance: pid, l1" in r.out
    assert math.isfinite(len(r.out))


def test_the_shipped_example_plans_the_papers_comparison():
    from pathlib import Path

    plan = build_plan(load_sweep(Path(__file__).parents[2] / "examples" / "lidar-resolution.toml"))
    assert len(plan.points) == 6 and plan.spec.replicates >= 100 and len(plan.runs) == 6 * plan.spec.replicates
    resolutions = {c.sensor_configs[1].horizontal_resolution_deg for c in plan.configs}
    densities = {c.forest_config.density_per_m2 for c in plan.configs}
    assert resolutions == {1.0, 5.0} and len(densities) == 3
