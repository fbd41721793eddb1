"""Recording benchmark: what a ROS 2 bag (``uasim fly --bag``) adds to the default mission's flight time.

The default ``uasim fly`` mission and suite (IMU, 1-degree 2-D LIDAR, camera counted for its SWaP only,
no ``--cameras``) is flown alternately without and with a bag, ``REPEATS`` times each. Measured around
the flight (``uasim.pipeline._fly``: the simulation, with the recorder watching when recording, the
LIDAR then taking its full echo model for every scan to give each return's intensity, ring, time and
label; and the summary) and around the bag's writing (``uasim.ros.record.write_flight_bag``: building,
encoding, compressing and writing every message):

- ``recording_overhead_fraction``: (median flight with recording + median bag writing) / median flight
  without, minus 1, in wall time (the issue's target: at most 0.15);
- ``recording_overhead_cpu_fraction``: the same in this process's CPU time, which other jobs on a
  shared machine disturb far less than wall time.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

REPEATS = 5


def _timing(module, name: str, sink: list):
    """Wrap ``module.name`` to append (cpu s, wall s) of each call to ``sink``; return the original."""
    original = getattr(module, name)

    def timed(*args, **kwargs):
        c0, w0 = time.process_time(), time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            sink.append((time.process_time() - c0, time.perf_counter() - w0))

    setattr(module, name, timed)
    return original


def run() -> list[dict]:
    import uasim.pipeline as pipeline
    import uasim.ros.record as record
    from uasim.pipeline import FlyConfig, run_flight

    config = FlyConfig()
    flights, bags, sizes = [], [], []
    fly, write = _timing(pipeline, "_fly", flights), _timing(record, "write_flight_bag", bags)
    try:
        with tempfile.TemporaryDirectory(prefix="uasim-bench-bag-") as tmp:
            run_flight(config)  # warm: numba compiles, imports
            run_flight(config, bag=Path(tmp) / "warm.mcap")
            flights.clear(), bags.clear()
            plain, recorded = [], []
            for k in range(REPEATS):
                run_flight(config)
                plain.append(flights.pop())
                bag = Path(tmp) / f"run{k}.mcap"
                run_flight(config, bag=bag)
                recorded.append(flights.pop())
                sizes.append(bag.stat().st_size)
    finally:
        pipeline._fly, record.write_flight_bag = fly, write
    med = lambda rows, i: statistics.median(r[i] for r in rows)  # noqa: E731
    note = f"default mission, {REPEATS} alternating repeats, medians"
    out = []
    for i, (suffix, what) in enumerate((("_cpu", "CPU time"), ("", "wall time"))):
        base, with_rec, bag_s = med(plain, i), med(recorded, i), med(bags, i)
        out.append({"name": f"recording_overhead{suffix}_fraction", "value": round((with_rec + bag_s) / base - 1.0, 4),
                    "unit": "fraction", "target": "<= 0.15",
                    "note": f"{note}, {what}: flight {base:.3f} s, with the recorder {with_rec:.3f} s, "
                            f"writing the bag {bag_s:.3f} s"})
    out.append({"name": "recording_bag_mb", "value": round(statistics.median(sizes) / 1e6, 3), "unit": "MB",
                "note": "the default mission's .mcap (zstd chunks)"})
    return out
