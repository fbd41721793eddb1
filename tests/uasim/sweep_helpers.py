"""Run functions for the sweep engine's fault tests, importable by worker processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path


def fly(config):
    """The real flight and its record (what a sweep runs by default)."""
    from uasim.pipeline import run_flight, run_record

    return run_record(run_flight(config))


def fail_on_replicate(config, replicate_seed: int):
    """Raise inside the run for the replicate whose run seed is ``replicate_seed``; fly the others."""
    if config.seed == replicate_seed:
        raise RuntimeError(f"sensor driver crashed at seed {config.seed}")
    return fly(config)


def kill_worker_once(config, marker_dir: str, seed: int):
    """Kill this worker process (SIGKILL, as the OOM killer does) the first time the run with run seed
    ``seed`` starts; every later attempt flies normally."""
    marker = Path(marker_dir) / f"killed-{config.seed}-{config.case_id()}"
    if config.seed == seed and not marker.exists():
        marker.write_text("killed\n")
        os.kill(os.getpid(), signal.SIGKILL)
    return fly(config)


def kill_worker_always(config, seed: int):
    """Kill this worker process every time the run with run seed ``seed`` starts."""
    if config.seed == seed:
        os.kill(os.getpid(), signal.SIGKILL)
    return fly(config)


def fly_checking_threads(config):
    """Fly, after checking that this worker runs with one thread per pool and without Dask's malloc
    trimming (uasim.sweep.engine's settings); raise otherwise, which the sweep records as an error."""
    import numba

    from uasim.threads import open3d_threads

    problems = []
    if os.environ.get("MALLOC_TRIM_THRESHOLD_") is not None:
        problems.append(f"MALLOC_TRIM_THRESHOLD_={os.environ['MALLOC_TRIM_THRESHOLD_']}")
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
        if os.environ.get(name) != "1":
            problems.append(f"{name}={os.environ.get(name)}")
    if numba.get_num_threads() != 1:
        problems.append(f"numba threads {numba.get_num_threads()}")
    if open3d_threads() != 1:
        problems.append(f"Open3D threads {open3d_threads()}")
    if problems:
        raise RuntimeError("worker settings: " + ", ".join(problems))
    return fly(config)


# Success probabilities of the stand-in flight, by the suite's range sensor.
STUB_SUCCESS = {"generic-2d": 0.3, "generic-2d-5deg": 0.35, "hokuyo-utm-30lx": 0.5, "velodyne-vlp16": 0.995}
# Mean energy per km of the stand-in flight (its draws spread +-50 J/km around these).
STUB_ENERGY_J_PER_KM = {"generic-2d": 3400.0, "generic-2d-5deg": 3400.0, "hokuyo-utm-30lx": 3300.0, "velodyne-vlp16": 3600.0}
_STUB_INTS = ("waypoints_reached", "waypoints_total", "avoidance_maneuvers", "trees_in_range", "trees_detected",
              "lidar_hits", "collision_seen")


def stub_flight(config, delay_s: float = 0.0):
    """A stand-in flight for search tests: completed with the probability ``STUB_SUCCESS`` gives the
    suite's range sensor, decided by one uniform draw from the run seed (so every candidate of a
    replicate shares it: common random numbers), with an energy per km around ``STUB_ENERGY_J_PER_KM``.
    Waits ``delay_s`` seconds first."""
    import time

    import numpy as np

    if delay_s:
        time.sleep(delay_s)
    name = next(c.name for c in config.sensor_configs if c.name in STUB_SUCCESS)
    u, noise = np.random.default_rng(config.seed).random(2)
    ok = u < STUB_SUCCESS[name]
    return {"outcome": "completed" if ok else "collision", "collision_what": "" if ok else "crown",
            "energy_per_km_j": STUB_ENERGY_J_PER_KM[name] + 100.0 * (noise - 0.5), **{k: 0 for k in _STUB_INTS}}


def fail_on_replicate_stub(config, replicate_seed: int):
    """:func:`stub_flight`, but raise for the replicate whose run seed is ``replicate_seed``."""
    if config.seed == replicate_seed:
        raise RuntimeError(f"sensor driver crashed at seed {config.seed}")
    return stub_flight(config)


def _toml_value(value) -> str:
    """A value in TOML's inline syntax (JSON's, but for tables, which TOML writes ``{ k = v }``)."""
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + " }"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(value)


def write_toml(path: Path, data: dict) -> Path:
    """A sweep or search file from plain data: ``base`` and ``candidates`` (when tables) as tables,
    ``factors`` as an array of tables, everything else (nested tables too) inline."""
    tables = [k for k in ("base", "candidates") if isinstance(data.get(k), dict)]
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if k not in (*tables, "factors")]
    for table in tables:
        if table in data:
            lines.append(f"[{table}]")
            lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in data[table].items()]
    for f in data.get("factors", []):
        lines.append("[[factors]]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in f.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def start_in_own_group(cmd: list[str], out: Path, parts: int, cwd: Path | None = None) -> subprocess.Popen:
    """``cmd`` as a process-group leader, returned once ``out/results`` holds ``parts`` parts (killed on failure)."""
    # SIGINT as in a foreground job: a test runner started in the background (make test &) ignores it,
    # and its children would inherit that
    proc = subprocess.Popen(cmd, cwd=cwd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and len(list((out / "results").glob("part-*.parquet"))) < parts:
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.05)
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    return proc


def stable(results):
    """A results table without what changes from run to run (times, attempts), in run_id order."""
    return results.drop(columns=["wall_s", "attempts"]).sort_values("run_id").reset_index(drop=True)
