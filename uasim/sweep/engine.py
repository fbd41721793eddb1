"""Running a sweep: every planned flight through dask.distributed, resumable and fault tolerant.

:func:`run_sweep` plans the sweep (every file and value checked before anything starts), then runs each
flight as one Dask task on a worker process with one thread: a ``LocalCluster`` it starts and closes,
or an existing cluster (``dask scheduler`` / ``dask worker``) by address. A bounded window of tasks is
in flight, fed from ``as_completed``; each task returns a flat record (:func:`uasim.pipeline.run_record`),
never a flight's arrays.

The output folder::

    DIR/sweep.json              what the folder holds: the sweep's id, its file's content, the version
    DIR/plan.parquet            every planned run: run_id, case_id, point, replicate, seeds, factors,
                                the suite's mass and power
    DIR/results/part-NNNNN.parquet
                                finished runs, each batch a part written to a temporary file and
                                renamed as it arrives; merged into one part when the call ends
    DIR/results.parquet, DIR/results.csv
                                the plan joined with every finished run (at the end, and on report)
    DIR/report.md, *.png        the statistics (uasim.sweep.report)

Faults: running the same sweep into the same folder resumes it (finished runs are kept, not redone; a
run is never written twice), after Ctrl-C or a SIGKILL of the whole process group alike. A flight that
raises is recorded with outcome ``error`` and its message, and the sweep goes on. A worker process that
dies (killed, out of memory) is replaced by its nanny and its run retried, up to ``max_retries`` times,
then recorded as ``error``. A different sweep into a non-empty folder is refused.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uasim import __version__
from uasim.errors import InputError
from uasim.fileio import atomic_path

__all__ = ["RESULT_COLUMNS", "SweepOutcome", "execute_run", "gather_results", "planned_config", "read_sweep_meta",
           "run_sweep", "sweep_meta"]

# What a task returns beyond the run record.
TASK_COLUMNS = ("run_id", "wall_s", "error", "attempts")
_INT_COLUMNS = ("run_id", "waypoints_reached", "waypoints_total", "avoidance_maneuvers", "trees_in_range",
                "trees_detected", "lidar_hits", "collision_seen", "attempts")
SCHEDULER_TIMEOUT_S = 20  # seconds to reach an existing scheduler before giving up
_PART_RE = re.compile(r"^part-(\d{5,})\.parquet$")
_ERROR_CHARS = 500


def _record_fields() -> list[str]:
    from uasim.pipeline import RECORD_FIELDS

    return list(RECORD_FIELDS)


# The record's own seeds and masses come from the plan; these are the columns a part holds.
def _part_columns() -> list[str]:
    skip = {"seed", "forest_seed", "noise_seed", "sensor_mass_kg", "sensor_power_w", "total_mass_kg"}
    return ["run_id"] + [c for c in _record_fields() if c not in skip] + ["wall_s", "error", "attempts"]


RESULT_COLUMNS = ("run_id", "case_id", "replicate", "seed", "<factor paths>", "outcome", "energy_used_j",
                  "energy_per_km_j", "sensor_energy_j", "distance_m", "duration_s", "waypoints_reached",
                  "avoidance_maneuvers", "min_clearance_m", "map_detected_fraction", "total_mass_kg",
                  "sensor_mass_kg", "sensor_power_w", "wall_s", "error")


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` did. Times in seconds: ``startup_s`` (planning, warm-up, cluster start),
    ``runs_s`` (first task submitted to last result), ``wall_s`` (the whole call), and ``phases_s``
    (plan, cluster_and_warm_up_here, warm_up_workers, runs, gather, report, close_wait)."""

    out_dir: Path
    planned: int
    finished: int
    ran_now: int
    successes: int
    errors: int
    startup_s: float
    runs_s: float
    wall_s: float
    workers: int
    results: Any  # pandas DataFrame
    phases_s: dict = field(default_factory=dict)


