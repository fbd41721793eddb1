"""Run uasim's benchmarks; print one JSON object per line: {"name", "value", "unit", ...}.

Usage: python benchmarks/run.py [--only SUBSTRING ...]

Each benchmarks/bench_*.py module exposes ``run() -> list[dict]``. Machines here are shared and noisy,
so the benchmarks report medians of repeats and ratios measured within one run.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
MODULES = ("bench_forest", "bench_scenes", "bench_trees", "bench_lidar", "bench_camera", "bench_mission", "bench_sweep",
           "bench_search", "bench_rosbag", "bench_feasibility")


def _machine() -> str:
    """CPU model and core count, for quoting figures with the machine they came from."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            model = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{model}, {os.cpu_count()} cores"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", action="append", default=[], help="run modules whose name contains this")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(HERE))
    machine = _machine()
    for name in MODULES:
        if args.only and not any(s in name for s in args.only):
            continue
        if not (HERE / f"{name}.py").exists():
            continue
        module = importlib.import_module(name)
        for row in module.run():
            row.setdefault("machine", machine)
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
