"""Sweep benchmark: the Dask path's speed-up on 2 workers, its per-run overhead, and runs per second.

A fixed 16-run sweep (the default forest and loop, 1-degree 2-D LIDAR and a Hokuyo UTM-30LX as the two
design points, 8 replicates) is run through ``uasim.sweep.run_sweep`` on a LocalCluster of 1 worker and
of 2 workers, in alternation, ``REPEATS`` times each:

- ``sweep_speedup_2_workers``: wall time of the whole ``run_sweep`` call (planning, warm-up, cluster
  start and close, the flights, results and report) on 1 worker / on 2 workers, medians;
- ``sweep_speedup_2_workers_runs``: the same for the flights alone (first task submitted to last
  result, ``SweepOutcome.runs_s``);
- ``sweep_overhead_vs_direct``: the 1-worker flights phase against calling ``run_flight`` +
  ``run_record`` on the same 16 configs in a loop in this (warm) process: runs_s / loop_s - 1, as a
  percentage (the Dask path's cost per run: serialising the config, scheduling, the record's trip back,
  writing its part);
- ``sweep_runs_per_s``: runs per second of wall time on 2 workers, whole call;
- ``sweep_startup_s``: planning, warm-up and cluster start on 2 workers (before the first task).
"""

from __future__ import annotations

import shutil
import statistics
import tempfile
import time
from pathlib import Path

REPEATS = 3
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
    tmp = Path(tempfile.mkdtemp(prefix="uasim-bench-sweep-"))
    try:
        for rep in range(REPEATS):
            t0 = time.perf_counter()
            for c in configs:
                run_record(run_flight(c))
            loops.append(time.perf_counter() - t0)
            for n in (1, 2):
                out = tmp / f"w{n}-{rep}"
                t0 = time.perf_counter()
                outcome = run_sweep(spec, out, workers=n)
                walls[n].append(time.perf_counter() - t0)
                runs[n].append(outcome.runs_s)
                if n == 2:
                    startup.append(outcome.startup_s)
                shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    med = statistics.median
    n_runs = len(configs)
    note = f"{n_runs} runs (default mission; 2-D 1 deg LIDAR and Hokuyo UTM-30LX), median of {REPEATS}"
    return [
        {"name": "sweep_speedup_2_workers", "value": round(med(walls[1]) / med(walls[2]), 3), "unit": "x",
         "target": ">= 1.7", "note": f"whole run_sweep call, 1 worker / 2 workers; {note}",
         "wall_1_worker_s": round(med(walls[1]), 2), "wall_2_workers_s": round(med(walls[2]), 2)},
        {"name": "sweep_speedup_2_workers_runs", "value": round(med(runs[1]) / med(runs[2]), 3), "unit": "x",
         "note": f"flights phase only (first submit to last result); {note}"},
        {"name": "sweep_overhead_vs_direct", "value": round(100.0 * (med(runs[1]) / med(loops) - 1.0), 2),
         "unit": "%", "target": "<= 5", "note": f"1-worker flights phase vs run_flight in a loop; {note}",
         "direct_loop_s": round(med(loops), 2), "runs_1_worker_s": round(med(runs[1]), 2)},
        {"name": "sweep_runs_per_s", "value": round(n_runs / med(walls[2]), 3), "unit": "runs/s",
         "note": f"2 workers, whole call; {note}"},
        {"name": "sweep_startup_s", "value": round(med(startup), 2), "unit": "s",
         "note": "2 workers: planning, warm-up flight here and on each worker, cluster start"},
    ]


if __name__ == "__main__":
    import json

    for row in run():
        print(json.dumps(row))