# -- the task ----------------------------------------------------------------------------------------
def _fly_record(config, bag: str | None = None, bag_record: str = "all") -> dict[str, Any]:
    from uasim.pipeline import run_flight, run_record

    return run_record(run_flight(config, bag=bag, bag_record=bag_record))


def _one_line(exc: BaseException) -> str:
    text = " ".join(f"{type(exc).__name__}: {exc}".split())
    return text[:_ERROR_CHARS]


def bag_path(bag_dir: Path, run_id: int) -> Path:
    """Where a sweep keeps the ROS 2 bag of run ``run_id``: ``bags/run-<run_id>.mcap`` in its folder."""
    return Path(bag_dir) / f"run-{int(run_id):06d}.mcap"


def error_record(run_id: int, message: str, *, wall_s: float = math.nan, attempts: int = 1) -> dict[str, Any]:
    """The part row of a run that produced no flight: outcome ``error``, metrics NaN."""
    row: dict[str, Any] = {c: math.nan for c in _part_columns()}
    row.update(run_id=int(run_id), outcome="error", error=message or "error", wall_s=float(wall_s),
               attempts=int(attempts), waypoints_reached=-1, waypoints_total=-1, avoidance_maneuvers=-1,
               trees_in_range=-1, trees_detected=-1, lidar_hits=-1, collision_what="", collision_seen=-1)
    return row


def execute_run(payload: dict[str, Any]) -> dict[str, Any]:
    """Fly one planned run (a Dask task): its record, or an error record carrying the exception's message.

    ``payload`` holds ``run_id``, ``config`` (the run's FlyConfig) and ``run_fn`` (config -> record;
    None for :func:`uasim.pipeline.run_flight` + :func:`uasim.pipeline.run_record`), and may hold
    ``bag`` (a ``.mcap`` path) with ``record`` ("all" or "failures"): the flight's ROS 2 bag.
    """
    from uasim.threads import limit_threads

    t0 = time.perf_counter()
    limit_threads(1)  # numba's thread count is per calling thread: cap the one that runs the flight
    run_fn = payload.get("run_fn")
    if run_fn is None and payload.get("bag") is not None:
        bag, mode = payload["bag"], payload["record"]
        run_fn = lambda config: _fly_record(config, bag=bag, bag_record=mode)  # noqa: E731
    run_fn = run_fn or _fly_record
    try:
        record = dict(run_fn(payload["config"]))
    except Exception as exc:  # noqa: BLE001 - any failure of one flight is that run's result, not the sweep's
        logging.getLogger("uasim.sweep").debug("run %s failed:\n%s", payload["run_id"], traceback.format_exc())
        return error_record(payload["run_id"], _one_line(exc), wall_s=time.perf_counter() - t0)
    row = {c: record.get(c, math.nan) for c in _part_columns()}
    row.update(run_id=int(payload["run_id"]), wall_s=time.perf_counter() - t0, error="", attempts=1)
    return row


def _attempts_on_scheduler(dask_scheduler=None, keys=()) -> dict[str, int]:
    """How many times each task ran: 1 plus the worker deaths it was caught in (the scheduler's count)."""
    out = {}
    for key in keys:
        ts = dask_scheduler.tasks.get(key)
        out[key] = 1 + (int(ts.suspicious) if ts is not None else 0)
    return out


# -- the folder --------------------------------------------------------------------------------------
def sweep_meta(plan) -> dict[str, Any]:
    """What sweep.json records, and what the report reads: the sweep's id, its spec and design."""
    spec = plan.spec
    return {
        "sweep_id": plan.sweep_id,
        "name": spec.name,
        "design": spec.design,
        "replicates": spec.replicates,
        "samples": spec.samples,
        "root_seed": spec.root_seed,
        "hold": spec.hold,
        "factors": [f.to_dict() for f in spec.factors],
        "points": len(plan.points),
        "runs": int(len(plan.runs)),
        "spec": spec.to_dict(),
        "uasim_version": __version__,
    }


def _write_json(path: Path, data: dict) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")


