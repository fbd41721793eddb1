"""The sweep engine on real dask.distributed clusters: worker counts, resume after SIGKILL, faults."""

import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from tests.uasim import sweep_helpers
from uasim.errors import InputError
from uasim.sweep.design import build_plan
from uasim.sweep.engine import gather_results, run_sweep
from uasim.sweep.spec import sweep_from_mapping

# A small forest and one 80 m leg: a flight takes a fraction of a second.
BASE = {
    "sensors": ["mems-imu", "generic-2d"],
    "forest": {"size_m": [300.0, 300.0], "density_per_m2": 0.002, "clearing_radius_m": 10.0},
    "mission_overrides": {"waypoints_m": [[80.0, 0.0, 10.0]], "start_m": [0.0, 0.0, 10.0], "start_heading_deg": 0.0,
                          "return_to_origin": False},
}
SWEEP = {"name": "engine-test", "root_seed": 5, "replicates": 8, "base": BASE,
         "factors": [{"path": "sensor.generic-2d.horizontal_resolution_deg", "levels": [1.0, 5.0]}]}
REQUIRED = ["run_id", "case_id", "replicate", "seed", "sensor.generic-2d.horizontal_resolution_deg", "outcome",
            "energy_used_j", "energy_per_km_j", "sensor_energy_j", "distance_m", "duration_s", "waypoints_reached",
            "avoidance_maneuvers", "min_clearance_m", "map_detected_fraction", "total_mass_kg", "sensor_mass_kg",
            "sensor_power_w", "wall_s", "error"]


def _spec(**changes):
    return sweep_from_mapping({**SWEEP, **changes}, source="engine-test.toml")


