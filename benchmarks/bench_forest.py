"""Forest generation benchmark: seconds, peak memory and file size to generate and write N trees.

Each size runs in a fresh subprocess so its peak resident memory (ru_maxrss) is its own.
"""

from __future__ import annotations

import json
import math
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SIZES = (10_000, 100_000, 1_000_000)
DENSITY_PER_M2 = 0.01  # the paper's densest realistic forest; 1M trees cover 10 km x 10 km


def _one(n: int, suffix: str) -> dict:
    from uasim.forestgen.forest import ForestConfig, generate_forest
    from uasim.forestgen.usd import write_usd

    side = math.sqrt(n / DENSITY_PER_M2)
    config = ForestConfig(size_m=(side, side), density_per_m2=DENSITY_PER_M2, seed=1)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"forest{suffix}"
        t0 = time.perf_counter()
        forest = generate_forest(config)
        t1 = time.perf_counter()
        write_usd(forest, path)
        t2 = time.perf_counter()
        size = path.stat().st_size
    return {
        "trees": len(forest.table),
        "generate_s": t1 - t0,
        "write_s": t2 - t1,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "file_bytes": size,
    }


def run() -> list[dict]:
    rows = []
    for n in SIZES:
        for suffix in (".usdc",) if n > 100_000 else (".usdc", ".usda"):
            out = subprocess.run(
                [sys.executable, __file__, str(n), suffix], check=True, capture_output=True, text=True
            ).stdout
            r = json.loads(out)
            tag = f"{n // 1000}k" if n < 1_000_000 else f"{n // 1_000_000}M"
            fmt = suffix.lstrip(".")
            rows += [
                {"name": f"forest_{tag}_generate_and_write_s_{fmt}", "value": round(r["generate_s"] + r["write_s"], 3),
                 "unit": "s", "trees": r["trees"], "generate_s": round(r["generate_s"], 3),
                 "write_s": round(r["write_s"], 3)},
                {"name": f"forest_{tag}_peak_rss_{fmt}", "value": round(r["peak_rss_mb"], 1), "unit": "MB"},
                {"name": f"forest_{tag}_file_size_{fmt}", "value": round(r["file_bytes"] / 1e6, 2), "unit": "MB"},
            ]
    return rows


if __name__ == "__main__":
    print(json.dumps(_one(int(sys.argv[1]), sys.argv[2])))