def _write_parquet(path: Path, frame) -> None:
    with atomic_path(path) as tmp:
        frame.to_parquet(tmp, index=False, engine="pyarrow", compression="zstd")


def prepare_folder(out_dir: Path, *, marker: str, meta: dict[str, Any], id_key: str, kind: str,
                   describe: Callable[[Mapping[str, Any]], str], first_files: Callable[[Path], None]) -> None:
    """Create the run folder ``out_dir``, or check that it already holds this very sweep or search.

    ``marker`` (``sweep.json``, ``search-spec.json``) names what a folder holds: ``meta``, whose
    ``id_key`` entry identifies the results. ``first_files(out_dir)`` writes what must exist before the
    marker (the sweep's plan); it also runs on a resume, for a folder killed between the two. A folder
    that holds another one (another id, or no marker while not empty) is refused, naming both
    (``describe(meta)``: the name and size).
    """
    from uasim.fileio import check_output_dir

    check_output_dir(out_dir, overwrite=True)  # where it is; what it holds is checked here
    meta_path = out_dir / marker
    if out_dir.is_dir() and any(out_dir.iterdir()):
        try:
            held = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            raise InputError(f"output folder {str(out_dir)!r} is not empty and holds no {kind}; "
                             "give a new or empty folder") from None
        if held.get(id_key) != meta[id_key]:
            raise InputError(
                f"output folder {str(out_dir)!r} holds another {kind} ({describe(held)}); this one is "
                f"{describe(meta)}: give a new folder to run it"
            )
        first_files(out_dir)
        (out_dir / "results").mkdir(exist_ok=True)
        return
    out_dir.mkdir(exist_ok=True)
    (out_dir / "results").mkdir(exist_ok=True)
    first_files(out_dir)
    _write_json(meta_path, meta)  # last: a folder with its marker has everything written before it


def _prepare_folder(out_dir: Path, plan) -> None:
    """Create ``out_dir`` for ``plan``, or check that it already holds this very sweep."""

    def plan_file(folder: Path) -> None:
        if not (folder / "plan.parquet").is_file():
            _write_parquet(folder / "plan.parquet", plan.runs)

    prepare_folder(out_dir, marker="sweep.json", meta=sweep_meta(plan), id_key="sweep_id", kind="sweep",
                   describe=lambda m: f"{m.get('name')!r}, {m.get('runs')} runs, id {m.get('sweep_id')}",
                   first_files=plan_file)


def _parts(out_dir: Path) -> list[Path]:
    folder = out_dir / "results"
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if _PART_RE.match(p.name))


def _clear_temporaries(out_dir: Path) -> None:
    """Remove temporary files a killed run left behind (they are never renamed into place)."""
    for folder in (out_dir, out_dir / "results"):
        if folder.is_dir():
            for p in folder.iterdir():
                if p.name.startswith(".") and p.is_file():
                    with contextlib.suppress(OSError):
                        p.unlink()


def _read_parts(out_dir: Path):
    import pandas as pd

    parts = _parts(out_dir)
    if not parts:
        return pd.DataFrame({c: [] for c in _part_columns()})
    frame = pd.concat([pd.read_parquet(p, engine="pyarrow") for p in parts], ignore_index=True)
    return frame.drop_duplicates("run_id", keep="first")


def gather_results(out_dir: str | os.PathLike, *, write: bool = True):
    """The plan joined with every finished run, by run_id (a pandas DataFrame); with ``write``, also
    ``results.parquet`` and ``results.csv`` in ``out_dir``. Unfinished runs are left out."""
    import pandas as pd

    out_dir = Path(out_dir)
    plan_path = out_dir / "plan.parquet"
    if not plan_path.is_file():
        raise InputError(f"{str(out_dir)!r} holds no sweep (no plan.parquet); run 'uasim sweep run' into it first")
    results = join_results(pd.read_parquet(plan_path, engine="pyarrow"), _read_parts(out_dir))
    if write:
        write_results(out_dir, results)
    return results