def _write_sweep_file(path: Path, **changes) -> Path:
    """The sweep as a TOML file."""
    return sweep_helpers.write_toml(path, {**SWEEP, **changes})


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The sweep on one local worker."""
    out = tmp_path_factory.mktemp("ref") / "sweep"
    calls = []
    outcome = run_sweep(_spec(), out, workers=1, progress=lambda *a: calls.append(a))
    outcome.progress_calls = calls
    return outcome


def test_one_worker_runs_every_planned_flight_and_writes_the_folder(reference):
    res = reference.results
    assert reference.planned == reference.finished == reference.ran_now == 16
    assert res["run_id"].tolist() == list(range(16)) and res["error"].eq("").all()
    assert set(REQUIRED) <= set(res.columns)
    assert set(res["outcome"]) <= {"completed", "collision", "timeout"}
    out = reference.out_dir
    for name in ("sweep.json", "plan.parquet", "results.parquet", "results.csv", "report.md"):
        assert (out / name).is_file(), name
    assert pd.read_csv(out / "results.csv")["run_id"].tolist() == list(range(16))
    # Progress: (done, total, successes), from 0 to every run, never going back.
    calls = reference.progress_calls
    assert calls[0] == (0, 16, 0) and calls[-1] == (16, 16, int((res["outcome"] == "completed").sum()))
    assert all(a[0] <= b[0] and a[2] <= b[2] for a, b in zip(calls, calls[1:]))
    on_disk = pd.read_parquet(out / "results.parquet")
    pd.testing.assert_frame_equal(on_disk, res)
    # Each record is what a direct run_flight of the planned config gives.
    plan = build_plan(_spec())
    direct = sweep_helpers.fly(plan.config_for(5))
    row = res.iloc[5]
    assert row["outcome"] == direct["outcome"] and row["energy_used_j"] == direct["energy_used_j"]


def test_two_workers_give_the_same_results_as_one(reference, tmp_path):
    # Each flight also checks its worker's settings: one thread per pool, no malloc trimming.
    two = run_sweep(_spec(), tmp_path / "two", workers=2, report=False, run_fn=sweep_helpers.fly_checking_threads)
    assert two.workers == 2 and two.results["error"].eq("").all(), two.results["error"].unique()
    pd.testing.assert_frame_equal(sweep_helpers.stable(two.results), sweep_helpers.stable(reference.results))


def _sweep_in_own_group(sweep_file: Path, out: Path, parts: int, *, quiet: bool = True) -> subprocess.Popen:
    """`uasim sweep run` as a process-group leader on 1 worker, returned once ``parts`` parts exist."""
    cmd = [sys.executable, "-c", "from uasim.cli.main import main; main()", "sweep", "run", str(sweep_file), "-o", str(out),
           "--workers", "1"] + (["--quiet"] if quiet else [])
    return sweep_helpers.start_in_own_group(cmd, out, parts)


def test_sigkill_of_the_process_group_then_the_same_command_resumes(reference, tmp_path):
    sweep_file = _write_sweep_file(tmp_path / "engine-test.toml")
    out = tmp_path / "killed"
    proc = _sweep_in_own_group(sweep_file, out, parts=3, quiet=False)  # with the progress bar
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(30)
    parts = list((out / "results").glob("part-*.parquet"))
    assert 3 <= len(parts) < 16, "the kill must land mid-sweep"
    assert not (out / "results.parquet").exists()
    partial = gather_results(out, write=False)
    assert partial["run_id"].is_unique and len(partial) == sum(len(pd.read_parquet(p)) for p in (out / "results").iterdir())

    resumed = run_sweep(sweep_file, out, workers=1)
    assert resumed.ran_now == 16 - len(partial)  # finished runs are not flown again
    kept = resumed.results.set_index("run_id").loc[partial["run_id"], "wall_s"]
    assert kept.tolist() == partial["wall_s"].tolist()  # their records are the ones written before the kill
    assert len(list((out / "results").glob("part-*.parquet"))) == 1  # merged once the sweep ended
    pd.testing.assert_frame_equal(sweep_helpers.stable(resumed.results), sweep_helpers.stable(reference.results))
    again = run_sweep(sweep_file, out, workers=1, report=False)  # a finished sweep runs nothing
    assert again.ran_now == 0 and again.finished == 16


def test_ctrl_c_stops_cleanly_and_the_same_command_resumes(reference, tmp_path):
    sweep_file = _write_sweep_file(tmp_path / "engine-test.toml")
    out = tmp_path / "interrupted"
    proc = _sweep_in_own_group(sweep_file, out, parts=2)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C sends: the whole foreground process group
    try:
        err = proc.communicate(timeout=60)[1].decode()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    lines = [line for line in err.strip().splitlines() if line.startswith("uasim:")]
    assert len(lines) == 1 and lines[0] == err.strip().splitlines()[-1]  # one line, the last
    assert lines[-1].startswith("uasim: interrupted; ") and "run the same command again to resume" in lines[-1]
    assert "Traceback" not in err
    saved = gather_results(out, write=False)
    assert 2 <= len(saved) < 16
    resumed = run_sweep(sweep_file, out, workers=1, report=False)
    assert resumed.ran_now == 16 - len(saved)
    pd.testing.assert_frame_equal(sweep_helpers.stable(resumed.results), sweep_helpers.stable(reference.results))


def test_a_run_that_raises_is_recorded_and_the_sweep_goes_on(reference, tmp_path):
    seed = int(reference.results.loc[reference.results["replicate"] == 1, "seed"].iloc[0])
    out = run_sweep(_spec(), tmp_path / "err", workers=2, report=True,
                    run_fn=functools.partial(sweep_helpers.fail_on_replicate, replicate_seed=seed))
    res = out.results
    bad = res["replicate"] == 1
    assert out.finished == 16 and bad.sum() == 2
    assert (res.loc[bad, "outcome"] == "error").all()
    assert res.loc[bad, "error"].str.contains("RuntimeError: sensor driver crashed at seed").all()
    assert res.loc[bad, "energy_used_j"].isna().all() and (res.loc[bad, "sensor_mass_kg"] > 0).all()
    good = sweep_helpers.stable(res[~bad])
    pd.testing.assert_frame_equal(good, sweep_helpers.stable(reference.results[~bad]).reset_index(drop=True), check_like=True)
    assert (tmp_path / "err" / "report.md").is_file()


def test_a_worker_killed_mid_run_is_replaced_and_its_run_retried(reference, tmp_path):
    seed = int(reference.results.loc[reference.results["replicate"] == 2, "seed"].iloc[0])
    markers = tmp_path / "markers"
    markers.mkdir()
    out = run_sweep(_spec(replicates=3), tmp_path / "kill", workers=2, report=False,
                    run_fn=functools.partial(sweep_helpers.kill_worker_once, marker_dir=str(markers), seed=seed))
    res = out.results
    hit = res["replicate"] == 2
    assert len(list(markers.iterdir())) == 2  # each of the replicate's two runs killed its worker once
    assert (res.loc[hit, "attempts"] == 2).all() and (res.loc[~hit, "attempts"] == 1).all()
    assert res["error"].eq("").all()
    ref = reference.results[reference.results["replicate"] < 3]
    pd.testing.assert_frame_equal(sweep_helpers.stable(res), sweep_helpers.stable(ref))


def test_a_run_that_always_kills_its_worker_ends_as_an_error_after_the_retries(reference, tmp_path):
    seed = int(reference.results.loc[reference.results["replicate"] == 0, "seed"].iloc[0])
    out = run_sweep(_spec(replicates=2, max_retries=1), tmp_path / "dead", workers=2, report=False,
                    run_fn=functools.partial(sweep_helpers.kill_worker_always, seed=seed))
    res = out.results
    dead = res["replicate"] == 0
    assert out.finished == 4 and (res.loc[dead, "outcome"] == "error").all()
    assert res.loc[dead, "error"].str.contains("worker died 2 times").all()
    assert (res.loc[~dead, "outcome"] != "error").all()


def test_an_existing_cluster_by_address(reference, tmp_path):
    dask = Path(sys.executable).parent / "dask"
    sched_file = tmp_path / "scheduler.json"
    root = Path(__file__).parents[2]
    env = {**os.environ, "PYTHONPATH": str(root), "DASK_CONFIG": str(root / "examples" / "dask")}
    scheduler = subprocess.Popen([str(dask), "scheduler", "--scheduler-file", str(sched_file), "--port", "0",
                                  "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    worker = None
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        worker = subprocess.Popen([str(dask), "worker", "--scheduler-file", str(sched_file), "--nthreads", "1",
                                   "--nworkers", "1", "--no-dashboard", "--preload", "uasim.sweep._worker"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        out = run_sweep(_spec(replicates=2), tmp_path / "ext", scheduler=address, report=False)
        assert out.workers == 1
        from distributed import Client

        with Client(address, timeout="20s") as client:  # the shipped worker settings took effect
            seen = list(client.run(lambda: (os.environ.get("MALLOC_TRIM_THRESHOLD_"),
                                            os.environ.get("OMP_NUM_THREADS"))).values())
        assert seen == [(None, "1")]
        ref = reference.results[reference.results["replicate"] < 2]
        pd.testing.assert_frame_equal(sweep_helpers.stable(out.results), sweep_helpers.stable(ref))
    finally:
        for p in (worker, scheduler):
            if p is not None:
                p.terminate()
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()


def test_unreachable_scheduler_is_one_clear_error(tmp_path, run_cli, monkeypatch):
    monkeypatch.setattr("uasim.sweep.engine.SCHEDULER_TIMEOUT_S", 2)
    sweep_file = _write_sweep_file(tmp_path / "s.toml", replicates=1)
    r = run_cli("sweep", "run", sweep_file, "-o", tmp_path / "out", "--scheduler", "tcp://127.0.0.1:9", "--quiet")
    assert r.code == 2 and "cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'" in r.err
    assert len(r.err.strip().splitlines()) == 1


def test_a_different_sweep_into_a_non_empty_folder_is_refused(reference, tmp_path, run_cli):
    other = _write_sweep_file(tmp_path / "other.toml", replicates=9)
    r = run_cli("sweep", "run", other, "-o", reference.out_dir, "--quiet")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1
    assert "holds another sweep ('engine-test', 16 runs" in r.err and "give a new folder" in r.err
    stray = tmp_path / "stray"
    stray.mkdir()
    (stray / "notes.txt").write_text("mine\n")
    with pytest.raises(InputError, match="is not empty and holds no sweep"):
        run_sweep(_spec(), stray)
    assert sorted(p.name for p in stray.iterdir()) == ["notes.txt"]


def test_report_and_replay_commands(reference, tmp_path, run_cli):
    r = run_cli("sweep", "report", reference.out_dir)
    assert r.code == 0, r.err
    assert "runs           16/16" in r.out
    row = reference.results.iloc[3]
    r = run_cli("sweep", "replay", reference.out_dir, "3", "-o", tmp_path / "replay", "--quiet")
    assert r.code == 0, r.err
    summary = json.loads((tmp_path / "replay" / "summary.json").read_text())
    assert summary["outcome"] == row["outcome"] and summary["energy_used_j"] == row["energy_used_j"]
    assert summary["seed"] == row["seed"] and summary["forest_seed"] == row["forest_seed"]
    r = run_cli("sweep", "replay", reference.out_dir, "99", "-o", tmp_path / "r99", "--quiet")
    assert r.code == 2 and "run_id must be an integer with 0 <= run_id < 16, got 99" in r.err
    r = run_cli("sweep", "report", tmp_path)
    assert r.code == 2 and "holds no sweep" in r.err


_WARM_UP_PROBE = """
import json, sys, threading
from uasim.sweep.engine import ClusterSession

start = threading.Thread.start

def probe(self):
    if self.name == "uasim-warm-up":
        names = ("pxr.Usd", "pxr.UsdGeom", "pxr.UsdUtils", "open3d", "distributed", "scipy.spatial")
        print(json.dumps({name: name in sys.modules for name in names}))
        raise SystemExit(0)
    return start(self)

threading.Thread.start = probe
ClusterSession(1, None, 0, warm=object()).client()
"""


def test_the_warm_up_thread_starts_after_every_compiled_library_is_loaded():
    """USD's libraries take the GIL while they load: the warm-up thread opening them while the main
    thread opens distributed's deadlocked a sweep for good. They are loaded before the thread starts."""
    out = subprocess.run([sys.executable, "-c", _WARM_UP_PROBE], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert all(loaded.values()), loaded
