"""Sweep benchmark: the Dask path's speed-up on 2 workers, its per-run overhead, and runs per second.

A fixed 16-run sweep (the default forest and loop, 1-degree 2-D LIDAR and a Hokuyo UTM-30LX as the two
design points, 8 replicates) is run through ``uasim.sweep.run_sweep`` on a LocalCluster of 1 worker and
of 2 workers, in alternation, ``REPEATS`` times each:

- ``sweep_speedup_2_workers``: wall time of the whole ``run_sweep`` call (planning, warm-up, cluster
  start and close, the flights, results and report) on 1 worker / on 2 workers, the median of the
  ratios of each repeat (the host's load drifts, so each ratio compares runs minutes apart at most);
- ``sweep_speedup_2_workers_runs``: the same for the flights alone (first task submitted to last
  result, ``SweepOutcome.runs_s``);
- ``sweep_overhead_vs_direct``: the 1-worker flights phase against calling ``run_flight`` +
  ``run_record`` on the same 16 configs in a loop in this (warm) process, with the same one-thread
  caps as a worker (``uasim.threads.limited_threads(1)``): runs_s / loop_s - 1, as a percentage (the
  Dask path's cost per run: serialising the config, scheduling, the record's trip back, writing its
  part);
- ``sweep_task_vs_direct_paired``: the per-run overhead of the Dask path measured in pairs: each
  flight called directly, then the same config as one task on a warm 1-worker cluster (submit to
  result), the median ratio minus 1. Pairs seconds apart cancel the host's drift, which moves loops
  minutes apart by 20 % and more;
- ``sweep_dispatch_overhead``: the 1-worker flights phase against the sum of the flights' own times
  measured inside the tasks (what the Dask path adds between flights), and
  ``sweep_flight_in_worker_vs_direct``: those in-task times against the direct loop (the same flights
  in a worker process); the two make up ``sweep_overhead_vs_direct``;
- ``sweep_runs_per_s``: runs per second of wall time on 2 workers, whole call;
- ``sweep_startup_s``: planning, warm-up and cluster start on 2 workers (before the first task);
- ``sweep_fixed_cost_s``: everything but the flights on 2 workers (start-up, results, report, close).
"""

from __future__ import annotations

import shutil
import statistics
import tempfile
import time
from pathlib import Path

REPEATS = 4
SWEEP = {
    "name": "bench-sweep",
    "root_seed": 11,
    "replicates": 8,
    "base": {"sensors": ["mems-imu", "generic-2d"]},
    "factors": [{"path": "sensors", "levels": [["mems-imu", "generic-2d"], ["mems-imu", "hokuyo-utm-30lx"]]}],
}