def join_results(plan, done):
    """The rows of ``plan`` (a table with ``run_id``) joined with the finished records ``done``, by
    run_id, in run_id order: the plan's columns, the record, then the suite's mass and power and the
    task's own columns. Planned runs without a record are left out."""
    results = plan.merge(done, on="run_id", how="inner", validate="one_to_one").sort_values("run_id")
    results = results.reset_index(drop=True)
    order = [c for c in plan.columns if c not in ("sensor_mass_kg", "sensor_power_w", "total_mass_kg")]
    order += [c for c in done.columns if c != "run_id" and c not in ("wall_s", "error", "attempts")]
    order += ["total_mass_kg", "sensor_mass_kg", "sensor_power_w", "wall_s", "error", "attempts"]
    return results[order]


def write_results(out_dir: Path, results) -> None:
    """``results.parquet`` and ``results.csv`` in ``out_dir``, each written atomically."""
    _write_parquet(out_dir / "results.parquet", results)
    with atomic_path(out_dir / "results.csv") as tmp:
        results.to_csv(tmp, index=False)


def read_sweep_meta(out_dir: str | os.PathLike) -> dict[str, Any]:
    """The sweep.json of the sweep folder ``out_dir`` (what :func:`sweep_meta` wrote); InputError if the
    folder holds no sweep or the file cannot be read."""
    meta_path = Path(out_dir) / "sweep.json"
    if not meta_path.exists() and (Path(out_dir) / "search-spec.json").is_file():
        raise InputError(f"{str(out_dir)!r} holds a design search, not a sweep; run the same 'uasim sweep search' "
                         "command again to rewrite its report (nothing is flown again)")
    try:
        return json.loads(meta_path.read_text())
    except FileNotFoundError:
        raise InputError(f"{str(out_dir)!r} holds no sweep (no sweep.json); run 'uasim sweep run' into it first") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read {str(meta_path)!r}: {exc}") from None


def planned_config(out_dir: str | os.PathLike, run_id: int):
    """The FlyConfig of run ``run_id`` of the sweep in ``out_dir``, rebuilt from its sweep.json; refused
    if the files it names have changed so that the plan is no longer the one that was run."""
    from uasim.sweep.design import build_plan
    from uasim.sweep.spec import spec_from_dict

    out_dir = Path(out_dir)
    meta = read_sweep_meta(out_dir)
    plan = build_plan(spec_from_dict(meta["spec"], source=str(out_dir / "sweep.json")))
    if plan.sweep_id != meta.get("sweep_id"):
        raise InputError(f"the files the sweep in {str(out_dir)!r} names have changed since it ran (plan id "
                         f"{plan.sweep_id}, was {meta.get('sweep_id')}); its runs cannot be flown again as they were")
    if isinstance(run_id, bool) or not isinstance(run_id, int) or not 0 <= run_id < len(plan.runs):
        raise InputError(f"run_id must be an integer with 0 <= run_id < {len(plan.runs)}, got {run_id!r}")
    return plan.config_for(run_id)


class _PartWriter:
    """Writes finished records as numbered parts, each atomically; numbering continues after a resume."""

    def __init__(self, out_dir: Path) -> None:
        self.folder = out_dir / "results"
        existing = [int(_PART_RE.match(p.name).group(1)) for p in _parts(out_dir)]
        self.next_index = max(existing, default=-1) + 1

    def write(self, records: list[dict[str, Any]]) -> None:
        import pandas as pd

        if not records:
            return
        frame = pd.DataFrame(records, columns=_part_columns())
        for c in _INT_COLUMNS:
            frame[c] = frame[c].astype("int64")
        self._write(frame)

    def _write(self, frame) -> Path:
        path = self.folder / f"part-{self.next_index:05d}.parquet"
        _write_parquet(path, frame)
        self.next_index += 1
        return path

    def compact(self) -> None:
        """Merge every part into one (written before the old ones are removed, so a kill in between
        leaves duplicates, which readers drop, and never a gap)."""
        parts = _parts(self.folder.parent)
        if len(parts) < 2:
            return
        merged = self._write(_read_parts(self.folder.parent))
        for p in parts:
            if p != merged:
                p.unlink()


