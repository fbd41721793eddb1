"""Run functions for the sweep engine's fault tests, importable by worker processes."""

from __future__ import annotations

import os
import signal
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