def run() -> list[dict]:
    from uasim.pipeline import run_flight, run_record
    from uasim.sweep.design import build_plan
    from uasim.threads import limited_threads
    from uasim.sweep.engine import run_sweep
    from uasim.sweep.spec import sweep_from_mapping

    spec = sweep_from_mapping(SWEEP, source="bench-sweep")
    plan = build_plan(spec)
    configs = [plan.config_for(i) for i in range(len(plan.runs))]
    for c in configs[:2]:  # warm this process (imports, kernels) before the direct loop
        run_flight(c)

    loops = []
    walls = {1: [], 2: []}
    runs = {1: [], 2: []}
    startup = []
    fixed = []
    in_task = []
    tmp = Path(tempfile.mkdtemp(prefix="uasim-bench-sweep-"))
    try:
        for rep in range(REPEATS):
            # Alternate the order within a repeat (direct, 1, 2 workers; then 2, 1, direct), so a drift
            # of the host's speed does not favour one of them.
            steps = ("direct", 1, 2) if rep % 2 == 0 else (2, 1, "direct")
            for step in steps:
                if step == "direct":
                    with limited_threads(1):
                        t0 = time.perf_counter()
                        for c in configs:
                            run_record(run_flight(c))
                        loops.append(time.perf_counter() - t0)
                    continue
                n = step
                out = tmp / f"w{n}-{rep}"
                t0 = time.perf_counter()
                outcome = run_sweep(spec, out, workers=n)
                walls[n].append(time.perf_counter() - t0)
                runs[n].append(outcome.runs_s)
                if n == 1:
                    in_task.append(float(outcome.results["wall_s"].sum()))
                if n == 2:
                    startup.append(outcome.startup_s)
                    fixed.append(walls[2][-1] - outcome.runs_s)
                shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    paired = _paired_overhead(plan, configs)
    med = statistics.median
    n_runs = len(configs)
    # Ratios are taken within each repeat (the host's load drifts over minutes), then the median.
    speedup = med([a / b for a, b in zip(walls[1], walls[2])])
    speedup_runs = med([a / b for a, b in zip(runs[1], runs[2])])
    overhead = med([a / b - 1.0 for a, b in zip(runs[1], loops)])
    dispatch = med([a / b - 1.0 for a, b in zip(runs[1], in_task)])
    in_worker = med([a / b - 1.0 for a, b in zip(in_task, loops)])
    note = f"{n_runs} runs (default mission; 2-D 1 deg LIDAR and Hokuyo UTM-30LX), median of {REPEATS}"
    return [
        {"name": "sweep_speedup_2_workers", "value": round(speedup, 3), "unit": "x",
         "target": ">= 1.7", "note": f"whole run_sweep call, 1 worker / 2 workers; {note}",
         "wall_1_worker_s": round(med(walls[1]), 2), "wall_2_workers_s": round(med(walls[2]), 2)},
        {"name": "sweep_speedup_2_workers_runs", "value": round(speedup_runs, 3), "unit": "x",
         "note": f"flights phase only (first submit to last result); {note}"},
        {"name": "sweep_overhead_vs_direct", "value": round(100.0 * overhead, 2),
         "unit": "%", "target": "<= 5", "note": f"1-worker flights phase vs run_flight in a loop; {note}",
         "direct_loop_s": round(med(loops), 2), "runs_1_worker_s": round(med(runs[1]), 2)},
        {"name": "sweep_task_vs_direct_paired", "value": round(100.0 * (med(paired) - 1.0), 2), "unit": "%",
         "target": "<= 5", "note": f"per run: one flight as a Dask task on a warm 1-worker cluster (submit to "
                                   f"result) / the same flight called directly just before, median of "
                                   f"{len(paired)} pairs (pairs cancel the host's drift)"},
        {"name": "sweep_dispatch_overhead", "value": round(100.0 * dispatch, 2), "unit": "%",
         "note": "1 worker: flights phase / the sum of the flights' own times (inside the tasks) - 1: what "
                 "scheduling, serialising and writing results add per run"},
        {"name": "sweep_flight_in_worker_vs_direct", "value": round(100.0 * in_worker, 2), "unit": "%",
         "note": "the sum of the flights' own times in the 1-worker sweep / the direct loop - 1 (the same "
                 "flights, in a worker process instead of this one)"},
        {"name": "sweep_runs_per_s", "value": round(n_runs / med(walls[2]), 3), "unit": "runs/s",
         "note": f"2 workers, whole call; {note}"},
        {"name": "sweep_startup_s", "value": round(med(startup), 2), "unit": "s",
         "note": "2 workers: planning, warm-up flight here and on each worker, cluster start"},
        {"name": "sweep_fixed_cost_s", "value": round(med(fixed), 2), "unit": "s",
         "note": "2 workers: the whole call minus the flights phase (start-up, results, report, close)"},
    ]


def _paired_overhead(plan, configs) -> list[float]:
    """Per flight, in alternation: run_flight + run_record called here, then the same config as one
    task (uasim.sweep.engine.execute_run) on a warm 1-worker cluster; the ratios task / direct."""
    from uasim.pipeline import run_flight, run_record
    import dask

    from uasim.sweep.engine import _client, _close, _dask_config, _warm_config, _warm_worker, execute_run
    from uasim.threads import limited_threads

    with dask.config.set(_dask_config(2)):
        client, cluster = _client(1, None, 2)
    ratios = []
    try:
        client.run(_warm_worker, _warm_config(plan, 0))
        for c in configs[:2]:
            client.submit(execute_run, {"run_id": 0, "config": c, "run_fn": None}, pure=False).result()
        with limited_threads(1):
            for _ in range(REPEATS):
                for i, c in enumerate(configs):
                    t0 = time.perf_counter()
                    run_record(run_flight(c))
                    direct = time.perf_counter() - t0
                    t0 = time.perf_counter()
                    client.submit(execute_run, {"run_id": i, "config": c, "run_fn": None}, pure=False).result()
                    ratios.append((time.perf_counter() - t0) / direct)
    finally:
        _close(client, cluster)
    return ratios


if __name__ == "__main__":
    import json

    for row in run():
        print(json.dumps(row))