# -- running -----------------------------------------------------------------------------------------
def _warm_config(plan, run_id: int):
    """A one-second flight for warming up: the given run's design point, carrying every sensor that
    any design point flies (each sensor model has kernels of its own to load); None if it cannot fly."""
    return warm_config(plan.spec.base, plan.points[int(plan.runs["point"].iloc[run_id])], plan.configs)


def warm_config(base: Mapping[str, Any], point: Mapping[str, Any], configs):
    """A one-second flight at ``point`` (factor path -> level, over ``base``) carrying every sensor of
    ``configs`` (each sensor model has kernels of its own to load); None if it cannot fly."""
    import copy

    from uasim.sweep.spec import apply_levels, fly_config

    kw = apply_levels(base, point)
    sim = kw.setdefault("sim", {})
    if not isinstance(sim, dict):
        return None
    sim["max_duration_s"] = 1.0
    try:
        first = fly_config(kw)
    except InputError:
        return None
    # The union of the points' sensors, by name (the first point's version of a name wins).
    sensors = {}
    for config in [first] + list(configs):
        for spec_text, resolved in zip(config.sensors, config.sensor_configs):
            sensors.setdefault(resolved.name, (spec_text, resolved))
    if len(sensors) == len(first.sensor_configs):
        return first
    out = copy.copy(first)
    object.__setattr__(out, "sensors", tuple(text for text, _ in sensors.values()))
    object.__setattr__(out, "sensor_configs", tuple(cfg for _, cfg in sensors.values()))
    return out


def _load_flight_libraries() -> None:
    """Import the compiled libraries a flight loads: USD, Open3D, numba's kernels, scipy's k-d trees.

    Called in the main thread before the warm-up flight starts in another while the cluster starts.
    CPython holds its GIL while it opens an extension module's shared library, and USD's libraries
    take the GIL in their static initialisers: one thread opening USD while the other opens any
    extension (distributed's imports do) deadlocks the two, for good. With every library loaded here
    first, the warm-up thread opens none.
    """
    import scipy.spatial  # noqa: F401
    from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdLux, UsdSemantics, UsdShade, UsdUtils, Vt  # noqa: F401

    import uasim.flightsim.simulate  # noqa: F401
    import uasim.pipeline  # noqa: F401
    import uasim.scenes.camera  # noqa: F401
    import uasim.scenes.lidar  # noqa: F401
    import uasim.scenes.loading  # noqa: F401


def _warm(config) -> float:
    """Fly ``config`` once and return the seconds it took: imports, numba's cached kernels (compiled
    first if the cache is cold) and Open3D's first scene, so the first planned run does not pay them."""
    from uasim.pipeline import run_flight

    t0 = time.perf_counter()
    if config is not None:
        with contextlib.suppress(Exception):  # a warm-up that fails only costs its run the same time later
            run_flight(config)
    return time.perf_counter() - t0


def _dask_config(max_retries: int) -> dict[str, Any]:
    """The Dask settings of a sweep's own cluster (``with dask.config.set(...)`` around its life)."""
    # distributed adds its defaults to dask's config when first imported: that must happen before the
    # settings are entered, or leaving them would take the defaults away with them.
    import distributed  # noqa: F401

    from uasim.threads import thread_env

    # A worker holds only the task it runs (saturation 1.0 with one thread): when it dies, only that
    # run counts the death toward its retries, not a run merely queued behind it.
    # The nanny's default environment for new workers sets MALLOC_TRIM_THRESHOLD_=65536, which makes
    # glibc hand freed memory back to the system at once; a flight frees and allocates arrays all the
    # time, and ran 14-22 % slower in such a worker than in a plain process (0-6 % without it, measured
    # in pairs of the same flight). Only the thread caps are kept.
    return {"distributed.scheduler.allowed-failures": int(max_retries),
            "distributed.scheduler.worker-saturation": 1.0,
            "distributed.nanny.pre-spawn-environ": thread_env(1),
            "distributed.admin.tick.limit": "10s"}


