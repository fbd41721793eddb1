"""`uasim sweep search`: search files, the search over Dask with a stand-in flight, resume after a
SIGKILL, the report, one tiny real search, and bad input."""

import functools
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tests.uasim import sweep_helpers
from uasim.errors import InputError
from uasim.sweep.design import replicate_seeds, seed_rows
from uasim.sweep.search import CONFIRM_STREAM, load_search, plan_search, run_search, search_from_mapping
from uasim.sweep.spec import sweep_from_mapping

ROOT = Path(__file__).parents[2]
SUITES = [["mems-imu", "velodyne-vlp16"], ["mems-imu", "generic-2d"], ["mems-imu", "hokuyo-utm-30lx"]]
BASE = {"sensors": ["mems-imu", "generic-2d"], "forest": {"size_m": [300.0, 300.0], "density_per_m2": 0.002}}
SEARCH = {"name": "search-test", "root_seed": 5, "target": {"probability": 0.7, "delta": 0.15}, "batch": 5,
          "confirm_replicates": 10, "base": BASE, "candidates": {"sensors": SUITES}}


def _spec(**changes):
    return search_from_mapping({**SEARCH, **changes}, source="search-test.toml")


def _decision(outcome) -> tuple:
    d = outcome.decision
    return (d.status, d.winner, d.search_runs, d.confirmation,
            [(c.candidate, c.status, c.runs, c.successes, c.history) for c in d.candidates])


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The search with the stand-in flight on one local worker."""
    out = tmp_path_factory.mktemp("search") / "ref"
    events = []
    outcome = run_search(_spec(), out, workers=1, run_fn=sweep_helpers.stub_flight, progress=events.append)
    outcome.events = events
    return outcome


def test_candidates_are_ranked_by_the_objective_and_fly_common_replicates():
    plan = plan_search(_spec())
    assert plan.order == [1, 2, 0]  # generic-2d 0.205 kg, Hokuyo 0.385 kg, VLP-16 0.845 kg
    assert [plan.label(c) for c in plan.order] == ["mems-imu,generic-2d", "mems-imu,hokuyo-utm-30lx",
                                                   "mems-imu,velodyne-vlp16"]
    by_power = plan_search(_spec(objective="sensor_power_w"))
    assert by_power.order == [1, 0, 2]  # 3.12 W, 8.12 W, 8.52 W
    # Ties (the same mass and power) keep the file's order.
    tied = plan_search(_spec(candidates={"sensors": [["mems-imu", "generic-2d-5deg"], ["mems-imu", "generic-2d"]]}))
    assert tied.order == [0, 1]
    # Search replicate r flies what replicate r of a sweep with the same root seed flies, at every candidate.
    sweep = sweep_from_mapping({"name": "s", "root_seed": 5, "replicates": 6, "base": BASE}, source="s.toml")
    flights = [plan.flights(r) for r in (_request("search", 1, 0, 6), _request("search", 0, 0, 6))]
    for a, b in zip(*flights):
        assert (a[1].seed, a[1].forest_seed_used) == (b[1].seed, b[1].forest_seed_used)
    assert [f[1].seed for f in flights[0]] == replicate_seeds(sweep)[:, 0].tolist()
    # The confirmation's replicates come from another stream: none of the search's seeds.
    confirm = seed_rows(5, np.arange(200), stream=CONFIRM_STREAM)
    assert not set(confirm[:, 0].tolist()) & set(seed_rows(5, np.arange(2000))[:, 0].tolist())


def _request(stage, candidate, start, stop):
    from uasim.sweep.sequential import Request

    return Request(stage, candidate, start, stop)


def test_the_search_rejects_the_light_suites_certifies_the_first_good_one_and_confirms_it(reference):
    d = reference.decision
    assert d.status == "certified" and d.winner == 0  # the VLP-16 (the stand-in's 99.5 %)
    assert [c.status for c in d.candidates] == ["rejected", "rejected", "certified"]
    res = reference.results
    assert len(res) == reference.recorded == reference.flown_now == d.search_runs + 10
    search = res[res["stage"] == "search"]
    for c in d.candidates:  # the recorded flights are the ones each test counted
        rows = search[search["candidate"] == c.candidate]
        assert sorted(rows["replicate"]) == list(range(c.runs))
        assert int((rows["outcome"] == "completed").sum()) == c.successes
    confirm = res[res["stage"] == "confirm"]
    assert sorted(confirm["replicate"]) == list(range(10)) and set(confirm["candidate"]) == {0}
    assert d.confirmation.successes == int((confirm["outcome"] == "completed").sum())
    # The same replicate flew the same forest and noise at each candidate it reached.
    assert (search.groupby("replicate")[["seed", "forest_seed", "noise_seed"]].nunique() == 1).all().all()
    assert reference.events[-1]["stage"] == "confirm" and reference.events[0]["label"] == "mems-imu,generic-2d"
    assert [e["search_runs"] for e in reference.events if e["stage"] == "search"] == list(range(5, d.search_runs + 1, 5))


def test_the_folder_and_report(reference):
    out = reference.out_dir
    for name in ("search-spec.json", "results.parquet", "results.csv", "search.md", "search.json", "sequential.png",
                 "candidates.png"):
        assert (out / name).is_file(), name
    s = json.loads((out / "search.json").read_text())
    assert s["status"] == "certified" and s["winner"]["label"] == "mems-imu,velodyne-vlp16"
    assert [c["status"] for c in s["candidates"]] == ["rejected", "rejected", "certified"]
    assert all(c["why"] for c in s["candidates"])
    fl = s["flights"]
    assert fl["search"] == reference.decision.search_runs and fl["fixed_n_design"] == 3 * fl["fixed_n_per_candidate"]
    md = (out / "search.md").read_text()
    assert "Wald's sequential probability ratio test of H0: p <= p0 = 0.7 against H1: p >= p1 = 0.85" in md
    assert "| 3 | mems-imu,velodyne-vlp16 | 0.845 kg | certified |" in md
    assert "Confirmation on 10 fresh forests" in md and "![each candidate's test](sequential.png)" in md
    on_disk = pd.read_parquet(out / "results.parquet")
    pd.testing.assert_frame_equal(on_disk, reference.results)
    # Run again into the same folder: nothing is flown, the same decision and report.
    again = run_search(_spec(), out, workers=1, run_fn=sweep_helpers.stub_flight)
    assert again.flown_now == 0 and _decision(again) == _decision(reference)
    assert json.loads((out / "search.json").read_text()) == s


def _search_in_own_group(search_file: Path, out: Path, parts: int) -> subprocess.Popen:
    """The stand-in search (0.1 s a flight) as a process-group leader on 1 worker, once ``parts`` parts exist."""
    code = ("import functools, sys; from tests.uasim.sweep_helpers import stub_flight; "
            "from uasim.sweep.search import run_search; "
            "run_search(sys.argv[1], sys.argv[2], workers=1, run_fn=functools.partial(stub_flight, delay_s=0.1))")
    return sweep_helpers.start_in_own_group([sys.executable, "-c", code, str(search_file), str(out)], out, parts, cwd=ROOT)


def test_sigkill_mid_search_then_the_same_search_resumes_to_the_same_decision(reference, tmp_path):
    search_file = tmp_path / "search-test.toml"
    sweep_helpers.write_toml(search_file, SEARCH)
    out = tmp_path / "killed"
    proc = _search_in_own_group(search_file, out, parts=12)  # past the first candidate's batches
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(30)
    kept = sum(len(pd.read_parquet(p)) for p in (out / "results").glob("part-*.parquet"))
    assert 12 <= kept < reference.recorded, "the kill must land mid-search"
    assert not (out / "search.md").exists()
    resumed = run_search(search_file, out, workers=1, run_fn=sweep_helpers.stub_flight)
    assert resumed.flown_now == reference.recorded - kept  # what was recorded is not flown again
    assert _decision(resumed) == _decision(reference)
    pd.testing.assert_frame_equal(sweep_helpers.stable(resumed.results), sweep_helpers.stable(reference.results))


def test_a_smaller_budget_is_undecided_and_a_larger_one_resumes_it(reference, tmp_path):
    out = tmp_path / "budget"
    short = run_search(_spec(), out, workers=1, run_fn=sweep_helpers.stub_flight, max_runs=12, report=False)
    assert short.decision.status == "undecided" and short.decision.search_runs == 12
    assert short.decision.confirmation is None
    more = run_search(_spec(), out, workers=1, run_fn=sweep_helpers.stub_flight)
    assert more.flown_now == reference.recorded - 12 and _decision(more) == _decision(reference)


def test_an_objective_estimated_from_flights_ranks_the_candidates_after_one_batch_of_each(tmp_path):
    spec = _spec(objective="energy_per_km_j", confirm_replicates=0)
    events = []
    out = run_search(spec, tmp_path / "energy", workers=1, run_fn=sweep_helpers.stub_flight, progress=events.append)
    # The stand-in's energies: Hokuyo 3300, generic-2d 3400, VLP-16 3600 J/km (+-50).
    assert out.plan.order == [2, 1, 0]
    assert [e["candidate"] for e in events if e["stage"] == "rank"] == [2, 1, 0]
    d = out.decision
    assert d.status == "certified" and d.winner == 0
    search = out.results[out.results["stage"] == "search"]
    assert len(search) == d.search_runs == out.flown_now  # the ranking round is counted once
    assert all(len(search[search["candidate"] == c]) >= 5 for c in range(3))
    s = out.summary
    assert s["objective_estimated"] and s["candidates"][0]["objective"] == pytest.approx(
        search[(search["candidate"] == 2) & (search["replicate"] < 5)]["energy_per_km_j"].mean())
    assert "estimated from 5 flights of every candidate" in s["statement"]
    with pytest.raises(InputError, match=r"--max-runs must be at least batch x candidates = 15"):
        run_search(spec, tmp_path / "small", max_runs=10)
    assert not (tmp_path / "small").exists()  # refused before the folder is made


def test_flights_that_raise_count_as_failures_and_are_reported(tmp_path):
    spec = _spec(candidates={"sensors": SUITES[:2]}, confirm_replicates=0)
    seed = int(seed_rows(5, [1])[0, 0])
    out = run_search(spec, tmp_path / "err", workers=1,
                     run_fn=functools.partial(sweep_helpers.fail_on_replicate_stub, replicate_seed=seed))
    res = out.results
    bad = res["seed"] == seed
    assert bad.any() and (res.loc[bad, "outcome"] == "error").all()
    assert res.loc[bad, "error"].str.contains("RuntimeError: sensor driver crashed at seed").all()
    s = out.summary
    flown = [c for c in s["candidates"] if c["runs"] > 1]
    assert flown and all(c["errors"] == 1 for c in flown)
    assert "count as failures" in (tmp_path / "err" / "search.md").read_text()


def test_a_tiny_real_search_through_the_command_line(tmp_path, run_cli):
    # Real flights (one 80 m leg in a small forest), to check the path a shipped search takes.
    base = {**BASE, "mission_overrides": {"waypoints_m": [[80.0, 0.0, 10.0]], "start_m": [0.0, 0.0, 10.0],
                                          "start_heading_deg": 0.0, "return_to_origin": False}}
    data = {**SEARCH, "base": base, "candidates": {"sensors": SUITES[1:]}, "target": {"probability": 0.5, "delta": 0.3},
            "batch": 2, "confirm_replicates": 2, "max_runs": 4}
    path = tmp_path / "tiny.toml"
    sweep_helpers.write_toml(path, data)
    r = run_cli("sweep", "search", path, "-o", tmp_path / "real", "--workers", "1")
    assert r.code == 0, r.err
    s = json.loads((tmp_path / "real" / "search.json").read_text())
    assert r.out.splitlines()[0] == f"search         search-test: {s['status']}"
    assert f"flights        {s['flights']['search']} search + {s['flights']['confirmation']} confirmation" in r.out
    assert "search         #1 mems-imu,generic-2d: " in r.err  # a line per batch
    res = pd.read_parquet(tmp_path / "real" / "results.parquet")
    assert res["error"].eq("").all(), res["error"].unique()
    assert set(res["outcome"]) <= {"completed", "collision", "timeout", "altitude_violation"}
    assert s["flights"]["search"] <= 4
    for c in s["candidates"]:
        rows = res[(res["stage"] == "search") & (res["candidate"] == c["candidate"])]
        assert len(rows) == c["runs"] and int((rows["outcome"] == "completed").sum()) == c["successes"]


T = SEARCH["target"]
BAD = [
    ({"target": None}, "search-test.toml needs target = { probability = <p0>, confidence = 0.95 }"),
    ({"target": {"confidence": 0.95}}, "target in search-test.toml needs probability = <p0>"),
    ({"target": {**T, "probability": 1.2}}, "target.probability must satisfy 0 < target.probability < 1, got 1.2 in"),
    ({"target": {**T, "probability": "high"}}, "target.probability must be a finite number, got 'high' in"),
    ({"target": {**T, "delta": 0.4}}, "target.delta must satisfy 0 < target.delta < 1 - target.probability = 0.3"),
    ({"target": {**T, "confidence": 1.0}}, "target.confidence must satisfy 0 < target.confidence < 1, got 1.0"),
    ({"target": {**T, "beta": 0}}, "target.beta must satisfy 0 < target.beta < 1, got 0"),
    ({"target": {**T, "outcome": "collision"}}, "unknown target outcome 'collision' in search-test.toml; choose one of: completed"),
    ({"target": {**T, "alpha": 0.05}}, "unknown key 'alpha' in target in search-test.toml; allowed keys: outcome,"),
    ({"target": 0.9}, "target in search-test.toml must be a table of target keys"),
    ({"batch": 0}, "batch must be an integer >= 1, got 0"),
    ({"confirm_replicates": -5}, "confirm_replicates must be an integer >= 0, got -5"),
    ({"max_runs": 0}, "max_runs in search-test.toml must be an integer with 1 <= max_runs"),
    ({"objective": "weight"}, "unknown objective 'weight' in search-test.toml; choose one of: sensor_mass_kg"),
    ({"replicates": 10}, "unknown key 'replicates' in search-test.toml; allowed keys:"),
    ({"candidates": [["mems-imu"]]}, "candidates in search-test.toml must be a table ([candidates])"),
    ({"candidates": {"sensors": []}}, "levels of factor 'sensors' in search-test.toml must be a non-empty list"),
    ({"candidates": {"sensor.generic-2d.wings": [1]}}, "unknown field 'wings' in factor path"),
    ({"candidates": {"aircraft.battery_wh": [60.0, -1.0]}}, "battery_wh must be > 0, got -1.0"),
    ({"candidates": {"sensors": [["mems-imu", "no-such-lidar"]]}}, "no-such-lidar"),
    ({"base": {"sensors": ["mems-imu"], "forest": {"seed": 3}}}, "sets seed; forests are drawn from root_seed"),
]


@pytest.mark.parametrize("changes, message", BAD, ids=[m[:32] for _, m in BAD])
def test_bad_search_files_are_one_line_and_exit_2(tmp_path, run_cli, changes, message):
    data = {k: v for k, v in {**SEARCH, **changes}.items() if v is not None}
    path = tmp_path / "search-test.toml"
    sweep_helpers.write_toml(path, data)
    r = run_cli("sweep", "search", path, "-o", tmp_path / "out", "--quiet")
    assert r.code == 2, r.err
    lines = r.err.replace(str(path), "search-test.toml").strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("uasim: error: ") and message in lines[0], r.err
    assert not (tmp_path / "out").exists()


def test_bad_command_lines_and_folders_are_one_line_and_exit_2(reference, tmp_path, run_cli):
    path = tmp_path / "search-test.toml"
    sweep_helpers.write_toml(path, SEARCH)
    cases = [
        (("--max-runs", "0"), "--max-runs must be >= 1, got 0"),
        (("--workers", "0"), "--workers must be >= 1, got 0"),
        (("--workers", "1", "--scheduler", "tcp://127.0.0.1:9"), "give workers (a local cluster) or a scheduler"),
    ]
    for extra, message in cases:
        r = run_cli("sweep", "search", path, "-o", tmp_path / "out", "--quiet", *extra)
        assert r.code == 2 and len(r.err.strip().splitlines()) == 1 and message in r.err, r.err
    r = run_cli("sweep", "search", tmp_path / "missing.toml", "-o", tmp_path / "out")
    assert r.code == 2 and "does not exist" in r.err
    (tmp_path / "broken.toml").write_text("target = [\n")
    r = run_cli("sweep", "search", tmp_path / "broken.toml", "-o", tmp_path / "out")
    assert r.code == 2 and "is not valid TOML" in r.err
    other = tmp_path / "other.toml"
    sweep_helpers.write_toml(other, {**SEARCH, "target": {"probability": 0.6, "delta": 0.15}})
    r = run_cli("sweep", "search", other, "-o", reference.out_dir, "--quiet")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1
    assert "holds another search ('search-test', 3 candidates, id" in r.err
    r = run_cli("sweep", "report", reference.out_dir)
    assert r.code == 2 and "holds a design search, not a sweep; run the same 'uasim sweep search'" in r.err
    stray = tmp_path / "stray"
    stray.mkdir()
    (stray / "notes.txt").write_text("mine\n")
    with pytest.raises(InputError, match="is not empty and holds no search"):
        run_search(_spec(), stray)
    assert not (tmp_path / "out").exists()


def test_the_shipped_example_is_a_valid_search():
    spec = load_search(ROOT / "examples" / "lightest-suite.toml")
    plan = plan_search(spec)
    assert spec.objective == "sensor_mass_kg" and plan.k >= 3
    masses = [plan.known[c]["sensor_mass_kg"] for c in plan.order]
    assert masses == sorted(masses)
