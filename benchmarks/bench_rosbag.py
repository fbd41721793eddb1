"""Recording benchmark: what a ROS 2 bag (``uasim fly --bag``) adds to the default mission's wall time.

The default ``uasim fly`` mission and suite (IMU, 1-degree 2-D LIDAR, camera counted for its SWaP only,
no ``--cameras``) is flown alternately without and with a bag, ``REPEATS`` times each. The flight's wall
time is ``FlightRun.timings_s["flight"]`` (the simulation, with the recorder watching when recording:
the LIDAR then takes its full echo model for every scan, which gives each return's intensity, ring,
time and label) and the bag's is ``timings_s["bag"]`` (building, serialising, compressing and writing
every message). ``recording_overhead_fraction`` = (median flight with recording + median bag writing)
/ median flight without, minus 1; the issue's target is at most 0.15.
"""

from __future__ import annotations

import statistics
import tempfile
from pathlib import Path

REPEATS = 5


def run() -> list[dict]:
    from uasim.pipeline import FlyConfig, run_flight

    config = FlyConfig()
    run_flight(config)  # warm: numba compiles, imports
    with tempfile.TemporaryDirectory(prefix="uasim-bench-bag-") as tmp:
        run_flight(config, bag=Path(tmp) / "warm.mcap")
        plain, recorded, written, sizes = [], [], [], []
        for k in range(REPEATS):
            plain.append(run_flight(config).timings_s["flight"])
            bag = Path(tmp) / f"run{k}.mcap"
            timings = run_flight(config, bag=bag).timings_s
            recorded.append(timings["flight"])
            written.append(timings["bag"])
            sizes.append(bag.stat().st_size)
    base = statistics.median(plain)
    with_bag = statistics.median(recorded)
    bag_s = statistics.median(written)
    note = f"default mission, {REPEATS} alternating repeats, medians"
    return [
        {"name": "recording_overhead_fraction", "value": round((with_bag + bag_s) / base - 1.0, 4), "unit": "fraction",
         "target": "<= 0.15", "note": note},
        {"name": "recording_flight_s", "value": round(with_bag, 4), "unit": "s",
         "note": f"flight with the recorder (without: {base:.4f} s)"},
        {"name": "recording_bag_write_s", "value": round(bag_s, 4), "unit": "s", "note": "writing the bag"},
        {"name": "recording_bag_mb", "value": round(statistics.median(sizes) / 1e6, 3), "unit": "MB",
         "note": "the default mission's .mcap (zstd chunks)"},
    ]