def _warm_worker(config) -> float:
    """:func:`_warm` on a worker, with its thread pools capped first (as :func:`execute_run` does), so
    the first kernels load their pools with one thread."""
    from uasim.threads import limit_threads

    limit_threads(1)
    return _warm(config)


def _client(workers: int | None, scheduler: str | None, max_retries: int):
    """A dask.distributed Client and the cluster it owns (None for an external scheduler); call it
    inside ``dask.config.set(_dask_config(max_retries))``."""
    from distributed import Client, LocalCluster

    from uasim.threads import thread_env

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s")
        except (OSError, TimeoutError) as exc:
            raise InputError(f"cannot reach the Dask scheduler at {scheduler!r}: {exc}") from None
        except ValueError as exc:
            raise InputError(f"scheduler address {scheduler!r} is not valid: {exc}") from None
        return client, None
    n = workers if workers is not None else (os.cpu_count() or 1)
    # The scheduler always serves HTTP (health checks; a dashboard where bokeh is installed): on a free
    # port, so several sweeps can run side by side.
    with _workers_ignore_ctrl_c():
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                               silence_logs=logging.ERROR, env=thread_env(1), preload=["uasim.sweep._worker"])
    return Client(cluster), cluster


def _close_then(client, cluster, settings) -> None:
    """Close the cluster, then leave its Dask settings (a nanny restarting a worker reads them)."""
    try:
        _close(client, cluster)
    finally:
        settings.__exit__(None, None, None)


def _close(client, cluster) -> None:
    """Close the client and the cluster it owns (None for an external one); errors are not results."""
    with contextlib.suppress(Exception):
        client.close(timeout=10)
    if cluster is not None:
        with contextlib.suppress(Exception):
            cluster.close(timeout=10)


@contextlib.contextmanager
def _workers_ignore_ctrl_c():
    """Start processes that ignore SIGINT: Ctrl-C reaches the whole process group, and the workers
    (and the nannies that restart them) should leave it to this process, which closes the cluster.

    An ignored signal stays ignored in a child process, and Python installs no handler of its own
    for a SIGINT it inherits as ignored.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class ClusterSession:
    """The Dask cluster of one sweep or search, started on first use and closed once.

    ``client()`` starts it the first time: the warm-up flight ``warm`` here (it compiles the kernels into
    numba's cache if that is cold) in a thread while the cluster starts, then on every worker, with the
    sweep's Dask settings (:func:`_dask_config`) entered for the cluster's life. ``close(wait=False)``
    starts the shut-down in a thread (the workers exit while the caller writes its results);
    ``join()`` waits for it. Times go into ``phases`` (``cluster_and_warm_up_here``, ``warm_up_workers``,
    ``close_wait``).
    """

    def __init__(self, workers: int | None, scheduler: str | None, max_retries: int, *, warm=None,
                 phases: dict[str, float] | None = None) -> None:
        self.workers, self.scheduler, self.max_retries, self.warm = workers, scheduler, max_retries, warm
        self.phases = phases if phases is not None else {}
        self._client = self._cluster = self._settings = self._closing = None
        self._closed = False
        self.n_workers = 0

    def client(self):
        if self._client is not None:
            return self._client
        import dask

        t0 = time.perf_counter()
        warming = None
        if self.warm is not None:
            import distributed  # noqa: F401 - its libraries too, before the thread starts (see below)

            _load_flight_libraries()
            warming = threading.Thread(target=_warm, args=(self.warm,), name="uasim-warm-up", daemon=True)
            warming.start()
        settings = dask.config.set(_dask_config(self.max_retries))
        settings.__enter__()
        try:
            client, cluster = _client(self.workers, self.scheduler, self.max_retries)
        except BaseException:
            settings.__exit__(None, None, None)
            raise
        finally:
            if warming is not None:
                warming.join()
        self._client, self._cluster, self._settings = client, cluster, settings
        self.phases["cluster_and_warm_up_here"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        if self.warm is not None:
            client.run(_warm_worker, self.warm)
        self.phases["warm_up_workers"] = time.perf_counter() - t0
        self.n_workers = (max(1, sum(client.nthreads().values())) if self.scheduler is not None
                          else (self.workers or os.cpu_count() or 1))
        return client

    def close(self, *, wait: bool = True) -> None:
        """Close the cluster (if it was started): now, or with ``wait=False`` in a thread (see :meth:`join`)."""
        if self._client is None or self._closed:
            return
        self._closed = True
        args = (self._client, self._cluster, self._settings)
        if wait:
            _close_then(*args)
            return
        self._closing = threading.Thread(target=_close_then, args=args, name="uasim-close-cluster", daemon=True)
        self._closing.start()

    def join(self) -> None:
        """Wait for a shut-down that :meth:`close` started in a thread."""
        if self._closing is not None:
            t0 = time.perf_counter()
            self._closing.join()
            self.phases["close_wait"] = time.perf_counter() - t0


def check_run_options(workers: int | None, scheduler: str | None, window: int | None = None) -> None:
    """InputError for a bad ``workers`` or ``window``, or for both ``workers`` and ``scheduler``."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise InputError(f"workers must be an integer >= 1, got {workers!r}")
    if workers is not None and scheduler is not None:
        raise InputError("give workers (a local cluster) or a scheduler address (an existing cluster), not both")
    if window is not None and (not isinstance(window, int) or window < 1):
        raise InputError(f"window must be an integer >= 1, got {window!r}")


def run_sweep(
    sweep,
    out_dir: str | os.PathLike,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int, int, int], None] | None = None,
    run_fn: Callable | None = None,
    window: int | None = None,
    report: bool = True,
    warm_up: bool = True,
) -> SweepOutcome:
    """Run (or resume) the sweep ``sweep`` (a SweepSpec or a sweep file path) into ``out_dir``.

    ``workers``: local worker processes (default: one per core); ``scheduler``: the address of an
    existing Dask scheduler instead (``tcp://host:8786``). ``progress(done, total, successes)`` is
    called as runs finish (``done`` counts the runs finished before a resume too). ``run_fn`` replaces
    the flight (config -> record; tests); ``window``: tasks in flight at once (default: twice the
    worker threads). Writes the results and, with ``report``, the report at the end.
    """
    from uasim.sweep.design import build_plan
    from uasim.sweep.spec import SweepSpec, load_sweep

    t_start = time.perf_counter()
    phases: dict[str, float] = {}
    check_run_options(workers, scheduler, window)
    spec = sweep if isinstance(sweep, SweepSpec) else load_sweep(sweep)
    plan = build_plan(spec)
    out_dir = Path(out_dir)
    _prepare_folder(out_dir, plan)
    _clear_temporaries(out_dir)
    finished = _read_parts(out_dir)
    done_ids = set(finished["run_id"].astype("int64").tolist())
    todo = [int(r) for r in plan.runs["run_id"] if int(r) not in done_ids]
    total = len(plan.runs)
    finished_before = total - len(todo)
    successes = int((finished["outcome"] == "completed").sum())
    ran = 0
    phases["plan"] = time.perf_counter() - t_start
    if progress is not None:
        progress(finished_before, total, successes)
    session = ClusterSession(workers, scheduler, spec.max_retries, phases=phases,
                             warm=_warm_config(plan, todo[0]) if todo and warm_up and run_fn is None else None)
    try:
        if todo:
            client = session.client()

            def on_batch(records: list[dict[str, Any]]) -> None:
                nonlocal ran, successes
                ran += len(records)
                successes += sum(row["outcome"] == "completed" for row in records)
                if progress is not None:
                    progress(finished_before + ran, total, successes)

            t0 = time.perf_counter()
            bag_dir = None
            if spec.record != "none":
                bag_dir = out_dir / "bags"
                bag_dir.mkdir(exist_ok=True)
            run_tasks(client, ((r, plan.config_for(r)) for r in todo), key_prefix=f"uasim-run-{plan.sweep_id}",
                      writer=_PartWriter(out_dir), run_fn=run_fn, window=window or 2 * session.n_workers,
                      on_batch=on_batch, record=spec.record, bag_dir=bag_dir)
            phases["runs"] = time.perf_counter() - t0
    except BaseException:
        session.close()
        raise
    # The cluster shuts down (its workers exit) while the results are gathered and reported.
    session.close(wait=False)
    try:
        t0 = time.perf_counter()
        _PartWriter(out_dir).compact()
        results = gather_results(out_dir)
        phases["gather"] = time.perf_counter() - t0
        if report:
            from uasim.sweep.report import write_report

            t0 = time.perf_counter()
            write_report(results, sweep_meta(plan), out_dir)
            phases["report"] = time.perf_counter() - t0
    finally:
        session.join()
    runs_s = phases.get("runs", 0.0)
    return SweepOutcome(
        out_dir=out_dir, planned=total, finished=int(len(results)), ran_now=ran,
        successes=int((results["outcome"] == "completed").sum()), errors=int((results["outcome"] == "error").sum()),
        startup_s=phases["plan"] + phases.get("cluster_and_warm_up_here", 0.0) + phases.get("warm_up_workers", 0.0),
        runs_s=runs_s, wall_s=time.perf_counter() - t_start, workers=session.n_workers, results=results,
        phases_s=phases,
    )


def run_tasks(client, runs: Iterable[tuple[int, Any]], *, key_prefix: str, writer: _PartWriter,
              run_fn: Callable | None, window: int,
              on_batch: Callable[[list[dict[str, Any]]], None] | None = None,
              record: str = "none", bag_dir: Path | None = None) -> list[dict[str, Any]]:
    """Fly ``runs`` (run_id, FlyConfig) as Dask tasks (:func:`execute_run`), ``window`` in flight at once
    (``runs`` is read as tasks are submitted); write each batch of finished runs as a part (``writer``)
    and pass it to ``on_batch``. ``record`` ("none", "failures", "all") with ``bag_dir``: the ROS 2 bag
    of each recorded run as ``bag_dir/run-<run_id>.mcap``. Returns every record, in the order they finished."""
    from distributed import as_completed
    from distributed.client import FutureCancelledError
    from distributed.scheduler import KilledWorker

    pending = iter(runs)
    keys: dict[str, int] = {}
    ac = as_completed()
    done: list[dict[str, Any]] = []

    def submit_next() -> bool:
        item = next(pending, None)
        if item is None:
            return False
        run_id, config = item
        payload = {"run_id": int(run_id), "config": config, "run_fn": run_fn}
        if record != "none" and bag_dir is not None:
            payload.update(bag=str(bag_path(bag_dir, run_id)), record=record)
        future = client.submit(execute_run, payload, key=f"{key_prefix}-{run_id}", pure=False)
        keys[future.key] = int(run_id)
        ac.add(future)
        return True

    for _ in range(window):
        if not submit_next():
            break
    for batch in ac.batches():
        attempts = client.run_on_scheduler(_attempts_on_scheduler, keys=[f.key for f in batch])
        records = []
        for future in batch:
            run_id = keys.pop(future.key)
            tries = int(attempts.get(future.key, 1))
            try:
                row = future.result()
                row["attempts"] = tries
            except KilledWorker as exc:
                row = error_record(run_id, f"worker died {tries - 1} times running this flight ({exc})", attempts=tries)
            except FutureCancelledError:
                continue
            except Exception as exc:  # noqa: BLE001 - a task that failed outside the flight is still a result
                row = error_record(run_id, _one_line(exc), attempts=tries)
            future.release()
            records.append(row)
        writer.write(records)
        done += records
        if on_batch is not None:
            on_batch(records)
        for _ in range(len(batch)):
            if not submit_next():
                break
    return done
